//! `flowgate train`: PPO fine-tuning from a pretrained checkpoint, with logs, scans,
//! checkpoints and exact resume (paper §3.2; docs/training.md).
//!
//! [`Trainer::outer_iteration`] is the loop, in CleanRL's order: collect → GAE → arm update →
//! PPO update → record → checkpoint/scan. The parts: [`open`] starts or resumes a run, [`state`]
//! holds what a checkpoint saves, [`batch`] turns rollout buffers into the update batch,
//! [`record`] the iteration's log line, [`persist`] the scans and checkpoints.
//!
//! Iteration numbering: the weights after outer iterations 0..i−1 are "iteration i"; iteration 0
//! is the pretrained policy (the tare), and with `scan_every = 20` the canonical scans are at
//! 20, 40, …, and at the last iteration. A checkpoint is written at every scan iteration (and
//! every `checkpoint_every`).
//!
//! A checkpoint's manifest is the last thing written for it: the scan of its weights and the log
//! line of the iteration that produced them (for checkpoint 0: the tare) are on disk before it.
//! A resume starts from the newest checkpoint that verifies and has its scan and every log line
//! before it; with none, from the pretrained policy. So a run killed at any moment and resumed
//! ends bit-identical to one done in one go.

mod batch;
mod open;
mod persist;
mod progress;
mod record;
mod state;

use std::path::PathBuf;
use std::time::Instant;

use crate::agent::{Acting, Cond};
use crate::config::Config;
use crate::error::{Result, TrainError};
use crate::lock::DirLock;
use crate::ppo::{self, Batch, UpdateStats};
use crate::rollout::{BufferData, EpisodeStats};
use crate::stop::{Signal, StopSignal};
use explore::UpdateView;
use measure::log::{IterationLog, PhaseSeconds};
use measure::scan::ScanRecord;

pub use open::{open_pretrained, Pretrained};
pub use state::slot_tasks;

/// A training run in progress. It holds the run directory's lock as long as it lives.
pub struct Trainer {
    cfg: Config,
    run: PathBuf,
    _lock: DirLock,
    /// Checked before each iteration: a stop request ends the run at that safe point.
    stop: StopSignal,
    suite: Box<dyn envs::Suite>,
    state: state::TrainState,
    /// Every task's conditioning: the MLP's frozen instruction embeddings or SmolVLA's tokens.
    task_cond: Cond,
    progress: bool,
}

/// What a finished (or stopped) run reports.
pub struct TrainOutcome {
    pub iterations: u64,
    pub seconds: f64,
    pub last_scan: Option<ScanRecord>,
    /// The signal that stopped the run before its last iteration, if one did; the run then has a
    /// complete checkpoint of `iterations` to resume from.
    pub stopped: Option<Signal>,
}

/// What one outer iteration's update must have done, from the configuration alone: `ppo.epochs`
/// optimizer steps, each over `samples_per_iteration` samples (the paper's trainer asserts this
/// before the iteration closes; issue 15 item 3).
struct Geometry {
    optimizer_steps: usize,
    samples_per_step: usize,
}

/// The update's counted steps and samples against the expected geometry. An update that skipped
/// its steps for a non-finite loss is reported as such by the log, not as a mismatch.
fn check_geometry(expected: &Geometry, up: &UpdateStats) -> Result<()> {
    if up.nonfinite.is_some() {
        return Ok(());
    }
    let counted_steps = up.samples_per_step.len();
    if up.optimizer_steps != expected.optimizer_steps
        || counted_steps != expected.optimizer_steps
        || up
            .samples_per_step
            .iter()
            .any(|&n| n != expected.samples_per_step)
    {
        return Err(TrainError::Run {
            op: "ppo",
            reason: format!(
                "optimizer_steps_this_outer={} samples_per_step={:?}, but the configuration \
                 expects {} steps (ppo.epochs) of {} samples (samples_per_iteration)",
                up.optimizer_steps,
                up.samples_per_step,
                expected.optimizer_steps,
                expected.samples_per_step
            ),
        });
    }
    Ok(())
}

/// Whether the weights of iteration `it` get a scan: the tare (0), every `run.scan_every`, and
/// the last iteration.
fn scan_due(cfg: &Config, it: u64) -> bool {
    it.is_multiple_of(cfg.run.scan_every) || it == cfg.run.iterations
}

