//! The movement-from-base figure of the report, on the run of checkpoints that ckpt's movement
//! tests build: groups that move are drawn, the rest named with the reason, and a point that is 0
//! on the log axis is left out rather than drawn as 0.

#[path = "../../ckpt/tests/common/mod.rs"]
mod common;

use std::fs;

use ckpt::{movement_from, DiffOptions, Dtype};
use common::*;
use measure::report::plot_from_base;

/// ckpt's fixture (`crates/ckpt/tests/movement.rs`): the frozen encoder never changes, the
/// trunk's first element grows by k/20, the head doubles at iteration 40.
fn model(k: u64) -> Vec<T> {
    let step = k as f32 / 20.0;
    vec![
        t("instr.emb", Dtype::BF16, &[2], bf16s(&[1.0, 2.0])),
        t("trunk.w", Dtype::BF16, &[2], bf16s(&[4.0 + step, 3.0])),
        t(
            "head.w",
            Dtype::F32,
            &[1],
            f32s(&[if k >= 40 { 2.0 } else { 1.0 }]),
        ),
    ]
}

#[test]
fn movement_from_zero_log_plot() {
    let run = tempfile::tempdir().unwrap();
    for k in [0, 20, 40, 60] {
        write_iter(run.path(), k, &model(k));
    }
    let r = movement_from(run.path(), 0, &DiffOptions::default()).unwrap();
    let png = run.path().join("movement.png");
    let notes = plot_from_base(&r, &png).unwrap();
    assert_eq!(notes.drawn, ["trunk", "head"]);
    let omitted: Vec<_> = notes.omitted.iter().map(|(g, _)| g.as_str()).collect();
    assert_eq!(
        omitted,
        [
            "frozen",
            "norm",
            "obs_encoder",
            "value",
            "noise",
            "controller",
            "other"
        ]
    );
    assert!(notes.omitted[0].1.contains("no position on a log axis"));
    // head is 0 at iteration 20: left out of the log plot, not drawn as 0.
    assert_eq!(notes.points_left_out, [("head".to_string(), 20)]);
    let bytes = fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert!(bytes.len() > 10_000);
}
