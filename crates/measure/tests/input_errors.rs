//! Malformed input gives an error naming the file, the row and the column (or the field).

mod common;

use std::path::{Path, PathBuf};

use measure::input::{load, LoadOptions};
use measure::scan::ScanKind;
use measure::Error;

const HEADER: &str = "run,arm,seed,iteration,task,successes,episodes,kind,instrument\n";

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn csv_err(body: &str) -> (Error, String) {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "x.csv", body);
    let e = load(&[p], &LoadOptions::default()).unwrap_err();
    let s = e.to_string();
    assert!(s.contains("x.csv"), "message does not name the file: {s}");
    (e, s)
}

fn assert_cell(e: &Error, want_row: usize, want_col: &str, want: &str) {
    match e {
        Error::Csv {
            row,
            column,
            reason,
            line,
            ..
        } => {
            assert_eq!(*row, want_row, "{e}");
            assert_eq!(column, want_col, "{e}");
            assert_eq!(*line, want_row as u64 + 1, "{e}");
            assert!(reason.contains(want), "{e}");
        }
        other => panic!("not a CSV error: {other}"),
    }
}

#[test]
fn missing_column_names_it() {
    let (e, s) = csv_err(
        "run,arm,seed,iteration,task,successes,kind,instrument\nr,F,1,0,t0,3,canonical,a\n",
    );
    assert_cell(&e, 0, "episodes", "missing column");
    assert!(s.contains("row 0 (line 1), column `episodes`"), "{s}");
}

#[test]
fn negative_count_names_row_and_column() {
    let (e, _) = csv_err(&format!(
        "{HEADER}r,F,1,0,t0,3,30,canonical,a\nr,F,1,20,t0,-2,30,canonical,a\n"
    ));
    assert_cell(&e, 2, "successes", "negative count -2");
}

#[test]
fn successes_above_episodes_names_row_and_column() {
    let (e, _) = csv_err(&format!("{HEADER}r,F,1,0,t0,31,30,canonical,a\n"));
    assert_cell(&e, 1, "successes", "31 successes exceed 30 episodes");
}

#[test]
fn nan_names_row_and_column() {
    let (e, _) = csv_err(&format!(
        "{HEADER}r,F,1,0,t0,3,30,canonical,a\nr,F,1,20,t0,3,NaN,canonical,a\n"
    ));
    assert_cell(&e, 2, "episodes", "NaN");
}

#[test]
fn fraction_and_text_counts_are_rejected() {
    let (e, _) = csv_err(&format!("{HEADER}r,F,1,0,t0,2.5,30,canonical,a\n"));
    assert_cell(&e, 1, "successes", "not a whole number");
    let (e, _) = csv_err(&format!("{HEADER}r,F,x1,0,t0,2,30,canonical,a\n"));
    assert_cell(&e, 1, "seed", "not a number");
}

#[test]
fn empty_file_and_header_only() {
    let (e, _) = csv_err("");
    assert!(matches!(e, Error::EmptyFile { .. }), "{e}");
    let (e, s) = csv_err(HEADER);
    assert!(s.contains("no data rows"), "{s}");
    assert!(matches!(e, Error::Csv { row: 0, .. }));
}

#[test]
fn bad_kind_and_short_row() {
    let (e, _) = csv_err(&format!("{HEADER}r,F,1,0,t0,2,30,final,a\n"));
    assert_cell(&e, 1, "kind", "not one of canonical, repeat, tare");
    let (e, _) = csv_err(&format!(
        "{HEADER}r,F,1,0,t0,2,30,canonical,a\nr,F,1,0,t1,2\n"
    ));
    assert_cell(&e, 2, "(row)", "row has 6 fields, the header has 9");
}

#[test]
fn inconsistent_arm_names_both_rows() {
    let (e, _) = csv_err(&format!(
        "{HEADER}r,F,1,0,t0,2,30,canonical,a\nr,K,1,20,t0,2,30,canonical,a\n"
    ));
    assert_cell(&e, 2, "arm", "has arm \"F\" at row 1");
}

#[test]
fn duplicate_task_with_scan_column_is_an_error() {
    let (e, _) = csv_err(
        "run,arm,seed,iteration,task,successes,episodes,kind,instrument,scan\n\
         r,F,1,0,t0,2,30,repeat,a,s1\nr,F,1,0,t0,3,30,repeat,a,s1\n",
    );
    assert_cell(&e, 2, "task", "appears twice");
}

