//! The paper's two collapse-definition cases, the completeness rule, tare lookup and the
//! seed-level test, read from run directories and from the interchange CSV.

mod common;

use std::path::PathBuf;

use measure::collapse::{collapse, CollapseOptions, CollapseReport};
use measure::input::{load, LoadOptions};
use measure::scan::ScanKind;
use measure::Error;

const NAMES: [&str; 2] = ["t0", "t4"];

fn report(inputs: &[PathBuf]) -> CollapseReport {
    let ds = load(inputs, &LoadOptions::default()).unwrap();
    collapse(&ds, &CollapseOptions::default()).unwrap()
}

/// Controller seed 3337, task t4: threshold 0.2 (tare 12/30); 0.167, 0.333, 0.167 in the last
/// three scans, ≥ 0.233 before; pooled 38/150 = 0.253.
fn k3337_t4() -> Vec<usize> {
    vec![9, 8, 7, 9, 8, 9, 9, 5, 10, 5]
}

/// Fixed seed 3337, task t0: threshold 0.3 (tare 18/30); 0.267, 0.233, 0.233 at 80, 100, 120,
/// above elsewhere.
fn f3337_t0() -> Vec<usize> {
    vec![10, 10, 10, 8, 7, 7, 10, 10, 10, 10]
}

fn scans(a: &[usize], b: &[usize]) -> Vec<Vec<usize>> {
    a.iter().zip(b).map(|(&x, &y)| vec![x, y]).collect()
}

#[test]
fn paper_case_last_scan_and_ever_not_sustained_not_pooled() {
    let dir = tempfile::tempdir().unwrap();
    // t0 healthy (tare 18/30, always 18); t4 is the case.
    let healthy = vec![18; 10];
    let run = common::run_dir(
        dir.path(),
        "k_s3337",
        "K",
        3337,
        &NAMES,
        Some(&[18, 12]),
        &scans(&healthy, &k3337_t4()),
    );
    let r = report(&[run]);
    let k = &r.runs[0];
    assert_eq!(k.window, vec![120, 140, 160, 180, 200]);
    let t4 = k.tasks.iter().find(|t| t.name == "t4").unwrap();
    assert!((t4.threshold - 0.2).abs() < 1e-15);
    assert_eq!((t4.pooled.successes, t4.pooled.episodes), (38, 150));
    assert!((t4.pooled.rate - 0.2533).abs() < 1e-4);
    assert!(t4.below_last && t4.ever && !t4.sustained && !t4.below_pooled);
    assert_eq!(t4.first_crossing, Some(160));
    assert_eq!(t4.first_sustained, None);
    assert_eq!(t4.below_at, vec![160, 200]);
    let d = &k.definitions;
    assert_eq!(
        (
            d.pooled.count,
            d.last.count,
            d.sustained.count,
            d.ever.count
        ),
        (0, 1, 0, 1)
    );
    assert_eq!(d.last.tasks, vec!["t4"]);
    assert_eq!(d.ever.tasks, vec!["t4"]);
    assert_eq!(k.first_crossing, Some(160));
    assert_eq!(k.first_sustained, None);
    assert_eq!(k.last_iteration, 200);
    assert!(k.tare.own);
}

#[test]
fn paper_case_sustained_and_ever_not_pooled_not_last() {
    let dir = tempfile::tempdir().unwrap();
    let healthy = vec![12; 10];
    let run = common::run_dir(
        dir.path(),
        "f_s3337",
        "F",
        3337,
        &NAMES,
        Some(&[18, 12]),
        &scans(&f3337_t0(), &healthy),
    );
    let r = report(&[run]);
    let f = &r.runs[0];
    let t0 = &f.tasks[0];
    assert_eq!(t0.name, "t0");
    assert!((t0.threshold - 0.3).abs() < 1e-15);
    assert!(t0.sustained && t0.ever && !t0.below_pooled && !t0.below_last);
    assert_eq!(t0.first_crossing, Some(80));
    assert_eq!(t0.first_sustained, Some(80));
    assert_eq!(t0.below_at, vec![80, 100, 120]);
    let d = &f.definitions;
    assert_eq!(
        (
            d.pooled.count,
            d.last.count,
            d.sustained.count,
            d.ever.count
        ),
        (0, 0, 1, 1)
    );
    assert_eq!(d.sustained.tasks, vec!["t0"]);
}

