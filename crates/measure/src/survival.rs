//! Time to first collapse (paper §5.3, Fig. "survival"): Kaplan–Meier curves of the fraction
//! of tasks not yet collapsed under the single-scan definition.
//!
//! The unit is a task-seed pair. Its event is the first scan of the run's series below the
//! threshold; a pair without one is right-censored at the run's last complete scan. A run's
//! curve uses its own tasks; an arm's curve pools the pairs of all its runs (the pairs of one
//! seed share one training trajectory, so they are not independent replicates; the curve
//! describes them, it does not test them).

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::collapse::{
    collapse, notes_text, CollapseOptions, CollapseReport, NotMeasured, RunCollapse,
};
use crate::error::Result;
use crate::input::{Dataset, Excluded};
use crate::plot::{Figure, Panel, Series, PALETTE};
use crate::stats::{KaplanMeier, Observation};
use crate::table::Table;

/// Horizontal offset between the curves of two seeds of one arm, as a fraction of the last
/// iteration, and the vertical one, in survival units: a few pixels at the figure's size.
const OFFSET_X: f64 = 0.006;
const OFFSET_Y: f64 = 0.008;

/// What the figure's caption says about the offsets.
pub const OFFSET_NOTE: &str = "Within a panel the curves (an arm's seeds, or the arms) are drawn \
     offset from one another by 0.6% of the iteration axis and 0.008 in survival, so that \
     identical steps do not hide each other; the tables give the exact values.";

/// One task-seed pair.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Pair {
    pub run: String,
    pub task: String,
    /// Iteration of the event, or of censoring.
    pub time: u64,
    pub event: bool,
}

/// One Kaplan–Meier curve.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Curve {
    /// Run name, or arm label for a pooled curve.
    pub label: String,
    pub arm: String,
    pub runs: Vec<String>,
    pub pairs: Vec<Pair>,
    pub km: KaplanMeier,
}

impl Curve {
    fn new(label: String, arm: String, runs: Vec<String>, pairs: Vec<Pair>) -> Result<Curve> {
        let obs: Vec<Observation> = pairs
            .iter()
            .map(|p| Observation {
                time: p.time as f64,
                event: p.event,
            })
            .collect();
        Ok(Curve {
            label,
            arm,
            runs,
            km: KaplanMeier::fit(&obs)?,
            pairs,
        })
    }

