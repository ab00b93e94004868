//! Rescoring, screening, survival and allocation against published and hand-derived values.

mod common;

use std::path::Path;

use measure::allocation::{allocation, read_log, AllocationOptions};
use measure::input::{load, LoadOptions};
use measure::plot::{Dash, Marker, PALETTE};
use measure::rescoring::rescoring;
use measure::scan::ScanKind;
use measure::screen::{read_returns, screen};
use measure::survival::survival;

/// Split `total` successes over 7 tasks of 30 episodes.
fn split(total: usize) -> Vec<(String, usize, usize)> {
    (0..7)
        .map(|i| {
            let k = total / 7 + usize::from(i < total % 7);
            (format!("t{i}"), k, 30)
        })
        .collect()
}

fn write_scan(dir: &Path, iteration: u64, kind: ScanKind, noise: u64, total: usize) {
    let tasks = split(total);
    let tasks: Vec<(&str, usize, usize)> =
        tasks.iter().map(|(n, k, e)| (n.as_str(), *k, *e)).collect();
    let mut rec = common::record(
        "k_s3337", "K", 3337, iteration, kind, "campaign", 30, &tasks,
    );
    rec.protocol.noise_seed = noise;
    common::write_record(dir, &rec);
}

#[test]
fn rescoring_published_sets() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("k_s3337");
    write_scan(&run, 0, ScanKind::Canonical, 1, 136);
    // Seed 3337's iteration-200 checkpoint: canonical 127, repeats 132, 118, 115 (of 210).
    write_scan(&run, 200, ScanKind::Canonical, 1, 127);
    for (noise, k) in [(2, 132), (3, 118), (4, 115)] {
        write_scan(&run, 200, ScanKind::Repeat, noise, k);
    }
    // A second checkpoint with only repeats: 116, 115, 122, 118.
    for (noise, k) in [(5, 116), (6, 115), (7, 122), (8, 118)] {
        write_scan(&run, 100, ScanKind::Repeat, noise, k);
    }
    let ds = load(&[run], &LoadOptions::default()).unwrap();
    let r = rescoring(&ds).unwrap();
    assert_eq!(r.sets.len(), 2);
    let s100 = &r.sets[0];
    assert_eq!(s100.iteration, 100);
    assert!(!s100.canonical_included);
    assert!((s100.sd.unwrap() - 0.0147).abs() < 5e-5);
    let s200 = &r.sets[1];
    assert!(s200.canonical_included);
    assert_eq!(s200.scans.len(), 4);
    assert!((s200.sd.unwrap() - 0.0375).abs() < 5e-5, "{:?}", s200.sd);
    assert!((s200.sd_repeats_only.unwrap() - 0.0432).abs() < 5e-5);
    // Pooled 492/840 = 0.5857; one 210-episode scan there has Wilson half-width 0.0660.
    assert!((s200.pooled_rate - 492.0 / 840.0).abs() < 1e-12);
    assert!(
        (s200.half_width - 0.06604).abs() < 5e-5,
        "{}",
        s200.half_width
    );
    assert!((s200.sd_over_half_width.unwrap() - s200.sd.unwrap() / s200.half_width).abs() < 1e-12);
    let text = r.to_text();
    assert!(
        text.contains("127/210*") && text.contains("0.0375") && text.contains("0.0432"),
        "{text}"
    );
}

#[test]
fn kitchen_complete_screening() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("RETURNS.csv");
    // Fixed 1.00, 1.98, 3.38; controller mean 3.56; learned inside the fixed range; largest
    // within-evaluation SD 0.80.
    std::fs::write(
        &p,
        "family,arm,seed,final_return,eval_sd\n\
         kitchen-complete,F,42,1.00,0.30\nkitchen-complete,F,43,1.98,0.80\nkitchen-complete,F,44,3.38,0.50\n\
         kitchen-complete,R,42,2.00,0.40\nkitchen-complete,R,43,2.50,0.60\nkitchen-complete,R,44,3.00,0.20\n\
         kitchen-complete,K,42,3.40,0.70\nkitchen-complete,K,43,3.50,0.10\nkitchen-complete,K,44,3.78,0.50\n",
    )
    .unwrap();
    let rows = read_returns(&p).unwrap();
    let r = screen(&rows, "F").unwrap();
    let k = r.arms.iter().find(|a| a.arm == "K").unwrap();
    assert!((k.mean - 3.56).abs() < 1e-12);
    assert!((k.difference - 1.44).abs() < 1e-12);
    assert!((k.owner.seed_ruler - 1.196).abs() < 5e-4);
    assert!((k.largest_eval_sd - 0.80).abs() < 1e-12);
    assert!((k.owner.ruler - 1.196).abs() < 5e-4);
    assert!(k.owner.outside_range && k.owner.exceeds_ruler && k.owner.separates);
    assert_eq!(k.direction, "up");
    assert!((k.strict.nearest_seed - 3.38).abs() < 1e-12);
    assert!((k.strict.margin - 0.18).abs() < 1e-12);
    assert!((k.strict.seed_ruler - 0.9767).abs() < 5e-4);
    assert!((k.strict.ruler - 0.9767).abs() < 5e-4);
    assert!(!k.strict.separates);
    let learned = r.arms.iter().find(|a| a.arm == "R").unwrap();
    assert!(!learned.owner.outside_range && !learned.owner.separates && !learned.strict.separates);
    let text = r.to_text();
    assert!(
        text.contains("+1.44") && text.contains("0.18") && text.contains("0.98"),
        "{text}"
    );
}

