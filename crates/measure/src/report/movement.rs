//! The report's parameter-movement section and its figure, read from each run's checkpoints
//! through `ckpt` (paper appendix "Parameter movement, read from the weights").
//!
//! The figure (paper Fig. "param" a) is the relative Frobenius movement of each group against
//! iteration on a log y-axis. A group that is exactly 0 at a checkpoint has no position on a log
//! axis: such points are left out, and a group that is 0 everywhere (the frozen null control) is
//! named in the title's note instead of being drawn. `flowgate ckpt movement --png` draws the same
//! figure for one run.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ckpt::groups::TOTAL;
use ckpt::movement::FromBaseReport;

use super::doc::Section;
use crate::error::{Error, Result};
use crate::input::Dataset;
use crate::plot::{Figure, Panel, Series};
use crate::table::num;

fn checkpoint_error(dir: &Path, source: ckpt::CkptError) -> Error {
    Error::Checkpoint {
        run: dir.to_path_buf(),
        source,
    }
}

/// Windows of two intervals between scanned checkpoints at the start, middle and end of a run
/// (the paper's 40-iteration windows at a 20-iteration cadence).
fn windows(kept: &[u64]) -> Vec<ckpt::Window> {
    let n = kept.len();
    let mut w: Vec<(u64, u64)> = match n {
        0 | 1 => Vec::new(),
        2 => vec![(kept[0], kept[1])],
        _ => {
            let m = (n / 2).clamp(1, n - 2);
            vec![
                (kept[0], kept[2]),
                (kept[m - 1], kept[m + 1]),
                (kept[n - 3], kept[n - 1]),
            ]
        }
    };
    w.dedup();
    w.into_iter()
        .map(|(start, end)| ckpt::Window { start, end })
        .collect()
}

/// Groups that are trained (everything but the frozen null control, the fixed normaliser and the
/// total row).
fn trained(name: &str) -> bool {
    !matches!(name, "frozen" | "norm" | "total")
}

/// One measured window of one run.
struct Measured {
    run: String,
    label: String,
    seed: u64,
    precision: String,
    window: ckpt::Window,
    report: Box<ckpt::DiffReport>,
}

/// Every run's windows: measured ones, unmeasured ones (with the reason), the trained groups
/// seen, and the first run of each precision regime (for the figures).
#[derive(Default)]
struct Readings {
    groups: Vec<String>,
    measured: Vec<Measured>,
    unmeasured: Vec<String>,
    first_of_regime: BTreeMap<String, PathBuf>,
}

/// The movement section: per run and window, relative Frobenius movement of each trained group,
/// the frozen control's bit-identical elements and the share of trained tensors left
/// bit-identical; plus a from-iteration-0 figure for the first run of each precision regime.
pub(crate) fn section(ds: &Dataset, order: &[String], out: &Path) -> Result<Section> {
    let mut s = Section::new("Parameter movement");
    s.para(
        "Read from the sha256-verified checkpoints of each run (`flowgate ckpt movement`): per \
         window of two scan intervals (checkpoints kept without a scan are not window ends), the \
         relative Frobenius movement ‖W1 − W0‖/‖W0‖ of each trained group of tensors, the \
         fraction of the frozen group's elements that are bit-identical (the null control: it \
         must read 100%), and the fraction of trained tensors that did not change in any \
         element. A window whose end is missing or fails verification is listed as unmeasured, \
         never as zero.",
    );
    let opts = ckpt::DiffOptions::default();
    let r = read_runs(ds, order, &opts)?;
    if r.measured.is_empty() && r.unmeasured.is_empty() {
        s.para("No run directory with checkpoints among the inputs.");
        return Ok(s);
    }
    let (headers, rows) = table(&r);
    s.table(&headers, rows);
    if !r.unmeasured.is_empty() {
        s.list(r.unmeasured.clone());
    }
    for (precision, dir) in &r.first_of_regime {
        let rep = ckpt::movement_from(dir, 0, &opts).map_err(|e| checkpoint_error(dir, e))?;
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let file = format!("movement_{name}.png");
        let notes = plot_from_base(&rep, &out.join(&file))?;
        s.figure(
            file,
            format!(
                "Relative Frobenius movement of each group of `{name}` ({precision}) from \
                 iteration 0 at every kept checkpoint, log axis. {}",
                notes.omitted_line()
            ),
        );
    }
    Ok(s)
}

