//! The report's section for return-valued families (paper appendix on the ReinFlow benchmarks):
//! per family, the return curves of every arm with the seeds' min–max band, the common tare
//! and the half-tare collapse level; the owner table; and both screening readings of each arm
//! against the fixed arm. Every number comes from [`crate::returns`] and [`crate::screen`].

use std::collections::BTreeMap;
use std::path::Path;

use super::doc::Section;
use super::{arm_key, ReportOptions};
use crate::error::Result;
use crate::input::Dataset;
use crate::plot::{Figure, HLine, Panel, Rgb, Series, PALETTE};
use crate::returns::{return_collapse, Family, ReturnReport, RunReturns};
use crate::screen::{screen_families, ArmScreen};

/// The arm the screening reads every other arm against.
pub const FIXED_ARM: &str = "F";

/// A run's return curve: its iteration-0 return, then each evaluation.
fn curve(r: &RunReturns) -> Vec<(f64, f64)> {
    std::iter::once((0.0, r.tare_return))
        .chain(r.evaluations.iter().map(|e| (e.iteration as f64, e.mean)))
        .collect()
}

/// The seeds' min–max band of one arm, at the iterations where every seed has a value.
pub fn seed_band(runs: &[&RunReturns]) -> Vec<(f64, f64, f64)> {
    let curves: Vec<Vec<(f64, f64)>> = runs.iter().map(|r| curve(r)).collect();
    let Some(first) = curves.first() else {
        return Vec::new();
    };
    first
        .iter()
        .filter_map(|&(x, _)| {
            let ys: Vec<f64> = curves
                .iter()
                .filter_map(|c| c.iter().find(|p| p.0 == x).map(|p| p.1))
                .collect();
            (ys.len() == curves.len()).then(|| {
                let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                (x, lo, hi)
            })
        })
        .collect()
}

/// A family's runs grouped by arm, arms in report order, seeds ascending.
fn by_arm<'a>(f: &'a Family, opts: &ReportOptions) -> Vec<(String, Vec<&'a RunReturns>)> {
    let mut m: BTreeMap<(usize, String), Vec<&RunReturns>> = BTreeMap::new();
    for r in &f.runs {
        m.entry(arm_key(&opts.arm_order, &r.arm))
            .or_default()
            .push(r);
    }
    m.into_iter()
        .map(|((_, a), mut v)| {
            v.sort_by_key(|r| (r.seed, r.run.clone()));
            (a, v)
        })
        .collect()
}

fn family_figure(f: &Family, opts: &ReportOptions, file: &Path) -> Result<()> {
    let arms = by_arm(f, opts);
    let x_max = f
        .runs
        .iter()
        .map(|r| r.last_iteration as f64)
        .fold(1.0, f64::max);
    let mut lines = vec![HLine {
        y: f.common_tare,
        label: Some(format!("common tare {:.1}", f.common_tare)),
        color: Some(Rgb(120, 120, 120)),
        dashed: true,
    }];
    if let Some(l) = f.level {
        lines.push(HLine {
            y: l,
            label: Some(format!("half tare {l:.1}")),
            color: Some(Rgb(214, 39, 40)),
            dashed: true,
        });
    }
    let panels = arms
        .iter()
        .enumerate()
        .map(|(i, (arm, runs))| {
            let color = PALETTE[i % PALETTE.len()];
            let mut series: Vec<Series> = runs
                .iter()
                .enumerate()
                .map(|(k, r)| {
                    Series {
                        color: Some(color),
                        ..Series::line(format!("{arm} s{}", r.seed), curve(r))
                    }
                    .seed_styled(k)
                })
                .collect();
            if let Some(s) = series.first_mut() {
                s.band = seed_band(runs);
            }
            Panel {
                title: format!("{} — arm {arm}", f.name),
                x_label: "outer iteration".into(),
                y_label: "mean episode return".into(),
                x_range: Some((0.0, x_max * 1.04)),
                series,
                hlines: lines.clone(),
                legend: true,
                ..Panel::default()
            }
        })
        .collect::<Vec<_>>();
    let cols = panels.len().clamp(1, 3);
    let rows = panels.len().div_ceil(cols).max(1);
    Figure {
        width: 520 * cols as u32,
        height: 420 * rows as u32,
        cols,
        panels,
    }
    .save_png(file)?;
    Ok(())
}