#[test]
fn screening_needs_the_fixed_arm() {
    let rows = vec![measure::screen::ReturnRow {
        family: "hopper".into(),
        arm: "K".into(),
        seed: 1,
        final_return: 1.0,
        eval_sd: 0.1,
    }];
    let e = screen(&rows, "F").unwrap_err().to_string();
    assert!(
        e.contains("hopper") && e.contains("no fixed arm \"F\""),
        "{e}"
    );
}

#[test]
fn returns_csv_errors_name_row_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("RETURNS.csv");
    std::fs::write(
        &p,
        "family,arm,seed,final_return,eval_sd\nh,F,1,12.5,1\nh,F,2,nan,1\n",
    )
    .unwrap();
    let e = read_returns(&p).unwrap_err().to_string();
    assert!(e.contains("row 2 (line 3), column `final_return`"), "{e}");
    std::fs::write(&p, "family,arm,seed,final_return\nh,F,1,12.5\n").unwrap();
    let e = read_returns(&p).unwrap_err().to_string();
    assert!(e.contains("column `eval_sd`: missing column"), "{e}");
    std::fs::write(&p, "family,arm,seed,final_return,eval_sd\nh,F,1,12.5,-1\n").unwrap();
    let e = read_returns(&p).unwrap_err().to_string();
    assert!(e.contains("column `eval_sd`: negative"), "{e}");
}

#[test]
fn survival_hand_derived() {
    // Two runs of one arm, three tasks, tare 20/30 (threshold 1/3 → below at ≤ 9/30).
    let dir = tempfile::tempdir().unwrap();
    let names = ["a", "b", "c"];
    // Run 1: a crosses at 20, b at 60, c never (censored at 80).
    let r1 = common::run_dir(
        dir.path(),
        "f1",
        "F",
        1,
        &names,
        Some(&[20, 20, 20]),
        &[
            vec![5, 20, 20],
            vec![20, 20, 20],
            vec![20, 5, 20],
            vec![20, 20, 20],
        ],
    );
    // Run 2: a crosses at 40; scans end at 40 (b and c censored at 40).
    let r2 = common::run_dir(
        dir.path(),
        "f2",
        "F",
        2,
        &names,
        Some(&[20, 20, 20]),
        &[vec![20, 20, 20], vec![5, 20, 20]],
    );
    let ds = load(&[r1, r2], &LoadOptions::default()).unwrap();
    let s = survival(&ds).unwrap();
    let f1 = &s.per_run[0];
    assert_eq!(f1.label, "f1");
    let pts = f1.points();
    assert_eq!(pts.len(), 4);
    assert!((f1.km.survival_at(20.0) - 2.0 / 3.0).abs() < 1e-15);
    assert!((f1.km.survival_at(60.0) - 1.0 / 3.0).abs() < 1e-15);
    assert!((f1.km.survival_at(80.0) - 1.0 / 3.0).abs() < 1e-15);
    // Pooled arm: times 20(e) 60(e) 80(c) 40(e) 40(c) 40(c): S(20)=5/6, S(40)=5/6·4/5=2/3,
    // S(60)=2/3·1/2=1/3.
    let arm = &s.per_arm[0];
    assert_eq!(arm.pairs.len(), 6);
    assert!((arm.km.survival_at(20.0) - 5.0 / 6.0).abs() < 1e-15);
    assert!((arm.km.survival_at(40.0) - 2.0 / 3.0).abs() < 1e-15);
    assert!((arm.km.survival_at(60.0) - 1.0 / 3.0).abs() < 1e-15);
    let png = dir.path().join("survival.png");
    s.save_png(&png).unwrap();
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    assert!(s.to_text().contains("Per arm"));
}

