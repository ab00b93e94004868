//! The seed-level test between arms (paper §5 and appendix "Collapse definitions"): per arm, the
//! seeds with at least one pooled-collapsed task; per pair of arms, the two-sided Fisher exact
//! test on (seeds with, seeds without) and the smallest p those seed counts can reach. The
//! independent unit is the seed, and only runs that reached the target iteration count
//! ([`crate::target`]); the others are named with the reason.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::collapse::RunCollapse;
use crate::error::Result;
use crate::input::Dataset;
use crate::stats::{fisher_min_attainable, fisher_two_sided};
use crate::table::{num, Table};
use crate::target::{ShortRun, Target};

/// The seeds of one arm at the seed level.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ArmSeeds {
    pub arm: String,
    pub runs: Vec<String>,
    pub seeds: Vec<u64>,
    /// Runs with at least one pooled-collapsed task.
    pub collapsed: usize,
    pub notes: Vec<String>,
}

/// Seed-level Fisher test of two arms on the pooled definition.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ArmPair {
    pub a: String,
    pub b: String,
    pub a_collapsed: usize,
    pub a_seeds: usize,
    pub b_collapsed: usize,
    pub b_seeds: usize,
    pub p: f64,
    /// Smallest p any outcome could give with these seed counts.
    pub min_attainable: f64,
}

/// The seed level of some runs' collapse readings.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeedLevel {
    pub target: Option<Target>,
    /// Runs with a series that stop before the target: not in `arms` or `pairs`.
    pub short_runs: Vec<ShortRun>,
    pub arms: Vec<ArmSeeds>,
    pub pairs: Vec<ArmPair>,
}

/// Per arm and per pair of arms, over the runs of `runs` that reached the target (`given`, or
/// resolved from the inputs).
pub fn seed_level(ds: &Dataset, runs: &[RunCollapse], given: Option<&Target>) -> Result<SeedLevel> {
    let (target, short_runs) = reached(ds, runs, given)?;
    let counted: Vec<&RunCollapse> = runs
        .iter()
        .filter(|r| !short_runs.iter().any(|x| x.run == r.run))
        .collect();
    let arms = arm_seeds(&counted);
    let mut pairs = Vec::new();
    for i in 0..arms.len() {
        for j in i + 1..arms.len() {
            let (a, b) = (&arms[i], &arms[j]);
            let (na, nb) = (a.runs.len(), b.runs.len());
            pairs.push(ArmPair {
                a: a.arm.clone(),
                b: b.arm.clone(),
                a_collapsed: a.collapsed,
                a_seeds: na,
                b_collapsed: b.collapsed,
                b_seeds: nb,
                p: fisher_two_sided(
                    a.collapsed as u64,
                    (na - a.collapsed) as u64,
                    b.collapsed as u64,
                    (nb - b.collapsed) as u64,
                )?,
                min_attainable: fisher_min_attainable(na as u64, nb as u64)?,
            });
        }
    }
    Ok(SeedLevel {
        target,
        short_runs,
        arms,
        pairs,
    })
}

/// The target of `runs` and the runs that stop before it.
fn reached(
    ds: &Dataset,
    runs: &[RunCollapse],
    given: Option<&Target>,
) -> Result<(Option<Target>, Vec<ShortRun>)> {
    let measured: Vec<(&str, u64)> = runs
        .iter()
        .map(|r| (r.run.as_str(), r.last_iteration))
        .collect();
    let target = crate::target::resolve(ds, given, &measured)?;
    let short = match &target {
        None => Vec::new(),
        Some(t) => runs
            .iter()
            .filter(|r| r.last_iteration < t.iteration)
            .map(|r| ShortRun::new(&r.run, &r.arm, r.seed, r.last_iteration, t))
            .collect(),
    };
    Ok((target, short))
}

fn arm_seeds(runs: &[&RunCollapse]) -> Vec<ArmSeeds> {
    let mut by_arm: BTreeMap<&str, Vec<&RunCollapse>> = BTreeMap::new();
    for &r in runs {
        by_arm.entry(&r.arm).or_default().push(r);
    }
    by_arm
        .into_iter()
        .map(|(arm, rs)| {
            let mut notes = Vec::new();
            let mut by_seed: BTreeMap<u64, Vec<&str>> = BTreeMap::new();
            for r in &rs {
                by_seed.entry(r.seed).or_default().push(&r.run);
            }
            for (seed, names) in by_seed.iter().filter(|(_, n)| n.len() > 1) {
                notes.push(format!(
                    "{} runs share seed {seed} ({}); each run is counted as one seed — give \
                     ablations their own arm label if they are not replicates",
                    names.len(),
                    names.join(", ")
                ));
            }
            ArmSeeds {
                arm: arm.to_string(),
                runs: rs.iter().map(|r| r.run.clone()).collect(),
                seeds: rs.iter().map(|r| r.seed).collect(),
                collapsed: rs.iter().filter(|r| r.definitions.pooled.count > 0).count(),
                notes,
            }
        })
        .collect()
}

/// The seed-level part of `flowgate collapse`'s text: the target and the runs it leaves out,
/// the seeds per arm and the Fisher tests.
pub(crate) fn seed_text(
    target: Option<&Target>,
    short: &[ShortRun],
    arms: &[ArmSeeds],
    pairs: &[ArmPair],
) -> String {
    let mut out = target_text(target, short);
    if !arms.is_empty() {
        out.push_str("\nSeed level (seeds with ≥1 pooled-collapsed task)\n");
        let mut t = Table::new(&["arm", "collapsed", "seeds", "runs"]);
        for a in arms {
            t.row(vec![
                a.arm.clone(),
                format!("{}/{}", a.collapsed, a.runs.len()),
                a.seeds
                    .iter()
                    .map(|s| s.to_string())
                    .collect::<Vec<_>>()
                    .join(","),
                a.runs.join(","),
            ]);
        }
        out.push_str(&t.render());
        for a in arms {
            for n in &a.notes {
                out.push_str(&format!("note: arm {}: {n}\n", a.arm));
            }
        }
    }
    if !pairs.is_empty() {
        out.push_str("\nFisher exact, two-sided, pooled definition\n");
        let mut t = Table::new(&["arms", "a", "b", "p", "smallest attainable p"]);
        for p in pairs {
            t.row(vec![
                format!("{} vs {}", p.a, p.b),
                format!("{}/{}", p.a_collapsed, p.a_seeds),
                format!("{}/{}", p.b_collapsed, p.b_seeds),
                num(Some(p.p), 3),
                num(Some(p.min_attainable), 3),
            ]);
        }
        out.push_str(&t.render());
    }
    out
}

/// The target iteration and the runs the seed-level counts leave out.
pub(crate) fn target_text(target: Option<&Target>, short: &[ShortRun]) -> String {
    let Some(t) = target else {
        return String::new();
    };
    let mut out = format!(
        "\nTarget iteration {} ({}): seed-level counts include only runs whose last complete \
         scan is at or past it\n",
        t.iteration, t.source
    );
    if short.is_empty() {
        out.push_str("  every run with a series reached it\n");
    }
    for r in short {
        out.push_str(&format!(
            "  not counted: {} (arm {}, seed {}): {}\n",
            r.run, r.arm, r.seed, r.reason
        ));
    }
    out
}