impl Trainer {
    /// One outer iteration; returns its record and the scan of the new weights, if one was due.
    fn outer_iteration(&mut self) -> Result<(IterationLog, Option<ScanRecord>)> {
        let it = self.state.iteration;
        let mut clock = Clock(Instant::now());
        // 1. Collect `rollout.accumulation` buffers of `rollout.steps` chunk steps on every slot.
        let (buffers, episodes) = self.collect(it)?;
        let rollout = clock.lap();
        // 2. GAE per buffer (advantages and returns), flattened into one update batch.
        let mode = self.state.model.geometry().logprob;
        let batch = batch::gae_batch(&buffers, &self.cfg.ppo, mode)?;
        // 3. The arm's own update (arm K: its novelty predictor and value ensemble).
        let features = batch::features(&buffers);
        let view = UpdateView {
            iteration: it,
            features: &features,
            returns: &batch.returns,
        };
        self.state.arm.update(view).map_err(|e| TrainError::Run {
            op: "arm update",
            reason: e.to_string(),
        })?;
        let arm_update = clock.lap();
        // 4. PPO: `ppo.epochs` optimizer steps, each over the whole batch.
        let up = self.ppo_update(&batch)?;
        let update = clock.lap();
        // 5. The record. The arm hears the mean σ its samples were collected with (the
        //    learned-noise warm-up takes its constant from it); its diagnostics, taken after
        //    that, belong to this iteration and are taken before the checkpoint stores the arm.
        let mut rec = record::iteration_log(record::Iteration {
            iteration: it,
            buffers: &buffers,
            batch: &batch,
            update: &up,
            episodes: &episodes,
            slot_tasks: &self.state.collector.slot_tasks,
            tasks: self.suite.spec().tasks.len(),
            arm: serde_json::Map::new(),
            seconds: PhaseSeconds {
                rollout,
                arm_update,
                update,
                ..PhaseSeconds::default()
            },
        });
        let arm = &mut self.state.arm;
        arm.applied_sigma(it, rec.sigma_mean)
            .map_err(|e| TrainError::Run {
                op: "arm warm-up",
                reason: e.to_string(),
            })?;
        rec.arm = arm.take_log();
        self.state.iteration += 1;
        // 6. The new weights' scan and checkpoint when due, with the record written between.
        let scan = self.persist(&mut rec)?;
        Ok((rec, scan))
    }

    /// Step 1: the iteration's rollout buffers and the episodes that ended during them.
    fn collect(&mut self, it: u64) -> Result<(Vec<BufferData>, EpisodeStats)> {
        let (r, p) = (&self.cfg.rollout, &self.cfg.ppo);
        let s = &mut self.state;
        let mut episodes = EpisodeStats::default();
        let buffers = (0..r.accumulation)
            .map(|_| {
                s.collector.collect(
                    &s.model,
                    &self.task_cond,
                    s.arm.as_mut(),
                    it,
                    r.steps,
                    p.gamma,
                    p.truncation_compensation,
                    &mut episodes,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        Ok((buffers, episodes))
    }

    /// Step 4, with its geometry checked against the configuration (not against the batch).
    fn ppo_update(&mut self, batch: &Batch) -> Result<UpdateStats> {
        let s = &mut self.state;
        let up = ppo::update(&s.model, &mut s.actor, &mut s.critic, batch, &self.cfg.ppo)?;
        let expected = Geometry {
            optimizer_steps: self.cfg.ppo.epochs,
            samples_per_step: self
                .cfg
                .samples_per_iteration(self.suite.spec().tasks.len()),
        };
        check_geometry(&expected, &up)?;
        Ok(up)
    }

    /// Runs outer iterations until `run.iterations`; returns what it did.
    pub fn run(&mut self) -> Result<TrainOutcome> {
        self.run_until(self.cfg.run.iterations)
    }

    /// Iterations completed so far.
    pub fn iteration(&self) -> u64 {
        self.state.iteration
    }

    /// Stops the run at the next safe point once `stop` is set (see [`StopSignal`]).
    pub fn stop_on(&mut self, stop: StopSignal) {
        self.stop = stop;
    }

    /// The run directory.
    pub fn run_dir(&self) -> &std::path::Path {
        &self.run
    }
}

/// Seconds since the last lap.
struct Clock(Instant);

impl Clock {
    fn lap(&mut self) -> f64 {
        let s = self.0.elapsed().as_secs_f64();
        self.0 = Instant::now();
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn update(steps: usize, samples: &[usize]) -> UpdateStats {
        UpdateStats {
            optimizer_steps: steps,
            samples_per_step: samples.to_vec(),
            ..UpdateStats::default()
        }
    }

    const PAPER: Geometry = Geometry {
        optimizer_steps: 2,
        samples_per_step: 2044,
    };

    #[test]
    fn batch_guard_passes_the_configured_geometry() {
        check_geometry(&PAPER, &update(2, &[2044, 2044])).unwrap();
    }

    #[test]
    fn batch_guard_stops_a_buffer_that_lost_a_slot() {
        // One slot of 4 × 73 chunk steps missing from the batch: the counts come from the
        // update itself, the expectation from the configuration, so the mismatch shows.
        let e = check_geometry(&PAPER, &update(2, &[2044 - 73, 2044 - 73])).unwrap_err();
        let m = e.to_string();
        assert!(m.contains("samples_per_step=[1971, 1971]"), "{m}");
        assert!(
            m.contains("expects 2 steps (ppo.epochs) of 2044 samples"),
            "{m}"
        );
    }

    #[test]
    fn batch_guard_stops_a_missing_optimizer_step() {
        assert!(check_geometry(&PAPER, &update(1, &[2044])).is_err());
        assert!(check_geometry(&PAPER, &update(2, &[2044])).is_err());
    }

    #[test]
    fn batch_guard_reports_a_non_finite_epoch_as_such_not_as_a_mismatch() {
        let mut up = update(1, &[2044]);
        up.nonfinite = Some("epoch 1: gradient norm actor NaN, critic 0.3".into());
        check_geometry(&PAPER, &up).unwrap();
    }
}
