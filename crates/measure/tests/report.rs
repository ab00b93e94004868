//! The campaign report over hand-built run directories: the numbers it prints are the
//! instruments' numbers, hand-derived here; ablation labels keep ablations out of their base
//! arm's seed-level test; every figure is a PNG in the report directory.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::{record, run_dir, write_record};
use measure::input::{load, LoadOptions};
use measure::report::{build, ReportOptions};
use measure::scan::ScanKind;

const TASKS: [&str; 2] = ["t0", "t1"];
/// Tare 20/30 and 12/30: thresholds 1/3 and 0.2.
const TARE: [usize; 2] = [20, 12];

fn campaign(root: &Path) {
    // f_s1: t1 is below at 20 (5/30) and 40 (4/30), not at 60 (8/30); pooled 17/90 < 0.2.
    run_dir(
        root,
        "f_s1",
        "F",
        1,
        &TASKS,
        Some(&TARE),
        &[vec![20, 5], vec![18, 4], vec![21, 8]],
    );
    run_dir(
        root,
        "f_s2",
        "F",
        2,
        &TASKS,
        Some(&TARE),
        &[vec![20, 10], vec![20, 10], vec![20, 10]],
    );
    let k1 = run_dir(
        root,
        "k_s1",
        "K",
        1,
        &TASKS,
        Some(&TARE),
        &[vec![20, 12], vec![20, 12], vec![20, 12]],
    );
    run_dir(
        root,
        "k_s2",
        "K",
        2,
        &TASKS,
        Some(&TARE),
        &[vec![19, 11], vec![19, 11], vec![19, 11]],
    );
    // An ablation of arm F at seed 1: both tasks far below.
    run_dir(
        root,
        "f015_s1",
        "F",
        1,
        &TASKS,
        Some(&TARE),
        &[vec![5, 2], vec![5, 2], vec![5, 2]],
    );
    // Two repeat scans of k_s1's iteration-60 weights: 31/60 and 35/60 beside the canonical 32/60.
    for (noise, ks) in [(101u64, [19, 12]), (102, [21, 14])] {
        let mut r = record(
            "k_s1",
            "K",
            1,
            60,
            ScanKind::Repeat,
            "campaign",
            30,
            &[("t0", ks[0], 30), ("t1", ks[1], 30)],
        );
        r.protocol.noise_seed = noise;
        write_record(&k1, &r);
    }
    // k_s1's log: σ 0.24 on the higher-tare task, 0.36 on the lower, mean 0.3, iterations 0..59.
    let mut log = String::new();
    for i in 0..60 {
        log.push_str(&format!(
            "{{\"iteration\": {i}, \"sigma_mean\": 0.3, \"sigma_per_task\": [0.24, 0.36]}}\n"
        ));
    }
    std::fs::write(k1.join("log.jsonl"), log).unwrap();
}

fn report(labels: &[(&str, &str)]) -> (String, String, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    campaign(&runs);
    let ds = load(&[runs], &LoadOptions::default()).unwrap();
    let out = dir.path().join("report");
    let opts = ReportOptions {
        title: "test campaign".into(),
        window: 5,
        labels: labels
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect::<BTreeMap<_, _>>(),
        arm_order: vec!["F".into(), "F0.15".into(), "K".into()],
        notes: vec!["campaign file: test".into()],
        target: None,
        returns: false,
    };
    let (doc, _) = build(&ds, &opts, &out).unwrap();
    doc.write(&out).unwrap();
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    (md, html, dir)
}

#[test]
fn pool_table_rows_carry_the_pooled_rate_wilson_interval_and_four_counts() {
    let (md, _, _d) = report(&[("f015_s1", "F0.15")]);
    // 76/180 pooled; Wilson 95% [0.3524, 0.4953]; 1 pooled, 0 last, 1 sustained, 1 ever of 2.
    assert!(
        md.contains(
            "| F | 1 | f_s1 | 60 | 20,40,60 | 76/180 = 0.4222 | [0.3524, 0.4953] | 1/2 | 0/2 | 1/2 | 1/2 |"
        ),
        "{md}"
    );
    assert!(
        md.contains("| F0.15 | 1 | f015_s1 | 60 | 20,40,60 | 21/180 = 0.1167 |"),
        "{md}"
    );
    // Definitions with task names and first crossings.
    assert!(
        md.contains("| F, seed 1 | 60 | 1/2 | 0/2 | 1/2 | 1/2 | 20 | 20 |"),
        "{md}"
    );
    assert!(md.contains("| f_s1 | t1 | none | t1 | t1 |"), "{md}");
    assert!(
        md.contains("| K, seed 2 | 60 | 0/2 | 0/2 | 0/2 | 0/2 | none | none |"),
        "{md}"
    );
}

