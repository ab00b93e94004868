//! The report's figure sections: learning curves with Wilson bands and tare lines, survival
//! curves, and applied noise. Each section holds the numbers its figure draws as a table too.

use std::collections::BTreeMap;
use std::path::Path;

use super::doc::Section;
use super::{arm_key, ordered, run_key, sigma_series, tare_total, ReportOptions};
use crate::allocation::{AllocationReport, RunAllocation};
use crate::collapse::{series, CollapseReport, RunCollapse};
use crate::error::Result;
use crate::input::Dataset;
use crate::plot::{Figure, HLine, Panel, Rgb, Series, PALETTE};
use crate::stats::{wilson, Z95};
use crate::survival::SurvivalReport;
use crate::table::num;
use crate::tare::Tares;

/// Colours by arm, in report order.
fn arm_colors(arms: &[String]) -> impl Fn(&str) -> Rgb + '_ {
    move |arm: &str| PALETTE[arms.iter().position(|a| a == arm).unwrap_or(0) % PALETTE.len()]
}

/// The distinct arms of some runs, in report order.
fn arms_in_order<'a>(arms: impl IntoIterator<Item = &'a str>, order: &[String]) -> Vec<String> {
    let mut arms: Vec<String> = arms.into_iter().map(str::to_string).collect();
    arms.sort_by_key(|a| arm_key(order, a));
    arms.dedup();
    arms
}

/// A success-rate panel against outer iteration.
fn success_panel(title: String, x_range: Option<(f64, f64)>) -> Panel {
    Panel {
        title,
        x_label: "outer iteration".into(),
        y_label: "success rate".into(),
        x_range,
        y_range: Some((0.0, 1.0)),
        legend: true,
        ..Panel::default()
    }
}

/// The dashed grey line of a tare.
fn tare_line(y: f64) -> HLine {
    HLine {
        y,
        label: Some(format!("tare {y:.3}")),
        color: Some(Rgb(120, 120, 120)),
        dashed: true,
    }
}

/// One point per complete canonical scan (iteration 0 = the run's tare), with its Wilson band.
struct Curve {
    points: Vec<(f64, f64)>,
    band: Vec<(f64, f64, f64)>,
    tare: f64,
}

fn curve(ds: &Dataset, tares: &Tares, r: &RunCollapse) -> Result<Curve> {
    let run = ds.run(&r.run).expect("collapse reads dataset runs");
    let (tk, tn) = tare_total(tares, r)?;
    let mut pts = vec![(0u64, tk, tn)];
    // The series collapse read (one instrument, r.instrument).
    for s in series(run).expect("collapse read this run's series") {
        let (k, n) = s.totals()?;
        pts.push((s.iteration, k, n));
    }
    let mut c = Curve {
        points: Vec::new(),
        band: Vec::new(),
        tare: tk as f64 / tn as f64,
    };
    for (i, k, n) in pts {
        let w = wilson(k, n, Z95)?;
        c.points.push((i as f64, w.rate));
        c.band.push((i as f64, w.lo, w.hi));
    }
    Ok(c)
}

/// The learning-curve figures (`curves.png`, `curves_by_arm.png`) and the table of the
/// numbers they draw.
pub(super) fn curves_section(
    ds: &Dataset,
    tares: &Tares,
    c: &CollapseReport,
    opts: &ReportOptions,
    sd_ruler: Option<f64>,
    out: &Path,
) -> Result<Section> {
    let mut s = Section::new("Learning curves");
    let runs = ordered(c, &opts.arm_order);
    if runs.is_empty() {
        s.para("No run has a series of complete canonical scans: nothing to draw.");
        return Ok(s);
    }
    let arms = arms_in_order(runs.iter().map(|r| r.arm.as_str()), &opts.arm_order);
    let mut curves = Vec::new();
    for r in &runs {
        curves.push((*r, curve(ds, tares, r)?));
    }
    let (all, mut per_arm) = curve_panels(&curves, &arms, sd_ruler);
    Figure {
        width: 1100,
        height: 620,
        cols: 1,
        panels: vec![all],
    }
    .save_png(&out.join("curves.png"))?;
    let panels: Vec<Panel> = arms.iter().filter_map(|a| per_arm.remove(a)).collect();
    let cols = panels.len().clamp(1, 3);
    let rows = panels.len().div_ceil(cols);
    Figure {
        width: 560 * cols as u32,
        height: 460 * rows as u32,
        cols,
        panels,
    }
    .save_png(&out.join("curves_by_arm.png"))?;
    s.figure(
        "curves.png",
        "Canonical success rate against outer iteration, one line per arm and seed (iteration 0 \
         is the tare); dashed grey lines are the tares; the black bar at the right margin is the \
         largest run-to-run rescoring SD, centred on the tare.",
    );
    s.figure(
        "curves_by_arm.png",
        "The same curves grouped by arm, each with the Wilson 95% interval of every single scan \
         as a shaded band and the arm's tare as the dashed grey line.",
    );
    let (headers, rows) = curve_table(&curves);
    s.para("Success rate per scan (iteration 0 = tare; — = no complete scan):")
        .table(&headers, rows);
    Ok(s)
}

