//! An episode the worker reported failed ([`FLAG_FAILED`](crate::bridge::protocol::FLAG_FAILED):
//! its simulator failed under it, e.g. MuJoCo's solver diverged and MuJoCo reset its own data):
//! the step already ended it as a terminal non-success (deterministic, so an outcome and not a
//! fault of the run: scans holding it stay complete); here it is told on stderr and recorded,
//! with the reason the worker wrote to its stderr before the reply.

use std::time::Duration;

use super::BridgeEnv;
use crate::EpisodeId;

/// How long the bridge waits for the worker's stderr line with the reason (written before the
/// reply, but read by another thread).
const REASON_WAIT: Duration = Duration::from_secs(2);

/// One episode a worker reported failed.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    pub slot: usize,
    pub worker: usize,
    pub episode: EpisodeId,
    /// The worker's reason (its failed-episode stderr line), when it wrote one.
    pub reason: Option<String>,
}

impl BridgeEnv {
    /// Records and prints the failure the last step of `slot` reported.
    pub(super) fn record_failure(&mut self, slot: usize) {
        let s = &self.slots[slot];
        let (worker, local) = (s.worker, s.local);
        let episode = s.episode.expect("a stepped slot was reset");
        let reason = self.workers[worker]
            .link
            .as_ref()
            .and_then(|l| l.take_failure(local, REASON_WAIT));
        eprintln!(
            "flowgate bridge: {} slot {slot}: episode (task {}, index {}, seed {}) ends \
             unsuccessfully in a terminal state (its simulator failed; the same episode fails \
             alike on every run), its worker reports: {}",
            self.env_name(slot),
            episode.task,
            episode.index,
            episode.seed,
            reason
                .as_deref()
                .unwrap_or("the episode cannot go on (no reason on its stderr)")
        );
        self.failures.push(Failure {
            slot,
            worker,
            episode,
            reason,
        });
    }
}
