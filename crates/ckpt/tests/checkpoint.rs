//! Checkpoint directories: the write/verify round trip and every refusal, each naming its file.

mod common;

use std::fs;
use std::path::Path;

use ckpt::{
    atomic_write, checkpoint_dir, latest_complete, read_checkpoint, read_manifest, verify,
    write_checkpoint, CkptError, MANIFEST_FILE, MODEL_FILE, TRAIN_STATE_FILE,
};
use common::*;

const ABC_SHA256: &str = "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad";

fn write_abc(dir: &Path) {
    write_checkpoint(
        dir,
        &[(MODEL_FILE, b"abc"), (TRAIN_STATE_FILE, b"optimizer state")],
        &meta(40),
    )
    .unwrap();
}

#[test]
fn write_verify_round_trip() {
    let run = tempfile::tempdir().unwrap();
    let dir = checkpoint_dir(run.path(), 40);
    assert!(dir.ends_with("ckpt/iter_000040"));
    write_abc(&dir);
    let m = verify(&dir).unwrap();
    assert_eq!(m.iteration, 40);
    assert_eq!(m.precision, "bf16-inplace");
    assert_eq!(m.files[MODEL_FILE].bytes, 3);
    assert_eq!(m.files[MODEL_FILE].sha256, ABC_SHA256);
    assert_eq!(m.meta["seed"], 1337);
    let c = read_checkpoint(&dir).unwrap();
    assert_eq!(c.model().unwrap(), b"abc");
    assert_eq!(c.file(TRAIN_STATE_FILE).unwrap(), b"optimizer state");
    assert_eq!(c.manifest, m);
    // The manifest on disk is plain JSON a person (or Python) can read.
    let raw: serde_json::Value =
        serde_json::from_slice(&fs::read(dir.join(MANIFEST_FILE)).unwrap()).unwrap();
    assert_eq!(raw["format"], "flowgate-checkpoint");
    assert_eq!(raw["format_version"], 1);
    assert_eq!(raw["files"]["model.safetensors"]["sha256"], ABC_SHA256);
    // Nothing but the three files (no temporaries left behind).
    let mut names: Vec<_> = fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(names, [MANIFEST_FILE, MODEL_FILE, TRAIN_STATE_FILE]);
}

fn expect_refusal(dir: &Path, file: &str, what: &str) {
    for (label, err) in [
        ("verify", verify(dir).unwrap_err()),
        ("read_checkpoint", read_checkpoint(dir).unwrap_err()),
    ] {
        let msg = format!("{err}");
        assert!(
            msg.contains(file) && msg.contains(what),
            "{label}: {msg:?} should name {file} and say {what}"
        );
    }
}

#[test]
fn refuses_missing_manifest() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("iter_000040");
    write_abc(&dir);
    fs::remove_file(dir.join(MANIFEST_FILE)).unwrap();
    assert!(matches!(
        verify(&dir),
        Err(CkptError::MissingManifest { .. })
    ));
    expect_refusal(&dir, "iter_000040", "no manifest.json");
}

#[test]
fn refuses_zero_length_file() {
    let d = tempfile::tempdir().unwrap();
    write_abc(d.path());
    fs::write(d.path().join(MODEL_FILE), b"").unwrap();
    assert!(matches!(
        verify(d.path()),
        Err(CkptError::ZeroLength { .. })
    ));
    expect_refusal(d.path(), MODEL_FILE, "empty (0 bytes)");
}

#[test]
fn refuses_truncated_file() {
    let d = tempfile::tempdir().unwrap();
    write_abc(d.path());
    fs::write(d.path().join(TRAIN_STATE_FILE), b"optimizer").unwrap();
    expect_refusal(
        d.path(),
        TRAIN_STATE_FILE,
        "truncated: 9 bytes, the manifest records 15",
    );
}

#[test]
fn refuses_longer_file() {
    let d = tempfile::tempdir().unwrap();
    write_abc(d.path());
    fs::write(d.path().join(MODEL_FILE), b"abcd").unwrap();
    expect_refusal(d.path(), MODEL_FILE, "longer than recorded");
}

#[test]
fn refuses_wrong_digest() {
    let d = tempfile::tempdir().unwrap();
    write_abc(d.path());
    fs::write(d.path().join(MODEL_FILE), b"abd").unwrap();
    assert!(matches!(
        verify(d.path()),
        Err(CkptError::DigestMismatch { .. })
    ));
    expect_refusal(d.path(), MODEL_FILE, ABC_SHA256);
}

#[test]
fn refuses_listed_but_missing_file() {
    let d = tempfile::tempdir().unwrap();
    write_abc(d.path());
    fs::remove_file(d.path().join(TRAIN_STATE_FILE)).unwrap();
    expect_refusal(
        d.path(),
        TRAIN_STATE_FILE,
        "listed in the manifest but missing",
    );
}