/// The windows of every run directory with checkpoints and a log, runs in the report's arm
/// order then by seed.
fn read_runs(ds: &Dataset, order: &[String], opts: &ckpt::DiffOptions) -> Result<Readings> {
    let mut runs: Vec<&crate::input::Run> = ds
        .runs
        .iter()
        .filter(|r| {
            r.dir
                .as_ref()
                .is_some_and(|d| d.join("ckpt").is_dir() && d.join("log.jsonl").is_file())
        })
        .collect();
    let key = |l: &str| order.iter().position(|o| o == l).unwrap_or(usize::MAX);
    runs.sort_by(|a, b| (key(&a.arm), &a.arm, a.seed).cmp(&(key(&b.arm), &b.arm, b.seed)));
    let mut out = Readings::default();
    for r in runs {
        let dir = r.dir.as_ref().expect("filtered");
        // Windows follow the scan cadence: checkpoints kept only for other reasons (e.g.
        // `run.extra_checkpoints`) would make one run's windows incomparable with another's.
        let scanned: std::collections::BTreeSet<u64> =
            r.scans.iter().map(|s| s.iteration).collect();
        let kept: Vec<u64> = ckpt::list_checkpoints(dir)
            .map_err(|e| checkpoint_error(dir, e))?
            .into_iter()
            .map(|(i, _)| i)
            .filter(|i| scanned.contains(i))
            .collect();
        let rep =
            ckpt::movement(dir, &windows(&kept), opts).map_err(|e| checkpoint_error(dir, e))?;
        for w in &rep.windows {
            match w {
                ckpt::movement::WindowResult::Measured { window, report } => {
                    let precision = ckpt::read_manifest(&ckpt::checkpoint_dir(dir, window.end))
                        .map(|m| m.precision)
                        .unwrap_or_else(|_| "?".into());
                    out.first_of_regime
                        .entry(precision.clone())
                        .or_insert_with(|| dir.clone());
                    for g in &report.groups {
                        if trained(&g.name) && g.tensors > 0 && !out.groups.contains(&g.name) {
                            out.groups.push(g.name.clone());
                        }
                    }
                    out.measured.push(Measured {
                        run: r.name.clone(),
                        label: r.arm.clone(),
                        seed: r.seed,
                        precision,
                        window: *window,
                        report: report.clone(),
                    });
                }
                ckpt::movement::WindowResult::Unmeasured { window, reason } => {
                    out.unmeasured.push(format!(
                        "`{}` {}-{}: UNMEASURED: {reason}",
                        r.name, window.start, window.end
                    ))
                }
            }
        }
    }
    Ok(out)
}

/// The section's table: one row per measured window.
fn table(r: &Readings) -> (Vec<String>, Vec<Vec<String>>) {
    let mut headers: Vec<String> = ["run", "arm", "seed", "precision", "window"]
        .iter()
        .map(|h| h.to_string())
        .collect();
    headers.extend(r.groups.iter().map(|g| format!("{g} rel.")));
    headers.push("frozen ident. %".into());
    headers.push("trained tensors ident. %".into());
    let rows = r
        .measured
        .iter()
        .map(|m| {
            let rep = &m.report;
            let mut row = vec![
                m.run.clone(),
                m.label.clone(),
                m.seed.to_string(),
                m.precision.clone(),
                format!("{}-{}", m.window.start, m.window.end),
            ];
            for g in &r.groups {
                row.push(rep.group(g).map_or("—".into(), |x| num(x.rel_frobenius, 5)));
            }
            row.push(
                rep.group("frozen")
                    .map_or("—".into(), |x| num(x.identical_element_pct, 2)),
            );
            let (t, moved) = rep
                .groups
                .iter()
                .filter(|g| trained(&g.name))
                .fold((0u64, 0u64), |(t, m), g| {
                    (t + g.tensors, m + g.tensors_moved)
                });
            row.push(if t == 0 {
                "—".into()
            } else {
                format!("{:.1}", 100.0 * (t - moved) as f64 / t as f64)
            });
            row
        })
        .collect();
    (headers, rows)
}

/// What the figure shows and what it leaves out (the CLI prints the notes too).
#[derive(Debug, Clone, PartialEq)]
pub struct PlotNotes {
    pub drawn: Vec<String>,
    /// (group, why it is not drawn)
    pub omitted: Vec<(String, String)>,
    /// Points of drawn groups left out because they are 0 or undefined: (group, iteration).
    pub points_left_out: Vec<(String, u64)>,
}

impl PlotNotes {
    /// One line naming the groups not drawn, or empty.
    pub fn omitted_line(&self) -> String {
        if self.omitted.is_empty() {
            return String::new();
        }
        let parts: Vec<String> = self
            .omitted
            .iter()
            .map(|(g, why)| format!("{g} ({why})"))
            .collect();
        format!("not drawn: {}", parts.join("; "))
    }
}

