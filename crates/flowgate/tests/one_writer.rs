//! Issue 12, items 1, 3, 4 and one bullet of 6, as a hostile user tries them on the binary: one
//! writer per run directory (two `train --out X` 20 ms apart, two `train --resume X` at once),
//! SIGTERM/SIGINT stop `train` at a safe point, stale temporary files of a killed writer are
//! removed when the lock is taken, and `--out` into a non-empty folder that is not a run is
//! refused. (Item 2, campaigns taking their children down, is in `campaign_signals.rs`.)

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::{logged, text};

const SETS: &[&str] = &[
    "bc.demos_per_task=2",
    "bc.epochs=2",
    "scan.episodes_per_task=2",
    "rollout.slots_per_task=1",
    "rollout.steps=6",
    "ppo.micro_batch=24",
    "run.scan_every=2",
    "policy.hidden=64",
    "policy.depth=2",
    "policy.prefix_dim=32",
    "policy.value_hidden=[64, 32]",
];

fn flowgate(args: &[&str], extra: &[String]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_flowgate"));
    c.args(args);
    for s in SETS
        .iter()
        .map(|s| s.to_string())
        .chain(extra.iter().cloned())
    {
        c.arg("--set").arg(s);
    }
    c.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

fn pretrained(dir: &Path) -> PathBuf {
    let pre = dir.join("bc");
    let o = flowgate(
        &["pretrain", "--quiet", "--out", pre.to_str().unwrap()],
        &[],
    )
    .output()
    .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    pre
}

fn train_out(pre: &Path, out: &Path, extra: &[String]) -> Command {
    flowgate(
        &[
            "train",
            "--quiet",
            "--pretrained",
            pre.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        extra,
    )
}

fn resume(run: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_flowgate"));
    c.args(["train", "--quiet", "--resume", run.to_str().unwrap()])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

fn iterations(n: u64) -> Vec<String> {
    vec![format!("run.iterations={n}")]
}

fn wait_for(what: &str, mut cond: impl FnMut() -> bool) {
    let start = Instant::now();
    while !cond() {
        assert!(
            start.elapsed() < Duration::from_secs(600),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn signal(child: &Child, sig: &str) {
    let s = Command::new("kill")
        .args([&format!("-{sig}"), &child.id().to_string()])
        .status()
        .unwrap();
    assert!(s.success());
}

fn model_sha(run: &Path, it: u64) -> String {
    let m: serde_json::Value = serde_json::from_slice(
        &std::fs::read(run.join(format!("ckpt/iter_{it:06}/manifest.json"))).unwrap(),
    )
    .unwrap();
    m["files"]["model.safetensors"]["sha256"]
        .as_str()
        .unwrap()
        .to_string()
}

/// Of two outputs, the one that succeeded and the one that was refused; the refusal names the
/// winner's pid.
fn one_refused(a: (u32, Output), b: (u32, Output)) -> (u32, String) {
    let (winner, loser) = match (a.1.status.success(), b.1.status.success()) {
        (true, false) => (a, b),
        (false, true) => (b, a),
        _ => panic!(
            "exactly one writer must win:\n--- A ---\n{}\n--- B ---\n{}",
            text(&a.1),
            text(&b.1)
        ),
    };
    let refusal = text(&loser.1);
    assert!(
        refusal.contains("in use by") && refusal.contains(&format!("pid {}", winner.0)),
        "the refusal must name the holder's pid {}: {refusal}",
        winner.0
    );
    (winner.0, refusal)
}

#[test]
fn two_writers_in_one_run_directory_train_out_20ms_apart() {
    let d = tempfile::tempdir().unwrap();
    let pre = pretrained(d.path());
    let x = d.path().join("x");
    // Different configurations, as in the issue: only one may end up in the directory.
    let a = train_out(&pre, &x, &[iterations(4), vec!["seed=1".into()]].concat())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(20));
    let b = train_out(&pre, &x, &[iterations(4), vec!["seed=2".into()]].concat())
        .spawn()
        .unwrap();
    let (pa, pb) = (a.id(), b.id());
    let (oa, ob) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    let (winner, _) = one_refused((pa, oa), (pb, ob));
    let cfg: serde_json::Value =
        serde_json::from_slice(&std::fs::read(x.join("config.json")).unwrap()).unwrap();
    let seed = cfg["config"]["seed"].as_u64().unwrap();
    assert_eq!(seed, if winner == pa { 1 } else { 2 });
    assert_eq!(logged(&x), [0, 1, 2, 3]);
    // What the winner left is one run: it verifies, and a resume finds it finished.
    let v = Command::new(env!("CARGO_BIN_EXE_flowgate"))
        .args([
            "ckpt",
            "verify",
            x.join("ckpt/iter_000004").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(v.status.success(), "{}", text(&v));
    let r = resume(&x).output().unwrap();
    assert!(r.status.success(), "{}", text(&r));
    assert_eq!(logged(&x), [0, 1, 2, 3]);
}

#[test]
fn two_writers_in_one_run_directory_resume_at_once() {
    let d = tempfile::tempdir().unwrap();
    let pre = pretrained(d.path());
    let x = d.path().join("x");
    // A run killed after its checkpoint 2.
    let mut t = train_out(&pre, &x, &iterations(6)).spawn().unwrap();
    wait_for("checkpoint 2", || {
        x.join("ckpt/iter_000002/manifest.json").is_file()
    });
    t.kill().unwrap();
    t.wait().unwrap();
    let a = resume(&x).spawn().unwrap();
    let b = resume(&x).spawn().unwrap();
    let (pa, pb) = (a.id(), b.id());
    let (oa, ob) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    one_refused((pa, oa), (pb, ob));
    // Each iteration logged once, in order (the log read 0,1,2,2,3,3,4,4,5,5).
    assert_eq!(logged(&x), [0, 1, 2, 3, 4, 5]);
}

#[test]
fn sigterm_stops_train_at_a_safe_point_and_the_resume_is_bit_exact() {
    let d = tempfile::tempdir().unwrap();
    let pre = pretrained(d.path());
    let reference = d.path().join("ref");
    let o = train_out(&pre, &reference, &iterations(6))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    for sig in ["TERM", "INT"] {
        let x = d.path().join(format!("x-{sig}"));
        let t = train_out(&pre, &x, &iterations(6)).spawn().unwrap();
        wait_for("the first log line", || !logged(&x).is_empty());
        signal(&t, sig);
        let o = t.wait_with_output().unwrap();
        let said = text(&o);
        let want = if sig == "TERM" { 143 } else { 130 };
        assert_eq!(o.status.code(), Some(want), "{said}");
        let stopped: u64 = said
            .split(&format!("stopped by SIG{sig} at iteration "))
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("where it stopped: {said}"));
        assert!(
            said.contains(&format!("flowgate train --resume {}", x.display())),
            "{said}"
        );
        // Stopped at a safe point: the checkpoint there is complete, every log line before it is
        // on disk, no temporary file is left.
        assert_eq!(logged(&x), (0..stopped).collect::<Vec<_>>());
        let ck = x.join(format!("ckpt/iter_{stopped:06}"));
        let v = Command::new(env!("CARGO_BIN_EXE_flowgate"))
            .args(["ckpt", "verify", ck.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(v.status.success(), "{}", text(&v));
        let r = resume(&x).output().unwrap();
        assert!(r.status.success(), "{}", text(&r));
        assert_eq!(logged(&x), [0, 1, 2, 3, 4, 5]);
        for it in [2, 4, 6] {
            assert_eq!(
                model_sha(&x, it),
                model_sha(&reference, it),
                "iteration {it}"
            );
        }
    }
}

#[test]
fn a_second_signal_stops_train_at_once() {
    let d = tempfile::tempdir().unwrap();
    let pre = pretrained(d.path());
    let x = d.path().join("x");
    let t = train_out(&pre, &x, &iterations(40)).spawn().unwrap();
    wait_for("the first log line", || !logged(&x).is_empty());
    // Two different signals (two pending SIGTERMs would merge into one), back to back: a
    // release build's tiny iteration can reach its safe point within 100 ms, which would make
    // this a test of the first signal alone.
    signal(&t, "TERM");
    signal(&t, "INT");
    let o = t.wait_with_output().unwrap();
    let said = text(&o);
    // 128 + the signal that ended it (the kernel may hand over the two in either order).
    assert!(matches!(o.status.code(), Some(130 | 143)), "{said}");
    // It did not wait for the safe point.
    assert!(!said.contains("stopped by"), "{said}");
    assert!(logged(&x).len() < 40);
}

#[test]
fn stale_temp_files_of_a_killed_write_are_removed_when_the_lock_is_taken() {
    let d = tempfile::tempdir().unwrap();
    let pre = pretrained(d.path());
    let x = d.path().join("x");
    let o = train_out(&pre, &x, &iterations(2)).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    // What a SIGKILL inside a checkpoint write and a log rewrite leaves behind.
    let stale = [
        x.join("ckpt/iter_000002/.model.safetensors.tmp-4194301-0"),
        x.join(".log.jsonl.tmp-4194301-1"),
        x.join("scans/.iter_000002.json.tmp-4194301-2"),
    ];
    for p in &stale {
        std::fs::write(p, vec![7u8; 1 << 20]).unwrap();
    }
    let r = resume(&x).output().unwrap();
    let said = text(&r);
    assert!(r.status.success(), "{said}");
    for p in &stale {
        assert!(!p.exists(), "{} survived: {said}", p.display());
        assert!(said.contains(&p.display().to_string()), "{said}");
    }
    let v = Command::new(env!("CARGO_BIN_EXE_flowgate"))
        .args([
            "ckpt",
            "verify",
            x.join("ckpt/iter_000002").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(v.status.success(), "{}", text(&v));
}

#[test]
fn out_into_a_nonempty_folder_that_is_not_a_run_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let pre = pretrained(d.path());
    let x = d.path().join("thesis");
    std::fs::create_dir_all(&x).unwrap();
    std::fs::write(x.join("chapter1.tex"), b"irreplaceable").unwrap();
    let o = train_out(&pre, &x, &iterations(2)).output().unwrap();
    let said = text(&o);
    assert!(!o.status.success(), "{said}");
    assert!(
        said.contains("is not empty and holds no run (chapter1.tex)"),
        "{said}"
    );
    assert!(!x.join("config.json").exists());
    assert_eq!(
        std::fs::read(x.join("chapter1.tex")).unwrap(),
        b"irreplaceable"
    );
    // The same for pretrain.
    let o = flowgate(&["pretrain", "--quiet", "--out", x.to_str().unwrap()], &[])
        .output()
        .unwrap();
    assert!(!o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("is not empty and holds no run"),
        "{}",
        text(&o)
    );
    assert!(!x.join("ckpt").exists());
}
