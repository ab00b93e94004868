//! The report's table sections: the runs, the plateau pool with its two rulers, the four
//! collapse definitions with the tasks behind each count, rescoring, and the excluded scans.

use super::doc::Section;
use super::{frac, ordered, rate, tare_total, ReportOptions};
use crate::collapse::{CollapseReport, RunCollapse};
use crate::error::Result;
use crate::input::Dataset;
use crate::rescoring::RescoringReport;
use crate::scan::ScanKind;
use crate::stats::{wilson, Z95};
use crate::table::{iter_or_none, iters, names_or_none, num};
use crate::tare::Tares;

pub(super) fn runs_section(
    ds: &Dataset,
    tares: &Tares,
    c: &CollapseReport,
    opts: &ReportOptions,
) -> Result<Section> {
    let mut s = Section::new("Runs");
    let mut rows = Vec::new();
    for r in ordered(c, &opts.arm_order) {
        let run = ds.run(&r.run).expect("collapse reads dataset runs");
        let repeats = run
            .scans
            .iter()
            .filter(|x| x.kind == ScanKind::Repeat)
            .count();
        let (k, n) = tare_total(tares, r)?;
        rows.push(vec![
            r.run.clone(),
            r.arm.clone(),
            r.seed.to_string(),
            r.last_iteration.to_string(),
            // The series: the complete canonical scans after iteration 0.
            r.iterations.len().to_string(),
            repeats.to_string(),
            r.instrument.clone(),
            rate(k, n),
            if r.tare.own { "own" } else { "shared" }.into(),
        ]);
    }
    s.table(
        &[
            "run",
            "arm",
            "seed",
            "last scan",
            "complete scans",
            "repeat scans",
            "instrument",
            "tare",
            "tare source",
        ],
        rows,
    );
    let others: Vec<String> = c
        .not_measured
        .iter()
        .map(|n| format!("`{}`: {}", n.run, n.reason))
        .collect();
    if !others.is_empty() {
        s.para("Inputs without a series of canonical scans (tare sources, repeat sets, or runs that stopped before their first scan):")
            .list(others);
    }
    Ok(s)
}

/// One row per run (pooled rate, Wilson interval, the four definitions' counts), the runs whose
/// window is short, and the two rulers.
pub(super) fn pool_section(c: &CollapseReport, opts: &ReportOptions, sd: Option<f64>) -> Section {
    let mut s = Section::new("Plateau pool");
    s.para(format!(
        "Pooled success over the last {} complete canonical scans of each run, its Wilson 95% \
         interval (z = {Z95}), and the number of tasks collapsed under the four definitions: \
         pooled (window pooled, then thresholded; primary), point (the last scan alone), \
         sustained (two consecutive scans below) and ever (any scan below). Every row is one \
         seed and carries no arm-level verdict.",
        opts.window
    ));
    let runs = ordered(c, &opts.arm_order);
    let rows = runs
        .iter()
        .map(|r| {
            let n = r.tasks_total;
            let d = &r.definitions;
            vec![
                r.arm.clone(),
                r.seed.to_string(),
                r.run.clone(),
                r.last_iteration.to_string(),
                iters(&r.window),
                rate(r.pooled.successes, r.pooled.episodes),
                format!("[{:.4}, {:.4}]", r.pooled_wilson.lo, r.pooled_wilson.hi),
                frac(d.pooled.count, n),
                frac(d.last.count, n),
                frac(d.sustained.count, n),
                frac(d.ever.count, n),
            ]
        })
        .collect();
    s.table(
        &[
            "arm",
            "seed",
            "run",
            "last",
            "window",
            "pool SR",
            "Wilson 95%",
            "pool",
            "point",
            "sust.",
            "ever",
        ],
        rows,
    );
    let short: Vec<String> = c
        .runs
        .iter()
        .filter(|r| r.window.len() < opts.window)
        .map(|r| {
            format!(
                "`{}` pools {} of {} scans: its series is shorter",
                r.run,
                r.window.len(),
                opts.window
            )
        })
        .collect();
    if !short.is_empty() {
        s.list(short);
    }
    // The two rulers, side by side and never merged.
    let rulers = rulers(runs.first().copied(), sd);
    s.para("Two rulers (reported separately; neither contains the other):")
        .list(rulers);
    s
}

/// The two rulers: one scan's Wilson half-width (the tare of `first`, the first run in report
/// order) and the largest rescoring SD `sd`.
fn rulers(first: Option<&RunCollapse>, sd: Option<f64>) -> Vec<String> {
    let mut rulers = Vec::new();
    if let Some(r) = first {
        // An actual scan: the tare of the first run, the scan every threshold is read against
        // (its sums already passed the checks of collapse's tare lookup).
        let totals = crate::input::bounds::add_counts(r.tasks.iter().map(|t| {
            (
                t.tare.successes,
                t.tare.episodes,
                t.name.as_str(),
                r.tare.source.as_str(),
            )
        }));
        if let Some((k, n, w)) = totals
            .ok()
            .and_then(|(k, n)| Some((k, n, wilson(k, n, Z95).ok()?)))
        {
            rulers.push(format!(
                "one scan: the tare of `{}`, {k}/{n} = {:.4}, has a Wilson 95% half-width of {:.4}",
                r.run, w.rate, w.half_width
            ));
        }
    }
    rulers.push(match sd {
        Some(v) => {
            format!("largest run-to-run rescoring SD of the repeat sets (Rescoring below): {v:.4}")
        }
        None => "run-to-run rescoring SD: no repeat set of two or more scans".into(),
    });
    rulers
}

