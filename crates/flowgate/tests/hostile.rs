//! Issue 12 items 5–8, as a hostile user tried them, through the built binary: each scenario
//! gets a clean error naming the file, row, key or value (or, where the input is valid, the right
//! answer), within a deadline — a hang is a failure, not a wait. Each test is named after the
//! bug it pins.

#[allow(dead_code)] // each test binary uses its own part of the helpers
mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::text;
use serde_json::{json, Value};

/// Runs flowgate in `dir`, killing it (and failing the test) if it runs past `secs` seconds.
fn within(secs: u64, dir: &Path, args: &[&str]) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_flowgate"))
        .args(args)
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("flowgate runs");
    let t0 = Instant::now();
    loop {
        if child.try_wait().expect("wait").is_some() {
            return child.wait_with_output().expect("output");
        }
        if t0.elapsed() > Duration::from_secs(secs) {
            let _ = child.kill();
            let o = child.wait_with_output().expect("output");
            panic!(
                "flowgate {args:?} did not finish in {secs} s (a hang):\n{}",
                text(&o)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Runs flowgate (30 s deadline) and returns its text, asserting it failed cleanly (exit 1, an
/// `error:` line, no panic).
fn refused(dir: &Path, args: &[&str]) -> String {
    let o = within(30, dir, args);
    let t = text(&o);
    assert_eq!(
        o.status.code(),
        Some(1),
        "flowgate {args:?} should fail cleanly:\n{t}"
    );
    assert!(t.contains("error:") && !t.contains("panicked"), "{t}");
    t
}

fn accepted(dir: &Path, args: &[&str]) -> String {
    let o = within(30, dir, args);
    let t = text(&o);
    assert!(o.status.success(), "flowgate {args:?} failed:\n{t}");
    t
}

const HEADER: &str = "run,arm,seed,iteration,task,successes,episodes,kind,instrument\n";

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    if let Some(d) = p.parent() {
        std::fs::create_dir_all(d).unwrap();
    }
    std::fs::write(&p, text).unwrap();
    p
}

/// A tare and three canonical scans of one fixed-noise run, two tasks.
fn good_csv() -> String {
    let mut s = String::from(HEADER);
    s.push_str("pre,bc,0,0,pick,24,30,tare,lab\npre,bc,0,0,place,12,30,tare,lab\n");
    for (it, a, b) in [(20, 22, 5), (40, 20, 4), (60, 21, 8)] {
        s.push_str(&format!("f1,F,1,{it},pick,{a},30,canonical,lab\n"));
        s.push_str(&format!("f1,F,1,{it},place,{b},30,canonical,lab\n"));
    }
    s
}

/// A scan record as `flowgate eval` writes it, one task of `episodes` episodes.
fn scan_record(run: &str, iteration: Value, successes: Value, episodes: u64) -> Value {
    let outcomes: Vec<Value> = (0..episodes)
        .map(|e| json!({"episode": e, "success": false, "steps": 10}))
        .collect();
    json!({
        "format": "flowgate.scan/1", "kind": "canonical", "run": run, "arm": "F", "seed": 1,
        "iteration": iteration, "suite": "builtin",
        "protocol": {"episodes_per_task": episodes, "horizon": 10, "sigma_eval": 0.25,
                     "scan_seed": 1, "noise_seed": 1},
        "instrument": {"id": "lab", "host": "h", "device": "cpu", "cpu": "c", "threads": 1,
                       "block_rows": 16, "intra_op_threads": 1, "build": "b",
                       "precision": "fp32"},
        "tasks": [{"task": 0, "name": "t0", "instruction": "i", "successes": successes,
                   "episodes": episodes, "outcomes": outcomes}]
    })
}

/// A run directory with a tare (iteration 0) and a scan at `last`, and a log line per iteration
/// in `logged`.
fn run_dir(root: &Path, last: Value, logged: &[Value]) -> PathBuf {
    let dir = root.join("r1");
    let tare = scan_record("r1", json!(0), json!(0), 2);
    write(&dir, "scans/iter_000000.json", &tare.to_string());
    let scan = scan_record("r1", last, json!(0), 2);
    write(&dir, "scans/iter_000020.json", &scan.to_string());
    let log: String = logged
        .iter()
        .map(|i| {
            format!(
                "{}\n",
                json!({"iteration": i, "sigma_mean": 0.25, "sigma_per_task": [0.25]})
            )
        })
        .collect();
    write(&dir, "log.jsonl", &log);
    dir
}

// ---- item 5: counts near 2^62 wrapped silently; `stats fisher` hung ----

#[test]
fn counts_near_2_pow_62_are_refused_with_file_row_and_value() {
    let d = tempfile::tempdir().unwrap();
    let big = 1u64 << 62;
    let s = good_csv().replace(
        "f1,F,1,60,pick,21,30",
        &format!("f1,F,1,60,pick,{},{big}", big - 9),
    );
    write(d.path(), "big.csv", &s);
    for cmd in ["collapse", "rescoring", "survival"] {
        let t = refused(d.path(), &[cmd, "big.csv"]);
        assert!(
            t.contains("big.csv: row 7 (line 8), column `successes`")
                && t.contains(&(big - 9).to_string())
                && t.contains("too large"),
            "{cmd}: {t}"
        );
    }
    // The same in a scan record.
    let rec = scan_record("r1", json!(20), json!(big), 2).to_string();
    write(d.path(), "scan.json", &rec);
    let t = refused(d.path(), &["collapse", "scan.json"]);
    assert!(
        t.contains("scan.json: field `tasks[0].successes`") && t.contains("too large"),
        "{t}"
    );
}

#[test]
fn a_report_of_wrapping_counts_fails_and_leaves_the_good_report_as_it_was() {
    let d = tempfile::tempdir().unwrap();
    write(d.path(), "good.csv", &good_csv());
    accepted(d.path(), &["report", "good.csv", "--out", "rep"]);
    let before: Vec<(String, Vec<u8>)> = files(&d.path().join("rep"));
    assert!(before.iter().any(|(n, _)| n == "report.md"), "{before:?}");
    let big = 1u64 << 62;
    let s = good_csv().replace(
        "f1,F,1,60,pick,21,30",
        &format!("f1,F,1,60,pick,{},{big}", big - 9),
    );
    write(d.path(), "big.csv", &s);
    refused(d.path(), &["report", "big.csv", "--out", "rep"]);
    // A report that fails while it draws (here: a window of no scans) leaves it as well.
    refused(
        d.path(),
        &["report", "good.csv", "--out", "rep", "--window", "0"],
    );
    assert_eq!(files(&d.path().join("rep")), before);
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().into_string().unwrap(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn stats_fisher_with_counts_of_1e9_answers_without_hanging() {
    let d = tempfile::tempdir().unwrap();
    let t = accepted(
        d.path(),
        &[
            "stats",
            "fisher",
            "1000000000",
            "999900000",
            "999900000",
            "1000000000",
            "--json",
        ],
    );
    let v: Value = serde_json::from_str(&t[..t.rfind('}').unwrap() + 1]).unwrap();
    // scipy.stats.fisher_exact gives 0.0015651473694444282 (tests/oracle.rs checks more).
    let p = v["p"].as_f64().unwrap();
    assert!((p - 0.0015651473694444282).abs() < 1e-8, "{p}");
    let t = refused(
        d.path(),
        &["stats", "fisher", "18446744073709551615", "1", "1", "1"],
    );
    assert!(t.contains("2^40"), "{t}");
}

// ---- item 6: silently accepted inputs ----

#[test]
fn collapse_window_0_is_refused() {
    let d = tempfile::tempdir().unwrap();
    write(d.path(), "good.csv", &good_csv());
    let t = refused(d.path(), &["collapse", "good.csv", "--window", "0"]);
    assert!(
        t.contains("--window 0") && t.contains("at least 1 scan"),
        "{t}"
    );
}

#[test]
fn a_duplicated_csv_header_column_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let s = good_csv().replacen("kind,instrument\n", "kind,instrument,successes\n", 1);
    let s = s
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 0 {
                l.to_string()
            } else {
                format!("{l},0")
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    write(d.path(), "dup.csv", &s);
    let t = refused(d.path(), &["collapse", "dup.csv"]);
    assert!(
        t.contains("dup.csv: row 0 (line 1), column `successes`") && t.contains("twice"),
        "{t}"
    );
}

#[test]
fn run_iterations_0_is_refused_before_any_work() {
    let d = tempfile::tempdir().unwrap();
    let t = refused(
        d.path(),
        &[
            "train",
            "--pretrained",
            "nowhere",
            "--out",
            "run",
            "--set",
            "run.iterations=0",
        ],
    );
    assert!(
        t.contains("run.iterations") && t.contains("at least 1"),
        "{t}"
    );
    assert!(!d.path().join("run").exists());
}

// ---- item 7: unbounded sizes ----

#[test]
fn unbounded_configuration_sizes_are_refused_naming_the_key_before_any_work() {
    let d = tempfile::tempdir().unwrap();
    for (set, key) in [
        ("rollout.slots_per_task=1000000", "rollout.slots_per_task"),
        (
            "rollout.slots_per_task=2305843009213693952",
            "rollout.slots_per_task",
        ),
        ("rollout.steps=1000000000000", "rollout.steps"),
        (
            "scan.episodes_per_task=1000000000000",
            "scan.episodes_per_task",
        ),
        ("threads=1000000", "threads"),
        ("policy.hidden=1000000000", "policy.hidden"),
    ] {
        for cmd in [
            vec!["train", "--pretrained", "nowhere", "--out", "run"],
            vec!["pretrain", "--out", "pre"],
        ] {
            let mut args = cmd.clone();
            args.extend(["--set", set]);
            let t = refused(d.path(), &args);
            assert!(t.contains(key) && t.contains("too large"), "{set}: {t}");
        }
        assert!(!d.path().join("run").exists() && !d.path().join("pre").exists());
    }
}

#[test]
fn eval_envs_100000000_is_refused_before_any_work() {
    let d = tempfile::tempdir().unwrap();
    for (flag, v) in [
        ("--envs", "100000000"),
        ("--threads", "1000000"),
        ("--episodes-per-task", "1000000000000"),
    ] {
        let t = refused(
            d.path(),
            &["eval", "--ckpt", "nowhere", "--out", "s.json", flag, v],
        );
        assert!(t.contains(flag) && t.contains("too large"), "{flag}: {t}");
    }
    // `flowgate bench` (the speed merge) takes the same bounds before it builds anything.
    for (flag, v) in [
        ("--threads", "1,1000000"),
        ("--train-iterations", "1000000000000"),
    ] {
        let t = refused(
            d.path(),
            &["bench", "--size", "tiny", "--python", "none", flag, v],
        );
        assert!(t.contains(flag) && t.contains("too large"), "{flag}: {t}");
    }
}

#[test]
fn allocation_iterations_4000000000_finishes_at_once() {
    let d = tempfile::tempdir().unwrap();
    let logged: Vec<Value> = (0..20).map(|i| json!(i)).collect();
    run_dir(d.path(), json!(20), &logged);
    let t = accepted(
        d.path(),
        &["allocation", "r1", "--iterations", "4000000000", "--json"],
    );
    let v: Value = serde_json::from_str(&t[..t.rfind('}').unwrap() + 1]).unwrap();
    let r = &v["runs"][0];
    assert_eq!(r["present"], 20);
    assert_eq!(r["missing"], json!([[20, 3_999_999_999u64]]));
    accepted(
        d.path(),
        &["allocation", "r1", "--iterations", "18446744073709551615"],
    );
}

#[test]
fn a_scan_or_log_line_at_iteration_u64_max_is_refused_by_every_reader() {
    let d = tempfile::tempdir().unwrap();
    let logged: Vec<Value> = (0..20).map(|i| json!(i)).collect();
    run_dir(d.path(), json!(u64::MAX), &logged);
    for cmd in [
        vec!["collapse", "r1"],
        vec!["survival", "r1"],
        vec!["rescoring", "r1"],
        vec!["allocation", "r1"],
        vec!["report", "r1", "--out", "rep"],
    ] {
        let t = refused(d.path(), &cmd);
        assert!(
            t.contains("iter_000020.json: field `iteration`") && t.contains("too large"),
            "{cmd:?}: {t}"
        );
    }
    assert!(!d.path().join("rep").exists());
    let e = tempfile::tempdir().unwrap();
    run_dir(e.path(), json!(20), &[json!(0), json!(u64::MAX)]);
    let t = refused(e.path(), &["allocation", "r1"]);
    assert!(
        t.contains("log.jsonl: field `line 2: iteration`") && t.contains("too large"),
        "{t}"
    );
}

// ---- item 8: messages ----

#[test]
fn a_count_of_18446744073709551616_is_too_large_not_fractional() {
    let d = tempfile::tempdir().unwrap();
    let s = good_csv().replace(
        "f1,F,1,60,pick,21,30",
        "f1,F,1,60,pick,21,18446744073709551616",
    );
    write(d.path(), "big.csv", &s);
    let t = refused(d.path(), &["collapse", "big.csv"]);
    assert!(
        t.contains("column `episodes`: 18446744073709551616 is too large")
            && !t.contains("whole number"),
        "{t}"
    );
    let rec = scan_record("r1", json!(20), json!(0), 2)
        .to_string()
        .replace("\"iteration\":20", "\"iteration\":18446744073709551616");
    write(d.path(), "scan.json", &rec);
    let t = refused(d.path(), &["collapse", "scan.json"]);
    assert!(
        t.contains("field `iteration`") && t.contains("too large"),
        "{t}"
    );
}

#[test]
fn a_json_scan_with_a_byte_order_mark_is_read_as_csv_is() {
    let d = tempfile::tempdir().unwrap();
    let dir = run_dir(d.path(), json!(20), &[json!(0)]);
    for f in [
        "scans/iter_000000.json",
        "scans/iter_000020.json",
        "log.jsonl",
    ] {
        let p = dir.join(f);
        let mut b = "\u{feff}".as_bytes().to_vec();
        b.extend(std::fs::read(&p).unwrap());
        std::fs::write(&p, b).unwrap();
    }
    accepted(d.path(), &["collapse", "r1"]);
    accepted(d.path(), &["allocation", "r1"]);
    write(d.path(), "bom.csv", &format!("\u{feff}{}", good_csv()));
    accepted(d.path(), &["collapse", "bom.csv"]);
}

#[test]
fn a_failed_report_leaves_no_empty_out_folder() {
    let d = tempfile::tempdir().unwrap();
    write(d.path(), "good.csv", &good_csv());
    refused(
        d.path(),
        &["report", "good.csv", "--out", "a/b/rep", "--window", "0"],
    );
    assert!(!d.path().join("a").exists());
    refused(d.path(), &["report", "missing.csv", "--out", "rep"]);
    assert!(!d.path().join("rep").exists());
}

#[test]
fn the_rescoring_error_names_the_files() {
    let d = tempfile::tempdir().unwrap();
    let mut s = String::from(HEADER);
    s.push_str("k,K,1,0,all,100,210,canonical,lab\n");
    s.push_str("k,K,1,200,all,100,210,canonical,lab\n");
    s.push_str("k,K,1,200,all,100,210,repeat,lab\n");
    s.push_str("k,K,1,200,all,100,300,repeat,lab\n");
    write(d.path(), "r.csv", &s);
    let t = refused(d.path(), &["rescoring", "r.csv"]);
    assert!(
        t.contains("different episode totals")
            && t.contains("210 episodes in r.csv row 2")
            && t.contains("300 episodes in r.csv row 4"),
        "{t}"
    );
}

// ---- fuzz findings: inputs `tests/fuzz.rs` found on the old main, in tests/fuzz/findings/ ----

fn finding(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz/findings")
        .join(name)
        .display()
        .to_string()
}

/// `example.csv` with one repeat scan's `episodes` set to u64::MAX: the scan's total overflowed
/// ("attempt to add with overflow" in debug) in rescoring and collapse.
#[test]
fn fuzz_finding_a_repeat_scan_of_u64_max_episodes_overflowed_its_total() {
    let d = tempfile::tempdir().unwrap();
    let f = finding("csv_repeat_episodes_u64_max.csv");
    for cmd in ["rescoring", "collapse"] {
        let t = refused(d.path(), &[cmd, &f]);
        assert!(
            t.contains("row 11 (line 12), column `episodes`: 18446744073709551615 is too large"),
            "{cmd}: {t}"
        );
    }
}

/// `example.csv` with one canonical scan's `episodes` set to u64::MAX: the pooled sums
/// overflowed.
#[test]
fn fuzz_finding_a_canonical_scan_of_u64_max_episodes_overflowed_the_pooled_sums() {
    let d = tempfile::tempdir().unwrap();
    let f = finding("csv_canonical_episodes_u64_max.csv");
    for cmd in ["collapse", "survival", "report"] {
        let mut args = vec![cmd, f.as_str()];
        if cmd == "report" {
            args.extend(["--out", "rep"]);
        }
        let t = refused(d.path(), &args);
        assert!(
            t.contains("row 9 (line 10), column `episodes`: 18446744073709551615 is too large"),
            "{cmd}: {t}"
        );
    }
    assert!(!d.path().join("rep").exists());
}

/// A canonical scan at iteration 9223372036854775807 beside a log: allocation listed every
/// missing iteration up to it (a hang, then a 17 GB allocation that aborted). Refused now; and
/// at an iteration within the bound, the missing ones are ranges, read in no time.
#[test]
fn fuzz_finding_a_scan_at_iteration_i64_max_made_allocation_list_every_missing_iteration() {
    let d = tempfile::tempdir().unwrap();
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz");
    let run = d.path().join("run");
    std::fs::create_dir_all(run.join("scans")).unwrap();
    for e in std::fs::read_dir(corpus.join("scan")).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, run.join("scans").join(p.file_name().unwrap())).unwrap();
    }
    std::fs::copy(corpus.join("log/log.jsonl"), run.join("log.jsonl")).unwrap();
    let found = std::fs::read_to_string(finding("scan_iteration_i64_max.json")).unwrap();
    std::fs::write(run.join("scans/iter_000003.json"), &found).unwrap();
    let t = refused(d.path(), &["allocation", "run"]);
    assert!(
        t.contains("iter_000003.json: field `iteration`: 9223372036854775807 is too large"),
        "{t}"
    );
    let within = found.replace("9223372036854775807", "4000000000");
    std::fs::write(run.join("scans/iter_000003.json"), within).unwrap();
    let t = accepted(d.path(), &["allocation", "run", "--json"]);
    let v: Value = serde_json::from_str(&t[..t.rfind('}').unwrap() + 1]).unwrap();
    assert_eq!(
        v["runs"][0]["missing"],
        json!([[2, 3_999_999_999u64]]),
        "{t}"
    );
}
