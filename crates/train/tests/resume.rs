//! A run resumed at iteration j ends bit-identical to the same run done in one go: weights,
//! optimizer and arm state, logs from j on (timings aside) and scans.

use std::path::Path;

use train::trainer::Trainer;
use train::Config;

mod common;

fn tiny(arm: &str, precision: &str) -> Config {
    let (arm, precision) = (format!("arm.kind={arm}"), format!("precision={precision}"));
    common::tiny(&[
        "scan.threads=2",
        "run.iterations=4",
        "run.scan_every=2",
        "arm.controller.novelty_min_count=8",
        "arm.controller.competence_warmup=1",
        &arm,
        &precision,
    ])
}

fn strip_timing(mut v: serde_json::Value) -> serde_json::Value {
    if let Some(o) = v.as_object_mut() {
        o.remove("seconds");
    }
    v
}

fn log_lines(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| strip_timing(serde_json::from_str(l).unwrap()))
        .collect()
}

fn files_equal(a: &Path, b: &Path, rel: &str) {
    let (x, y) = (
        std::fs::read(a.join(rel)).unwrap(),
        std::fs::read(b.join(rel)).unwrap(),
    );
    assert!(
        x == y,
        "{rel} differs between the uninterrupted and the resumed run"
    );
}

fn scan_outcomes(run: &Path, it: u64) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_slice(
        &std::fs::read(run.join(format!("scans/iter_{it:06}.json"))).unwrap(),
    )
    .unwrap();
    let o = v.as_object_mut().unwrap();
    o.remove("seconds");
    o.remove("run");
    v
}

fn resume_equals_uninterrupted(arm: &str, precision: &str) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny(arm, precision);
    let pre = dir.path().join("bc");
    train::pretrain::pretrain(&cfg, &pre, false).unwrap();
    let a = dir.path().join("a");
    Trainer::start(cfg.clone(), &pre, &a, false)
        .unwrap()
        .run()
        .unwrap();
    let b = dir.path().join("b");
    let mut t = Trainer::start(cfg.clone(), &pre, &b, false).unwrap();
    t.run_until(2).unwrap();
    drop(t);
    // Simulate a crash inside iteration 3: a torn log line must not survive the resume.
    let mut log = std::fs::OpenOptions::new()
        .append(true)
        .open(b.join("log.jsonl"))
        .unwrap();
    std::io::Write::write_all(&mut log, b"{\"iteration\": 2, \"torn").unwrap();
    drop(log);
    let mut r = Trainer::resume(&b, false).unwrap();
    assert_eq!(r.iteration(), 2);
    r.run().unwrap();
    for it in [2u64, 4] {
        files_equal(&a, &b, &format!("ckpt/iter_{it:06}/model.safetensors"));
        files_equal(
            &a,
            &b,
            &format!("ckpt/iter_{it:06}/train_state.safetensors"),
        );
        assert_eq!(scan_outcomes(&a, it), scan_outcomes(&b, it), "scan at {it}");
    }
    assert_eq!(log_lines(&a), log_lines(&b));
    assert_eq!(log_lines(&a).len(), 4);
}

#[test]
fn resumed_fixed_arm_run_is_bit_identical() {
    resume_equals_uninterrupted("F", "fp32");
}

#[test]
fn resumed_learned_arm_run_is_bit_identical() {
    resume_equals_uninterrupted("R", "fp32");
}

#[test]
fn resumed_controller_arm_run_is_bit_identical() {
    resume_equals_uninterrupted("K", "fp32");
}

#[test]
fn resumed_bf16_inplace_run_is_bit_identical() {
    resume_equals_uninterrupted("F", "bf16-inplace");
}

#[test]
fn resumed_fp32_master_run_is_bit_identical() {
    resume_equals_uninterrupted("K", "fp32-master");
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Everything a run leaves — checkpoints (byte for byte), scans, log lines apart from timings —
/// is the same in `a` and `b`.
fn runs_equal(a: &Path, b: &Path, what: &str) {
    assert_eq!(
        names(&a.join("ckpt")),
        names(&b.join("ckpt")),
        "{what}: checkpoints"
    );
    for it in names(&a.join("ckpt")) {
        for f in names(&a.join("ckpt").join(&it)) {
            files_equal(a, b, &format!("ckpt/{it}/{f}"));
        }
        assert_eq!(
            names(&a.join("ckpt").join(&it)),
            names(&b.join("ckpt").join(&it)),
            "{what}: files of {it}"
        );
    }
    assert_eq!(
        names(&a.join("scans")),
        names(&b.join("scans")),
        "{what}: scans"
    );
    for it in [0u64, 2, 4] {
        assert_eq!(
            scan_outcomes(a, it),
            scan_outcomes(b, it),
            "{what}: scan at {it}"
        );
    }
    assert_eq!(log_lines(a), log_lines(b), "{what}: log lines");
}

/// Removes the log line of iteration `it`, as if the process died before appending it.
fn drop_log_line(run: &Path, it: u64) {
    let p = run.join("log.jsonl");
    let kept: String = std::fs::read_to_string(&p)
        .unwrap()
        .lines()
        .filter(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["iteration"] != it)
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&p, kept).unwrap();
}

