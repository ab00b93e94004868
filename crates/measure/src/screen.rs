//! Seed-level screening for return-valued benchmarks (docs/measure.md; paper appendix on the ReinFlow
//! benchmarks). Both readings are computed and printed; neither is a hypothesis test.
//!
//! For a family, an arm A other than the fixed arm F, with the other arms' seeds as reference:
//! - **owner rule**: mean(A) lies outside the range of the other arms' seeds, and
//!   |mean(A) − mean(F)| > max(sample SD of F's seeds, largest within-evaluation SD);
//! - **strict rule**: mean(A) clears the nearest individual seed of the other arms by more than
//!   max(population SD of F's seeds, largest within-evaluation SD).
//!
//! The largest within-evaluation SD is taken over every row of the family.
//!
//! The rows come from a RETURNS.csv (one row per run) or from the families of scan records and
//! interchange CSVs with returns ([`crate::returns`]): one row per run that reached the target
//! iteration, its final return and the within-evaluation SD of its last scan.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::input::csv::{cell, CsvTable};
use crate::returns::ReturnReport;
use crate::stats::{population_sd, sample_sd};
use crate::table::Table;
use crate::target::{ShortRun, Target};

/// The columns of RETURNS.csv.
pub const COLUMNS: [&str; 5] = ["family", "arm", "seed", "final_return", "eval_sd"];

/// One run's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReturnRow {
    pub family: String,
    pub arm: String,
    pub seed: u64,
    pub final_return: f64,
    pub eval_sd: f64,
}

/// Whether `path` is a RETURNS.csv: a `.csv` file whose header names `final_return` (an
/// interchange CSV never does).
pub fn is_returns_table(path: &Path) -> bool {
    use std::io::BufRead;
    if path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        != Some("csv".into())
    {
        return false;
    }
    let Ok(f) = std::fs::File::open(path) else {
        return false;
    };
    let mut first = String::new();
    if std::io::BufReader::new(f).read_line(&mut first).is_err() {
        return false;
    }
    first
        .split(',')
        .any(|c| c.trim().trim_start_matches('\u{feff}') == "final_return")
}

/// Read RETURNS.csv; errors name the row and column.
pub fn read_returns(path: &Path) -> Result<Vec<ReturnRow>> {
    let t = CsvTable::read(path, &COLUMNS, &[])?;
    let mut out: Vec<ReturnRow> = Vec::new();
    let mut seen: BTreeMap<(String, String, u64), usize> = BTreeMap::new();
    for (row, line, rec) in &t.rows {
        let c = |i: usize| cell(&t, *row, *line, rec, i, COLUMNS[i]);
        let r = ReturnRow {
            family: c(0).nonempty()?,
            arm: c(1).nonempty()?,
            seed: c(2).whole()?,
            final_return: c(3).real()?,
            eval_sd: c(4).real()?,
        };
        if r.eval_sd < 0.0 {
            return Err(c(4).fail(format!("negative standard deviation {}", r.eval_sd)));
        }
        if let Some(first) = seen.insert((r.family.clone(), r.arm.clone(), r.seed), *row) {
            return Err(c(2).fail(format!(
                "family {:?} arm {:?} seed {} already given at row {first}",
                r.family, r.arm, r.seed
            )));
        }
        out.push(r);
    }
    Ok(out)
}

/// The owner rule's reading.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OwnerReading {
    /// mean(A) < min or > max of the other arms' seeds.
    pub outside_range: bool,
    /// Sample SD (n − 1) of the fixed arm's seeds.
    pub seed_ruler: f64,
    pub ruler: f64,
    pub exceeds_ruler: bool,
    pub separates: bool,
}

/// The strict rule's reading.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StrictReading {
    /// The other arms' seed nearest to mean(A) on the side it lies (the range's edge).
    pub nearest_seed: f64,
    /// How far mean(A) lies beyond that seed; negative when inside the range.
    pub margin: f64,
    /// Population SD (n) of the fixed arm's seeds.
    pub seed_ruler: f64,
    pub ruler: f64,
    /// margin − ruler.
    pub excess: f64,
    pub separates: bool,
}

/// One arm against the fixed arm within one family.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ArmScreen {
    pub family: String,
    pub arm: String,
    pub seeds: Vec<u64>,
    pub returns: Vec<f64>,
    pub mean: f64,
    pub fixed_mean: f64,
    /// mean(A) − mean(F).
    pub difference: f64,
    /// The other arms' seeds span [others_min, others_max].
    pub others_min: f64,
    pub others_max: f64,
    pub largest_eval_sd: f64,
    pub owner: OwnerReading,
    pub strict: StrictReading,
    /// `up` or `down` (the sign of the difference).
    pub direction: &'static str,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScreenReport {
    pub fixed_arm: String,
    pub arms: Vec<ArmScreen>,
    /// The target iteration the runs had to reach (`None` for a RETURNS.csv, one row per run).
    pub target: Option<Target>,
    /// Runs left out because they stop before the target.
    pub not_counted: Vec<ShortRun>,
}

