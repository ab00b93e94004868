//! The scan record: one canonical, repeat or tare scan of one set of weights (paper appendix "Measurement protocol"; docs/measure.md).
//!
//! This is the on-disk format of `runs/<run>/scans/iter_NNNNNN.json`. The trainer writes it and
//! every instrument in this crate reads it; other trainers' results enter through the CSV
//! interchange format instead (see `README.md`).

use serde::{Deserialize, Serialize};

/// Format tag written into every scan record; readers refuse other values.
pub const SCAN_FORMAT: &str = "flowgate.scan/1";

/// What a scan is for. A tare is the scan of the pretrained weights that thresholds are read
/// against; a repeat rescores weights that already have a canonical scan, changing only the
/// noise seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScanKind {
    Canonical,
    Repeat,
    Tare,
}

impl ScanKind {
    pub fn as_str(self) -> &'static str {
        match self {
            ScanKind::Canonical => "canonical",
            ScanKind::Repeat => "repeat",
            ScanKind::Tare => "tare",
        }
    }
}

/// The evaluation protocol a scan followed. Two scans are comparable only under one protocol.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Protocol {
    /// Episodes per task the protocol asks for; a task with fewer makes the scan incomplete.
    pub episodes_per_task: usize,
    /// Environment steps before a time-limit truncation.
    pub horizon: usize,
    /// SDE noise level of the evaluation sampler.
    pub sigma_eval: f64,
    /// Seed of the episode identities (initial states). Fixed across the scans of a run.
    pub scan_seed: u64,
    /// Seed of the sampling noise; the only thing a repeat scan changes.
    pub noise_seed: u64,
}

/// What scored the weights. Outcomes are comparable only within one `id`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Instrument {
    /// Name of the instrument; tares are looked up by it.
    pub id: String,
    pub host: String,
    /// `cpu` or the accelerator's name.
    pub device: String,
    pub cpu: String,
    /// Worker threads that ran blocks (does not change outcomes).
    pub threads: usize,
    /// Rows per policy forward (part of the numeric geometry, so part of the id).
    pub block_rows: usize,
    /// Intra-op threads of each policy forward (part of the numeric geometry).
    pub intra_op_threads: usize,
    /// Code version (git describe) of the build that scored.
    pub build: String,
    /// Precision regime of the forward pass.
    pub precision: String,
}

/// One episode's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    /// Episode index within its task (its identity together with the task and scan seed).
    pub episode: u64,
    pub success: bool,
    /// Environment steps until the episode ended (success, the env's own termination or the
    /// time limit): the episode's length.
    pub steps: usize,
    /// Sum of the episode's rewards (its undiscounted return), in f64. The built-in suite's
    /// sparse reward makes it 1 on success and 0 otherwise. Absent in records written before
    /// returns were recorded; the return instruments refuse such records, naming them.
    #[serde(rename = "return", default, skip_serializing_if = "Option::is_none")]
    pub episode_return: Option<f64>,
    /// True when the episode could not be completed (e.g. a simulator worker died); never a success.
    #[serde(default)]
    pub failed: bool,
    /// FNV-1a digest of the episode's final observation (hex), when the scorer records it: two
    /// instruments that agree on it ran the episode identically, not just to the same outcome.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub final_obs_digest: String,
}

/// Outcomes of one task in one scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskOutcome {
    /// Index of the task in its suite.
    pub task: usize,
    /// Short, stable task name (e.g. `t0` or `press-button`).
    pub name: String,
    pub instruction: String,
    pub successes: usize,
    pub episodes: usize,
    /// Per-episode outcomes, sorted by episode index.
    pub outcomes: Vec<EpisodeOutcome>,
}

/// One scan record, as written to `scans/iter_NNNNNN.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanRecord {
    /// Always [`SCAN_FORMAT`].
    pub format: String,
    pub kind: ScanKind,
    /// Run name (the run directory's name).
    pub run: String,
    /// Exploration arm of the run (`F`, `R`, `K`, or `bc` for the pretrained weights).
    pub arm: String,
    pub seed: u64,
    /// Outer iteration of the weights that were scored (0 = pretrained).
    pub iteration: u64,
    pub suite: String,
    pub protocol: Protocol,
    pub instrument: Instrument,
    /// sha256 of the model file that was scored (empty when unknown).
    #[serde(default)]
    pub weights_sha256: String,
    /// Wall-clock seconds the scan took.
    #[serde(default)]
    pub seconds: f64,
    pub tasks: Vec<TaskOutcome>,
}
