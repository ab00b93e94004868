//! Killing `flowgate train` at some moment loses at most the iterations since its last complete
//! checkpoint: resuming ends bit-identical to the run done in one go (checkpoints, scans, log
//! lines apart from their timings), and no checkpoint it left loads wrongly.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

const SETS: &[&str] = &[
    "bc.demos_per_task=2",
    "bc.epochs=2",
    "scan.episodes_per_task=2",
    "rollout.slots_per_task=1",
    "rollout.steps=6",
    "ppo.micro_batch=24",
    "run.iterations=6",
    "run.scan_every=2",
    "policy.hidden=64",
    "policy.depth=2",
    "policy.prefix_dim=32",
    "policy.value_hidden=[64, 32]",
    "arm.kind=K",
    "arm.controller.ensemble_size=2",
    "arm.controller.novelty_min_count=8",
    "arm.controller.competence_warmup=1",
];

fn flowgate() -> Command {
    Command::new(env!("CARGO_BIN_EXE_flowgate"))
}

fn with_sets(mut c: Command, sub: &[&str]) -> Command {
    c.args(sub);
    for s in SETS {
        c.arg("--set").arg(s);
    }
    c
}

fn ok(mut c: Command) {
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{:?} failed:\n{}",
        c,
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The log's lines, timings aside.
fn log_lines(p: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(p.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("seconds");
            v
        })
        .collect()
}

fn lines(p: &Path) -> usize {
    std::fs::read_to_string(p.join("log.jsonl"))
        .map(|t| t.lines().count())
        .unwrap_or(0)
}

#[test]
fn killed_run_resumes_to_the_same_bits() {
    let dir = tempfile::tempdir().unwrap();
    let pre = dir.path().join("bc");
    let mut c = with_sets(flowgate(), &["pretrain", "--quiet"]);
    c.arg("--out").arg(&pre);
    ok(c);
    let a = dir.path().join("a");
    let mut c = with_sets(flowgate(), &["train", "--quiet"]);
    c.arg("--pretrained").arg(&pre).arg("--out").arg(&a);
    ok(c);

    let b = dir.path().join("b");
    let mut c = with_sets(flowgate(), &["train", "--quiet"]);
    c.arg("--pretrained").arg(&pre).arg("--out").arg(&b);
    let mut child = c.stdout(std::process::Stdio::null()).spawn().unwrap();
    let start = Instant::now();
    while lines(&b) < 3 && start.elapsed() < Duration::from_secs(300) {
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL, in the middle of iteration 3 or later
    child.wait().unwrap();
    assert!(lines(&b) >= 3, "the run did not get going");
    let mut c = flowgate();
    c.args(["train", "--quiet", "--resume"]).arg(&b);
    ok(c);
    for it in [2u64, 4, 6] {
        for f in [
            "model.safetensors",
            "train_state.safetensors",
            "manifest.json",
        ] {
            let rel = format!("ckpt/iter_{it:06}/{f}");
            assert!(
                std::fs::read(a.join(&rel)).unwrap() == std::fs::read(b.join(&rel)).unwrap(),
                "{rel} differs"
            );
        }
        let scan = |p: &Path| {
            let mut v: serde_json::Value = serde_json::from_slice(
                &std::fs::read(p.join(format!("scans/iter_{it:06}.json"))).unwrap(),
            )
            .unwrap();
            let o = v.as_object_mut().unwrap();
            o.remove("seconds");
            o.remove("run");
            v
        };
        assert_eq!(scan(&a), scan(&b));
    }
    let (la, lb) = (log_lines(&a), log_lines(&b));
    assert_eq!(
        la.iter()
            .map(|v| v["iteration"].as_u64().unwrap())
            .collect::<Vec<_>>(),
        (0..6).collect::<Vec<_>>(),
        "the uninterrupted run logs every iteration once"
    );
    assert_eq!(la, lb, "log lines differ (timings aside)");
    let mut c = flowgate();
    c.args(["ckpt", "verify"]).arg(&b);
    ok(c);
}

/// Issue 15 item 3: `flowgate train ... > train.log` without `--quiet` printed only its last line,
/// because indicatif's `println` on a bar with no terminal prints nothing.
#[test]
fn train_without_a_terminal_still_prints_the_batch_line_of_every_iteration() {
    let dir = tempfile::tempdir().unwrap();
    let pre = dir.path().join("bc");
    let mut c = with_sets(flowgate(), &["pretrain", "--quiet"]);
    c.arg("--out").arg(&pre);
    ok(c);
    let a = dir.path().join("a");
    let mut c = with_sets(flowgate(), &["train"]);
    c.args(["--set", "run.iterations=2"])
        .arg("--pretrained")
        .arg(&pre)
        .arg("--out")
        .arg(&a);
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with("optimizer_steps_this_outer="))
        .collect();
    assert_eq!(lines.len(), 2, "stdout was:\n{text}");
    // The counted values, equal to the configuration's geometry.
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.join("config.json")).unwrap()).unwrap();
    let epochs = &info["config"]["ppo"]["epochs"];
    let samples = &info["samples_per_iteration"];
    let want = format!(
        "optimizer_steps_this_outer={epochs} (expected {epochs}) samples_per_step={samples}"
    );
    assert!(lines.iter().all(|l| *l == want), "{lines:?} vs {want}");
}
