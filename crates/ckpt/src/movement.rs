//! Parameter movement of a run, read from its kept checkpoints (paper appendix "Parameter
//! movement"): diff tables over windows `a-b`, and movement of every group from a base iteration
//! (normally 0, the starting weights) at every kept checkpoint.
//!
//! Every endpoint is sha256-verified before it is read. A window whose endpoint is absent or does
//! not verify is *unmeasured*, with the reason; it is never reported as zero movement.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::checkpoint::{list_checkpoints, verify, MODEL_FILE};
use crate::diff::{diff_files, DiffOptions, DiffReport, GroupStats};
use crate::error::{CkptError, Result};
use crate::render::fmt_rel;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Window {
    pub start: u64,
    pub end: u64,
}

/// Parses `0-40,100-140,160-200`.
pub fn parse_windows(spec: &str) -> Result<Vec<Window>> {
    let mut out = Vec::new();
    for part in spec.split(',').map(str::trim) {
        let bad = |reason: &str| CkptError::BadWindow {
            spec: part.to_string(),
            reason: reason.to_string(),
        };
        let (s, e) = part.split_once('-').ok_or_else(|| bad("no '-'"))?;
        let start: u64 = s
            .trim()
            .parse()
            .map_err(|_| bad("start is not a non-negative integer"))?;
        let end: u64 = e
            .trim()
            .parse()
            .map_err(|_| bad("end is not a non-negative integer"))?;
        if end <= start {
            return Err(bad("end must be after start"));
        }
        out.push(Window { start, end });
    }
    Ok(out)
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum WindowResult {
    Measured {
        window: Window,
        report: Box<DiffReport>,
    },
    Unmeasured {
        window: Window,
        reason: String,
    },
}

impl WindowResult {
    pub fn window(&self) -> Window {
        match self {
            WindowResult::Measured { window, .. } | WindowResult::Unmeasured { window, .. } => {
                *window
            }
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MovementReport {
    pub run: PathBuf,
    /// Iterations with an `iter_NNNNNN` directory (verified or not).
    pub kept: Vec<u64>,
    pub windows: Vec<WindowResult>,
}

/// The run's checkpoints, each verified at most once.
struct Kept {
    ckpt_dir: PathBuf,
    dirs: BTreeMap<u64, PathBuf>,
    verified: BTreeMap<u64, std::result::Result<PathBuf, String>>,
}

impl Kept {
    fn open(run_dir: &Path) -> Result<Kept> {
        Ok(Kept {
            ckpt_dir: run_dir.join("ckpt"),
            dirs: list_checkpoints(run_dir)?.into_iter().collect(),
            verified: BTreeMap::new(),
        })
    }

    fn iterations(&self) -> Vec<u64> {
        self.dirs.keys().copied().collect()
    }

    /// The verified model file of an iteration, or why there is none.
    fn model(&mut self, it: u64) -> std::result::Result<PathBuf, String> {
        if let Some(r) = self.verified.get(&it) {
            return r.clone();
        }
        let r = match self.dirs.get(&it) {
            None => Err(format!(
                "no checkpoint iter_{it:06} in {} (kept: {})",
                self.ckpt_dir.display(),
                list_iters(&self.iterations())
            )),
            Some(dir) => match verify(dir) {
                Err(e) => Err(format!("iter_{it:06} fails verification: {e}")),
                Ok(m) if !m.files.contains_key(MODEL_FILE) => {
                    Err(format!("iter_{it:06} has no {MODEL_FILE} in its manifest"))
                }
                Ok(_) => Ok(dir.join(MODEL_FILE)),
            },
        };
        self.verified.insert(it, r.clone());
        r
    }
}

fn list_iters(its: &[u64]) -> String {
    if its.is_empty() {
        return "none".into();
    }
    its.iter()
        .map(u64::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Diff tables for each window of a run.
pub fn movement(run_dir: &Path, windows: &[Window], opts: &DiffOptions) -> Result<MovementReport> {
    let mut kept = Kept::open(run_dir)?;
    let mut out = Vec::with_capacity(windows.len());
    for &w in windows {
        let a = kept.model(w.start);
        let b = kept.model(w.end);
        let res = match (a, b) {
            (Ok(a), Ok(b)) => WindowResult::Measured {
                window: w,
                report: Box::new(diff_files(&a, &b, opts)?),
            },
            (a, b) => {
                let reasons: Vec<String> = [("start", a), ("end", b)]
                    .into_iter()
                    .filter_map(|(which, r)| r.err().map(|e| format!("{which}: {e}")))
                    .collect();
                WindowResult::Unmeasured {
                    window: w,
                    reason: reasons.join("; "),
                }
            }
        };
        out.push(res);
    }
    Ok(MovementReport {
        run: run_dir.to_path_buf(),
        kept: kept.iterations(),
        windows: out,
    })
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FromBasePoint {
    pub iteration: u64,
    /// The configured groups, `other`, then `total` — the same order as [`FromBaseReport::groups`].
    pub groups: Vec<GroupStats>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FromBaseReport {
    pub run: PathBuf,
    pub base: u64,
    pub groups: Vec<String>,
    pub points: Vec<FromBasePoint>,
    /// Kept checkpoints that could not be read, with the reason.
    pub unmeasured: Vec<(u64, String)>,
}

/// Movement of every group from `base` at every other kept checkpoint.
pub fn movement_from(run_dir: &Path, base: u64, opts: &DiffOptions) -> Result<FromBaseReport> {
    let mut kept = Kept::open(run_dir)?;
    let base_model = kept.model(base).map_err(|reason| CkptError::BadRun {
        run: run_dir.to_path_buf(),
        reason: format!("base of --from {base}: {reason}"),
    })?;
    let mut groups: Vec<String> = opts
        .groups
        .groups()
        .iter()
        .map(|g| g.name.clone())
        .collect();
    groups.push(crate::groups::OTHER.into());
    groups.push(crate::groups::TOTAL.into());
    let mut points = Vec::new();
    let mut unmeasured = Vec::new();
    for it in kept.iterations() {
        if it == base {
            continue;
        }
        match kept.model(it) {
            Err(reason) => unmeasured.push((it, reason)),
            Ok(m) => {
                let r = diff_files(&base_model, &m, opts)?;
                let mut g = r.groups;
                g.push(r.total);
                points.push(FromBasePoint {
                    iteration: it,
                    groups: g,
                });
            }
        }
    }
    Ok(FromBaseReport {
        run: run_dir.to_path_buf(),
        base,
        groups,
        points,
        unmeasured,
    })
}

fn pct(v: Option<f64>) -> String {
    v.map(|p| format!("{p:.2}")).unwrap_or_else(|| "-".into())
}

fn metric_table(
    out: &mut String,
    title: &str,
    group_names: &[String],
    rows: &[(String, Option<&[GroupStats]>, &str)],
    cell: fn(&GroupStats) -> String,
) {
    let _ = writeln!(out, "{title}");
    let _ = write!(out, "{:<12}", "window");
    for g in group_names {
        let _ = write!(out, " {g:>12}");
    }
    let _ = writeln!(out);
    for (label, stats, reason) in rows {
        let _ = write!(out, "{label:<12}");
        match stats {
            Some(stats) => {
                for s in stats.iter() {
                    let _ = write!(out, " {:>12}", cell(s));
                }
            }
            None => {
                let _ = write!(out, " UNMEASURED: {reason}");
            }
        }
        let _ = writeln!(out);
    }
}

fn rel_cell(s: &GroupStats) -> String {
    if s.tensors == 0 {
        "-".into()
    } else {
        fmt_rel(s.rel_frobenius)
    }
}

/// Three tables, one row per window: relative Frobenius, bit-identical tensor %, bit-identical
/// element % of each group; unmeasured windows carry their reason.
pub fn render_movement(r: &MovementReport) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "run: {}", r.run.display());
    let _ = writeln!(out, "kept checkpoints: {}", list_iters(&r.kept));
    let mut names: Option<Vec<String>> = None;
    let mut rows: Vec<(String, Option<Vec<GroupStats>>, String)> = Vec::new();
    for w in &r.windows {
        let label = format!("{}-{}", w.window().start, w.window().end);
        match w {
            WindowResult::Measured { report, .. } => {
                let mut g = report.groups.clone();
                g.push(report.total.clone());
                names.get_or_insert_with(|| g.iter().map(|s| s.name.clone()).collect());
                rows.push((label, Some(g), String::new()));
            }
            WindowResult::Unmeasured { reason, .. } => rows.push((label, None, reason.clone())),
        }
    }
    let names = names.unwrap_or_default();
    let rows: Vec<(String, Option<&[GroupStats]>, &str)> = rows
        .iter()
        .map(|(l, g, r)| (l.clone(), g.as_deref(), r.as_str()))
        .collect();
    metric_table(
        &mut out,
        "relative Frobenius movement ||W_end - W_start|| / ||W_start||",
        &names,
        &rows,
        rel_cell,
    );
    metric_table(
        &mut out,
        "bit-identical tensors % (no element changed across the window)",
        &names,
        &rows,
        |s| pct(s.identical_tensor_pct),
    );
    metric_table(
        &mut out,
        "bit-identical elements % (absorbed fraction)",
        &names,
        &rows,
        |s| pct(s.identical_element_pct),
    );
    out
}

/// One row per kept checkpoint: relative Frobenius of each group from the base.
pub fn render_from_base(r: &FromBaseReport) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "run: {}", r.run.display());
    let _ = writeln!(
        out,
        "relative Frobenius movement from iteration {} ||W_t - W_{}|| / ||W_{}||",
        r.base, r.base, r.base
    );
    let _ = write!(out, "{:<10}", "iteration");
    for g in &r.groups {
        let _ = write!(out, " {g:>12}");
    }
    let _ = writeln!(out);
    for p in &r.points {
        let _ = write!(out, "{:<10}", p.iteration);
        for s in &p.groups {
            let _ = write!(out, " {:>12}", rel_cell(s));
        }
        let _ = writeln!(out);
    }
    for (it, reason) in &r.unmeasured {
        let _ = writeln!(out, "{it:<10} UNMEASURED: {reason}");
    }
    out
}