/// The screening rows of a return report: one per run that reached the target, with its final
/// return and the within-evaluation SD of its last scan.
pub fn rows_of(r: &ReturnReport) -> Result<Vec<ReturnRow>> {
    let mut out = Vec::new();
    let mut seen: BTreeMap<(&str, &str, u64), &str> = BTreeMap::new();
    for f in &r.families {
        for run in f.runs.iter().filter(|x| x.reached_target) {
            if let Some(other) = seen.insert((&f.name, &run.arm, run.seed), &run.run) {
                return Err(Error::Returns {
                    family: f.name.clone(),
                    reason: format!(
                        "runs {other} and {} are both arm {} seed {}; the screening counts one \
                         run per seed (give ablations their own arm label)",
                        run.run, run.arm, run.seed
                    ),
                });
            }
            let eval_sd = run.final_sd.ok_or_else(|| Error::Returns {
                family: f.name.clone(),
                reason: format!(
                    "run {} iteration {}: no within-evaluation SD (a CSV needs a `return_sd` column for the screening)",
                    run.run, run.last_iteration
                ),
            })?;
            out.push(ReturnRow {
                family: f.name.clone(),
                arm: run.arm.clone(),
                seed: run.seed,
                final_return: run.final_return,
                eval_sd,
            });
        }
    }
    Ok(out)
}

/// Screen the families of a return report (runs that reached the target only).
pub fn screen_families(r: &ReturnReport, fixed_arm: &str) -> Result<ScreenReport> {
    let mut s = screen(&rows_of(r)?, fixed_arm)?;
    s.target = r.target.clone();
    s.not_counted = r.short_runs.clone();
    Ok(s)
}

/// Screen every non-fixed arm of every family.
pub fn screen(rows: &[ReturnRow], fixed_arm: &str) -> Result<ScreenReport> {
    let mut fams: BTreeMap<&str, BTreeMap<&str, Vec<&ReturnRow>>> = BTreeMap::new();
    for r in rows {
        fams.entry(&r.family)
            .or_default()
            .entry(&r.arm)
            .or_default()
            .push(r);
    }
    let mut arms = Vec::new();
    for (family, by_arm) in &fams {
        let fixed = FixedArm::of(family, by_arm, fixed_arm)?;
        let largest_eval_sd = by_arm
            .values()
            .flatten()
            .map(|r| r.eval_sd)
            .fold(0.0, f64::max);
        for (arm, rs) in by_arm.iter().filter(|(a, _)| **a != fixed_arm) {
            arms.push(screen_arm(family, arm, rs, by_arm, &fixed, largest_eval_sd));
        }
    }
    Ok(ScreenReport {
        fixed_arm: fixed_arm.to_string(),
        arms,
        target: None,
        not_counted: Vec::new(),
    })
}

/// The fixed arm's seeds in one family: their mean and both SDs (the rules' seed rulers).
struct FixedArm {
    mean: f64,
    /// Sample SD (n − 1): the owner rule's.
    sample_sd: f64,
    /// Population SD (n): the strict rule's.
    population_sd: f64,
}

impl FixedArm {
    fn of(
        family: &str,
        by_arm: &BTreeMap<&str, Vec<&ReturnRow>>,
        fixed_arm: &str,
    ) -> Result<FixedArm> {
        let fixed = by_arm.get(fixed_arm).ok_or_else(|| {
            Error::domain(
                "screen",
                format!(
                    "family {family:?} has no fixed arm {fixed_arm:?} (arms: {})",
                    by_arm.keys().copied().collect::<Vec<_>>().join(", ")
                ),
            )
        })?;
        let fixed_ret: Vec<f64> = fixed.iter().map(|r| r.final_return).collect();
        if fixed_ret.len() < 2 {
            return Err(Error::domain(
                "screen",
                format!(
                    "family {family:?}: the fixed arm {fixed_arm:?} has {} seed; its sample SD needs two",
                    fixed_ret.len()
                ),
            ));
        }
        Ok(FixedArm {
            mean: fixed_ret.iter().sum::<f64>() / fixed_ret.len() as f64,
            sample_sd: sample_sd(&fixed_ret)?,
            population_sd: population_sd(&fixed_ret)?,
        })
    }
}