/// A file-name-safe form of a family name.
fn slug(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn owner_rows(f: &Family, opts: &ReportOptions) -> Vec<Vec<String>> {
    by_arm(f, opts)
        .into_iter()
        .flat_map(|(_, runs)| runs)
        .map(|r| {
            vec![
                r.run.clone(),
                r.arm.clone(),
                r.seed.to_string(),
                r.last_iteration.to_string(),
                format!("{:.2}", r.final_return),
                r.final_sd.map_or("—".into(), |s| format!("{s:.2}")),
                format!("{}/{}", r.below, r.evaluations.len()),
                if f.level.is_none() {
                    "—"
                } else if r.ever {
                    "yes"
                } else {
                    "no"
                }
                .into(),
                format!("{:.2}", r.tare_return),
            ]
        })
        .collect()
}

/// The owner and strict readings of each arm against the fixed arm, one row per (family, arm).
fn screen_rows(arms: &[ArmScreen]) -> Vec<Vec<String>> {
    let verdict = |sep: bool, dir: &str| {
        if sep {
            dir.to_string()
        } else {
            "within".into()
        }
    };
    arms.iter()
        .map(|a| {
            vec![
                a.family.clone(),
                format!("{} vs {FIXED_ARM}", a.arm),
                format!("{:.2}", a.mean),
                format!("{:.2}", a.fixed_mean),
                format!("{:+.2}", a.difference),
                format!("[{:.2}, {:.2}]", a.others_min, a.others_max),
                format!("{:.2}", a.owner.ruler),
                verdict(a.owner.separates, a.direction),
                format!("{:.2}", a.strict.margin),
                format!("{:.2}", a.strict.ruler),
                verdict(a.strict.separates, a.direction),
            ]
        })
        .collect()
}

/// The section; figures go into `out` as `returns_<family>.png`.
pub(super) fn section(ds: &Dataset, opts: &ReportOptions, out: &Path) -> Result<Section> {
    let mut s = Section::new("Return families");
    s.para(
        "For benchmarks scored by episode return, a family is one task and the runs made on it \
         from one base checkpoint. Its common tare is the mean iteration-0 return of its runs; \
         the collapse level is half of it, and an evaluation is below when its mean return is \
         strictly under the level (Ever: any evaluation below). Curves: one panel per arm, one \
         line per seed (iteration 0 = the run's tare), the shaded band the seeds' min–max where \
         every seed has a value; dashed lines: the common tare (grey) and the level (red).",
    );
    let rep: ReturnReport = match return_collapse(ds, opts.target.as_ref()) {
        Ok(r) => r,
        Err(e) => {
            s.para(format!("No return families could be read: {e}"));
            return Ok(s);
        }
    };
    if rep.families.is_empty() {
        s.para("No run has a series of canonical scans with episode returns.");
        return Ok(s);
    }
    for f in &rep.families {
        family_block(&mut s, f, opts, out)?;
    }
    s.para(format!(
        "Screening of each arm against the fixed arm {FIXED_ARM} (runs that reached the target \
         iteration). Owner rule: the arm's mean lies outside the other arms' seeds and differs \
         from {FIXED_ARM}'s mean by more than max(sample SD of {FIXED_ARM}'s seeds, largest \
         within-evaluation SD). Strict rule: the margin past the nearest seed of the other arms \
         exceeds max(population SD of {FIXED_ARM}'s seeds, largest within-evaluation SD). \
         Neither is a hypothesis test."
    ));
    screening_block(&mut s, &rep, opts);
    Ok(s)
}

/// One family: its figure (`returns_<family>.png` in `out`), tare and level, owner table.
fn family_block(s: &mut Section, f: &Family, opts: &ReportOptions, out: &Path) -> Result<()> {
    let file = format!("returns_{}.png", slug(&f.name));
    family_figure(f, opts, &out.join(&file))?;
    s.para(format!(
        "**{}**: common tare {:.2} over {} runs from {}; level {}.",
        f.name,
        f.common_tare,
        f.runs.len(),
        f.base,
        f.level.map_or("none".into(), |l| format!("{l:.2}"))
    ));
    if let Some(n) = &f.level_note {
        s.para(n.clone());
    }
    s.figure(
        file,
        format!(
            "{}: mean evaluation return by outer iteration, per arm and seed, with the seed \
             min–max band, the common tare and the half-tare level.",
            f.name
        ),
    );
    s.table(
        &[
            "run",
            "arm",
            "seed",
            "last iteration",
            "final return",
            "within-eval SD",
            "evaluations below",
            "ever",
            "tare return",
        ],
        owner_rows(f, opts),
    );
    Ok(())
}

/// Both screening readings of each arm against the fixed arm, and the runs not counted.
fn screening_block(s: &mut Section, rep: &ReturnReport, opts: &ReportOptions) {
    match screen_families(rep, FIXED_ARM) {
        Ok(sc) => {
            let mut arms = sc.arms.clone();
            arms.sort_by_key(|a| (a.family.clone(), arm_key(&opts.arm_order, &a.arm)));
            s.table(
                &[
                    "family",
                    "pair",
                    "mean",
                    "F mean",
                    "difference",
                    "other arms' seeds",
                    "owner ruler",
                    "owner",
                    "strict margin",
                    "strict ruler",
                    "strict",
                ],
                screen_rows(&arms),
            );
            if !sc.not_counted.is_empty() {
                s.para("Not counted (stopped before the target iteration):")
                    .list(
                        sc.not_counted
                            .iter()
                            .map(|r| {
                                format!(
                                    "`{}` (arm {}, seed {}): {}",
                                    r.run, r.arm, r.seed, r.reason
                                )
                            })
                            .collect(),
                    );
            }
        }
        Err(e) => {
            s.para(format!("The screening could not be read: {e}"));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::returns::Evaluation;

    fn run(seed: u64, tare: f64, evals: &[(u64, f64)]) -> RunReturns {
        RunReturns {
            run: format!("F_s{seed}"),
            arm: "F".into(),
            seed,
            instrument: "i".into(),
            tare_return: tare,
            tare_source: "t".into(),
            base: None,
            evaluations: evals
                .iter()
                .map(|&(i, m)| Evaluation {
                    iteration: i,
                    mean: m,
                    sd: None,
                    below: false,
                })
                .collect(),
            last_iteration: evals.last().map_or(0, |e| e.0),
            final_return: evals.last().map_or(tare, |e| e.1),
            final_sd: None,
            below: 0,
            ever: false,
            first_below: None,
            reached_target: true,
        }
    }

    #[test]
    fn the_band_is_drawn_only_where_every_seed_has_a_value() {
        // Seed 2 stopped after iteration 4: the band covers 0 and 4 only.
        let a = run(1, 10.0, &[(4, 12.0), (8, 20.0)]);
        let b = run(2, 10.0, &[(4, 6.0)]);
        let c = run(3, 10.0, &[(4, 9.0), (8, 25.0)]);
        let band = seed_band(&[&a, &b, &c]);
        assert_eq!(band, vec![(0.0, 10.0, 10.0), (4.0, 6.0, 12.0)]);
        assert!(seed_band(&[]).is_empty());
    }

    #[test]
    fn slugs_keep_names_file_safe() {
        assert_eq!(slug("mujoco:Hopper-v5/x"), "mujoco_Hopper-v5_x");
    }
}