/// The four definitions' counts and first crossings per run, the tasks behind each count,
/// then each run's task table.
pub(super) fn definitions_section(c: &CollapseReport, opts: &ReportOptions) -> Section {
    let mut s = Section::new("Collapse definitions");
    s.para(
        "The four definitions side by side, with the tasks behind each count. First crossing: \
         the earliest scan at which any task fell below its threshold (the first event of ever); \
         first sustained: the first iteration of the earliest run of two consecutive scans below.",
    );
    let runs = ordered(c, &opts.arm_order);
    let rows = runs
        .iter()
        .map(|r| {
            let n = r.tasks_total;
            let d = &r.definitions;
            vec![
                format!("{}, seed {}", r.arm, r.seed),
                r.last_iteration.to_string(),
                frac(d.pooled.count, n),
                frac(d.last.count, n),
                frac(d.sustained.count, n),
                frac(d.ever.count, n),
                iter_or_none(r.first_crossing),
                iter_or_none(r.first_sustained),
            ]
        })
        .collect();
    s.table(
        &[
            "arm",
            "last",
            "pooled",
            "last scan",
            "sustained",
            "ever",
            "first crossing",
            "first sustained",
        ],
        rows,
    );
    let rows = runs
        .iter()
        .map(|r| {
            let d = &r.definitions;
            vec![
                r.run.clone(),
                names_or_none(&d.pooled.tasks),
                names_or_none(&d.last.tasks),
                names_or_none(&d.sustained.tasks),
                names_or_none(&d.ever.tasks),
            ]
        })
        .collect();
    s.para("Task identities:")
        .table(&["run", "pooled", "last scan", "sustained", "ever"], rows);
    for r in runs {
        task_table(&mut s, r);
    }
    s
}

/// One run's tasks under the four definitions, with the scans each was below at.
fn task_table(s: &mut Section, r: &RunCollapse) {
    let mark = |b: bool| if b { "x" } else { "." }.to_string();
    let rows = r
        .tasks
        .iter()
        .map(|t| {
            vec![
                t.name.clone(),
                format!("{}/{}", t.tare.successes, t.tare.episodes),
                format!("{:.4}", t.threshold),
                format!("{:.4}", t.pooled.rate),
                format!("{:.4}", t.last.rate),
                mark(t.below_pooled),
                mark(t.below_last),
                mark(t.sustained),
                mark(t.ever),
                iter_or_none(t.first_crossing),
                iter_or_none(t.first_sustained),
                iters(&t.below_at),
            ]
        })
        .collect();
    s.para(format!(
        "`{}` (arm {}, seed {}; tare {}):",
        r.run, r.arm, r.seed, r.tare.source
    ))
    .table(
        &[
            "task",
            "tare",
            "threshold",
            "pooled",
            "last",
            "P",
            "L",
            "S",
            "E",
            "first",
            "first sust.",
            "below at",
        ],
        rows,
    );
}

pub(super) fn rescoring_section(r: &RescoringReport) -> Section {
    let mut s = Section::new("Rescoring");
    s.para(
        "Repeat scans of the same weights, changing only the noise seed: each scan's rate, the \
         sample SD (n − 1) with the canonical (or tare) scan of those weights included where it \
         is complete, the SD of the repeats alone, and the SD as a fraction of one scan's Wilson \
         95% half-width at the pooled rate.",
    );
    if r.sets.is_empty() {
        s.para("No checkpoint has complete repeat scans.");
        return s;
    }
    let rows = r
        .sets
        .iter()
        .map(|x| {
            vec![
                x.run.clone(),
                x.arm.clone(),
                x.iteration.to_string(),
                x.scans.len().to_string(),
                x.scans
                    .iter()
                    .map(|sc| {
                        let star = if sc.kind == ScanKind::Repeat { "" } else { "*" };
                        format!("{}/{}{star}", sc.successes, sc.episodes)
                    })
                    .collect::<Vec<_>>()
                    .join(" "),
                num(x.sd, 4),
                num(x.sd_repeats_only, 4),
                format!("{:.4}", x.pooled_rate),
                format!("{:.4}", x.half_width),
                num(x.sd_over_half_width, 3),
            ]
        })
        .collect();
    s.table(
        &[
            "run",
            "arm",
            "iteration",
            "scans",
            "successes (* = canonical or tare)",
            "sd",
            "sd repeats",
            "pooled",
            "half-width",
            "sd/half-width",
        ],
        rows,
    );
    let notes: Vec<String> = r
        .sets
        .iter()
        .filter_map(|x| {
            x.canonical_note
                .as_ref()
                .map(|n| format!("`{}` iteration {}: {n}", x.run, x.iteration))
        })
        .collect();
    if !notes.is_empty() {
        s.list(notes);
    }
    s
}

pub(super) fn excluded_section(c: &CollapseReport) -> Section {
    let mut s = Section::new("Excluded scans");
    if c.excluded.is_empty() && c.skipped.is_empty() {
        s.para("None: every scan read was complete.");
        return s;
    }
    let mut items: Vec<String> = c
        .excluded
        .iter()
        .map(|e| {
            format!(
                "`{}` iteration {} ({}, {}): {} — {}",
                e.run,
                e.iteration,
                e.kind.as_str(),
                e.instrument,
                e.reasons.join("; "),
                e.source
            )
        })
        .collect();
    items.extend(c.skipped.iter().map(|x| format!("skipped: {x}")));
    s.list(items);
    s
}
