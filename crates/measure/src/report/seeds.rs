//! The report's seed-level section: seeds with a pooled-collapsed task per arm, the runs left
//! out for stopping before the target iteration, and the Fisher tests between arms.

use super::doc::Section;
use super::{arm_key, frac, ReportOptions};
use crate::collapse::CollapseReport;

pub(super) fn seed_section(c: &CollapseReport, opts: &ReportOptions) -> Section {
    let mut s = Section::new("Seed-level tests");
    s.para(
        "Per arm, the seeds with at least one pooled-collapsed task; per pair of arms, the \
         two-sided Fisher exact test on (seeds with ≥ 1 pooled-collapsed task, seeds without) and \
         the smallest p those seed counts can reach. The task-seed pairs of one seed share one \
         training trajectory; the independent unit is the seed.",
    );
    let mut arms: Vec<_> = c.arms.iter().collect();
    arms.sort_by_key(|a| arm_key(&opts.arm_order, &a.arm));
    let rows = arms
        .iter()
        .map(|a| {
            vec![
                a.arm.clone(),
                frac(a.collapsed, a.runs.len()),
                a.seeds
                    .iter()
                    .map(u64::to_string)
                    .collect::<Vec<_>>()
                    .join(", "),
                a.runs.join(", "),
            ]
        })
        .collect();
    s.table(&["arm", "collapsed seeds", "seeds", "runs"], rows);
    if let Some(t) = &c.target {
        s.para(format!(
            "Target iteration {} ({}): a run counts only if its last complete scan is at or \
             past it.{}",
            t.iteration,
            t.source,
            if c.short_runs.is_empty() {
                " Every run with a series reached it."
            } else {
                " Not counted:"
            }
        ));
        if !c.short_runs.is_empty() {
            s.list(
                c.short_runs
                    .iter()
                    .map(|r| format!("`{}` (arm {}, seed {}): {}", r.run, r.arm, r.seed, r.reason))
                    .collect(),
            );
        }
    }
    let notes: Vec<String> = arms.iter().flat_map(|a| a.notes.clone()).collect();
    if !notes.is_empty() {
        s.list(notes);
    }
    let mut pairs: Vec<_> = c.pairs.iter().collect();
    pairs.sort_by_key(|p| {
        (
            arm_key(&opts.arm_order, &p.a),
            arm_key(&opts.arm_order, &p.b),
        )
    });
    let rows: Vec<Vec<String>> = pairs
        .iter()
        .map(|p| {
            vec![
                format!("{} vs {}", p.a, p.b),
                frac(p.a_collapsed, p.a_seeds),
                frac(p.b_collapsed, p.b_seeds),
                format!("{:.3}", p.p),
                format!("{:.3}", p.min_attainable),
            ]
        })
        .collect();
    if rows.is_empty() {
        s.para("Fisher exact: fewer than two arms with a series, no pair to test.");
    } else {
        s.para("Fisher exact, two-sided, pooled definition:")
            .table(&["arms", "a", "b", "p", "smallest attainable p"], rows);
    }
    s
}