#[test]
fn duplicated_canonical_rows_are_an_error() {
    let (_, s) = csv_err(&format!(
        "{HEADER}r,F,1,20,t0,2,30,canonical,a\nr,F,1,20,t0,2,30,canonical,a\n"
    ));
    assert!(s.contains("two canonical scans at iteration 20"), "{s}");
}

fn json_err(text: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "scan.json", text);
    let s = load(&[p], &LoadOptions::default()).unwrap_err().to_string();
    assert!(s.contains("scan.json"), "{s}");
    s
}

#[test]
fn json_errors_name_the_file_and_field() {
    assert!(json_err("").contains("file is empty"));
    assert!(json_err("{\"format\": ").contains("not a valid scan record"));
    let s = json_err("{\"format\": \"other/1\", \"x\": 1}");
    assert!(
        s.contains("field `format` is \"other/1\", expected \"flowgate.scan/1\""),
        "{s}"
    );
    assert!(json_err("{\"kind\": \"tare\"}").contains("field `format`: missing"));
    let s = json_err("{\"format\": \"flowgate.scan/1\", \"kind\": \"tare\"}");
    assert!(s.contains("missing field"), "{s}");

    let mut rec = common::record(
        "r",
        "F",
        1,
        0,
        ScanKind::Tare,
        "a",
        30,
        &[("t0", 3, 30), ("t1", 4, 30)],
    );
    rec.tasks[1].successes = 31;
    rec.tasks[1].outcomes.clear();
    let s = json_err(&serde_json::to_string(&rec).unwrap());
    assert!(
        s.contains("field `tasks[1].successes`: 31 successes exceed 30 episodes"),
        "{s}"
    );

    let mut rec = common::record("r", "F", 1, 0, ScanKind::Tare, "a", 30, &[("t0", 3, 30)]);
    rec.tasks[0].successes = 4;
    let s = json_err(&serde_json::to_string(&rec).unwrap());
    assert!(
        s.contains("tasks[0].successes") && s.contains("3 outcomes are successes"),
        "{s}"
    );
}

#[test]
fn failed_episodes_make_a_scan_incomplete() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec = common::record(
        "r",
        "F",
        1,
        20,
        ScanKind::Canonical,
        "a",
        30,
        &[("t0", 3, 30)],
    );
    rec.tasks[0].outcomes[29].failed = true;
    let p = common::write_record(dir.path(), &rec);
    let ds = load(&[p], &LoadOptions::default()).unwrap();
    let ex = ds.excluded();
    assert_eq!(ex.len(), 1);
    assert!(
        ex[0].reasons[0].contains("1 of 30 episodes failed"),
        "{:?}",
        ex[0].reasons
    );
}

#[test]
fn run_directory_records_must_agree() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("r");
    common::write_record(
        &run,
        &common::record(
            "r",
            "F",
            1,
            0,
            ScanKind::Canonical,
            "a",
            30,
            &[("t0", 3, 30)],
        ),
    );
    common::write_record(
        &run,
        &common::record(
            "r",
            "F",
            2,
            20,
            ScanKind::Canonical,
            "a",
            30,
            &[("t0", 3, 30)],
        ),
    );
    let s = load(&[run], &LoadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(s.contains("iter_000020.json: field `seed`: is 2"), "{s}");
}

#[test]
fn unknown_inputs_and_empty_run_directories() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "notes.txt", "hello");
    assert!(matches!(
        load(&[p], &LoadOptions::default()),
        Err(Error::UnknownInput { .. })
    ));
    let empty = dir.path().join("run");
    std::fs::create_dir_all(empty.join("scans")).unwrap();
    let s = load(&[empty], &LoadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(s.contains("no scans found"), "{s}");
    let e = load(&[dir.path().join("absent")], &LoadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("absent"), "{e}");
}

#[test]
fn campaign_directory_lists_runs_without_scans() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("campaign").join("runs");
    common::run_dir(&runs, "a", "F", 1, &["t0"], Some(&[20]), &[vec![20]]);
    std::fs::create_dir_all(runs.join("b").join("scans")).unwrap();
    std::fs::create_dir_all(runs.join("c")).unwrap();
    // Temporary files of an atomic writer are not scans.
    std::fs::write(
        runs.join("a").join("scans").join(".iter_000040.json.tmp"),
        "",
    )
    .unwrap();
    let ds = load(&[dir.path().join("campaign")], &LoadOptions::default()).unwrap();
    assert_eq!(ds.runs.len(), 1);
    assert_eq!(ds.skipped.len(), 2, "{:?}", ds.skipped);
    // The same run through two inputs is read once.
    let ds = load(&[runs.clone(), runs.join("a")], &LoadOptions::default()).unwrap();
    assert_eq!(ds.runs[0].scans.len(), 2);
}

