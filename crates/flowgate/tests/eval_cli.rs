//! `flowgate eval`: a run or pretrain directory stands for its newest complete checkpoint (the
//! same per-episode outcomes as naming the checkpoint itself), and zero lanes or threads are
//! refused by flag name before any work.

mod common;

use std::path::Path;

use common::{flowgate, ok};

const TINY: &[&str] = &[
    "bc.demos_per_task=2",
    "bc.epochs=1",
    "bc.batch_size=128",
    "scan.episodes_per_task=1",
    "scan.envs=8",
    "policy.hidden=32",
    "policy.depth=1",
    "policy.prefix_dim=16",
    "policy.value_hidden=[16]",
];

fn episodes(p: &Path) -> serde_json::Value {
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap();
    v["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["episodes"].clone())
        .collect()
}

#[test]
fn eval_of_a_pretrain_directory_uses_its_newest_checkpoint_and_zero_lanes_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path();
    let mut args = vec!["pretrain", "--out", "pre", "--quiet"];
    for s in TINY {
        args.extend(["--set", s]);
    }
    ok(&flowgate(root, &args));
    let t = ok(&flowgate(
        root,
        &["eval", "--ckpt", "pre", "--out", "a.json", "--quiet"],
    ));
    assert!(t.contains("iteration 0"), "{t}");
    ok(&flowgate(
        root,
        &[
            "eval",
            "--ckpt",
            "pre/ckpt/iter_000000",
            "--out",
            "b.json",
            "--envs",
            "3",
            "--quiet",
        ],
    ));
    assert_eq!(
        episodes(&root.join("a.json")),
        episodes(&root.join("b.json"))
    );
    for flag in ["--envs", "--threads"] {
        let o = flowgate(
            root,
            &["eval", "--ckpt", "pre", "--out", "c.json", flag, "0"],
        );
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && e.contains(flag), "{e}");
    }
    assert!(!root.join("c.json").exists());
}