/// The panel of every run, and one panel per arm with the Wilson bands; both with the tare
/// lines and, given a rescoring SD, its bar at the right margin.
fn curve_panels(
    curves: &[(&RunCollapse, Curve)],
    arms: &[String],
    sd_ruler: Option<f64>,
) -> (Panel, BTreeMap<String, Panel>) {
    let color = arm_colors(arms);
    let x_max = curves
        .iter()
        .flat_map(|(_, c)| c.points.iter().map(|p| p.0))
        .fold(0.0f64, f64::max);
    let x_range = Some((0.0, (x_max * 1.06).max(1.0)));
    let mut all = success_panel("Canonical success, every arm and seed".into(), x_range);
    let mut per_arm: BTreeMap<String, Panel> = BTreeMap::new();
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut tare_lines: Vec<f64> = Vec::new();
    for (r, cv) in curves {
        // Seeds of one arm share its colour and differ in line style and marker.
        let k = seen.entry(r.arm.clone()).or_insert(0);
        let line = Series {
            color: Some(color(&r.arm)),
            ..Series::line(format!("{} s{}", r.arm, r.seed), cv.points.clone())
        }
        .seed_styled(*k);
        *k += 1;
        all.series.push(line.clone());
        if !tare_lines.iter().any(|t| (t - cv.tare).abs() < 1e-12) {
            tare_lines.push(cv.tare);
        }
        let p = per_arm
            .entry(r.arm.clone())
            .or_insert_with(|| success_panel(format!("Arm {}", r.arm), x_range));
        p.series.push(Series {
            band: cv.band.clone(),
            ..line
        });
        if !p.hlines.iter().any(|h| (h.y - cv.tare).abs() < 1e-12) {
            p.hlines.push(tare_line(cv.tare));
        }
    }
    all.hlines.extend(tare_lines.iter().map(|&t| tare_line(t)));
    // The second ruler: a bar of ± the largest rescoring SD at the right margin, on the tare.
    if let (Some(sd), Some(t)) = (sd_ruler, tare_lines.first()) {
        let x = x_max * 1.03;
        for p in per_arm.values_mut().chain(std::iter::once(&mut all)) {
            p.series.push(Series {
                color: Some(Rgb(0, 0, 0)),
                width: 4,
                ..Series::line(
                    format!("rescoring SD ±{sd:.4}"),
                    vec![(x, t - sd), (x, t + sd)],
                )
            });
        }
    }
    (all, per_arm)
}

/// The numbers the curves draw: one row per run, one column per scanned iteration.
fn curve_table(curves: &[(&RunCollapse, Curve)]) -> (Vec<String>, Vec<Vec<String>>) {
    let mut iters: Vec<u64> = curves
        .iter()
        .flat_map(|(_, c)| c.points.iter().map(|p| p.0 as u64))
        .collect();
    iters.sort();
    iters.dedup();
    let mut headers = vec!["run".to_string()];
    headers.extend(iters.iter().map(|i| i.to_string()));
    let rows = curves
        .iter()
        .map(|(r, cv)| {
            let mut row = vec![r.run.clone()];
            for i in &iters {
                row.push(
                    cv.points
                        .iter()
                        .find(|p| p.0 as u64 == *i)
                        .map_or("—".into(), |p| format!("{:.3}", p.1)),
                );
            }
            row
        })
        .collect();
    (headers, rows)
}

