//! Return-valued collapse (paper appendix "The reference mechanism re-run on its own
//! benchmarks"): for benchmarks judged by episode return rather than success, a family is one
//! task together with the runs made on it. Its **common tare** is the mean iteration-0 return of
//! all its runs, which must start from one base checkpoint; its collapse level is half of it, and
//! a run collapses under the **Ever** definition when any evaluation of its series falls below
//! that level. The owner table gives per run its last iteration, final return, within-evaluation
//! SD and the number of evaluations below the level.
//!
//! A run's evaluations are its series (complete canonical scans after iteration 0, as for the
//! success instruments); its iteration-0 return is read from the tare it would be read against
//! ([`crate::tare`]). A run's final return is the mean return of its last complete scan, and its
//! within-evaluation SD the population SD of that scan's episode returns
//! ([`crate::input::returns`]).

use std::collections::BTreeMap;

use serde::Serialize;

use crate::collapse::{notes_text, series, series_instrument, series_tasks, NotMeasured};
use crate::error::{Error, Result};
use crate::input::{Dataset, Excluded, Returns, Run, Scan};
use crate::table::{iter_or_none, Table};
use crate::tare::Tares;
use crate::target::{ShortRun, Target};

/// One evaluation (scan) of one run on one family.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    pub iteration: u64,
    /// Mean return over the scan's episodes of the task.
    pub mean: f64,
    /// Population SD of those returns, where recorded.
    pub sd: Option<f64>,
    /// `mean` is strictly below the family's level.
    pub below: bool,
}

/// One run of a family.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunReturns {
    pub run: String,
    pub arm: String,
    pub seed: u64,
    pub instrument: String,
    /// This run's iteration-0 mean return, and the scan it came from.
    pub tare_return: f64,
    pub tare_source: String,
    /// The scored weights of that scan, where recorded (the run's base checkpoint).
    pub base: Option<String>,
    pub evaluations: Vec<Evaluation>,
    pub last_iteration: u64,
    pub final_return: f64,
    /// Within-evaluation SD of the last evaluation.
    pub final_sd: Option<f64>,
    /// Evaluations below the level (the owner table's collapse count).
    pub below: usize,
    /// Ever collapsed: some evaluation is below the level.
    pub ever: bool,
    pub first_below: Option<u64>,
    /// The run's last complete scan is at or past the target iteration.
    pub reached_target: bool,
}

/// One family: a task and the runs made on it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Family {
    pub name: String,
    /// The base checkpoint every run starts from: the weights its iteration-0 scans scored, or
    /// the one tare scan they all read.
    pub base: String,
    /// Mean iteration-0 return of the family's runs.
    pub common_tare: f64,
    /// Half of the common tare; `None` when the tare is not positive (half of it is no level).
    pub level: Option<f64>,
    pub level_note: Option<String>,
    pub runs: Vec<RunReturns>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReturnReport {
    pub families: Vec<Family>,
    /// The iteration a run must reach to enter the seed-level readings (`flowgate screen`).
    pub target: Option<Target>,
    pub short_runs: Vec<ShortRun>,
    pub not_measured: Vec<NotMeasured>,
    pub excluded: Vec<Excluded>,
    pub skipped: Vec<String>,
}

fn fam_err(family: &str, reason: impl Into<String>) -> Error {
    Error::Returns {
        family: family.to_string(),
        reason: reason.into(),
    }
}

/// The returns of `task` in `scan`, or an error saying which scan lacks them.
fn returns_of(run: &Run, scan: &Scan, task: &str) -> Result<Returns> {
    scan.task(task).and_then(|t| t.returns).ok_or_else(|| {
        fam_err(
            task,
            format!(
                "run {} iteration {} ({}): no episode returns for this task (a scan record \
                 written before returns were recorded, or a CSV without a `return` column)",
                run.name, scan.iteration, scan.source
            ),
        )
    })
}

/// A run's readings on one family, before the family's level is known.
struct Pending {
    row: RunReturns,
    /// The tare scan's source, to tell one shared tare scan from copies.
    tare_key: String,
}

