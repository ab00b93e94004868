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

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::CameraSpec;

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

/// Appends the frame header for a payload of `len` bytes.
pub fn frame(payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(4 + payload.len());
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

fn put_u32(b: &mut Vec<u8>, v: u32) {
    b.extend_from_slice(&v.to_le_bytes());
}

fn put_f32s(b: &mut Vec<u8>, v: &[f32]) {
    for x in v {
        b.extend_from_slice(&x.to_le_bytes());
    }
}

/// `u32 len` and the bytes.
fn put_bytes(b: &mut Vec<u8>, v: &[u8]) {
    put_u32(b, v.len() as u32);
    b.extend_from_slice(v);
}

fn put_json<T: Serialize>(b: &mut Vec<u8>, v: &T) {
    let text = serde_json::to_vec(v).expect("protocol JSON serializes");
    put_u32(b, text.len() as u32);
    b.extend_from_slice(&text);
}

/// A cursor over a payload that names the frame in its errors.
struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
    what: &'static str,
    /// The payload's owner, when frames may share it.
    owner: Option<&'a Arc<Vec<u8>>>,
}

impl<'a> Reader<'a> {
    fn new(buf: &'a [u8], what: &'static str) -> Self {
        Reader {
            buf,
            at: 1,
            what,
            owner: None,
        }
    }

    fn owned_by(self, owner: Option<&'a Arc<Vec<u8>>>) -> Self {
        Reader { owner, ..self }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        if self.buf.len() - self.at < n {
            return Err(bad(
                self.what,
                format!(
                    "ends at byte {} but {} more bytes were expected at byte {}",
                    self.buf.len(),
                    n,
                    self.at
                ),
            ));
        }
        let s = &self.buf[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, DecodeError> {
        Ok(self.take(1)?[0])
    }

    fn u32(&mut self) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }

    fn u64(&mut self) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }

    fn f32(&mut self) -> Result<f32, DecodeError> {
        Ok(f32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }

    /// A count of items of at least `min_item` bytes each, checked against what is left so a
    /// corrupt count cannot make us allocate gigabytes.
    fn count(&mut self, min_item: usize) -> Result<usize, DecodeError> {
        let n = self.u32()? as usize;
        let left = self.buf.len() - self.at;
        if n.saturating_mul(min_item) > left {
            return Err(bad(
                self.what,
                format!("count {n} does not fit in the {left} bytes left"),
            ));
        }
        Ok(n)
    }

    fn f32s(&mut self) -> Result<Vec<f32>, DecodeError> {
        let n = self.count(4)?;
        (0..n).map(|_| self.f32()).collect()
    }

    /// `u32 len` and that many raw bytes (camera frames): a share of the payload when the
    /// reader owns it, else a copy.
    fn bytes(&mut self) -> Result<FrameBytes, DecodeError> {
        let n = self.count(1)?;
        let start = self.at;
        let slice = self.take(n)?;
        Ok(match self.owner {
            Some(buf) => FrameBytes {
                buf: Arc::clone(buf),
                start,
                end: start + n,
            },
            None => FrameBytes::from(slice.to_vec()),
        })
    }

    fn json<T: serde::de::DeserializeOwned>(&mut self) -> Result<T, DecodeError> {
        let n = self.count(1)?;
        let text = self.take(n)?;
        serde_json::from_slice(text).map_err(|e| bad(self.what, format!("JSON: {e}")))
    }

    fn text(&mut self) -> Result<String, DecodeError> {
        let n = self.count(1)?;
        Ok(String::from_utf8_lossy(self.take(n)?).into_owned())
    }

    fn end(&self) -> Result<(), DecodeError> {
        if self.at != self.buf.len() {
            return Err(bad(
                self.what,
                format!(
                    "{} trailing bytes after byte {}",
                    self.buf.len() - self.at,
                    self.at
                ),
            ));
        }
        Ok(())
    }
}

impl Request {
    /// The payload (without the length header).
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::new();
        self.encode_into(&mut b);
        b
    }