    /// Points of the step function from (0, 1).
    pub fn points(&self) -> Vec<(f64, f64)> {
        let mut v = vec![(0.0, 1.0)];
        v.extend(self.km.steps.iter().map(|s| (s.time, s.survival)));
        v
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SurvivalReport {
    pub per_run: Vec<Curve>,
    pub per_arm: Vec<Curve>,
    pub not_measured: Vec<NotMeasured>,
    pub excluded: Vec<Excluded>,
    pub skipped: Vec<String>,
}

/// The task-seed pairs of one run.
pub fn pairs_of(r: &RunCollapse) -> Vec<Pair> {
    r.tasks
        .iter()
        .map(|t| Pair {
            run: r.run.clone(),
            task: t.name.clone(),
            time: t.first_crossing.unwrap_or(r.last_iteration),
            event: t.first_crossing.is_some(),
        })
        .collect()
}

/// Kaplan–Meier per run and per arm.
pub fn survival(ds: &Dataset) -> Result<SurvivalReport> {
    survival_of(&collapse(ds, &CollapseOptions::default())?)
}

/// Kaplan–Meier per run and per arm from collapse readings already made (the survival event and
/// censoring time do not depend on the pooled window).
pub fn survival_of(c: &CollapseReport) -> Result<SurvivalReport> {
    let mut per_run = Vec::new();
    let mut by_arm: BTreeMap<String, (Vec<String>, Vec<Pair>)> = BTreeMap::new();
    for r in &c.runs {
        let pairs = pairs_of(r);
        let e = by_arm.entry(r.arm.clone()).or_default();
        e.0.push(r.run.clone());
        e.1.extend(pairs.iter().cloned());
        per_run.push(Curve::new(
            r.run.clone(),
            r.arm.clone(),
            vec![r.run.clone()],
            pairs,
        )?);
    }
    let per_arm = by_arm
        .into_iter()
        .map(|(arm, (runs, pairs))| Curve::new(arm.clone(), arm, runs, pairs))
        .collect::<Result<Vec<_>>>()?;
    Ok(SurvivalReport {
        per_run,
        per_arm,
        not_measured: c.not_measured.clone(),
        excluded: c.excluded.clone(),
        skipped: c.skipped.clone(),
    })
}

impl SurvivalReport {
    pub fn to_text(&self) -> String {
        let mut out = String::from(
            "Kaplan–Meier: fraction of tasks not yet collapsed (single-scan definition), \
             right-censored at each run's last complete scan\n",
        );
        for (title, curves) in [
            ("Per run", &self.per_run),
            ("Per arm (pooled task-seed pairs)", &self.per_arm),
        ] {
            out.push_str(&format!("\n{title}\n"));
            let mut t = Table::new(&[
                "curve",
                "arm",
                "iteration",
                "at_risk",
                "events",
                "censored",
                "survival",
            ]);
            for c in curves.iter() {
                for s in &c.km.steps {
                    t.row(vec![
                        c.label.clone(),
                        c.arm.clone(),
                        format!("{}", s.time),
                        s.at_risk.to_string(),
                        s.events.to_string(),
                        s.censored.to_string(),
                        format!("{:.4}", s.survival),
                    ]);
                }
            }
            out.push_str(&t.render());
        }
        out.push_str("\nEvents per curve\n");
        let mut t = Table::new(&["curve", "pairs", "events", "censored", "final survival"]);
        for c in self.per_run.iter().chain(&self.per_arm) {
            let ev = c.km.events();
            t.row(vec![
                c.label.clone(),
                c.km.units.to_string(),
                ev.to_string(),
                (c.km.units - ev).to_string(),
                format!("{:.4}", c.km.steps.last().map_or(1.0, |s| s.survival)),
            ]);
        }
        out.push_str(&t.render());
        out.push_str(&notes_text(
            &self.not_measured,
            &self.excluded,
            &self.skipped,
        ));
        out
    }

    /// One small panel per arm with a curve per run, then one panel of the per-arm curves;
    /// arms in alphabetical order.
    pub fn figure(&self) -> Figure {
        self.figure_ordered(&[])
    }

    /// As [`SurvivalReport::figure`], arms in `order` (arms not named follow alphabetically),
    /// each in the colour its position gives it, so the figure agrees with the report's others.
    /// Runs of one arm share its colour and differ in line style and marker; their curves are
    /// offset by a few pixels ([`OFFSET_NOTE`]) so that identical steps stay visible.
    pub fn figure_ordered(&self, order: &[String]) -> Figure {
        let key = |a: &str| {
            (
                order.iter().position(|o| o == a).unwrap_or(usize::MAX),
                a.to_string(),
            )
        };
        let mut arms: Vec<&Curve> = self.per_arm.iter().collect();
        arms.sort_by_key(|c| key(&c.arm));
        let color = |arm: &str| {
            PALETTE[arms.iter().position(|c| c.arm == arm).unwrap_or(0) % PALETTE.len()]
        };
        let x_max = self
            .per_run
            .iter()
            .flat_map(|c| c.points())
            .map(|p| p.0)
            .fold(0.0f64, f64::max)
            .max(1.0);
        let x_range = Some((-0.04 * x_max, 1.04 * x_max));
        let panel = |title: String, series: Vec<Series>| Panel {
            title,
            x_label: "outer iteration".into(),
            y_label: "fraction of tasks not collapsed".into(),
            x_range,
            y_range: Some((0.0, 1.08)),
            series,
            legend: true,
            ..Panel::default()
        };
        // Curve j of n drawn j − (n − 1)/2 steps of OFFSET_X of the span and OFFSET_Y away.
        let offset = |c: &Curve, j: usize, n: usize| -> Vec<(f64, f64)> {
            let f = j as f64 - (n as f64 - 1.0) / 2.0;
            let (dx, dy) = (f * OFFSET_X * x_max, f * OFFSET_Y);
            c.points().iter().map(|&(x, y)| (x + dx, y + dy)).collect()
        };
        let mut panels = Vec::new();
        for a in &arms {
            let runs: Vec<&Curve> = self.per_run.iter().filter(|c| c.arm == a.arm).collect();
            let series = runs
                .iter()
                .enumerate()
                .map(|(j, c)| Series {
                    color: Some(color(&c.arm)),
                    ..Series::step(c.label.clone(), offset(c, j, runs.len())).seed_styled(j)
                })
                .collect();
            panels.push(panel(format!("Arm {}: per seed", a.arm), series));
        }
        let pooled = arms
            .iter()
            .enumerate()
            .map(|(j, c)| Series {
                color: Some(color(&c.arm)),
                width: 3,
                ..Series::step(c.label.clone(), offset(c, j, arms.len()))
            })
            .collect();
        panels.push(panel("Per arm (pooled task-seed pairs)".into(), pooled));
        let cols = panels.len().clamp(1, 3);
        let rows = panels.len().div_ceil(cols);
        Figure {
            width: 520 * cols as u32,
            height: 420 * rows as u32,
            cols,
            panels,
        }
    }

    pub fn save_png(&self, path: &Path) -> Result<()> {
        self.figure().save_png(path).map(|_| ())
    }
}
