//! Seed-level counts include only runs that reached the target iteration (paper appendix
//! "Exposure"): a campaign-like set of run directories where one run stopped early.

mod common;

use std::path::{Path, PathBuf};

use measure::collapse::{collapse, CollapseOptions, CollapseReport};
use measure::input::{load, LoadOptions};
use measure::report::{build, ReportOptions};
use measure::target::Target;

const TASKS: [&str; 2] = ["t0", "t1"];
/// Thresholds 1/3 and 0.2.
const TARE: [usize; 2] = [20, 12];

/// `config.json` as `flowgate train` writes it (only the key the target reads matters here).
fn config(dir: &Path, iterations: u64) {
    let v = serde_json::json!({"kind": "train", "config": {"run": {"iterations": iterations}}});
    std::fs::write(dir.join("config.json"), v.to_string()).unwrap();
}

/// Arms F and K, three seeds each, configured for 100 iterations and scanned every 20. F seeds
/// 1 and 2 collapse t1 (pooled); K seed 3 stopped after its scan at 60 with t1 collapsed, so it
/// must not count.
fn campaign(root: &Path, configured: bool) -> PathBuf {
    let runs = root.join("runs");
    let bad = vec![vec![20, 3]; 5];
    let good = vec![vec![20, 12]; 5];
    for (name, arm, seed, scans) in [
        ("F_s1", "F", 1, bad.clone()),
        ("F_s2", "F", 2, bad.clone()),
        ("F_s3", "F", 3, good.clone()),
        ("K_s1", "K", 1, good.clone()),
        ("K_s2", "K", 2, good.clone()),
        ("K_s3", "K", 3, bad[..3].to_vec()),
    ] {
        let dir = common::run_dir(&runs, name, arm, seed, &TASKS, Some(&TARE), &scans);
        if configured {
            config(&dir, 100);
        }
    }
    runs
}

fn read(inputs: &[PathBuf], target: Option<Target>) -> CollapseReport {
    let ds = load(inputs, &LoadOptions::default()).unwrap();
    collapse(
        &ds,
        &CollapseOptions {
            target,
            ..CollapseOptions::default()
        },
    )
    .unwrap()
}

#[test]
fn a_run_that_stopped_early_is_named_and_left_out_of_the_seed_level_counts() {
    let dir = tempfile::tempdir().unwrap();
    let runs = campaign(dir.path(), true);
    let r = read(&[runs], None);
    // Its per-run readings stay: it collapsed t1 pooled over 20..60.
    let k3 = r.runs.iter().find(|x| x.run == "K_s3").unwrap();
    assert_eq!((k3.last_iteration, k3.definitions.pooled.count), (60, 1));
    let t = r.target.as_ref().unwrap();
    assert_eq!(t.iteration, 100);
    assert_eq!(t.source, "the runs' configured run.iterations");
    assert_eq!(r.short_runs.len(), 1);
    let s = &r.short_runs[0];
    assert_eq!((s.run.as_str(), s.arm.as_str(), s.seed), ("K_s3", "K", 3));
    assert_eq!(s.last_iteration, 60);
    assert!(
        s.reason.contains("iteration 60") && s.reason.contains("target iteration 100"),
        "{}",
        s.reason
    );
    let f = r.arms.iter().find(|a| a.arm == "F").unwrap();
    let k = r.arms.iter().find(|a| a.arm == "K").unwrap();
    assert_eq!((f.collapsed, f.runs.len()), (2, 3));
    assert_eq!((k.collapsed, k.runs.len()), (0, 2));
    assert_eq!(k.runs, vec!["K_s1", "K_s2"]);
    // Fisher on [[2, 1], [0, 2]]: p = 0.4 (tables as or less likely: 2/10 + 0 ... hand-derived:
    // hypergeometric with margins 2 collapsed of 5: P(a=2) = C(3,2)C(2,0)/C(5,2) = 0.3,
    // P(a=0) = C(3,0)C(2,2)/C(5,2) = 0.1, P(a=1) = 0.6; two-sided = 0.3 + 0.1 = 0.4.
    let p = &r.pairs[0];
    assert_eq!(
        (p.a_collapsed, p.a_seeds, p.b_collapsed, p.b_seeds),
        (2, 3, 0, 2)
    );
    assert!((p.p - 0.4).abs() < 1e-12, "{}", p.p);
    // Text and JSON name it with the reason.
    let text = r.to_text();
    assert!(
        text.contains("Target iteration 100 (the runs' configured run.iterations)")
            && text
                .contains("not counted: K_s3 (arm K, seed 3): last complete scan at iteration 60"),
        "{text}"
    );
    let json = serde_json::to_value(&r).unwrap();
    assert_eq!(json["target"]["iteration"], 100);
    assert_eq!(json["short_runs"][0]["run"], "K_s3");
    assert!(json["short_runs"][0]["reason"]
        .as_str()
        .unwrap()
        .contains("before the target iteration 100"));
}

