//! One round of requests to the workers, and sorting their answers: the reply asked for, a
//! dead or hung link (which the caller recovers from), or an error naming the worker.

use std::time::Duration;

use super::{cameras_text, BridgeEnv};
use crate::bridge::link::LinkError;
use crate::bridge::protocol::{Reply, Request};
use crate::EnvError;

/// What went wrong in one exchange with a worker.
pub(super) enum Fault {
    Link(LinkError),
    /// The worker answered with an error of its own (a Python exception).
    Worker(String),
    /// The worker answered, but not what was asked (wrong reply, wrong slots).
    Protocol(String),
}

impl BridgeEnv {
    /// One request to each listed worker, all sent before any reply is awaited.
    pub(super) fn exchange(
        &mut self,
        reqs: Vec<(usize, Request)>,
    ) -> Vec<(usize, Result<Reply, Fault>)> {
        let timeout = self.timeout();
        let mut sent = Vec::with_capacity(reqs.len());
        for (w, req) in reqs {
            let r = match self.workers[w].link.as_mut() {
                Some(l) => l.send(&req).map_err(Fault::Link),
                None => Err(Fault::Link(LinkError::Dead("not running".into()))),
            };
            sent.push((w, r));
        }
        let mut out = Vec::with_capacity(sent.len());
        for (w, r) in sent {
            let reply = r.and_then(|_| {
                let link = self.workers[w].link.as_mut().expect("sent");
                match link.recv(timeout) {
                    Ok(Reply::Error(m)) => Err(Fault::Worker(m)),
                    Ok(r) => Ok(r),
                    Err(e) => Err(Fault::Link(e)),
                }
            });
            out.push((w, reply));
        }
        out
    }

    pub(super) fn fault_error(&self, w: usize, op: &'static str, f: Fault) -> EnvError {
        let tail = self.workers[w]
            .link
            .as_ref()
            .map(|l| l.stderr_tail(Duration::from_millis(50)))
            .unwrap_or_default();
        let reason = match f {
            Fault::Worker(m) => m,
            Fault::Protocol(m) => m,
            Fault::Link(e) => e.to_string(),
        };
        EnvError::Worker {
            env: self.def.spec.name.clone(),
            worker: w,
            op,
            reason,
            stderr_tail: tail,
        }
    }

    pub(super) fn check_obs(
        &self,
        slot: usize,
        obs: &[f32],
        frames: &[u8],
    ) -> Result<(), EnvError> {
        let want_bytes = self.def.spec.image_bytes();
        if frames.len() != want_bytes {
            return Err(EnvError::BadObservation {
                env: self.env_name(slot),
                slot,
                reason: format!(
                    "camera frames of {} bytes, expected {want_bytes} ({})",
                    frames.len(),
                    cameras_text(&self.def.spec.cameras)
                ),
            });
        }
        let want = self.def.spec.obs_dim;
        if obs.len() != want {
            return Err(EnvError::BadObservation {
                env: self.env_name(slot),
                slot,
                reason: format!("length {}, expected {want}", obs.len()),
            });
        }
        if let Some(k) = obs.iter().position(|v| !v.is_finite()) {
            return Err(EnvError::BadObservation {
                env: self.env_name(slot),
                slot,
                reason: format!("component {k} is {}, not a finite number", obs[k]),
            });
        }
        Ok(())
    }

    /// Sorts worker `w`'s answer to `op`: `Ok(Ok(_))` is the reply `pick` takes, `Ok(Err(_))`
    /// a dead or hung link (the caller restarts the worker), `Err` any other fault.
    pub(super) fn answer<T>(
        &self,
        w: usize,
        op: &'static str,
        r: Result<Reply, Fault>,
        pick: impl FnOnce(Reply) -> Result<T, Reply>,
    ) -> Result<Result<T, LinkError>, EnvError> {
        match r {
            Ok(reply) => pick(reply).map(Ok).map_err(|other| {
                self.fault_error(
                    w,
                    op,
                    Fault::Protocol(format!(
                        "answered {} with {}",
                        op.to_uppercase(),
                        other.name()
                    )),
                )
            }),
            Err(Fault::Link(e)) => Ok(Err(e)),
            Err(f) => Err(self.fault_error(w, op, f)),
        }
    }

    /// Checks that a reply lists exactly `want` (local slots, in order).
    pub(super) fn check_rows(
        &self,
        w: usize,
        what: &str,
        got: impl Iterator<Item = u32> + Clone,
        want: &[u32],
    ) -> Result<(), EnvError> {
        if got.clone().eq(want.iter().copied()) {
            return Ok(());
        }
        let got: Vec<u32> = got.collect();
        Err(self.fault_error(
            w,
            "reply",
            Fault::Protocol(format!(
                "{what} reply for worker slots {got:?}, asked for {want:?}"
            )),
        ))
    }
}
