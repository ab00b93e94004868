//! Stopping at a safe point on SIGTERM or SIGINT.
//!
//! [`StopSignal::install`] records the first SIGTERM or SIGINT for the work to see at its next
//! safe point (the trainer: after the iteration in flight, see docs/training.md); a second one
//! ends the process at once, with exit status 128 + the signal. A Slurm job at its time limit
//! gets SIGTERM first and SIGKILL later; docs/campaigns.md says how `--signal` gives a run the
//! time to stop cleanly.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use signal_hook::consts::{SIGINT, SIGTERM};

/// Whether a stop was asked for, and by which signal.
#[derive(Debug, Clone, Default)]
pub struct StopSignal {
    any: Arc<AtomicBool>,
    term: Arc<AtomicBool>,
}

impl StopSignal {
    /// Never set: for callers that install no handlers.
    pub fn never() -> StopSignal {
        StopSignal::default()
    }

    /// Installs the handlers of SIGTERM and SIGINT for this process.
    pub fn install() -> std::io::Result<StopSignal> {
        let s = StopSignal::default();
        for sig in [SIGTERM, SIGINT] {
            // Registered first, so that it sees the flag as the previous signal left it: the
            // second signal ends the process before anything else runs.
            signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, s.any.clone())?;
            signal_hook::flag::register(sig, s.any.clone())?;
        }
        signal_hook::flag::register(SIGTERM, s.term.clone())?;
        Ok(s)
    }

    /// The signal that asked to stop, if one did.
    pub fn requested(&self) -> Option<Signal> {
        if !self.any.load(Ordering::SeqCst) {
            None
        } else if self.term.load(Ordering::SeqCst) {
            Some(Signal::Term)
        } else {
            Some(Signal::Int)
        }
    }
}

/// The two stop signals.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    Term,
    Int,
}

impl Signal {
    pub fn name(self) -> &'static str {
        match self {
            Signal::Term => "SIGTERM",
            Signal::Int => "SIGINT",
        }
    }

    /// The conventional exit status of a process stopped by this signal (128 + its number).
    pub fn exit_code(self) -> i32 {
        128 + match self {
            Signal::Term => SIGTERM,
            Signal::Int => SIGINT,
        }
    }
}