    /// The whole frame, [`frame`]`(&self.encode())`, built in one buffer (what a step sends).
    pub fn encode_frame(&self) -> Vec<u8> {
        let mut b = vec![0u8; 4];
        self.encode_into(&mut b);
        let n = (b.len() - 4) as u32;
        b[..4].copy_from_slice(&n.to_le_bytes());
        b
    }

    /// Appends the payload to `b`.
    fn encode_into(&self, b: &mut Vec<u8>) {
        match self {
            Request::Hello(h) => {
                b.push(HELLO);
                b.extend_from_slice(MAGIC);
                put_u32(b, VERSION);
                put_json(b, h);
            }
            Request::Reset(entries) => {
                b.push(RESET);
                put_u32(b, entries.len() as u32);
                for &(slot, seed, variation) in entries {
                    put_u32(b, slot);
                    b.extend_from_slice(&seed.to_le_bytes());
                    put_u32(b, variation);
                }
            }
            Request::Step {
                slots,
                act_dim,
                actions,
            } => {
                b.push(STEP);
                put_u32(b, slots.len() as u32);
                put_u32(b, *act_dim);
                for (j, &slot) in slots.iter().enumerate() {
                    put_u32(b, slot);
                    let d = *act_dim as usize;
                    put_f32s(b, &actions[j * d..(j + 1) * d]);
                }
            }
            Request::Expert(slots) => {
                b.push(EXPERT);
                put_u32(b, slots.len() as u32);
                for &s in slots {
                    put_u32(b, s);
                }
            }
            Request::Close => b.push(CLOSE),
        }
    }

    /// Parses a request payload (what a worker written in Rust does).
    pub fn decode(payload: &[u8]) -> Result<Request, DecodeError> {
        let tag = *payload
            .first()
            .ok_or_else(|| bad("request", "empty payload"))?;
        let r = match tag {
            HELLO => {
                let mut r = Reader::new(payload, "HELLO");
                if r.take(8)? != MAGIC {
                    return Err(bad("HELLO", "missing the FGBRIDGE magic"));
                }
                let v = r.u32()?;
                if v != VERSION {
                    return Err(bad(
                        "HELLO",
                        format!("protocol version {v}, this side speaks {VERSION}"),
                    ));
                }
                let h = r.json()?;
                r.end()?;
                Request::Hello(h)
            }
            RESET => {
                let mut r = Reader::new(payload, "RESET");
                let n = r.count(16)?;
                let e = (0..n)
                    .map(|_| Ok((r.u32()?, r.u64()?, r.u32()?)))
                    .collect::<Result<_, DecodeError>>()?;
                r.end()?;
                Request::Reset(e)
            }
            STEP => {
                let mut r = Reader::new(payload, "STEP");
                let n = r.count(4)?;
                let d = r.u32()?;
                let mut slots = Vec::with_capacity(n);
                let mut actions = Vec::with_capacity(n * d as usize);
                for _ in 0..n {
                    slots.push(r.u32()?);
                    for _ in 0..d {
                        actions.push(r.f32()?);
                    }
                }
                r.end()?;
                Request::Step {
                    slots,
                    act_dim: d,
                    actions,
                }
            }
            EXPERT => {
                let mut r = Reader::new(payload, "EXPERT");
                let n = r.count(4)?;
                let s = (0..n).map(|_| r.u32()).collect::<Result<_, _>>()?;
                r.end()?;
                Request::Expert(s)
            }
            CLOSE => {
                Reader::new(payload, "CLOSE").end()?;
                Request::Close
            }
            t => return Err(bad("request", format!("unknown tag {t}"))),
        };
        Ok(r)
    }
}

