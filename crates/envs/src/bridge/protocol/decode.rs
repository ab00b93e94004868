//! Parsing payloads: a [`Reader`] that names the frame and byte in every error, and each
//! request's and reply's fields in the order of the table in [`super`] (what `encode.rs` writes).

use std::sync::Arc;

use super::*;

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
}
