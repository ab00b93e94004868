//! `flowgate report` writes report.md, report.html and PNG figures, and the HTML renders in
//! headless Chromium with every figure loaded (`scripts/check-report-html.sh`). The test FAILS
//! where Chromium is missing, unless `FLOWGATE_SKIP_CHROMIUM=1` is set.

use std::path::Path;
use std::process::Command;

use serde_json::{json, Value};

/// A scan record as JSON (the on-disk format; optional fields left to their defaults).
fn scan(run: &str, arm: &str, seed: u64, iteration: u64, kind: &str, ks: &[usize]) -> Value {
    json!({
        "format": measure::scan::SCAN_FORMAT,
        "kind": kind,
        "run": run, "arm": arm, "seed": seed, "iteration": iteration,
        "suite": "test",
        "protocol": {"episodes_per_task": 10, "horizon": 100, "sigma_eval": 0.25,
                     "scan_seed": 1, "noise_seed": 1},
        "instrument": {"id": "lab", "host": "h", "device": "cpu", "cpu": "c", "threads": 1,
                       "block_rows": 16, "intra_op_threads": 1, "build": "t", "precision": "fp32"},
        "tasks": ks.iter().enumerate().map(|(i, &k)| json!({
            "task": i, "name": format!("t{i}"), "instruction": format!("task {i}"),
            "successes": k, "episodes": 10,
            "outcomes": (0..10).map(|e| json!({"episode": e, "success": e < k, "steps": 5}))
                .collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
    })
}

fn write_run(root: &Path, run: &str, arm: &str, seed: u64, series: &[[usize; 3]]) {
    let dir = root.join(run).join("scans");
    std::fs::create_dir_all(&dir).unwrap();
    let mut all = vec![(0, "tare", [8, 6, 4])];
    all.extend(
        series
            .iter()
            .enumerate()
            .map(|(i, k)| (10 * (i as u64 + 1), "canonical", *k)),
    );
    for (it, kind, ks) in all {
        let p = dir.join(format!("iter_{it:06}.json"));
        std::fs::write(
            p,
            serde_json::to_vec(&scan(run, arm, seed, it, kind, &ks)).unwrap(),
        )
        .unwrap();
    }
    let log: String = (0..30)
        .map(|i| format!("{{\"iteration\": {i}, \"sigma_mean\": 0.25, \"sigma_per_task\": [0.25, 0.25, 0.25]}}\n"))
        .collect();
    std::fs::write(root.join(run).join("log.jsonl"), log).unwrap();
}

#[test]
fn report_html_renders_in_headless_chromium_with_every_figure_loaded() {
    let d = tempfile::tempdir().unwrap();
    let runs = d.path().join("runs");
    write_run(&runs, "F_s1", "F", 1, &[[8, 2, 4], [7, 1, 3], [8, 2, 1]]);
    write_run(&runs, "K_s1", "K", 1, &[[8, 6, 4], [8, 5, 4], [9, 6, 4]]);
    let out = d.path().join("report");
    let o = Command::new(env!("CARGO_BIN_EXE_flowgate"))
        .args(["report"])
        .arg(&runs)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    // F_s1 pools 23+5+8 = 36 of 90; t1 (tare 6/10) pools 5/30 < 0.3, t2 (tare 4/10) 8/30 ≥ 0.2.
    assert!(
        md.contains("| F | 1 | F_s1 | 30 | 10,20,30 | 36/90 = 0.4000 |"),
        "{md}"
    );
    assert!(
        md.contains("| F vs K | 1/1 | 0/1 | 1.000 | 1.000 |"),
        "{md}"
    );

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/check-report-html.sh");
    let o = Command::new("bash")
        .arg(&script)
        .arg(&out)
        .output()
        .unwrap();
    let t = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    if o.status.code() == Some(2) && std::env::var("FLOWGATE_SKIP_CHROMIUM").as_deref() == Ok("1") {
        eprintln!("skipped: chromium is missing and FLOWGATE_SKIP_CHROMIUM=1: {t}");
        return;
    }
    assert!(o.status.success(), "{t}");
    assert!(t.contains("all 4 figures loaded"), "{t}");

    // A figure that does not decode is caught.
    std::fs::write(out.join("survival.png"), b"not a png").unwrap();
    let o = Command::new("bash")
        .arg(&script)
        .arg(&out)
        .output()
        .unwrap();
    let t = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        t.contains("3 of 4 figures loaded") && t.contains("survival.png"),
        "{t}"
    );
}
