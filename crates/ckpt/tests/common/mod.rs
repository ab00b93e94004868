//! Builders shared by the integration tests.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::Path;

use ckpt::st::serialize;
use ckpt::{write_checkpoint, CheckpointMeta, Dtype, MODEL_FILE, TRAIN_STATE_FILE};

/// An owned tensor for building files.
#[derive(Clone, Debug)]
pub struct T {
    pub name: String,
    pub dtype: Dtype,
    pub shape: Vec<u64>,
    pub data: Vec<u8>,
}

pub fn t(name: &str, dtype: Dtype, shape: &[u64], data: Vec<u8>) -> T {
    T {
        name: name.into(),
        dtype,
        shape: shape.to_vec(),
        data,
    }
}

pub fn f32s(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

pub fn f64s(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

pub fn u16s(v: &[u16]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// bf16 bits of an f32 that is exactly representable in bf16 (the low 16 bits are zero).
pub fn bf16(x: f32) -> u16 {
    let b = x.to_bits();
    assert_eq!(b & 0xffff, 0, "{x} is not a bf16 value");
    (b >> 16) as u16
}

pub fn bf16s(v: &[f32]) -> Vec<u8> {
    u16s(&v.iter().map(|&x| bf16(x)).collect::<Vec<_>>())
}

pub fn file(tensors: &[T]) -> Vec<u8> {
    let refs: Vec<(&str, Dtype, &[u64], &[u8])> = tensors
        .iter()
        .map(|t| {
            (
                t.name.as_str(),
                t.dtype,
                t.shape.as_slice(),
                t.data.as_slice(),
            )
        })
        .collect();
    serialize(&refs, &BTreeMap::new())
}

pub fn meta(iteration: u64) -> CheckpointMeta {
    CheckpointMeta {
        iteration,
        precision: "bf16-inplace".into(),
        code_version: "test".into(),
        extra: serde_json::json!({"seed": 1337}),
    }
}

/// Writes `RUN/ckpt/iter_NNNNNN` with a model file and a small train state.
pub fn write_iter(run: &Path, iteration: u64, model: &[T]) {
    let dir = ckpt::checkpoint_dir(run, iteration);
    let state = file(&[t(
        "adam.step",
        Dtype::I64,
        &[1],
        (iteration as i64).to_le_bytes().to_vec(),
    )]);
    write_checkpoint(
        &dir,
        &[(MODEL_FILE, &file(model)), (TRAIN_STATE_FILE, &state)],
        &meta(iteration),
    )
    .unwrap();
}

/// The interpreter for Python oracles: $FLOWGATE_PYTHON or <workspace>/.venv/bin/python.
pub fn python() -> std::path::PathBuf {
    match std::env::var_os("FLOWGATE_PYTHON") {
        Some(p) => p.into(),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python"),
    }
}
