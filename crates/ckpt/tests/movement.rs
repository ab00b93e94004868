//! Movement over a run's kept checkpoints: windows (absent endpoints unmeasured, never zero),
//! movement from iteration 0 (its figure is measure's, `tests/movement_figure.rs` there), and the
//! export round trip.

mod common;

use std::fs;

use ckpt::movement::{render_from_base, render_movement, WindowResult};
use ckpt::{
    checkpoint_dir, export, movement, movement_from, open_model, parse_windows, read_export,
    CkptError, DiffOptions, Dtype, SafeTensorsFile, Window, MODEL_FILE,
};
use common::*;

/// A model at "iteration" k: the frozen encoder never changes, the trunk's first element grows by
/// k/20 (in exact bf16 steps), the head doubles at iteration 40.
fn model(k: u64) -> Vec<T> {
    let step = k as f32 / 20.0; // 0, 1, 2, 3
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

fn run_with(iters: &[u64]) -> tempfile::TempDir {
    let run = tempfile::tempdir().unwrap();
    for &k in iters {
        write_iter(run.path(), k, &model(k));
    }
    run
}

#[test]
fn windows_are_measured_or_unmeasured_with_the_reason() {
    let run = run_with(&[0, 20, 40, 60]);
    // Corrupt iteration 60 after the fact.
    let p = checkpoint_dir(run.path(), 60).join(MODEL_FILE);
    let mut b = fs::read(&p).unwrap();
    let n = b.len();
    b[n - 1] ^= 0x40;
    fs::write(&p, b).unwrap();

    let w = parse_windows("0-20,20-40,40-80,60-100,0-40").unwrap();
    let r = movement(run.path(), &w, &DiffOptions::default()).unwrap();
    assert_eq!(r.kept, [0, 20, 40, 60]);
    assert_eq!(r.windows.len(), 5);

    let WindowResult::Measured { report, .. } = &r.windows[0] else {
        panic!("0-20 must be measured: {:?}", r.windows[0]);
    };
    // trunk: [4,3] -> [5,3]: ||dW|| = 1, ||W0|| = 5.
    assert_eq!(report.group("trunk").unwrap().rel_frobenius, Some(0.2));
    assert_eq!(
        report.group("frozen").unwrap().identical_element_pct,
        Some(100.0)
    );
    assert_eq!(report.group("frozen").unwrap().rel_frobenius, Some(0.0));
    assert_eq!(report.group("head").unwrap().tensors_moved, 0);

    let WindowResult::Measured { report, .. } = &r.windows[4] else {
        panic!()
    };
    // 0-40: trunk [4,3] -> [6,3]: 2/5; head 1 -> 2: 1.
    assert_eq!(report.group("trunk").unwrap().rel_frobenius, Some(0.4));
    assert_eq!(report.group("head").unwrap().rel_frobenius, Some(1.0));

    match &r.windows[2] {
        WindowResult::Unmeasured { window, reason } => {
            assert_eq!(*window, Window { start: 40, end: 80 });
            assert!(
                reason.starts_with("end: no checkpoint iter_000080"),
                "{reason}"
            );
            assert!(reason.contains("kept: 0, 20, 40, 60"), "{reason}");
        }
        other => panic!("40-80 must be unmeasured: {other:?}"),
    }
    match &r.windows[3] {
        WindowResult::Unmeasured { reason, .. } => {
            assert!(
                reason.contains("start: iter_000060 fails verification"),
                "{reason}"
            );
            assert!(reason.contains("sha256"), "{reason}");
            assert!(
                reason.contains("end: no checkpoint iter_000100"),
                "{reason}"
            );
        }
        other => panic!("60-100 must be unmeasured: {other:?}"),
    }
    let text = render_movement(&r);
    assert!(
        text.contains("40-80        UNMEASURED: end: no checkpoint"),
        "{text}"
    );
    assert!(
        !text.contains("40-80            0"),
        "an unmeasured window never reads as 0"
    );
    // The JSON form tags each window.
    let json = serde_json::to_value(&r).unwrap();
    assert_eq!(json["windows"][2]["status"], "unmeasured");
    assert_eq!(json["windows"][0]["status"], "measured");
}

#[test]
fn window_specs_are_checked() {
    assert_eq!(
        parse_windows("0-40, 100-140").unwrap(),
        [
            Window { start: 0, end: 40 },
            Window {
                start: 100,
                end: 140
            }
        ]
    );
    for (spec, want) in [
        ("40", "no '-'"),
        ("40-0", "after start"),
        ("a-4", "start"),
        ("0-x", "end"),
    ] {
        let err = parse_windows(spec).unwrap_err().to_string();
        assert!(err.contains(want), "{spec}: {err}");
    }
}

#[test]
fn movement_from_zero_table() {
    let run = run_with(&[0, 20, 40, 60]);
    let r = movement_from(run.path(), 0, &DiffOptions::default()).unwrap();
    let its: Vec<_> = r.points.iter().map(|p| p.iteration).collect();
    assert_eq!(its, [20, 40, 60]);
    let gi = |name: &str| r.groups.iter().position(|g| g == name).unwrap();
    let trunk: Vec<_> = r
        .points
        .iter()
        .map(|p| p.groups[gi("trunk")].rel_frobenius)
        .collect();
    assert_eq!(trunk, [Some(0.2), Some(0.4), Some(0.6)]);
    for p in &r.points {
        assert_eq!(p.groups[gi("frozen")].rel_frobenius, Some(0.0));
        assert_eq!(p.groups[gi("frozen")].identical_element_pct, Some(100.0));
    }
    let text = render_from_base(&r);
    assert!(text.contains("iteration"), "{text}");

    // No base checkpoint: an error, not an empty table.
    let run = run_with(&[20, 40]);
    let err = movement_from(run.path(), 0, &DiffOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("base of --from 0") && err.contains("no checkpoint iter_000000"),
        "{err}"
    );
}

#[test]
fn export_round_trip_and_refusals() {
    let run = run_with(&[0, 40]);
    let dir = checkpoint_dir(run.path(), 40);
    let out = run.path().join("policy_40.safetensors");
    let m = export(&dir, &out).unwrap();
    assert_eq!((m.iteration, m.precision.as_str()), (40, "bf16-inplace"));
    let back = read_export(&out).unwrap();
    assert_eq!(back, m);
    assert_eq!(back.meta["seed"], 1337);
    // Same tensors, same bytes as the checkpoint's model file.
    let src = SafeTensorsFile::open(&dir.join(MODEL_FILE)).unwrap();
    let exp = SafeTensorsFile::open(&out).unwrap();
    assert_eq!(src.tensors(), exp.tensors());
    assert_eq!(src.data_section(), exp.data_section());
    assert_eq!(exp.metadata()["flowgate.export.format"], "flowgate-export");
    // open_model takes either form.
    assert_eq!(open_model(&out).unwrap().iteration, 40);
    let from_dir = open_model(&dir).unwrap();
    assert_eq!(from_dir.model_file, dir.join(MODEL_FILE));
    assert_eq!(from_dir.source_sha256, m.source_sha256);

    // A flipped data byte in the export is caught by its own digest.
    let mut b = fs::read(&out).unwrap();
    let n = b.len();
    b[n - 2] ^= 1;
    let bad = run.path().join("bad.safetensors");
    fs::write(&bad, &b).unwrap();
    let err = read_export(&bad).unwrap_err().to_string();
    assert!(
        err.contains("bad.safetensors") && err.contains("does not match"),
        "{err}"
    );
    fs::write(&bad, b"").unwrap();
    assert!(read_export(&bad).unwrap_err().to_string().contains("empty"));
    // A plain safetensors file is not an export.
    let err = read_export(&dir.join(MODEL_FILE)).unwrap_err().to_string();
    assert!(err.contains("not a flowgate export"), "{err}");

    // Exporting a corrupt checkpoint refuses and writes nothing.
    let p = dir.join(MODEL_FILE);
    let mut b = fs::read(&p).unwrap();
    let n = b.len();
    b[n - 1] ^= 1;
    fs::write(&p, b).unwrap();
    let out2 = run.path().join("never.safetensors");
    let err = export(&dir, &out2).unwrap_err();
    assert!(matches!(err, CkptError::DigestMismatch { .. }), "{err}");
    assert!(err.to_string().contains(MODEL_FILE));
    assert!(!out2.exists());
}

#[test]
fn export_keeps_the_trainers_model_metadata() {
    // The trainer's model files carry flowgate.format / flowgate.policy / flowgate.precision,
    // which its loader checks; an export must pass them through unchanged.
    let run = tempfile::tempdir().unwrap();
    let mut meta = std::collections::BTreeMap::new();
    meta.insert(
        "flowgate.format".to_string(),
        "flowgate.model/1".to_string(),
    );
    meta.insert(
        "flowgate.policy".to_string(),
        r#"{"hidden":64}"#.to_string(),
    );
    let w = f32s(&[1.0, 2.0]);
    let model = ckpt::st::serialize(&[("trunk.w", Dtype::F32, &[2], &w)], &meta);
    let dir = checkpoint_dir(run.path(), 7);
    ckpt::write_checkpoint(&dir, &[(MODEL_FILE, &model)], &common::meta(7)).unwrap();
    let out = run.path().join("m.safetensors");
    export(&dir, &out).unwrap();
    let exp = SafeTensorsFile::open(&out).unwrap();
    for (k, v) in &meta {
        assert_eq!(&exp.metadata()[k], v, "{k}");
    }
    assert_eq!(exp.metadata()["flowgate.export.iteration"], "7");
    assert_eq!(read_export(&out).unwrap().iteration, 7);
    // The reference reader (what the trainer's loader uses) accepts the rewritten header.
    let bytes = fs::read(&out).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.tensor("trunk.w").unwrap().data(), &w[..]);
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let md = header.metadata().as_ref().unwrap();
    assert_eq!(md["flowgate.format"], "flowgate.model/1");
    assert_eq!(md["flowgate.export.format"], "flowgate-export");
}