pub(super) fn survival_section(
    r: &SurvivalReport,
    opts: &ReportOptions,
    out: &Path,
) -> Result<Section> {
    let mut s = Section::new("Survival");
    s.para(
        "Kaplan–Meier estimate of the fraction of tasks not yet collapsed under the point-wise \
         definition (the event of a task-seed pair is its first scan below threshold), \
         right-censored at each run's last complete scan. The per-arm curve pools the pairs of \
         its seeds; pairs of one seed share one trajectory and are not independent replicates.",
    );
    if r.per_run.is_empty() {
        s.para("No run has a series: no curve.");
        return Ok(s);
    }
    r.figure_ordered(&opts.arm_order)
        .save_png(&out.join("survival.png"))?;
    s.figure(
        "survival.png",
        format!(
            "Fraction of tasks not collapsed by outer iteration (point-wise definition): one \
             panel per arm with a curve per seed (its own line style and marker), then the \
             pooled curve of every arm. {}",
            crate::survival::OFFSET_NOTE
        ),
    );
    let mut arms: Vec<_> = r.per_arm.iter().collect();
    arms.sort_by_key(|c| arm_key(&opts.arm_order, &c.arm));
    let mut rows = Vec::new();
    for c in arms {
        let events = c.pairs.iter().filter(|p| p.event).count();
        for st in &c.km.steps {
            rows.push(vec![
                c.arm.clone(),
                format!("{}", st.time),
                st.at_risk.to_string(),
                st.events.to_string(),
                st.censored.to_string(),
                format!("{:.4}", st.survival),
                format!("{events}/{}", c.pairs.len()),
            ]);
        }
    }
    s.table(
        &[
            "arm",
            "iteration",
            "at risk",
            "events",
            "censored",
            "survival",
            "pairs with an event",
        ],
        rows,
    );
    Ok(s)
}

/// Applied noise: the run table, per-task mean σ, the σ figure (`sigma.png`) and the runs
/// not read.
pub(super) fn allocation_section(
    ds: &Dataset,
    a: &std::result::Result<AllocationReport, String>,
    opts: &ReportOptions,
    out: &Path,
) -> Result<Section> {
    let mut s = Section::new("Noise allocation");
    s.para(
        "Mean applied σ over the logged outer iterations (the logged `sigma_mean` field) and, per \
         task, the mean of the per-task field (the slot → task binding is used only after the \
         fact); the three lowest- and highest-tare tasks and the Spearman rank correlation of tare \
         against per-task mean σ (undefined when σ is the same for every task, as on a fixed arm).",
    );
    let a = match a {
        Ok(a) => a,
        Err(e) => {
            s.para(format!("Not computed: {e}"));
            return Ok(s);
        }
    };
    let mut runs: Vec<_> = a.runs.iter().collect();
    runs.sort_by_key(|r| run_key(&opts.arm_order, &r.arm, r.seed, &r.run));
    allocation_tables(&mut s, &runs);
    let caption = sigma_figure(ds, &runs, opts, &out.join("sigma.png"))?;
    s.figure("sigma.png", caption);
    if !a.without_log.is_empty() {
        s.list(
            a.without_log
                .iter()
                .map(|n| format!("not read for allocation: `{}`: {}", n.run, n.reason))
                .collect(),
        );
    }
    Ok(s)
}