#[test]
fn rate_equal_to_threshold_is_not_below() {
    // Tare 12/30 → threshold 0.2; a scan at 6/30 = 0.2 exactly is not below (strict).
    let dir = tempfile::tempdir().unwrap();
    let run = common::run_dir(
        dir.path(),
        "r",
        "F",
        1,
        &["t0"],
        Some(&[12]),
        &[vec![6], vec![6]],
    );
    let r = report(&[run]);
    assert_eq!(r.runs[0].definitions.ever.count, 0);
}

#[test]
fn fragment_is_excluded_and_the_window_reaches_back() {
    // Paper: a 14-episode fragment at 160 is excluded, so the five complete scans span 100–200.
    let dir = tempfile::tempdir().unwrap();
    let run = common::run_dir(
        dir.path(),
        "k_local",
        "K",
        1337,
        &NAMES,
        Some(&[18, 12]),
        &scans(&[18; 10], &[12; 10]),
    );
    let frag = common::record(
        "k_local",
        "K",
        1337,
        160,
        ScanKind::Canonical,
        "campaign",
        30,
        &[("t0", 14, 14), ("t4", 0, 0)],
    );
    common::write_record(&run, &frag);
    let r = report(&[run]);
    assert_eq!(r.runs[0].window, vec![100, 120, 140, 180, 200]);
    assert_eq!(r.excluded.len(), 1);
    let e = &r.excluded[0];
    assert_eq!(e.iteration, 160);
    assert!(
        e.reasons
            .iter()
            .any(|x| x.contains("t0: 14 of 30 episodes")),
        "{:?}",
        e.reasons
    );
    assert!(r.to_text().contains("Excluded scans (incomplete): 1"));
}

#[test]
fn tare_comes_from_the_pretrained_directory_when_the_run_has_none() {
    let dir = tempfile::tempdir().unwrap();
    let run = common::run_dir(
        dir.path(),
        "f_s1",
        "F",
        1,
        &NAMES,
        None,
        &scans(&[5; 10], &[12; 10]),
    );
    let pre = common::pretrained_dir(dir.path(), &NAMES, &[18, 12], "campaign");
    let r = report(&[run.clone(), pre]);
    assert_eq!(r.runs.len(), 1);
    assert!(!r.runs[0].tare.own);
    assert!(r.runs[0].tare.source.contains("pretrained"));
    assert_eq!(r.runs[0].definitions.pooled.tasks, vec!["t0"]);
    // The pretrained directory is listed, not silently dropped.
    assert_eq!(r.not_measured.len(), 1);
    assert_eq!(r.not_measured[0].run, "pretrained");

    // Alone, the run has no tare: an error naming the run and the instrument.
    let ds = load(&[run], &LoadOptions::default()).unwrap();
    let e = collapse(&ds, &CollapseOptions::default()).unwrap_err();
    assert!(
        matches!(&e, Error::NoTare { run, instrument } if run == "f_s1" && instrument == "campaign"),
        "{e}"
    );
}

#[test]
fn two_pretrained_dirs_under_one_run_name_are_duplicate_tares() {
    let dir = tempfile::tempdir().unwrap();
    let run = common::run_dir(
        dir.path(),
        "f_s1",
        "F",
        1,
        &NAMES,
        None,
        &scans(&[5; 10], &[12; 10]),
    );
    let a = common::pretrained_dir(&dir.path().join("a"), &NAMES, &[18, 12], "campaign");
    let b = common::pretrained_dir(&dir.path().join("b"), &NAMES, &[19, 12], "campaign");
    let ds = load(&[run.clone(), a.clone()], &LoadOptions::default());
    // a and b share the run name "pretrained" and iteration 0: two tares of one run.
    assert!(ds.is_ok());
    let e = load(&[run, a, b], &LoadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("two tare scans at iteration 0"), "{e}");
}

#[test]
fn ambiguous_tare_across_runs_names_both() {
    let dir = tempfile::tempdir().unwrap();
    let run = common::run_dir(
        dir.path(),
        "f_s1",
        "F",
        1,
        &NAMES,
        None,
        &scans(&[5; 10], &[12; 10]),
    );
    let a = common::run_dir(
        dir.path(),
        "k_s1",
        "K",
        1,
        &NAMES,
        Some(&[18, 12]),
        &scans(&[18; 10], &[12; 10]),
    );
    let b = common::run_dir(
        dir.path(),
        "k_s2",
        "K",
        2,
        &NAMES,
        Some(&[17, 12]),
        &scans(&[18; 10], &[12; 10]),
    );
    let ds = load(&[run, a, b], &LoadOptions::default()).unwrap();
    let e = collapse(&ds, &CollapseOptions::default()).unwrap_err();
    match &e {
        Error::AmbiguousTare {
            run, candidates, ..
        } => {
            assert_eq!(run, "f_s1");
            assert_eq!(candidates.len(), 2);
        }
        other => panic!("{other}"),
    }
}