fn run_family(ds: &Dataset, tares: &Tares, run: &Run, s: &[&Scan], task: &str) -> Result<Pending> {
    let instrument = series_instrument(run, s)?;
    let tu = tares.lookup(&run.name, &instrument)?;
    let tare_scan = ds
        .run(&tu.tare.run)
        .and_then(|r| r.scans.iter().find(|x| x.source == tu.tare.source))
        .expect("a tare is a scan of the dataset");
    let tare_run = ds
        .run(&tu.tare.run)
        .expect("a tare's run is in the dataset");
    let tare = returns_of(tare_run, tare_scan, task)?;
    let mut evaluations = Vec::new();
    for sc in s {
        let r = returns_of(run, sc, task)?;
        evaluations.push(Evaluation {
            iteration: sc.iteration,
            mean: r.mean,
            sd: r.sd,
            below: false,
        });
    }
    let last = evaluations.last().expect("a series is not empty").clone();
    Ok(Pending {
        row: RunReturns {
            run: run.name.clone(),
            arm: run.arm.clone(),
            seed: run.seed,
            instrument,
            tare_return: tare.mean,
            tare_source: tu.tare.describe(),
            base: tare_scan.weights_sha256.clone(),
            evaluations,
            last_iteration: last.iteration,
            final_return: last.mean,
            final_sd: last.sd,
            below: 0,
            ever: false,
            first_below: None,
            reached_target: true,
        },
        tare_key: format!("{} {}", tu.tare.run, tu.tare.source),
    })
}

/// The one base checkpoint of a family's runs, or why they cannot be shown to share one.
fn common_base(family: &str, runs: &[Pending]) -> Result<String> {
    let first = &runs[0];
    if runs.iter().all(|p| p.tare_key == first.tare_key) {
        return Ok(match &first.row.base {
            Some(w) => format!("weights {w}"),
            None => format!("the one tare scan {}", first.row.tare_source),
        });
    }
    if let Some(p) = runs.iter().find(|p| p.row.base.is_none()) {
        return Err(fam_err(
            family,
            format!(
                "run {}'s iteration-0 scan ({}) does not record the weights it scored, so the \
                 runs cannot be shown to share one base checkpoint (scan records carry \
                 `weights_sha256`; a CSV needs a `weights` column, or every run read against \
                 one shared tare)",
                p.row.run, p.row.tare_source
            ),
        ));
    }
    let mut by_base: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for p in runs {
        by_base
            .entry(p.row.base.as_deref().expect("checked above"))
            .or_default()
            .push(&p.row.run);
    }
    if by_base.len() > 1 {
        return Err(fam_err(
            family,
            format!(
                "its runs start from {} different checkpoints ({}); a common tare needs one \
                 base checkpoint",
                by_base.len(),
                by_base
                    .iter()
                    .map(|(w, rs)| format!("weights {w}: {}", rs.join(", ")))
                    .collect::<Vec<_>>()
                    .join("; ")
            ),
        ));
    }
    Ok(format!(
        "weights {}",
        by_base.keys().next().expect("one base")
    ))
}

/// Fills the level-dependent fields of a family's runs.
fn family(name: &str, pending: Vec<Pending>) -> Result<Family> {
    let base = common_base(name, &pending)?;
    let mut runs: Vec<RunReturns> = pending.into_iter().map(|p| p.row).collect();
    // Common tare and its half, the collapse level (paper appendix "The reference mechanism
    // re-run on its own benchmarks").
    let common_tare = runs.iter().map(|r| r.tare_return).sum::<f64>() / runs.len() as f64;
    let (level, level_note) = if common_tare > 0.0 {
        (Some(common_tare / 2.0), None)
    } else {
        (
            None,
            Some(format!(
                "the common tare {common_tare} is not positive: half of it is no collapse level, \
                 so no evaluation is read against one"
            )),
        )
    };
    if let Some(l) = level {
        for r in &mut runs {
            for e in &mut r.evaluations {
                e.below = e.mean < l;
            }
            r.below = r.evaluations.iter().filter(|e| e.below).count();
            r.ever = r.below > 0;
            r.first_below = r.evaluations.iter().find(|e| e.below).map(|e| e.iteration);
        }
    }
    Ok(Family {
        name: name.to_string(),
        base,
        common_tare,
        level,
        level_note,
        runs,
    })
}