/// One row per run (coverage, mean σ, the tare groups' σ, Spearman), the notes on undefined
/// Spearman, then per-task mean σ with one column per run.
fn allocation_tables(s: &mut Section, runs: &[&RunAllocation]) {
    let rows = runs
        .iter()
        .map(|r| {
            vec![
                r.run.clone(),
                r.arm.clone(),
                r.seed.to_string(),
                format!("{}/{}", r.present, r.expected),
                format!("{:.4}", r.mean_sigma),
                format!("{:.4}", r.lower.mean_sigma),
                format!("{:.4}", r.higher.mean_sigma),
                num(r.spearman, 3),
                format!("{:.4}", r.max_iteration_gap),
            ]
        })
        .collect();
    s.table(
        &[
            "run",
            "arm",
            "seed",
            "coverage",
            "mean σ",
            "lower-tare σ",
            "higher-tare σ",
            "spearman",
            "max gap",
        ],
        rows,
    );
    let notes: Vec<String> = runs
        .iter()
        .filter_map(|r| {
            r.spearman_note
                .as_ref()
                .map(|n| format!("`{}` spearman: {n}", r.run))
        })
        .collect();
    if !notes.is_empty() {
        s.list(notes);
    }
    if let Some(first) = runs.first() {
        let mut headers = vec!["task".to_string(), "tare".to_string()];
        headers.extend(runs.iter().map(|r| r.run.clone()));
        let rows = first
            .per_task
            .iter()
            .map(|t| {
                let mut row = vec![t.name.clone(), format!("{:.4}", t.tare_rate)];
                for r in runs {
                    row.push(
                        r.per_task
                            .iter()
                            .find(|x| x.name == t.name)
                            .map_or("—".into(), |x| format!("{:.4}", x.mean_sigma)),
                    );
                }
                row
            })
            .collect();
        s.para("Per-task mean σ:").table(&headers, rows);
    }
}

/// Two panels into `file`: mean applied σ per logged iteration, and per-task mean σ against
/// tare; one line per run, coloured by arm and styled by seed.
fn sigma_figure(
    ds: &Dataset,
    runs: &[&RunAllocation],
    opts: &ReportOptions,
    file: &Path,
) -> Result<&'static str> {
    let groups = task_groups(runs);
    if groups.len() > 1 {
        family_sigma_figure(ds, &groups, opts, file)?;
        return Ok(
            "The logged mean applied σ of every outer iteration, per run, one panel per \
                   family (the runs scanned on the same tasks); the per-task σ against the tare \
                   is in the tables above.",
        );
    }
    let arms = arms_in_order(runs.iter().map(|r| r.arm.as_str()), &opts.arm_order);
    let color = arm_colors(&arms);
    let mut over_time = Panel {
        title: "Mean applied σ per outer iteration".into(),
        x_label: "outer iteration".into(),
        y_label: "σ".into(),
        legend: true,
        ..Panel::default()
    };
    let mut by_tare = Panel {
        title: "Per-task mean σ against tare".into(),
        x_label: "tare success rate".into(),
        y_label: "mean σ".into(),
        legend: true,
        ..Panel::default()
    };
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    for r in runs {
        let k = seen.entry(r.arm.clone()).or_insert(0);
        let seed = *k;
        *k += 1;
        let label = format!("{} s{}", r.arm, r.seed);
        if let Some(p) = ds.run(&r.run).and_then(|x| x.log_path()) {
            over_time
                .series
                .push(sigma_line(color(&r.arm), label.clone(), &p, seed)?);
        }
        let mut pts: Vec<(f64, f64)> = r
            .per_task
            .iter()
            .map(|t| (t.tare_rate, t.mean_sigma))
            .collect();
        pts.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
        by_tare.series.push(Series {
            color: Some(color(&r.arm)),
            ..Series::line(label, pts).seed_styled(seed)
        });
    }
    Figure {
        width: 1400,
        height: 560,
        cols: 2,
        panels: vec![over_time, by_tare],
    }
    .save_png(file)?;
    Ok(
        "Left: the logged mean applied σ of every outer iteration, per run. Right: each task's \
        mean σ against its tare, per run (points joined in tare order).",
    )
}

/// One run's logged σ per iteration. One point per logged iteration: the line style tells
/// seeds apart, markers would only crowd it.
fn sigma_line(color: Rgb, label: String, log: &Path, seed: usize) -> Result<Series> {
    Ok(Series {
        color: Some(color),
        markers: false,
        ..Series::line(label, sigma_series(log)?).seed_styled(seed)
    })
}