/// Arm `arm` (seeds `rs`) of one family under both rules, against the other arms' seeds.
fn screen_arm(
    family: &str,
    arm: &str,
    rs: &[&ReturnRow],
    by_arm: &BTreeMap<&str, Vec<&ReturnRow>>,
    fixed: &FixedArm,
    largest_eval_sd: f64,
) -> ArmScreen {
    let returns: Vec<f64> = rs.iter().map(|r| r.final_return).collect();
    let mean = returns.iter().sum::<f64>() / returns.len() as f64;
    let others: Vec<f64> = by_arm
        .iter()
        .filter(|(a, _)| **a != arm)
        .flat_map(|(_, v)| v.iter().map(|r| r.final_return))
        .collect();
    let lo = others.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = others.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let difference = mean - fixed.mean;
    // Owner rule and strict rule (paper appendix "The reference mechanism re-run on its own
    // benchmarks", "Why Kitchen complete is not counted").
    let owner_ruler = fixed.sample_sd.max(largest_eval_sd);
    let outside = mean > hi || mean < lo;
    let exceeds = difference.abs() > owner_ruler;
    // The edge on mean(A)'s side of the range's midpoint is the seed it must clear.
    let (nearest, margin) = if mean - hi >= lo - mean {
        (hi, mean - hi)
    } else {
        (lo, lo - mean)
    };
    let strict_ruler = fixed.population_sd.max(largest_eval_sd);
    ArmScreen {
        family: family.to_string(),
        arm: arm.to_string(),
        seeds: rs.iter().map(|r| r.seed).collect(),
        returns,
        mean,
        fixed_mean: fixed.mean,
        difference,
        others_min: lo,
        others_max: hi,
        largest_eval_sd,
        owner: OwnerReading {
            outside_range: outside,
            seed_ruler: fixed.sample_sd,
            ruler: owner_ruler,
            exceeds_ruler: exceeds,
            separates: outside && exceeds,
        },
        strict: StrictReading {
            nearest_seed: nearest,
            margin,
            seed_ruler: fixed.population_sd,
            ruler: strict_ruler,
            excess: margin - strict_ruler,
            separates: margin > strict_ruler,
        },
        direction: if difference >= 0.0 { "up" } else { "down" },
    }
}

impl ScreenReport {
    /// The owner rule's table, the strict rule's, and the target the runs had to reach.
    pub fn to_text(&self) -> String {
        let mut out = format!(
            "Screening against fixed arm {:?}\n\nOwner rule: mean outside the other arms' seeds, and \
             |mean − fixed mean| > max(sample SD of fixed seeds, largest eval SD)\n",
            self.fixed_arm
        );
        out.push_str(&self.owner_table());
        out.push_str(
            "\nStrict rule: mean clears the nearest seed of the other arms by more than \
             max(population SD of fixed seeds, largest eval SD)\n",
        );
        out.push_str(&self.strict_table());
        out.push_str(&crate::seeds::target_text(
            self.target.as_ref(),
            &self.not_counted,
        ));
        out
    }

    fn owner_table(&self) -> String {
        let mut t = Table::new(&[
            "family",
            "arm",
            "mean",
            "fixed_mean",
            "diff",
            "others",
            "outside",
            "sample_sd",
            "eval_sd",
            "ruler",
            "exceeds",
            "separates",
        ]);
        for a in &self.arms {
            t.row(vec![
                a.family.clone(),
                a.arm.clone(),
                format!("{:.2}", a.mean),
                format!("{:.2}", a.fixed_mean),
                format!("{:+.2}", a.difference),
                format!("[{:.2}, {:.2}]", a.others_min, a.others_max),
                yn(a.owner.outside_range),
                format!("{:.2}", a.owner.seed_ruler),
                format!("{:.2}", a.largest_eval_sd),
                format!("{:.2}", a.owner.ruler),
                yn(a.owner.exceeds_ruler),
                format!(
                    "{} {}",
                    yn(a.owner.separates),
                    if a.owner.separates { a.direction } else { "" }
                )
                .trim_end()
                .to_string(),
            ]);
        }
        t.render()
    }

    fn strict_table(&self) -> String {
        let mut t = Table::new(&[
            "family",
            "arm",
            "mean",
            "nearest_seed",
            "margin",
            "pop_sd",
            "eval_sd",
            "ruler",
            "excess",
            "separates",
        ]);
        for a in &self.arms {
            t.row(vec![
                a.family.clone(),
                a.arm.clone(),
                format!("{:.2}", a.mean),
                format!("{:.2}", a.strict.nearest_seed),
                format!("{:.2}", a.strict.margin),
                format!("{:.2}", a.strict.seed_ruler),
                format!("{:.2}", a.largest_eval_sd),
                format!("{:.2}", a.strict.ruler),
                format!("{:+.2}", a.strict.excess),
                format!(
                    "{} {}",
                    yn(a.strict.separates),
                    if a.strict.separates { a.direction } else { "" }
                )
                .trim_end()
                .to_string(),
            ]);
        }
        t.render()
    }
}

fn yn(b: bool) -> String {
    if b { "yes" } else { "no" }.to_string()
}