/// Every family of the inputs, with the target iteration applied.
pub fn return_collapse(ds: &Dataset, target: Option<&Target>) -> Result<ReturnReport> {
    let tares = Tares::collect(ds);
    let mut pending: BTreeMap<String, Vec<Pending>> = BTreeMap::new();
    let mut not_measured = Vec::new();
    let mut measured: Vec<(&str, u64)> = Vec::new();
    for run in &ds.runs {
        let s = match series(run) {
            Ok(s) => s,
            Err(reason) => {
                not_measured.push(NotMeasured {
                    run: run.name.clone(),
                    reason,
                });
                continue;
            }
        };
        measured.push((&run.name, s.last().expect("not empty").iteration));
        for (_, task) in series_tasks(&s) {
            let p = run_family(ds, &tares, run, &s, &task)?;
            pending.entry(task).or_default().push(p);
        }
    }
    let target = crate::target::resolve(ds, target, &measured)?;
    let mut families = pending
        .into_iter()
        .map(|(name, p)| family(&name, p))
        .collect::<Result<Vec<_>>>()?;
    let mut short_runs: Vec<ShortRun> = Vec::new();
    if let Some(t) = &target {
        for f in &mut families {
            for r in &mut f.runs {
                r.reached_target = r.last_iteration >= t.iteration;
                if !r.reached_target && !short_runs.iter().any(|x| x.run == r.run) {
                    short_runs.push(ShortRun::new(&r.run, &r.arm, r.seed, r.last_iteration, t));
                }
            }
        }
    }
    Ok(ReturnReport {
        families,
        target,
        short_runs,
        not_measured,
        excluded: ds.excluded(),
        skipped: ds.skipped.clone(),
    })
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("—".into(), |x| format!("{x:.digits$}"))
}

impl ReturnReport {
    /// The owner table per family, for people.
    pub fn to_text(&self) -> String {
        let mut out = String::from(
            "Return collapse (Ever at half the family's common tare = the mean iteration-0 \
             return of its runs; below = return < level)\n",
        );
        for f in &self.families {
            out.push_str(&format!(
                "\n{}: common tare {:.4} over {} runs from {}; level {}\n",
                f.name,
                f.common_tare,
                f.runs.len(),
                f.base,
                opt(f.level, 4)
            ));
            if let Some(n) = &f.level_note {
                out.push_str(&format!("  {n}\n"));
            }
            let mut t = Table::new(&[
                "run",
                "arm",
                "seed",
                "last",
                "final_return",
                "eval_sd",
                "below",
                "ever",
                "first_below",
                "tare",
                "reached",
            ]);
            for r in &f.runs {
                t.row(vec![
                    r.run.clone(),
                    r.arm.clone(),
                    r.seed.to_string(),
                    r.last_iteration.to_string(),
                    format!("{:.4}", r.final_return),
                    opt(r.final_sd, 4),
                    format!("{}/{}", r.below, r.evaluations.len()),
                    if f.level.is_none() {
                        "—"
                    } else if r.ever {
                        "yes"
                    } else {
                        "no"
                    }
                    .into(),
                    iter_or_none(r.first_below),
                    format!("{:.4}", r.tare_return),
                    if r.reached_target { "yes" } else { "no" }.into(),
                ]);
            }
            out.push_str(&t.render());
        }
        out.push_str(&crate::seeds::target_text(
            self.target.as_ref(),
            &self.short_runs,
        ));
        out.push_str(&notes_text(
            &self.not_measured,
            &self.excluded,
            &self.skipped,
        ));
        out
    }
}
