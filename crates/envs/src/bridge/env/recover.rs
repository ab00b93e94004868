//! What happens when a worker dies or hangs: its episodes in flight end as failed, it is
//! restarted (up to `max_restarts` times without a healthy run), and an [`Incident`] records it.

use super::BridgeEnv;
use crate::bridge::link::LinkError;
use crate::{EnvError, EpisodeId};

/// One worker death or hang, and what it cost.
#[derive(Debug, Clone, PartialEq)]
pub struct Incident {
    pub worker: usize,
    /// The request that failed: `step`, `reset` or `expert`.
    pub op: &'static str,
    /// Why: died, hung, garbled stream.
    pub cause: String,
    /// How the process ended.
    pub status: String,
    pub stderr_tail: String,
    /// Episodes that ended as failed: (slot, identity).
    pub failed_episodes: Vec<(usize, EpisodeId)>,
    /// The worker's restart count after this incident: restarts since it last completed
    /// `healthy_steps` step requests after a restart.
    pub restart: usize,
}

impl std::fmt::Display for Incident {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "worker {} failed during {}: {} ({}); restarting it (restart {} since it last ran healthily); failed episodes: ",
            self.worker, self.op, self.cause, self.status, self.restart
        )?;
        if self.failed_episodes.is_empty() {
            write!(f, "none")?;
        }
        for (i, (slot, e)) in self.failed_episodes.iter().enumerate() {
            if i > 0 {
                write!(f, ", ")?;
            }
            write!(
                f,
                "slot {slot} (task {} episode {} seed {})",
                e.task, e.index, e.seed
            )?;
        }
        write!(f, "{}", crate::tail(&self.stderr_tail))
    }
}

impl BridgeEnv {
    /// Kills and restarts worker `w` after `cause`; its episodes in flight fail. Errs once the
    /// worker has been restarted `max_restarts` times without completing `healthy_steps`
    /// steps after any of those restarts.
    pub(super) fn restart(
        &mut self,
        w: usize,
        op: &'static str,
        cause: LinkError,
        failed_now: &[usize],
    ) -> Result<(), EnvError> {
        let (mut status, mut tail) = match self.workers[w].link.take() {
            Some(mut l) => l.kill(),
            None => ("not running".into(), String::new()),
        };
        let mut cause = cause.to_string();
        let mut last = format!("{cause} during {op}");
        let mut failed = Vec::new();
        for &s in &self.workers[w].slots.clone() {
            let slot = &mut self.slots[s];
            if let Some(e) = slot.episode {
                if !slot.done && !slot.lost {
                    failed.push((s, e));
                    // Ended now if it was in the failing call, else at its next step.
                    if failed_now.contains(&s) {
                        slot.done = true;
                    } else {
                        slot.lost = true;
                    }
                }
            }
        }
        self.workers[w].healthy = 0;
        loop {
            if self.workers[w].restarts >= self.cfg.max_restarts {
                let restarts = self.workers[w].restarts;
                let e = EnvError::WorkerGaveUp {
                    env: self.def.spec.name.clone(),
                    worker: w,
                    restarts,
                    cause: format!(
                        "{last} ({status}); worker {w} hosts {}; it was given up \
                         on after {restarts} restart(s) without completing {} steps after any \
                         of them (suite.bridge.max_restarts, suite.bridge.healthy_steps)",
                        self.hosted(w),
                        self.cfg.healthy_steps
                    ),
                    stderr_tail: tail,
                };
                eprintln!("flowgate bridge: {e}");
                return Err(e);
            }
            self.workers[w].restarts += 1;
            let started = self.launch(w).and_then(|l| self.handshake(l));
            let incident = Incident {
                worker: w,
                op,
                cause: cause.clone(),
                status: status.clone(),
                stderr_tail: tail.clone(),
                failed_episodes: std::mem::take(&mut failed),
                restart: self.workers[w].restarts,
            };
            eprintln!("flowgate bridge: {}: {incident}", self.def.spec.name);
            self.incidents.push(incident);
            match started {
                Ok(link) => {
                    self.workers[w].link = Some(link);
                    return Ok(());
                }
                Err((c, t)) => {
                    cause = format!("restart failed: {c}");
                    last = cause.clone();
                    status = "did not start".into();
                    tail = t;
                }
            }
        }
    }

    /// The slots worker `w` hosts and their tasks, for messages.
    pub(super) fn hosted(&self, w: usize) -> String {
        let slots = &self.workers[w].slots;
        let mut tasks: Vec<&str> = Vec::new();
        for &s in slots {
            let t = self.def.spec.tasks[self.slots[s].task].name.as_str();
            if !tasks.contains(&t) {
                tasks.push(t);
            }
        }
        let slot_list: Vec<String> = slots.iter().map(|s| s.to_string()).collect();
        format!(
            "slot{} {} (task{} {})",
            if slots.len() == 1 { "" } else { "s" },
            slot_list.join(", "),
            if tasks.len() == 1 { "" } else { "s" },
            tasks.join(", "),
        )
    }

    /// Worker `w` completed a step request: after `healthy_steps` of them since its last
    /// restart, its restart count goes back to 0.
    pub(super) fn stepped_ok(&mut self, w: usize) {
        let wk = &mut self.workers[w];
        if wk.restarts > 0 {
            wk.healthy += 1;
            if wk.healthy >= self.cfg.healthy_steps {
                wk.restarts = 0;
                wk.healthy = 0;
            }
        }
    }
}