/// One drawn line: a group and its (iteration, movement) points.
pub type PlotSeries = (String, Vec<(u64, f64)>);

/// Decides what to draw: every group except `total`, points with a positive movement.
pub fn plan(r: &FromBaseReport) -> (Vec<PlotSeries>, PlotNotes) {
    let mut notes = PlotNotes {
        drawn: Vec::new(),
        omitted: Vec::new(),
        points_left_out: Vec::new(),
    };
    let mut series = Vec::new();
    for (gi, name) in r.groups.iter().enumerate() {
        if name == TOTAL {
            continue;
        }
        let stats: Vec<_> = r
            .points
            .iter()
            .map(|p| (p.iteration, &p.groups[gi]))
            .collect();
        if stats.iter().all(|(_, s)| s.tensors == 0) {
            notes
                .omitted
                .push((name.clone(), "no tensors in this group".into()));
            continue;
        }
        // Points that cannot be drawn stay in the series as NaN so the line breaks there
        // instead of bridging the gap.
        let mut pts = Vec::new();
        let mut left_out = Vec::new();
        for (it, s) in &stats {
            match s.rel_frobenius {
                Some(v) if v > 0.0 => pts.push((*it, v)),
                _ => {
                    left_out.push((name.clone(), *it));
                    pts.push((*it, f64::NAN));
                }
            }
        }
        if pts.iter().all(|(_, v)| v.is_nan()) {
            let why = if stats.iter().all(|(_, s)| s.rel_frobenius == Some(0.0)) {
                "exactly 0 at every checkpoint: no position on a log axis"
            } else {
                "no positive value to draw on a log axis"
            };
            notes.omitted.push((name.clone(), why.into()));
            continue;
        }
        notes.points_left_out.extend(left_out);
        notes.drawn.push(name.clone());
        series.push((name.clone(), pts));
    }
    (series, notes)
}

/// Draws `r` to a PNG at `path` (atomically).
pub fn plot_from_base(r: &FromBaseReport, path: &Path) -> Result<PlotNotes> {
    let (series, notes) = plan(r);
    if series.is_empty() {
        return Err(Error::Plot {
            path: path.to_path_buf(),
            reason: format!(
                "no group has a positive movement to draw ({})",
                notes.omitted_line()
            ),
        });
    }
    // Name the groups that are exactly 0 (the null control) on the figure itself; groups with no
    // tensors at all are only in the notes.
    let zero: Vec<&str> = notes
        .omitted
        .iter()
        .filter(|(_, why)| why.starts_with("exactly 0"))
        .map(|(g, _)| g.as_str())
        .collect();
    let mut title = format!("Parameter movement from iteration {}", r.base);
    if !zero.is_empty() {
        title.push_str(&format!(
            " ({}: exactly 0, not drawn on a log axis)",
            zero.join(", ")
        ));
    }
    // Whole decades, so the log axis always carries labelled ticks.
    let (lo, hi) = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|&(_, v)| v))
        .filter(|v| !v.is_nan())
        .fold((f64::INFINITY, 0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let y_range = (
        0.9 * 10f64.powf(lo.log10().floor()),
        1.1 * 10f64.powf((hi.log10() + 1e-9).ceil()),
    );
    let panel = Panel {
        title,
        x_label: "outer iteration".into(),
        y_label: format!("||W_t - W_{0}|| / ||W_{0}||", r.base),
        log_y: true,
        y_range: Some(y_range),
        legend: true,
        series: series
            .into_iter()
            .map(|(name, pts)| Series {
                markers: true,
                ..Series::line(name, pts.into_iter().map(|(x, y)| (x as f64, y)).collect())
            })
            .collect(),
        ..Panel::default()
    };
    let fig = Figure {
        width: 1100,
        height: 650,
        cols: 1,
        panels: vec![panel],
    };
    fig.save_png(path)?;
    Ok(notes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn movement_windows_span_two_kept_intervals_at_start_middle_and_end() {
        let w = |k: &[u64]| {
            windows(k)
                .iter()
                .map(|w| (w.start, w.end))
                .collect::<Vec<_>>()
        };
        let paper: Vec<u64> = (0..=200).step_by(20).collect();
        assert_eq!(w(&paper), [(0, 40), (80, 120), (160, 200)]);
        assert_eq!(w(&[0, 4, 8, 12, 16, 20]), [(0, 8), (8, 16), (12, 20)]);
        assert_eq!(w(&[0, 2]), [(0, 2)]);
        assert!(w(&[0]).is_empty());
    }
}