impl Reply {
    /// The payload (what a worker written in Rust sends).
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::new();
        let rows = |b: &mut Vec<u8>, tag: u8, rows: &[(u32, Vec<f32>)]| {
            b.push(tag);
            put_u32(b, rows.len() as u32);
            for (slot, v) in rows {
                put_u32(b, *slot);
                put_u32(b, v.len() as u32);
                put_f32s(b, v);
            }
        };
        match self {
            Reply::Spec { version, spec } => {
                b.push(SPEC);
                put_u32(&mut b, *version);
                put_json(&mut b, spec);
            }
            Reply::Obs(r) => {
                b.push(OBS);
                put_u32(&mut b, r.len() as u32);
                for e in r {
                    put_u32(&mut b, e.slot);
                    put_u32(&mut b, e.obs.len() as u32);
                    put_f32s(&mut b, &e.obs);
                    put_bytes(&mut b, &e.frames);
                }
            }
            Reply::Actions(r) => rows(&mut b, ACTIONS, r),
            Reply::Stepped(s) => {
                b.push(STEPPED);
                put_u32(&mut b, s.len() as u32);
                for e in s {
                    put_u32(&mut b, e.slot);
                    b.extend_from_slice(&e.reward.to_le_bytes());
                    b.push(e.flags);
                    put_u32(&mut b, e.obs.len() as u32);
                    put_f32s(&mut b, &e.obs);
                    put_bytes(&mut b, &e.frames);
                }
            }
            Reply::Bye => b.push(BYE),
            Reply::Error(m) => {
                b.push(ERROR);
                put_u32(&mut b, m.len() as u32);
                b.extend_from_slice(m.as_bytes());
            }
        }
        b
    }

    /// Parses a reply payload (camera frames are copied out of it).
    pub fn decode(payload: &[u8]) -> Result<Reply, DecodeError> {
        Reply::decode_in(payload, None)
    }

    /// Parses a reply payload it takes over: camera frames stay in it, shared, not copied.
    pub fn decode_owned(payload: Vec<u8>) -> Result<Reply, DecodeError> {
        let buf = Arc::new(payload);
        Reply::decode_in(&buf, Some(&buf))
    }

    fn decode_in(payload: &[u8], owner: Option<&Arc<Vec<u8>>>) -> Result<Reply, DecodeError> {
        let tag = *payload
            .first()
            .ok_or_else(|| bad("reply", "empty payload"))?;
        let rows = |what: &'static str| -> Result<Vec<(u32, Vec<f32>)>, DecodeError> {
            let mut r = Reader::new(payload, what);
            let n = r.count(8)?;
            let v = (0..n)
                .map(|_| Ok((r.u32()?, r.f32s()?)))
                .collect::<Result<_, DecodeError>>()?;
            r.end()?;
            Ok(v)
        };
        let r = match tag {
            SPEC => {
                let mut r = Reader::new(payload, "SPEC");
                let version = r.u32()?;
                let spec = r.json()?;
                r.end()?;
                Reply::Spec { version, spec }
            }
            OBS => {
                let mut r = Reader::new(payload, "OBS").owned_by(owner);
                let n = r.count(12)?;
                let v = (0..n)
                    .map(|_| {
                        Ok(Observed {
                            slot: r.u32()?,
                            obs: r.f32s()?,
                            frames: r.bytes()?,
                        })
                    })
                    .collect::<Result<_, DecodeError>>()?;
                r.end()?;
                Reply::Obs(v)
            }
            ACTIONS => Reply::Actions(rows("ACTIONS")?),
            STEPPED => {
                let mut r = Reader::new(payload, "STEPPED").owned_by(owner);
                let n = r.count(17)?;
                let v = (0..n)
                    .map(|_| {
                        Ok(Stepped {
                            slot: r.u32()?,
                            reward: r.f32()?,
                            flags: r.u8()?,
                            obs: r.f32s()?,
                            frames: r.bytes()?,
                        })
                    })
                    .collect::<Result<_, DecodeError>>()?;
                r.end()?;
                Reply::Stepped(v)
            }
            BYE => {
                Reader::new(payload, "BYE").end()?;
                Reply::Bye
            }
            ERROR => {
                let mut r = Reader::new(payload, "ERROR");
                let m = r.text()?;
                r.end()?;
                Reply::Error(m)
            }
            t => return Err(bad("reply", format!("unknown tag {t}"))),
        };
        Ok(r)
    }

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