/// The seed-level vectors through the CSV path: fixed 2/3, controller 0/3, learned 3/3.
#[test]
fn seed_level_fisher_from_csv() {
    let dir = tempfile::tempdir().unwrap();
    let mut csv = String::from("run,arm,seed,iteration,task,successes,episodes,kind,instrument\n");
    csv.push_str("pre,bc,0,0,t0,18,30,tare,campaign\npre,bc,0,0,t1,24,30,tare,campaign\n");
    // (arm, seed, t0 successes in every scan): 4/30 < 0.3 collapses t0 under every definition.
    let runs = [
        ("F", 1337, 4),
        ("F", 2337, 4),
        ("F", 3337, 18),
        ("K", 1337, 18),
        ("K", 2337, 18),
        ("K", 3337, 18),
        ("R", 1337, 4),
        ("R", 2337, 4),
        ("R", 3337, 4),
    ];
    for (arm, seed, k) in runs {
        for it in (20..=200).step_by(20) {
            csv.push_str(&format!(
                "{arm}_{seed},{arm},{seed},{it},t0,{k},30,canonical,campaign\n"
            ));
            csv.push_str(&format!(
                "{arm}_{seed},{arm},{seed},{it},t1,24,30,canonical,campaign\n"
            ));
        }
    }
    let p = dir.path().join("scans.csv");
    std::fs::write(&p, csv).unwrap();
    let r = report(&[p]);
    assert_eq!(r.runs.len(), 9);
    let pair = |a: &str, b: &str| r.pairs.iter().find(|p| p.a == a && p.b == b).unwrap();
    let fk = pair("F", "K");
    assert_eq!(
        (fk.a_collapsed, fk.a_seeds, fk.b_collapsed, fk.b_seeds),
        (2, 3, 0, 3)
    );
    assert!((fk.p - 0.4).abs() < 1e-12);
    assert!((fk.min_attainable - 0.1).abs() < 1e-12);
    assert!((pair("K", "R").p - 0.1).abs() < 1e-12);
    assert!((pair("F", "R").p - 1.0).abs() < 1e-12);
    let text = r.to_text();
    assert!(text.contains("F vs K"), "{text}");
}

#[test]
fn csv_fragment_is_incomplete_against_the_most_episodes_seen() {
    let dir = tempfile::tempdir().unwrap();
    let mut csv = String::from("run,arm,seed,iteration,task,successes,episodes,kind,instrument\n");
    csv.push_str("r,K,1,0,t0,20,30,canonical,local\n");
    for it in [20, 40, 60] {
        let n = if it == 40 { 14 } else { 30 };
        csv.push_str(&format!("r,K,1,{it},t0,10,{n},canonical,local\n"));
    }
    let p = dir.path().join("s.csv");
    std::fs::write(&p, &csv).unwrap();
    let r = report(std::slice::from_ref(&p));
    assert_eq!(r.runs[0].iterations, vec![20, 60]);
    assert_eq!(r.excluded.len(), 1);
    assert!(
        r.excluded[0].reasons[0].contains("14 of 30"),
        "{:?}",
        r.excluded
    );
    assert!(
        r.excluded[0].source.contains("row 3"),
        "{}",
        r.excluded[0].source
    );
    // --episodes-per-task 50 makes every scan incomplete, tare included.
    let ds = load(
        &[p],
        &LoadOptions {
            episodes_per_task: Some(50),
        },
    )
    .unwrap();
    assert_eq!(ds.excluded().len(), 4);
}

#[test]
fn several_instruments_in_one_series_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let mut csv = String::from("run,arm,seed,iteration,task,successes,episodes,kind,instrument\n");
    csv.push_str("r,K,1,0,t0,20,30,canonical,a\nr,K,1,20,t0,20,30,canonical,a\nr,K,1,40,t0,20,30,canonical,b\n");
    let p = dir.path().join("s.csv");
    std::fs::write(&p, &csv).unwrap();
    let ds = load(&[p], &LoadOptions::default()).unwrap();
    let e = collapse(&ds, &CollapseOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("run r") && e.contains("several instruments (a, b)"),
        "{e}"
    );
}