#[test]
fn ablation_labels_keep_ablations_out_of_their_base_arm_seed_test() {
    // Relabelled: F 1/2 vs K 0/2 gives p = 1; F0.15 1/1 vs K 0/2 gives p = 1/3.
    let (md, _, _d) = report(&[("f015_s1", "F0.15")]);
    assert!(
        md.contains("| F vs K | 1/2 | 0/2 | 1.000 | 0.333 |"),
        "{md}"
    );
    assert!(
        md.contains("| F0.15 vs K | 1/1 | 0/2 | 0.333 | 0.333 |"),
        "{md}"
    );
    // Without the label the ablation is a third F seed: 2/3 vs 0/2, p = 0.4.
    let (md, _, _d) = report(&[]);
    assert!(
        md.contains("| F vs K | 2/3 | 0/2 | 0.400 | 0.100 |"),
        "{md}"
    );
}

#[test]
fn rescoring_and_allocation_numbers_come_from_the_repeat_sets_and_logs() {
    let (md, _, _d) = report(&[("f015_s1", "F0.15")]);
    // Rates 32/60, 31/60, 35/60: sample SD 0.0347 (repeats alone 0.0471).
    assert!(
        md.contains("| k_s1 | K | 60 | 3 | 32/60* 31/60 35/60 | 0.0347 | 0.0471 |"),
        "{md}"
    );
    assert!(
        md.contains("largest run-to-run rescoring SD of the repeat sets (Rescoring below): 0.0347"),
        "{md}"
    );
    // Tare 32/60 is the one-scan ruler: Wilson half-width 0.1224.
    assert!(
        md.contains("32/60 = 0.5333, has a Wilson 95% half-width of 0.1224"),
        "{md}"
    );
    // Allocation: 60/60 iterations, mean σ 0.3, lower-tare (t1) 0.36, higher (t0) 0.24, ρ = −1.
    assert!(
        md.contains("| k_s1 | K | 1 | 60/60 | 0.3000 | 0.3600 | 0.2400 | -1.000 | 0.0000 |"),
        "{md}"
    );
    assert!(md.contains("| t1 | 0.4000 | 0.3600 |"), "{md}");
}

#[test]
fn every_figure_is_a_png_and_the_html_embeds_it() {
    let (md, html, d) = report(&[("f015_s1", "F0.15")]);
    let out = d.path().join("report");
    for f in [
        "curves.png",
        "curves_by_arm.png",
        "survival.png",
        "sigma.png",
    ] {
        let bytes = std::fs::read(out.join(f)).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{f}");
        assert!(md.contains(&format!("]({f})")), "{f} in md");
        assert!(html.contains(&format!("<img src=\"{f}\"")), "{f} in html");
    }
    // The curves table: iteration 0 is the tare (32/60), then the scans.
    assert!(
        md.contains("| f_s1 | 0.533 | 0.417 | 0.367 | 0.483 |"),
        "{md}"
    );
    // Survival per arm: F0.15 loses both tasks at 20.
    assert!(
        md.contains("| F0.15 | 20 | 2 | 2 | 0 | 0.0000 | 2/2 |"),
        "{md}"
    );
}

#[test]
fn the_opening_says_which_precision_regime_each_block_of_runs_used() {
    let (md, _, _d) = report(&[("f015_s1", "F0.15")]);
    assert!(
        md.contains(
            "Precision regime of each block of runs (the forward pass that scored its scans, from \
             the scan records): `fp32` — F, F0.15, K."
        ),
        "{md}"
    );
    // A pilot block in another regime (as the paper preset's F-fp32m / K-fp32m beside its
    // bf16 campaign): K's records say fp32-master.
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    campaign(&runs);
    for run in ["k_s1", "k_s2"] {
        for e in std::fs::read_dir(runs.join(run).join("scans")).unwrap() {
            let p = e.unwrap().path();
            let mut v: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
            v["instrument"]["precision"] = "fp32-master".into();
            std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
        }
    }
    let ds = load(&[runs], &LoadOptions::default()).unwrap();
    let opts = ReportOptions {
        labels: [("f015_s1".to_string(), "F0.15".to_string())].into(),
        arm_order: vec!["F".into(), "F0.15".into(), "K".into()],
        ..Default::default()
    };
    let out = dir.path().join("report");
    let (doc, _) = build(&ds, &opts, &out).unwrap();
    doc.write(&out).unwrap();
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let opening = md.split("\n## ").next().unwrap();
    assert!(
        opening.contains("`fp32` — F, F0.15; `fp32-master` — K."),
        "{opening}"
    );
}
