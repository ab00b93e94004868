//! The worker protocol, version [`VERSION`]: length-prefixed binary frames over a worker's
//! stdin (requests) and stdout (replies).
//!
//! A frame is a `u32` little-endian payload length, then the payload: one tag byte and the
//! tag's fields, all little-endian. One request gets exactly one reply, in order:
//!
//! | request | fields | reply | fields |
//! |---|---|---|---|
//! | `HELLO` 1 | magic `FGBRIDGE`, u32 version, u32 len + JSON [`Hello`] | `SPEC` 101 | u32 version, u32 len + JSON [`WorkerSpec`] |
//! | `RESET` 2 | u32 n, n × (u32 slot, u64 seed, u32 variation) | `OBS` 102 | u32 n, n × (u32 slot, u32 len, len × f32, u32 bytes, bytes × u8 frames) |
//! | `STEP` 3 | u32 n, u32 act_dim, n × (u32 slot, act_dim × f32) | `STEPPED` 103 | u32 n, n × (u32 slot, f32 reward, u8 flags, u32 len, len × f32 obs, u32 bytes, bytes × u8 frames) |
//! | `EXPERT` 4 | u32 n, n × u32 slot | `ACTIONS` 104 | u32 n, n × (u32 slot, u32 len, len × f32) |
//! | `CLOSE` 5 | — | `BYE` 105 | — |
//!
//! Any request may instead get `ERROR` 255 (u32 len + UTF-8 text: the worker's exception).
//!
//! A `STEPPED` row's `flags` are bits: [`FLAG_SUCCESS`] 1 (the env's success predicate holds),
//! [`FLAG_TERMINATED`] 2 and [`FLAG_TRUNCATED`] 4 (the env's own), [`FLAG_FAILED`] 8 (the
//! episode cannot go on, e.g. MuJoCo reset a diverged simulator: the bridge ends it as
//! truncated in a terminal state, never a success, whatever the other bits say). Before such a reply
//! the worker writes one line to its stderr, [`FAILED_LINE_PREFIX`]`<slot> failed: <reason>`,
//! from which the bridge takes the reason for its own message (see [`parse_failed_line`]).
//! Slots are the worker's own (0-based, in the order of `Hello::slots`); all of a worker's
//! slots in one step travel in one `STEP` frame. Lengths are explicit so that a wrong shape on
//! either side is an error naming the slot, never a misread stream.
//!
//! Camera frames travel as raw bytes inside `OBS` and `STEPPED`: each row's `frames` are the
//! slot's cameras in the order of [`Hello::cameras`], each `height × width × 3` uint8 (HWC,
//! rows top to bottom), concatenated — no JSON, no pickle, no per-pixel encoding; a state-only
//! suite sends `bytes = 0`. The worker reports what each task's frames hold in
//! [`WorkerTask::cameras`], and the bridge refuses a worker whose cameras differ from the
//! suite's.
//!
//! This file holds the constants and the message types; `encode.rs` turns them into frames and
//! `decode.rs` parses frames back, each side following the table above.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::CameraSpec;

mod decode;
mod encode;

pub use encode::frame;

/// One slot's camera frames: a range of the received payload, shared with it instead of copied
/// out (a step's frames are megabytes), or owned bytes when built to be sent.
#[derive(Clone, Default)]
pub struct FrameBytes {
    buf: Arc<Vec<u8>>,
    start: usize,
    end: usize,
}

impl FrameBytes {
    pub fn as_slice(&self) -> &[u8] {
        &self.buf[self.start..self.end]
    }
}

impl std::ops::Deref for FrameBytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        self.as_slice()
    }
}

impl From<Vec<u8>> for FrameBytes {
    fn from(v: Vec<u8>) -> Self {
        let end = v.len();
        FrameBytes {
            buf: Arc::new(v),
            start: 0,
            end,
        }
    }
}

impl PartialEq for FrameBytes {
    fn eq(&self, other: &Self) -> bool {
        self.as_slice() == other.as_slice()
    }
}

impl std::fmt::Debug for FrameBytes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "FrameBytes({} bytes)", self.len())
    }
}

/// Protocol version; the worker refuses any other.
pub const VERSION: u32 = 2;
/// First bytes of a `HELLO` payload after the tag (catches a program that is not a worker).
pub const MAGIC: &[u8; 8] = b"FGBRIDGE";
/// `RESET` variation meaning "no goal variation: the seed alone picks the initial state".
pub const NO_VARIATION: u32 = u32::MAX;
/// Largest frame accepted (a stray `print` to stdout reads as a huge length).
pub const MAX_FRAME: usize = 64 << 20;

pub const HELLO: u8 = 1;
pub const RESET: u8 = 2;
pub const STEP: u8 = 3;
pub const EXPERT: u8 = 4;
pub const CLOSE: u8 = 5;
pub const SPEC: u8 = 101;
pub const OBS: u8 = 102;
pub const STEPPED: u8 = 103;
pub const ACTIONS: u8 = 104;
pub const BYE: u8 = 105;
pub const ERROR: u8 = 255;

