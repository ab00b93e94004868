//! The report as a document of plain blocks, rendered two ways: Markdown (`report.md`) and a
//! self-contained HTML page (`report.html`) whose figures are relative `<img>` paths. Keeping the
//! content structured, rather than converting Markdown, means both files carry the same numbers.

use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};

/// One block of content.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum Block {
    /// A paragraph; `code` spans in backticks are kept as code in both renderings.
    Para(String),
    /// A table; every row has the headers' length (shorter rows are padded with empty cells).
    Table {
        headers: Vec<String>,
        rows: Vec<Vec<String>>,
    },
    /// A PNG in the report directory, by file name, with its caption.
    Figure { file: String, caption: String },
    /// A bulleted list.
    List(Vec<String>),
    /// Preformatted text.
    Code(String),
}

/// A titled section.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Section {
    pub title: String,
    pub blocks: Vec<Block>,
}

impl Section {
    pub fn new(title: impl Into<String>) -> Section {
        Section {
            title: title.into(),
            blocks: Vec::new(),
        }
    }
    pub fn para(&mut self, text: impl Into<String>) -> &mut Self {
        self.blocks.push(Block::Para(text.into()));
        self
    }
    pub fn table<S: AsRef<str>>(&mut self, headers: &[S], rows: Vec<Vec<String>>) -> &mut Self {
        self.blocks.push(Block::Table {
            headers: headers.iter().map(|h| h.as_ref().to_string()).collect(),
            rows,
        });
        self
    }
    pub fn figure(&mut self, file: impl Into<String>, caption: impl Into<String>) -> &mut Self {
        self.blocks.push(Block::Figure {
            file: file.into(),
            caption: caption.into(),
        });
        self
    }
    pub fn list(&mut self, items: Vec<String>) -> &mut Self {
        self.blocks.push(Block::List(items));
        self
    }
    pub fn code(&mut self, text: impl Into<String>) -> &mut Self {
        self.blocks.push(Block::Code(text.into()));
        self
    }
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Document {
    pub title: String,
    pub preamble: Vec<Block>,
    pub sections: Vec<Section>,
}

fn md_cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

fn html_escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

/// Escapes text for HTML and turns `code` spans into `<code>` elements.
fn html_inline(s: &str) -> String {
    let mut out = String::new();
    for (i, part) in s.split('`').enumerate() {
        if i % 2 == 1 {
            out.push_str("<code>");
            out.push_str(&html_escape(part));
            out.push_str("</code>");
        } else {
            out.push_str(&html_escape(part));
        }
    }
    out
}

/// A slug for section anchors: lowercase ASCII letters and digits joined by `-`.
fn slug(s: &str) -> String {
    let mut out = String::new();
    for c in s.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('-') && !out.is_empty() {
            out.push('-');
        }
    }
    out.trim_end_matches('-').to_string()
}

fn padded(row: &[String], n: usize) -> Vec<String> {
    let mut r: Vec<String> = row.iter().take(n).cloned().collect();
    r.resize(n, String::new());
    r
}

fn md_block(b: &Block, out: &mut String) {
    match b {
        Block::Para(t) => {
            out.push_str(t);
            out.push_str("\n\n");
        }
        Block::Table { headers, rows } => {
            let n = headers.len();
            out.push_str(&format!(
                "| {} |\n",
                headers
                    .iter()
                    .map(|h| md_cell(h))
                    .collect::<Vec<_>>()
                    .join(" | ")
            ));
            out.push_str(&format!("|{}\n", "---|".repeat(n)));
            for r in rows {
                out.push_str(&format!(
                    "| {} |\n",
                    padded(r, n)
                        .iter()
                        .map(|c| md_cell(c))
                        .collect::<Vec<_>>()
                        .join(" | ")
                ));
            }
            out.push('\n');
        }
        Block::Figure { file, caption } => {
            out.push_str(&format!(
                "![{}]({file})\n\n*{caption}*\n\n",
                md_cell(caption)
            ));
        }
        Block::List(items) => {
            for i in items {
                out.push_str(&format!("- {i}\n"));
            }
            out.push('\n');
        }
        Block::Code(t) => {
            out.push_str("```\n");
            out.push_str(t.trim_end());
            out.push_str("\n```\n\n");
        }
    }
}