/// A process killed between writing a checkpoint and writing what belongs to it (the scan of its
/// weights, the log line of the iteration that made them) must not resume from that checkpoint
/// and lose them. Each case leaves the run directory exactly as a kill in one window would; the
/// resumed run must end with every scan and log line, equal to the run done in one go.
#[test]
fn killed_between_checkpoint_and_scan_resumes_with_every_scan_and_log_line() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny("K", "fp32");
    let pre = dir.path().join("bc");
    train::pretrain::pretrain(&cfg, &pre, false).unwrap();
    let a = dir.path().join("a");
    Trainer::start(cfg.clone(), &pre, &a, false)
        .unwrap()
        .run()
        .unwrap();
    let rm = |p: std::path::PathBuf| std::fs::remove_file(&p).unwrap();
    type Kill = fn(&Path, &dyn Fn(std::path::PathBuf));
    let cases: [(&str, u64, Kill); 5] = [
        // The old order: checkpoint 2 complete, then killed before its scan and log line.
        ("after checkpoint 2, before its scan", 2, |b, rm| {
            rm(b.join("scans/iter_000002.json"));
            drop_log_line(b, 1);
        }),
        // The scan written, killed before the log line (checkpoint 2 has no manifest yet).
        ("after scan 2, before log line 1", 2, |b, rm| {
            rm(b.join("ckpt/iter_000002/manifest.json"));
            drop_log_line(b, 1);
        }),
        // Scan and log line written, killed before the checkpoint's manifest.
        ("after log line 1, before manifest 2", 2, |b, rm| {
            rm(b.join("ckpt/iter_000002/manifest.json"));
        }),
        // At the start: the tare written, killed before checkpoint 0's manifest.
        ("after the tare, before manifest 0", 0, |b, rm| {
            rm(b.join("ckpt/iter_000000/manifest.json"));
        }),
        // At the start: config.json written, killed before the tare.
        ("after config.json, before the tare", 0, |b, _| {
            std::fs::remove_dir_all(b.join("ckpt")).unwrap();
            std::fs::remove_dir_all(b.join("scans")).unwrap();
        }),
    ];
    for (i, (what, stop, kill)) in cases.into_iter().enumerate() {
        let b = dir.path().join(format!("b{i}"));
        let mut t = Trainer::start(cfg.clone(), &pre, &b, false).unwrap();
        t.run_until(stop).unwrap();
        drop(t);
        kill(&b, &rm);
        let mut r = Trainer::resume(&b, false).unwrap();
        assert_eq!(
            r.iteration(),
            0,
            "{what}: resumed from the wrong checkpoint"
        );
        r.run().unwrap();
        runs_equal(&a, &b, what);
        assert_eq!(log_lines(&b).len(), 4, "{what}");
    }
}

#[test]
fn pretraining_twice_gives_the_same_bits() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny("F", "fp32");
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    train::pretrain::pretrain(&cfg, &a, false).unwrap();
    train::pretrain::pretrain(&cfg, &b, false).unwrap();
    files_equal(&a, &b, "ckpt/iter_000000/model.safetensors");
    files_equal(&a, &b, "ckpt/iter_000000/manifest.json");
    assert_eq!(scan_outcomes(&a, 0), scan_outcomes(&b, 0));
    // Another seed is another policy.
    let mut other = cfg.clone();
    other.seed += 1;
    let c = dir.path().join("c");
    train::pretrain::pretrain(&other, &c, false).unwrap();
    assert_ne!(
        std::fs::read(a.join("ckpt/iter_000000/model.safetensors")).unwrap(),
        std::fs::read(c.join("ckpt/iter_000000/model.safetensors")).unwrap()
    );
}