#[test]
fn campaign_directory_includes_its_pretrained_weights() {
    // Regression: `flowgate rescoring runs/paper` dropped the BC weights' repeat set.
    let dir = tempfile::tempdir().unwrap();
    let campaign = dir.path().join("campaign");
    common::run_dir(
        &campaign.join("runs"),
        "a",
        "F",
        1,
        &["t0"],
        Some(&[20]),
        &[vec![20]],
    );
    common::pretrained_dir(&campaign, &["t0"], &[18], "i");
    let ds = load(std::slice::from_ref(&campaign), &LoadOptions::default()).unwrap();
    let names: Vec<&str> = ds.runs.iter().map(|r| r.name.as_str()).collect();
    assert!(names.contains(&"pretrained"), "{names:?}");
    // Naming it as well reads it once.
    let ds = load(
        &[campaign.clone(), campaign.join("pretrained")],
        &LoadOptions::default(),
    )
    .unwrap();
    let pre = ds.runs.iter().find(|r| r.name == "pretrained").unwrap();
    assert_eq!(pre.scans.len(), 1);
}

/// Issue 12 item 5: a count near 2^62 wrapped the pooled sums silently in release (and
/// panicked in debug). The loader refuses it at its cell; the sums themselves are checked too,
/// for datasets built without the loader.
#[test]
fn counts_near_2_pow_62_are_refused_at_their_cell_and_in_every_sum() {
    let big = 1u64 << 62;
    let (e, s) = csv_err(&format!(
        "{HEADER}r,F,1,0,t0,3,30,tare,a\nr,F,1,20,t0,3,{big},canonical,a\n"
    ));
    assert_cell(&e, 2, "episodes", "too large");
    assert!(s.contains(&big.to_string()), "{s}");
    // 8192 scans of 2^40 episodes each after a 30-episode tare: every count within bounds,
    // their sum past 2^53 at the last row.
    let mut text = format!("{HEADER}r,F,1,0,t0,3,30,tare,a\n");
    for i in 1..=8192u64 {
        text.push_str(&format!("r,F,1,{i},t0,0,{},canonical,a\n", 1u64 << 40));
    }
    let (e, s) = csv_err(&text);
    assert!(
        matches!(e, Error::CountOverflow { .. }) && s.contains("x.csv row 8193"),
        "{s}"
    );
    let mut ds = measure::input::Dataset {
        runs: vec![measure::input::Run {
            name: "r".into(),
            arm: "F".into(),
            seed: 1,
            dir: None,
            scans: [
                (0, ScanKind::Tare),
                (20, ScanKind::Canonical),
                (40, ScanKind::Canonical),
            ]
            .iter()
            .map(|&(iteration, kind)| measure::input::Scan {
                iteration,
                kind,
                instrument: "a".into(),
                precision: None,
                source: format!("mem:{iteration}"),
                protocol_episodes: None,
                noise_seed: None,
                weights_sha256: None,
                tasks: vec![measure::input::TaskCount {
                    index: Some(0),
                    name: "t0".into(),
                    successes: 1,
                    episodes: u64::MAX - 8,
                    failed: 0,
                    returns: None,
                }],
                incomplete: Vec::new(),
            })
            .collect(),
        }],
        skipped: Vec::new(),
    };
    measure::input::complete::mark(&mut ds, &LoadOptions::default());
    let e = measure::collapse::collapse(&ds, &Default::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("mem:20") && e.contains("task t0"), "{e}");
}

/// Issue 12 item 6: a header that names a column twice let the first one win silently.
#[test]
fn a_duplicated_header_column_is_refused() {
    let (e, _) = csv_err(
        "run,arm,seed,iteration,task,successes,episodes,kind,instrument,episodes\n\
         r,F,1,0,t0,3,30,tare,a,40\n",
    );
    assert_cell(&e, 0, "episodes", "twice (fields 7 and 10)");
}

/// Issue 12 item 8: a count past u64 was "not a whole number"; it is too large.
#[test]
fn a_count_past_u64_is_too_large() {
    let (e, _) = csv_err(&format!(
        "{HEADER}r,F,1,0,t0,3,18446744073709551616,tare,a\n"
    ));
    assert_cell(&e, 1, "episodes", "18446744073709551616 is too large");
    let (e, _) = csv_err(&format!(
        "{HEADER}r,F,1,18446744073709551615,t0,3,30,tare,a\n"
    ));
    assert_cell(&e, 1, "iteration", "too large: an iteration is at most");
}
