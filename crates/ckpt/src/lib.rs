//! Checkpoint files without libtorch.
