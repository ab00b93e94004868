//! Building frames: the length header and each request's and reply's payload, field by field
//! in the order of the table in [`super`]. The decoder in `decode.rs` reads them back.

use serde::Serialize;

use super::*;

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
}
