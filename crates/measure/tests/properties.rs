//! Properties that must hold on any input: the implications between the four definitions
//! (pooled, last and sustained each imply ever; nothing orders pooled against sustained or last
//! against sustained), Kaplan–Meier bounds and monotonicity, and Fisher/Wilson invariants.

use measure::collapse::{collapse, CollapseOptions};
use measure::input::{complete, Dataset, LoadOptions, Run, Scan, TaskCount};
use measure::scan::ScanKind;
use measure::stats::{fisher_min_attainable, fisher_two_sided, wilson, Z95};
use measure::survival::survival;
use proptest::prelude::*;

fn scan(iteration: u64, kind: ScanKind, counts: &[u64]) -> Scan {
    Scan {
        iteration,
        kind,
        instrument: "i".into(),
        precision: None,
        source: format!("mem:{iteration}"),
        protocol_episodes: Some(30),
        noise_seed: None,
        weights_sha256: None,
        tasks: counts
            .iter()
            .enumerate()
            .map(|(i, &k)| TaskCount {
                index: Some(i),
                name: format!("t{i}"),
                successes: k,
                episodes: 30,
                failed: 0,
                returns: None,
            })
            .collect(),
        incomplete: Vec::new(),
    }
}

/// Runs of random tasks and scans: (tare per task, successes per scan per task).
fn dataset(runs: &[(Vec<u64>, Vec<Vec<u64>>)]) -> Dataset {
    let mut ds = Dataset {
        runs: runs
            .iter()
            .enumerate()
            .map(|(r, (tare, scans))| {
                let mut s = vec![scan(0, ScanKind::Tare, tare)];
                for (i, ks) in scans.iter().enumerate() {
                    s.push(scan(20 * (i as u64 + 1), ScanKind::Canonical, ks));
                }
                Run {
                    name: format!("r{r}"),
                    arm: ["F", "K"][r % 2].into(),
                    seed: r as u64,
                    dir: None,
                    scans: s,
                }
            })
            .collect(),
        skipped: Vec::new(),
    };
    complete::mark(&mut ds, &LoadOptions::default());
    ds
}

fn runs_strategy() -> impl Strategy<Value = Vec<(Vec<u64>, Vec<Vec<u64>>)>> {
    (1usize..5, 1usize..4).prop_flat_map(|(ntask, nrun)| {
        prop::collection::vec(
            (
                prop::collection::vec(0u64..=30, ntask),
                prop::collection::vec(prop::collection::vec(0u64..=30, ntask), 1..12),
            ),
            nrun,
        )
    })
}

proptest! {
    #[test]
    fn definition_implications_hold(runs in runs_strategy(), window in 1usize..7) {
        let ds = dataset(&runs);
        let rep = collapse(
            &ds,
            &CollapseOptions {
                window,
                ..CollapseOptions::default()
            },
        ).unwrap();
        for r in &rep.runs {
            let d = &r.definitions;
            prop_assert!(d.ever.count >= d.sustained.count);
            prop_assert!(d.ever.count >= d.last.count);
            prop_assert!(d.ever.count >= d.pooled.count);
            prop_assert!(d.ever.count <= r.tasks_total);
            for t in &r.tasks {
                prop_assert!(!t.below_pooled || t.ever);
                prop_assert!(!t.below_last || t.ever);
                prop_assert!(!t.sustained || t.ever);
                prop_assert_eq!(t.ever, t.first_crossing.is_some());
                prop_assert_eq!(t.sustained, t.first_sustained.is_some());
                if let (Some(a), Some(b)) = (t.first_crossing, t.first_sustained) {
                    prop_assert!(b >= a);
                }
            }
            for def in [&d.pooled, &d.last, &d.sustained, &d.ever] {
                prop_assert_eq!(def.count, def.tasks.len());
            }
            prop_assert_eq!(r.first_crossing.is_some(), d.ever.count > 0);
            prop_assert!(r.window.len() == window.min(r.iterations.len()));
            prop_assert!(r.pooled_wilson.lo <= r.pooled.rate && r.pooled.rate <= r.pooled_wilson.hi);
        }
    }

    #[test]
    fn kaplan_meier_is_non_increasing_in_unit_interval(runs in runs_strategy()) {
        let ds = dataset(&runs);
        let rep = collapse(&ds, &CollapseOptions::default()).unwrap();
        let s = survival(&ds).unwrap();
        for c in s.per_run.iter().chain(&s.per_arm) {
            let mut prev = 1.0f64;
            for st in &c.km.steps {
                prop_assert!((0.0..=1.0).contains(&st.survival));
                prop_assert!(st.survival <= prev + 1e-15);
                prev = st.survival;
            }
        }
        // Every event of the survival curves is a task counted by the ever definition.
        let events: usize = s.per_run.iter().map(|c| c.km.events()).sum();
        let ever: usize = rep.runs.iter().map(|r| r.definitions.ever.count).sum();
        prop_assert_eq!(events, ever);
        // Without censoring before the last time, the final value is the never-crossed share.
        for (c, r) in s.per_run.iter().zip(&rep.runs) {
            let last = c.km.steps.last().unwrap().survival;
            let never = (r.tasks_total - r.definitions.ever.count) as f64 / r.tasks_total as f64;
            prop_assert!((last - never).abs() < 1e-12);
        }
    }

    #[test]
    fn fisher_p_is_a_probability_no_smaller_than_attainable(a in 0u64..12, b in 0u64..12, c in 0u64..12, d in 0u64..12) {
        let p = fisher_two_sided(a, b, c, d).unwrap();
        prop_assert!(p > 0.0 && p <= 1.0);
        prop_assert!(p >= fisher_min_attainable(a + b, c + d).unwrap() * (1.0 - 1e-12));
        prop_assert!((fisher_two_sided(d, c, b, a).unwrap() - p).abs() < 1e-12);
    }

    #[test]
    fn wilson_contains_rate_and_stays_in_unit_interval(n in 1u64..5000, k_frac in 0.0f64..=1.0) {
        let k = ((n as f64) * k_frac).round() as u64;
        let w = wilson(k, n, Z95).unwrap();
        prop_assert!(0.0 <= w.lo && w.lo <= w.rate && w.rate <= w.hi && w.hi <= 1.0);
        // Quadrupling the trials at the same rate roughly halves the width.
        let w4 = wilson(4 * k, 4 * n, Z95).unwrap();
        prop_assert!(w4.half_width < w.half_width);
    }
}

/// Pooled and sustained are not ordered: each occurs without the other.
#[test]
fn pooled_and_sustained_are_not_ordered() {
    // Tare 30/30 → threshold 0.5. One deep dip in the window: pooled, not sustained.
    let ds = dataset(&[(
        vec![30],
        vec![vec![16], vec![16], vec![0], vec![16], vec![16]],
    )]);
    let r = &collapse(&ds, &CollapseOptions::default()).unwrap().runs[0];
    assert_eq!(
        (r.definitions.pooled.count, r.definitions.sustained.count),
        (1, 0)
    );
    // Two consecutive shallow dips early, recovered: sustained, not pooled.
    let ds = dataset(&[(
        vec![30],
        vec![
            vec![14],
            vec![14],
            vec![20],
            vec![20],
            vec![20],
            vec![20],
            vec![20],
        ],
    )]);
    let r = &collapse(&ds, &CollapseOptions::default()).unwrap().runs[0];
    assert_eq!(
        (r.definitions.pooled.count, r.definitions.sustained.count),
        (0, 1)
    );
}
