//! Checkpoint files and the instruments read from them, without libtorch.
//!
//! The trainer (which holds the tensors, through tch) serializes its weights and optimizer state
//! to safetensors bytes and hands them to [`write_checkpoint`]; everything that reads a checkpoint
//! back — resume, `eval`, and the parameter-movement and update-absorption instruments (paper
//! appendix "Parameter movement, read from the weights") — goes through this crate, which
//! verifies every file against its manifest first.
//! Because it reads safetensors directly it also diffs checkpoints of other trainers (PyTorch,
//! LeRobot). See docs/checkpoints.md for the layout, the manifest and the tensor-name groups.
//!
//! It owns checkpoint files, atomic writes and the checkpoint instruments; it depends on no other
//! crate of the workspace and never on libtorch (figures of its numbers are drawn by `measure`).

pub mod atomic;
pub mod checkpoint;
pub mod diff;
pub mod error;
pub mod export;
pub mod groups;
mod kernel;
pub mod movement;
pub mod render;
pub mod st;

pub use atomic::{atomic_write, atomic_write_with};
pub use checkpoint::{
    checkpoint_dir, latest_complete, list_checkpoints, read_checkpoint, read_manifest, verify,
    write_checkpoint, Checkpoint, CheckpointMeta, FileDigest, Latest, Manifest, Skipped,
    MANIFEST_FILE, MODEL_FILE, TRAIN_STATE_FILE,
};
pub use diff::{diff, diff_files, DiffOptions, DiffReport, GroupStats, TensorDiff};
pub use error::{CkptError, Result};
pub use export::{export, model_file_for_diff, open_model, read_export, VerifiedModel};
pub use groups::{Alias, Group, Groups, DEFAULT_GROUPS};
pub use movement::{
    movement, movement_from, parse_windows, FromBaseReport, MovementReport, Window,
};
pub use st::{Dtype, SafeTensorsFile};

/// Bit-identical element fraction of each group between two model files (the update-absorption
/// measure; the paper's 96.02% is this for the action expert over three consecutive iterations).
pub fn absorbed(
    a: &std::path::Path,
    b: &std::path::Path,
    opts: &DiffOptions,
) -> Result<Vec<(String, Option<f64>)>> {
    let r = diff_files(a, b, opts)?;
    Ok(r.groups
        .iter()
        .chain(std::iter::once(&r.total))
        .map(|g| (g.name.clone(), g.absorbed()))
        .collect())
}