#[test]
fn refuses_bad_manifests_naming_the_field() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("iter_000020");
    write_abc(&dir); // meta says iteration 40
    let err = verify(&dir).unwrap_err().to_string();
    assert!(
        err.contains("\"iteration\" is 40") && err.contains("iteration 20"),
        "{err}"
    );

    let dir = d.path().join("x");
    write_abc(&dir);
    let mpath = dir.join(MANIFEST_FILE);
    let good = fs::read_to_string(&mpath).unwrap();
    for (edit, want) in [
        (good.replace("flowgate-checkpoint", "other"), "\"format\""),
        (
            good.replace("\"format_version\": 1", "\"format_version\": 9"),
            "format_version",
        ),
        (good.replace(ABC_SHA256, "xyz"), "not 64 hex digits"),
        (good.replace("\"bytes\": 3", "\"bytes\": 0"), "bytes is 0"),
        (
            good.replace("\"model.safetensors\"", "\"../model.safetensors\""),
            "plain file name",
        ),
        ("".to_string(), "empty file"),
        ("{".to_string(), "not a manifest"),
    ] {
        fs::write(&mpath, &edit).unwrap();
        let err = verify(&dir).unwrap_err().to_string();
        assert!(err.contains("manifest.json") && err.contains(want), "{err}");
    }
}

#[test]
fn write_refuses_empty_files_bad_names_and_overwriting_a_complete_checkpoint() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("iter_000040");
    let err = write_checkpoint(&dir, &[(MODEL_FILE, b"")], &meta(40)).unwrap_err();
    assert!(err.to_string().contains("model.safetensors"), "{err}");
    assert!(!dir.exists(), "a refused write creates nothing");
    for name in ["", MANIFEST_FILE, ".hidden", "a/b", ".."] {
        assert!(
            write_checkpoint(&dir, &[(name, b"x")], &meta(40)).is_err(),
            "{name:?}"
        );
    }
    assert!(write_checkpoint(&dir, &[("a", b"x"), ("a", b"y")], &meta(40)).is_err());

    write_abc(&dir);
    let err = write_checkpoint(&dir, &[(MODEL_FILE, b"new")], &meta(40)).unwrap_err();
    assert!(matches!(err, CkptError::AlreadyComplete { .. }), "{err}");
    assert_eq!(read_checkpoint(&dir).unwrap().model().unwrap(), b"abc");
}

#[test]
fn incomplete_checkpoint_is_overwritten_by_a_new_write() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("iter_000040");
    fs::create_dir_all(&dir).unwrap();
    atomic_write(&dir.join(MODEL_FILE), b"half-written run").unwrap();
    write_abc(&dir);
    assert_eq!(read_checkpoint(&dir).unwrap().model().unwrap(), b"abc");
}

#[test]
fn crash_between_data_and_manifest_is_skipped_by_latest_complete() {
    let run = tempfile::tempdir().unwrap();
    let model = [t("trunk.w", ckpt::Dtype::F32, &[2], f32s(&[1.0, 2.0]))];
    write_iter(run.path(), 0, &model);
    write_iter(run.path(), 20, &model);
    // iter 40: the data files landed, then the process died before the manifest.
    let dir40 = checkpoint_dir(run.path(), 40);
    fs::create_dir_all(&dir40).unwrap();
    atomic_write(&dir40.join(MODEL_FILE), &file(&model)).unwrap();
    atomic_write(&dir40.join(TRAIN_STATE_FILE), b"state").unwrap();
    // iter 60: complete but a bit flipped on disk since.
    write_iter(run.path(), 60, &model);
    let p = checkpoint_dir(run.path(), 60).join(MODEL_FILE);
    let mut bytes = fs::read(&p).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    fs::write(&p, bytes).unwrap();
    // Junk that is not a checkpoint directory is ignored.
    fs::create_dir_all(run.path().join("ckpt/notes")).unwrap();

    let latest = latest_complete(run.path()).unwrap();
    let (it, dir, m) = latest.found.unwrap();
    assert_eq!((it, m.iteration), (20, 20));
    assert_eq!(dir, checkpoint_dir(run.path(), 20));
    let skipped: Vec<_> = latest.skipped.iter().map(|s| s.iteration).collect();
    assert_eq!(skipped, [60, 40]);
    assert!(matches!(
        latest.skipped[0].error,
        CkptError::DigestMismatch { .. }
    ));
    assert!(matches!(
        latest.skipped[1].error,
        CkptError::MissingManifest { .. }
    ));
    assert!(read_manifest(&dir40).is_err());
}

#[test]
fn latest_complete_of_a_run_without_checkpoints() {
    let run = tempfile::tempdir().unwrap();
    let err = latest_complete(run.path()).unwrap_err().to_string();
    assert!(err.contains("no checkpoint directory"), "{err}");
    fs::create_dir_all(run.path().join("ckpt")).unwrap();
    let l = latest_complete(run.path()).unwrap();
    assert!(l.found.is_none() && l.skipped.is_empty());
}