/// `STEPPED` flag: the env's success predicate holds at this step (`info["success"]`).
pub const FLAG_SUCCESS: u8 = 1;
/// `STEPPED` flag: the env's own `terminated`.
pub const FLAG_TERMINATED: u8 = 2;
/// `STEPPED` flag: the env's own `truncated`.
pub const FLAG_TRUNCATED: u8 = 4;
/// `STEPPED` flag: the episode cannot go on (the worker's simulator failed under it, e.g.
/// MuJoCo's solver diverged and MuJoCo reset its data); it ends as a terminal non-success.
pub const FLAG_FAILED: u8 = 8;

/// How the stderr line a worker writes before a `FLAG_FAILED` reply starts; then the worker's
/// slot, ` failed: ` and the reason (`flowgate_wire.FAILED_LINE`).
pub const FAILED_LINE_PREFIX: &str = "flowgate worker: slot ";

/// The worker slot and reason of a [`FAILED_LINE_PREFIX`] stderr line; `None` for any other.
pub fn parse_failed_line(line: &str) -> Option<(u32, &str)> {
    let rest = line.strip_prefix(FAILED_LINE_PREFIX)?;
    let (slot, reason) = rest.split_once(" failed: ")?;
    Some((slot.parse().ok()?, reason.trim_end()))
}

/// What a worker hosts: sent once in `HELLO`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    /// `metaworld` or `gym`.
    pub kind: String,
    /// The suite's task names (Meta-World env names or gymnasium ids), indexed by task.
    pub tasks: Vec<String>,
    /// Task index of each of this worker's slots (empty: a probe that only reports the spec).
    pub slots: Vec<usize>,
    /// The suite's horizon; the worker keeps the env's own time limit out of its way.
    pub horizon: usize,
    /// Seed of the goal-variation pool (Meta-World).
    pub variation_seed: u64,
    /// Keyword arguments for `gymnasium.make` (gym).
    pub env_kwargs: serde_json::Map<String, serde_json::Value>,
    /// Folders put in front of the worker's `sys.path` (where a user's own env modules live).
    #[serde(default)]
    pub python_path: Vec<String>,
    /// Index of this worker (for its messages).
    pub worker: usize,
    /// Cameras every slot's frames must carry, in order (empty: state only). A probe (no
    /// slots) sends none and learns from [`WorkerTask::cameras`] what the envs offer.
    #[serde(default)]
    pub cameras: Vec<CameraSpec>,
    /// Suite-specific settings for the worker's env class (e.g. LIBERO's benchmark name).
    #[serde(default)]
    pub options: serde_json::Map<String, serde_json::Value>,
}

/// One task as the worker sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorkerTask {
    pub name: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub has_expert: bool,
    /// The env's own time limit, when it has one.
    pub max_episode_steps: Option<usize>,
    /// The cameras its frames carry, in order (for a probe: every camera the env offers).
    #[serde(default)]
    pub cameras: Vec<CameraSpec>,
    /// The task's instruction, when the env knows it (LIBERO's language goal).
    #[serde(default)]
    pub instruction: Option<String>,
}

/// The worker's answer to `HELLO`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorkerSpec {
    pub tasks: Vec<WorkerTask>,
    /// Interpreter and package versions, for the record.
    #[serde(default)]
    pub versions: std::collections::BTreeMap<String, String>,
}

/// A request, as the client builds it and a worker decodes it.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    Hello(Hello),
    /// `(slot, seed, variation)` per entry.
    Reset(Vec<(u32, u64, u32)>),
    /// Slots and their actions, row-major `[slots.len(), act_dim]`.
    Step {
        slots: Vec<u32>,
        act_dim: u32,
        actions: Vec<f32>,
    },
    Expert(Vec<u32>),
    Close,
}

/// One slot's result in a `STEPPED` reply.
#[derive(Debug, Clone, PartialEq)]
pub struct Stepped {
    pub slot: u32,
    pub reward: f32,
    pub flags: u8,
    pub obs: Vec<f32>,
    /// The slot's camera frames, concatenated (empty for a state-only suite).
    pub frames: FrameBytes,
}

/// One slot's observation in an `OBS` reply.
#[derive(Debug, Clone, PartialEq)]
pub struct Observed {
    pub slot: u32,
    pub obs: Vec<f32>,
    /// The slot's camera frames, concatenated (empty for a state-only suite).
    pub frames: FrameBytes,
}

/// A reply, as a worker builds it and the client decodes it.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    Spec {
        version: u32,
        spec: WorkerSpec,
    },
    /// One row per reset slot.
    Obs(Vec<Observed>),
    Stepped(Vec<Stepped>),
    /// `(slot, action)` per asked slot.
    Actions(Vec<(u32, Vec<f32>)>),
    Bye,
    Error(String),
}

/// A payload that does not parse; `what` names the frame and field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("malformed {what}: {reason}")]
pub struct DecodeError {
    pub what: &'static str,
    pub reason: String,
}

fn bad(what: &'static str, reason: impl Into<String>) -> DecodeError {
    DecodeError {
        what,
        reason: reason.into(),
    }
}

impl Reply {
    /// The reply's name, for errors.
    pub fn name(&self) -> &'static str {
        match self {
            Reply::Spec { .. } => "SPEC",
            Reply::Obs(_) => "OBS",
            Reply::Stepped(_) => "STEPPED",
            Reply::Actions(_) => "ACTIONS",
            Reply::Bye => "BYE",
            Reply::Error(_) => "ERROR",
        }
    }
}

#[cfg(test)]
mod tests;