fn html_block(b: &Block, out: &mut String) {
    match b {
        Block::Para(t) => out.push_str(&format!("<p>{}</p>\n", html_inline(t))),
        Block::Table { headers, rows } => {
            let n = headers.len();
            out.push_str("<table>\n<thead><tr>");
            for h in headers {
                out.push_str(&format!("<th>{}</th>", html_inline(h)));
            }
            out.push_str("</tr></thead>\n<tbody>\n");
            for r in rows {
                out.push_str("<tr>");
                for c in padded(r, n) {
                    out.push_str(&format!("<td>{}</td>", html_inline(&c)));
                }
                out.push_str("</tr>\n");
            }
            out.push_str("</tbody>\n</table>\n");
        }
        Block::Figure { file, caption } => out.push_str(&format!(
            "<figure><img src=\"{}\" alt=\"{}\"><figcaption>{}</figcaption></figure>\n",
            html_escape(file),
            html_escape(caption),
            html_inline(caption)
        )),
        Block::List(items) => {
            out.push_str("<ul>\n");
            for i in items {
                out.push_str(&format!("<li>{}</li>\n", html_inline(i)));
            }
            out.push_str("</ul>\n");
        }
        Block::Code(t) => out.push_str(&format!("<pre>{}</pre>\n", html_escape(t.trim_end()))),
    }
}

const STYLE: &str = "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;\
color:#222}table{border-collapse:collapse;margin:0.5em 0 1.5em;font-size:0.9em}\
th,td{border:1px solid #ccc;padding:2px 8px;text-align:right}th{background:#f2f2f2}\
td:first-child,th:first-child{text-align:left}figure{margin:1em 0}img{max-width:100%;\
border:1px solid #ddd}figcaption{font-style:italic;color:#555}code,pre{background:#f6f6f6}\
pre{padding:0.5em;overflow-x:auto}#figure-check{display:none}";

/// Written into the page so a headless browser can report, in the DOM it dumps, whether every
/// figure decoded (`naturalWidth` > 0): `scripts/check-report-html.sh` reads these lines.
const CHECK_SCRIPT: &str = "<pre id=\"figure-check\"></pre>\n<script>\n\
window.addEventListener('load', function () {\n\
  var out = [];\n\
  var imgs = document.getElementsByTagName('img');\n\
  for (var i = 0; i < imgs.length; i++) {\n\
    out.push('figure ' + imgs[i].getAttribute('src') + ' naturalWidth=' + imgs[i].naturalWidth +\n\
             ' complete=' + imgs[i].complete);\n\
  }\n\
  out.push('figures ' + imgs.length);\n\
  document.getElementById('figure-check').textContent = out.join('\\n');\n\
});\n</script>\n";

impl Document {
    pub fn to_markdown(&self) -> String {
        let mut out = format!("# {}\n\n", self.title);
        for b in &self.preamble {
            md_block(b, &mut out);
        }
        if self.sections.len() > 1 {
            for s in &self.sections {
                out.push_str(&format!("- [{}](#{})\n", s.title, slug(&s.title)));
            }
            out.push('\n');
        }
        for s in &self.sections {
            out.push_str(&format!("## {}\n\n", s.title));
            for b in &s.blocks {
                md_block(b, &mut out);
            }
        }
        out
    }

    pub fn to_html(&self) -> String {
        let mut out = format!(
            "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
             <title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>{}</h1>\n",
            html_escape(&self.title),
            html_escape(&self.title)
        );
        for b in &self.preamble {
            html_block(b, &mut out);
        }
        if self.sections.len() > 1 {
            out.push_str("<ul>\n");
            for s in &self.sections {
                out.push_str(&format!(
                    "<li><a href=\"#{}\">{}</a></li>\n",
                    slug(&s.title),
                    html_escape(&s.title)
                ));
            }
            out.push_str("</ul>\n");
        }
        for s in &self.sections {
            out.push_str(&format!(
                "<h2 id=\"{}\">{}</h2>\n",
                slug(&s.title),
                html_escape(&s.title)
            ));
            for b in &s.blocks {
                html_block(b, &mut out);
            }
        }
        out.push_str(CHECK_SCRIPT);
        out.push_str("</body>\n</html>\n");
        out
    }