#[test]
fn survival_figure_gives_every_seed_its_own_style_and_keeps_identical_steps_apart() {
    let dir = tempfile::tempdir().unwrap();
    let names = ["a", "b"];
    // Three K seeds and two F seeds with the same trajectory: identical steps.
    let mut inputs = Vec::new();
    for (run, arm, seed) in [
        ("k1", "K", 1),
        ("k2", "K", 2),
        ("k3", "K", 3),
        ("f1", "F", 1),
        ("f2", "F", 2),
    ] {
        inputs.push(common::run_dir(
            dir.path(),
            run,
            arm,
            seed,
            &names,
            Some(&[20, 20]),
            &[vec![5, 20], vec![20, 20]],
        ));
    }
    let ds = load(&inputs, &LoadOptions::default()).unwrap();
    let s = survival(&ds).unwrap();
    // The report's arm order: K first.
    let fig = s.figure_ordered(&["K".into(), "F".into()]);
    let titles: Vec<&str> = fig.panels.iter().map(|p| p.title.as_str()).collect();
    assert_eq!(
        titles,
        [
            "Arm K: per seed",
            "Arm F: per seed",
            "Per arm (pooled task-seed pairs)"
        ]
    );
    let k = &fig.panels[0].series;
    assert_eq!(k.len(), 3);
    let styles: Vec<_> = k.iter().map(|x| (x.dash, x.marker, x.markers)).collect();
    assert_eq!(
        styles,
        [
            (Dash::Solid, Marker::Circle, true),
            (Dash::Dashed, Marker::Triangle, true),
            (Dash::Dotted, Marker::Square, true)
        ]
    );
    // One colour per arm, the same in its panel and in the pooled one.
    assert!(k.iter().all(|x| x.color == Some(PALETTE[0])));
    assert!(fig.panels[1]
        .series
        .iter()
        .all(|x| x.color == Some(PALETTE[1])));
    assert_eq!(fig.panels[2].series[0].color, Some(PALETTE[0]));
    // The same curve three times, drawn apart: centred offsets in x and y.
    let first: Vec<(f64, f64)> = k.iter().map(|x| x.points[1]).collect();
    let truth = s.per_run[0].points()[1];
    assert!(first[0].0 < first[1].0 && first[1].0 < first[2].0);
    assert!(first[0].1 < first[1].1 && first[1].1 < first[2].1);
    assert_eq!(first[1], truth);
    assert!((first[2].1 - first[1].1 - 0.008).abs() < 1e-12);
    // The pooled curves of the two arms, identical here, are drawn apart too.
    let pooled = &fig.panels[2].series;
    let k_true = s.per_arm.iter().find(|c| c.arm == "K").unwrap().points();
    assert_eq!(pooled[0].points.len(), k_true.len());
    assert!((pooled[1].points[1].1 - pooled[0].points[1].1 - 0.008).abs() < 1e-12);
    assert!((pooled[0].points[1].1 + 0.004 - k_true[1].1).abs() < 1e-12);
    let png = dir.path().join("survival.png");
    fig.save_png(&png).unwrap();
}

fn log_line(it: u64, mean: f64, per: &[f64]) -> String {
    serde_json::json!({"iteration": it, "sigma_mean": mean, "sigma_per_task": per, "approx_kl": 0.01}).to_string()
}