#[test]
fn the_given_target_wins_and_a_target_everyone_reached_excludes_no_one() {
    let dir = tempfile::tempdir().unwrap();
    let runs = campaign(dir.path(), true);
    let r = read(
        std::slice::from_ref(&runs),
        Some(Target::given(60, "--target-iteration")),
    );
    assert!(r.short_runs.is_empty());
    let k = r.arms.iter().find(|a| a.arm == "K").unwrap();
    assert_eq!((k.collapsed, k.runs.len()), (1, 3));
    assert!(r.to_text().contains("every run with a series reached it"));
    // A target past every run excludes them all from the counts (and names each).
    let r = read(
        &[runs],
        Some(Target::given(120, "the campaign's iterations")),
    );
    assert_eq!(r.short_runs.len(), 6);
    assert!(r.arms.is_empty() && r.pairs.is_empty());
    assert!(r.short_runs[0]
        .reason
        .contains("(the campaign's iterations)"));
}

#[test]
fn without_configured_iterations_the_target_is_the_furthest_series() {
    let dir = tempfile::tempdir().unwrap();
    let runs = campaign(dir.path(), false);
    let r = read(&[runs], None);
    let t = r.target.unwrap();
    assert_eq!(t.iteration, 100);
    assert!(t.source.contains("furthest series"), "{}", t.source);
    assert_eq!(r.short_runs.len(), 1);
}

#[test]
fn configured_iterations_that_differ_take_the_largest_and_say_so() {
    let dir = tempfile::tempdir().unwrap();
    let runs = campaign(dir.path(), true);
    config(&runs.join("K_s3"), 60);
    let r = read(std::slice::from_ref(&runs), None);
    let t = r.target.unwrap();
    assert_eq!(t.iteration, 100);
    assert!(
        t.source.contains("K_s3 60") && t.source.contains("F_s1 100"),
        "{}",
        t.source
    );
    // A malformed config.json is an error naming the file.
    std::fs::write(runs.join("F_s1").join("config.json"), "{").unwrap();
    let ds = load(&[runs], &LoadOptions::default()).unwrap();
    let e = collapse(&ds, &CollapseOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("F_s1") && e.contains("config.json"), "{e}");
}

#[test]
fn the_report_names_the_run_left_out_of_the_seed_level_tests() {
    let dir = tempfile::tempdir().unwrap();
    let runs = campaign(dir.path(), true);
    let ds = load(&[runs], &LoadOptions::default()).unwrap();
    let out = dir.path().join("report");
    let opts = ReportOptions {
        target: Some(Target::given(100, "the campaign's iterations")),
        ..ReportOptions::default()
    };
    let (doc, c) = build(&ds, &opts, &out).unwrap();
    doc.write(&out).unwrap();
    assert_eq!(c.collapse.short_runs.len(), 1);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let seed = &md[md.find("## Seed-level tests").unwrap()..];
    assert!(
        seed.contains("Target iteration 100 (the campaign's iterations)")
            && seed.contains(
                "`K_s3` (arm K, seed 3): last complete scan at iteration 60, before the target \
                 iteration 100 (the campaign's iterations)"
            )
            && seed.contains("| K | 0/2 |"),
        "{seed}"
    );
}
