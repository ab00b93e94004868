#!/usr/bin/env bash
# Renders REPORT_DIR/report.html in headless Chromium and checks that every figure it embeds
# loaded: the page's own script writes each <img>'s naturalWidth into the DOM, which Chromium
# dumps after the load event. Exit 0 when every figure decoded, 1 when one did not (or the page
# has none), 2 when Chromium is missing.
#
#   bash scripts/check-report-html.sh runs/quick/report
set -euo pipefail

dir=${1:?usage: scripts/check-report-html.sh REPORT_DIR}
html="$dir/report.html"
if [ ! -s "$html" ]; then
  echo "check-report-html: $html is missing or empty" >&2
  exit 1
fi
chrome=$(command -v chromium || command -v chromium-browser || command -v google-chrome || true)
if [ -z "$chrome" ]; then
  echo "check-report-html: chromium is not installed (Debian: apt-get install chromium)" >&2
  exit 2
fi
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
url="file://$(cd "$dir" && pwd)/report.html"
dom=$("$chrome" --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
  --disable-background-networking --disable-component-update --disable-sync \
  --user-data-dir="$profile" --virtual-time-budget=15000 --dump-dom "$url" 2>"$profile/stderr") || {
  echo "check-report-html: chromium failed on $url:" >&2
  tail -n 20 "$profile/stderr" >&2
  exit 1
}
expected=$(grep -o '<img src="[^"]*"' "$html" | wc -l)
lines=$(printf '%s\n' "$dom" | sed -e 's/<pre id="figure-check">//' -e 's/<\/pre>//' | grep -E '^(figure [^ ]+ naturalWidth=[0-9]+ complete=(true|false)|figures [0-9]+)$' || true)
reported=$(printf '%s\n' "$lines" | sed -n 's/^figures \([0-9]*\)$/\1/p')
if [ -z "$reported" ]; then
  echo "check-report-html: the page's figure check did not run (no 'figures N' line in the DOM)" >&2
  exit 1
fi
bad=$(printf '%s\n' "$lines" | grep -E '^figure ' | grep -Ev 'naturalWidth=[1-9][0-9]* complete=true' || true)
ok=$(printf '%s\n' "$lines" | grep -Ec 'naturalWidth=[1-9][0-9]* complete=true' || true)
printf '%s\n' "$lines" | grep -E '^figure ' || true
if [ "$expected" -eq 0 ]; then
  echo "check-report-html: $html embeds no figure" >&2
  exit 1
fi
if [ "$reported" -ne "$expected" ] || [ -n "$bad" ] || [ "$ok" -ne "$expected" ]; then
  echo "check-report-html: $ok of $expected figures loaded in $html" >&2
  [ -n "$bad" ] && printf 'not loaded: %s\n' "$bad" >&2
  exit 1
fi
echo "check-report-html: all $expected figures loaded in $html"