#[test]
fn allocation_keeps_last_line_and_reports_coverage() {
    let dir = tempfile::tempdir().unwrap();
    let names = ["t0", "t1", "t2", "t3", "t4", "t5", "t6"];
    // Tares (of 30): t5 11, t4 12, t0 18, t6 19, t3 24, t2 25, t1 27 — the paper's order.
    let tare = [18, 27, 25, 24, 12, 11, 19];
    let run = common::run_dir(
        dir.path(),
        "k_s1337",
        "K",
        1337,
        &names,
        Some(&tare),
        &vec![tare.to_vec(); 3],
    );
    // Scans end at 60, so iterations 0..59 are expected; 0..39 are logged, 5 twice (resumed).
    let per = |i: u64| -> Vec<f64> {
        // Lower-tare tasks get more noise.
        let base = [0.30, 0.20, 0.22, 0.24, 0.34, 0.36, 0.31];
        base.iter().map(|b| b + 0.001 * (i % 2) as f64).collect()
    };
    let mut text = String::new();
    for i in 0..40u64 {
        let p = per(i);
        let m = p.iter().sum::<f64>() / 7.0;
        if i == 5 {
            text.push_str(&log_line(i, 9.0, &p));
            text.push('\n');
        }
        text.push_str(&log_line(i, m, &p));
        text.push('\n');
    }
    std::fs::write(run.join("log.jsonl"), &text).unwrap();
    let ds = load(std::slice::from_ref(&run), &LoadOptions::default()).unwrap();
    let r = allocation(&ds, &AllocationOptions::default()).unwrap();
    let a = &r.runs[0];
    assert_eq!((a.present, a.expected), (40, 60));
    assert_eq!(a.missing, vec![(40, 59)]);
    assert_eq!(a.superseded_lines, 1);
    // The superseded line (sigma_mean 9.0) is not in the mean.
    assert!(a.max_iteration_gap < 1e-12, "{}", a.max_iteration_gap);
    assert_eq!(a.lower.tasks, vec!["t5", "t4", "t0"]);
    assert_eq!(a.higher.tasks, vec!["t3", "t2", "t1"]);
    assert_eq!(a.middle, vec!["t6"]);
    let t5 = a.per_task.iter().find(|t| t.name == "t5").unwrap();
    assert!((t5.mean_sigma - 0.3605).abs() < 1e-12);
    // σ order is the reverse of tare order except t6 (tare rank 4, σ rank 3): ρ = −(1 − 6·2/336).
    let rho = a.spearman.unwrap();
    assert!((rho + (1.0 - 12.0 / 336.0)).abs() < 1e-12, "{rho}");
    assert!((a.lower.mean_sigma - (0.3605 + 0.3405 + 0.3005) / 3.0).abs() < 1e-12);
    // --iterations 40: full coverage.
    let r = allocation(
        &ds,
        &AllocationOptions {
            iterations: Some(40),
        },
    )
    .unwrap();
    assert_eq!(r.runs[0].coverage, 1.0);
}

#[test]
fn allocation_of_a_fixed_arm_has_no_spearman_and_says_why() {
    let dir = tempfile::tempdir().unwrap();
    let names = ["t0", "t1"];
    let run = common::run_dir(
        dir.path(),
        "f",
        "F",
        1,
        &names,
        Some(&[10, 20]),
        &[vec![10, 20]],
    );
    let text = (0..20)
        .map(|i| log_line(i, 0.25, &[0.25, 0.25]) + "\n")
        .collect::<String>();
    std::fs::write(run.join("log.jsonl"), text).unwrap();
    let ds = load(&[run], &LoadOptions::default()).unwrap();
    let r = allocation(&ds, &AllocationOptions::default()).unwrap();
    assert_eq!(r.runs[0].spearman, None);
    assert!(r.runs[0]
        .spearman_note
        .as_deref()
        .unwrap()
        .contains("mean σ is constant"));
    assert!((r.runs[0].mean_sigma - 0.25).abs() < 1e-15);
}

#[test]
fn log_errors_name_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("log.jsonl");
    std::fs::write(
        &p,
        format!(
            "{}\n{{\"iteration\": 1, \"sigma_mean\": null, \"sigma_per_task\": [0.2]}}\n",
            log_line(0, 0.2, &[0.2])
        ),
    )
    .unwrap();
    let e = read_log(&p).unwrap_err().to_string();
    assert!(e.contains("log.jsonl: field `line 2: sigma_mean`"), "{e}");
    std::fs::write(&p, "{\"iteration\": 1, \"sigma_mean\": 0.2}\n").unwrap();
    assert!(read_log(&p)
        .unwrap_err()
        .to_string()
        .contains("line 1: sigma_per_task`: missing"));
    std::fs::write(
        &p,
        "{\"iteration\": 1, \"sigma_mean\": 0.2, \"sigma_per_task\": [0.2]}\n{\"iter",
    )
    .unwrap();
    assert!(read_log(&p)
        .unwrap_err()
        .to_string()
        .contains("line 2: (line)`: not JSON"));
    std::fs::write(&p, "").unwrap();
    assert!(read_log(&p)
        .unwrap_err()
        .to_string()
        .contains("file is empty"));
}

#[test]
fn log_with_wrong_task_count_names_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let run = common::run_dir(
        dir.path(),
        "f",
        "F",
        1,
        &["t0", "t1"],
        Some(&[10, 20]),
        &[vec![10, 20]],
    );
    std::fs::write(
        run.join("log.jsonl"),
        log_line(0, 0.25, &[0.25, 0.25]) + "\n" + &log_line(1, 0.25, &[0.25]) + "\n",
    )
    .unwrap();
    let ds = load(&[run], &LoadOptions::default()).unwrap();
    let e = allocation(&ds, &AllocationOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("line 2: sigma_per_task") && e.contains("has 1 values, the run has 2 tasks"),
        "{e}"
    );
}