/// The runs grouped by the tasks they were scanned on, in first-seen order: one group in a
/// multi-task campaign, one per family in a family campaign (each family's runs share its
/// task). A group's name is its task, or the number of its tasks.
fn task_groups<'a>(runs: &[&'a RunAllocation]) -> Vec<(String, Vec<&'a RunAllocation>)> {
    let mut groups: Vec<(Vec<&str>, Vec<&'a RunAllocation>)> = Vec::new();
    for &r in runs {
        let tasks: Vec<&str> = r.per_task.iter().map(|t| t.name.as_str()).collect();
        match groups.iter_mut().find(|(t, _)| *t == tasks) {
            Some((_, g)) => g.push(r),
            None => groups.push((tasks, vec![r])),
        }
    }
    groups
        .into_iter()
        .map(|(tasks, g)| {
            let name = match tasks.as_slice() {
                [one] => one.to_string(),
                many => format!("{} tasks", many.len()),
            };
            (name, g)
        })
        .collect()
}

/// One σ-over-time panel per family, each seed of an arm in its own line style.
fn family_sigma_figure(
    ds: &Dataset,
    groups: &[(String, Vec<&RunAllocation>)],
    opts: &ReportOptions,
    file: &Path,
) -> Result<()> {
    let all = groups
        .iter()
        .flat_map(|(_, g)| g.iter().map(|r| r.arm.as_str()));
    let arms = arms_in_order(all, &opts.arm_order);
    let color = arm_colors(&arms);
    let mut panels = Vec::new();
    for (name, runs) in groups {
        let mut panel = Panel {
            title: format!("{name}: mean applied σ per outer iteration"),
            x_label: "outer iteration".into(),
            y_label: "σ".into(),
            legend: true,
            ..Panel::default()
        };
        let mut seen: BTreeMap<&str, usize> = BTreeMap::new();
        for r in runs {
            let k = seen.entry(r.arm.as_str()).or_insert(0);
            let seed = *k;
            *k += 1;
            if let Some(p) = ds.run(&r.run).and_then(|x| x.log_path()) {
                let label = format!("{} s{}", r.arm, r.seed);
                panel
                    .series
                    .push(sigma_line(color(&r.arm), label, &p, seed)?);
            }
        }
        panels.push(panel);
    }
    let rows = panels.len().div_ceil(2) as u32;
    Figure {
        width: 1400,
        height: 460 * rows,
        cols: 2,
        panels,
    }
    .save_png(file)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::allocation::{Group, TaskAllocation};

    fn run(name: &str, arm: &str, tasks: &[&str]) -> RunAllocation {
        let group = Group {
            tasks: Vec::new(),
            mean_sigma: 0.0,
        };
        RunAllocation {
            run: name.into(),
            arm: arm.into(),
            seed: 1,
            log: String::new(),
            instrument: String::new(),
            expected: 1,
            present: 1,
            coverage: 1.0,
            missing: Vec::new(),
            beyond_expected: Vec::new(),
            superseded_lines: 0,
            mean_sigma: 0.2,
            per_task: tasks
                .iter()
                .enumerate()
                .map(|(index, t)| TaskAllocation {
                    index,
                    name: t.to_string(),
                    tare_rate: 0.5,
                    mean_sigma: 0.2,
                })
                .collect(),
            max_iteration_gap: 0.0,
            run_mean_gap: 0.0,
            lower: group.clone(),
            higher: group,
            middle: Vec::new(),
            spearman: None,
            spearman_note: None,
        }
    }

    #[test]
    fn runs_group_by_the_tasks_they_were_scanned_on_in_first_seen_order() {
        // A multi-task campaign is one group (the σ figure keeps its two panels); a family
        // campaign is one group per family (one σ panel each).
        let multi = [run("F_s1", "F", &["a", "b"]), run("K_s1", "K", &["a", "b"])];
        let g = task_groups(&multi.iter().collect::<Vec<_>>());
        assert_eq!(g.len(), 1);
        assert_eq!((g[0].0.as_str(), g[0].1.len()), ("2 tasks", 2));
        let fam = [
            run("walker-F_s1", "F", &["Walker2d-v5"]),
            run("hopper-F_s1", "F", &["Hopper-v5"]),
            run("walker-K_s1", "K", &["Walker2d-v5"]),
        ];
        let g = task_groups(&fam.iter().collect::<Vec<_>>());
        let names: Vec<(&str, Vec<&str>)> = g
            .iter()
            .map(|(n, rs)| (n.as_str(), rs.iter().map(|r| r.run.as_str()).collect()))
            .collect();
        assert_eq!(
            names,
            [
                ("Walker2d-v5", vec!["walker-F_s1", "walker-K_s1"]),
                ("Hopper-v5", vec!["hopper-F_s1"]),
            ]
        );
    }
}