    /// Replaces `from` by `to` in every text of the document (e.g. an absolute directory prefix
    /// by nothing, so that the report names files relative to the campaign's output root).
    pub fn replace_text(&mut self, from: &str, to: &str) {
        if from.is_empty() {
            return;
        }
        let r = |s: &mut String| {
            if s.contains(from) {
                *s = s.replace(from, to);
            }
        };
        let fix = |b: &mut Block| match b {
            Block::Para(t) | Block::Code(t) => r(t),
            Block::Table { headers, rows } => {
                headers.iter_mut().for_each(r);
                rows.iter_mut().flatten().for_each(r);
            }
            Block::Figure { caption, .. } => r(caption),
            Block::List(items) => items.iter_mut().for_each(r),
        };
        self.preamble.iter_mut().for_each(fix);
        for s in &mut self.sections {
            r(&mut s.title);
            s.blocks.iter_mut().for_each(fix);
        }
    }

    /// File names of every figure the document shows, in order.
    pub fn figures(&self) -> Vec<&str> {
        self.preamble
            .iter()
            .chain(self.sections.iter().flat_map(|s| s.blocks.iter()))
            .filter_map(|b| match b {
                Block::Figure { file, .. } => Some(file.as_str()),
                _ => None,
            })
            .collect()
    }

    /// Writes `report.md` and `report.html` into `dir` (atomically). Every figure the document
    /// names must already be a file in `dir`: a report that points at a missing figure is refused.
    pub fn write(&self, dir: &Path) -> Result<()> {
        for f in self.figures() {
            let p = dir.join(f);
            match std::fs::metadata(&p) {
                Ok(m) if m.is_file() && m.len() > 0 => {}
                _ => {
                    return Err(Error::Plot {
                        path: p,
                        reason: "the report names this figure but it was not written".into(),
                    })
                }
            }
        }
        write_atomic(&dir.join("report.md"), self.to_markdown().as_bytes())?;
        write_atomic(&dir.join("report.html"), self.to_html().as_bytes())
    }
}

/// Temporary name in the same directory, fsync, rename: a reader sees the old file or the new
/// one, never a part.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| Error::io("create directory", dir, e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let res = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    res.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io("write", path, e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc() -> Document {
        let mut s = Section::new("Plateau pool");
        s.para("pooled over `5` scans <b>")
            .table(&["run", "rate"], vec![vec!["a|b".into(), "0.5".into()]])
            .figure("curves.png", "Learning curves");
        Document {
            title: "T & R".into(),
            preamble: vec![],
            sections: vec![s, Section::new("Other")],
        }
    }

    #[test]
    fn markdown_escapes_pipes_and_links_sections() {
        let md = doc().to_markdown();
        assert!(md.contains("| a\\|b | 0.5 |"), "{md}");
        assert!(md.contains("- [Plateau pool](#plateau-pool)"), "{md}");
        assert!(md.contains("![Learning curves](curves.png)"), "{md}");
    }

    #[test]
    fn html_escapes_text_and_keeps_code_and_images() {
        let h = doc().to_html();
        assert!(h.contains("<title>T &amp; R</title>"));
        assert!(
            h.contains("pooled over <code>5</code> scans &lt;b&gt;"),
            "{h}"
        );
        assert!(h.contains("<img src=\"curves.png\""));
        assert!(h.contains("<h2 id=\"plateau-pool\">"));
        assert!(h.contains("id=\"figure-check\""));
    }

    #[test]
    fn write_refuses_a_missing_figure() {
        let dir = tempfile::tempdir().unwrap();
        let e = doc().write(dir.path()).unwrap_err().to_string();
        assert!(e.contains("curves.png") && e.contains("not written"), "{e}");
        assert!(!dir.path().join("report.md").exists());
    }
}
