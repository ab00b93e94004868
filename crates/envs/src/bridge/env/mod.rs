//! [`BridgeEnv`]: the slots of one env spread over its workers, the suite's episode rule on
//! top of their raw results, and what happens when a worker dies or hangs.
//!
//! This file holds the env's state and its small accessors; `start.rs` spreads the slots and
//! starts the workers, `exchange.rs` sends one round of requests and sorts the answers,
//! `step.rs` is the [`VecEnv`](crate::VecEnv) face (reset, step, expert and the episode rule),
//! `recover.rs` restarts a worker that died or hung and records the [`Incident`], and
//! `failed.rs` records an episode the worker reported failed ([`Failure`]).

use std::sync::Arc;
use std::time::{Duration, Instant};

use super::link::{Launcher, Link};
use super::protocol::{self, Request};
use super::{BridgeConfig, SuiteDef};
use crate::{EnvError, EpisodeId, StepCheck};

mod exchange;
mod failed;
mod recover;
mod start;
mod step;

pub use failed::Failure;
pub use recover::Incident;

struct Worker {
    link: Option<Link>,
    /// Env slots hosted, in the worker's own slot order.
    slots: Vec<usize>,
    /// Restarts since the worker last completed `healthy_steps` steps after a restart.
    restarts: usize,
    /// Step requests completed since the last restart (counted while `restarts > 0`).
    healthy: usize,
}

#[derive(Debug, Clone)]
struct Slot {
    task: usize,
    worker: usize,
    local: u32,
    obs: Vec<f32>,
    /// The camera frames that came with `obs` (a share of the reply's payload, not a copy).
    frames: protocol::FrameBytes,
    episode: Option<EpisodeId>,
    steps: u32,
    streak: u32,
    done: bool,
    /// Its worker died mid-episode: the next step ends the episode as failed.
    lost: bool,
}

impl Slot {
    /// A slot of `task` on worker `worker` (its `local` slot there), before its first reset.
    fn new(task: usize, worker: usize, local: u32, obs_dim: usize) -> Slot {
        Slot {
            task,
            worker,
            local,
            obs: vec![0.0; obs_dim],
            frames: Default::default(),
            episode: None,
            steps: 0,
            streak: 0,
            done: false,
            lost: false,
        }
    }
}

/// A vectorized env whose slots live in bridge workers.
pub struct BridgeEnv {
    def: SuiteDef,
    cfg: BridgeConfig,
    launcher: Arc<dyn Launcher>,
    workers: Vec<Worker>,
    slots: Vec<Slot>,
    incidents: Vec<Incident>,
    failures: Vec<Failure>,
    check: StepCheck,
}

impl std::fmt::Debug for BridgeEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BridgeEnv")
            .field("suite", &self.def.spec.name)
            .field("slots", &self.slots.len())
            .field("workers", &self.workers.len())
            .finish()
    }
}

impl BridgeEnv {
    /// Every worker death or hang so far, oldest first.
    pub fn incidents(&self) -> &[Incident] {
        &self.incidents
    }

    /// Every episode a worker reported failed (its simulator failed under it), oldest first.
    pub fn failures(&self) -> &[Failure] {
        &self.failures
    }

    /// OS process id of each worker (`None` for a worker that is not a process or not running).
    pub fn worker_pids(&self) -> Vec<Option<u32>> {
        self.workers
            .iter()
            .map(|w| w.link.as_ref().and_then(Link::pid))
            .collect()
    }

    /// The worker hosting `slot`.
    pub fn worker_of(&self, slot: usize) -> Option<usize> {
        self.slots.get(slot).map(|s| s.worker)
    }

    fn env_name(&self, slot: usize) -> String {
        let s = &self.slots[slot];
        format!(
            "{} (task {}, worker {})",
            self.def.spec.name, self.def.spec.tasks[s.task].name, s.worker
        )
    }

    fn slot_ref(&self, slot: usize) -> Result<&Slot, EnvError> {
        self.slots.get(slot).ok_or(EnvError::SlotOutOfRange {
            env: self.def.spec.name.clone(),
            slot,
            slots: self.slots.len(),
        })
    }

    fn timeout(&self) -> Duration {
        Duration::from_secs_f64(self.cfg.step_timeout_s)
    }
}

/// `agentview 128x128, wrist 128x128` (or `none`), for messages.
pub(crate) fn cameras_text(c: &[crate::CameraSpec]) -> String {
    if c.is_empty() {
        return "none".into();
    }
    c.iter()
        .map(|c| format!("{} {}x{}", c.name, c.height, c.width))
        .collect::<Vec<_>>()
        .join(", ")
}

impl Drop for BridgeEnv {
    fn drop(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(3);
        let links: Vec<Link> = self
            .workers
            .iter_mut()
            .filter_map(|w| w.link.take())
            .collect();
        // CLOSE to all first so they wind down in parallel.
        let mut closing = Vec::with_capacity(links.len());
        for mut l in links {
            let _ = l.send(&Request::Close);
            closing.push(l);
        }
        for l in closing {
            l.finish(deadline);
        }
    }
}
