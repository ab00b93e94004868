//! Running iterations with progress: a bar (or plain lines when quiet) showing σ̄, the training
//! success rate, the update's geometry and every scan's total.

use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

use super::{TrainOutcome, Trainer};
use crate::error::Result;

impl Trainer {
    /// Runs outer iterations until `stop` (at most `run.iterations`).
    pub fn run_until(&mut self, stop: u64) -> Result<TrainOutcome> {
        let start = Instant::now();
        let total = stop.min(self.cfg.run.iterations);
        let bar = if self.progress {
            ProgressBar::new(self.cfg.run.iterations)
        } else {
            ProgressBar::hidden()
        };
        bar.set_style(
            ProgressStyle::with_template(
                "train {bar:30} {pos}/{len} iterations  {msg}  [{elapsed}<{eta}]",
            )
            .expect("template"),
        );
        bar.set_position(self.state.iteration);
        // indicatif draws nothing, println included, when stderr is not a terminal (`train >
        // log`): the lines then go to stdout as in quiet mode.
        let drawn = self.progress && !bar.is_hidden();
        let say = |m: &str| {
            if drawn {
                bar.println(m);
            } else {
                println!("{m}");
            }
        };
        let mut last_scan = None;
        let mut stopped = None;
        while self.state.iteration < total {
            // The safe point: between iterations, everything of the last one is on disk.
            if let Some(sig) = self.stop.requested() {
                bar.finish_and_clear();
                self.checkpoint_for_stop()?;
                stopped = Some(sig);
                break;
            }
            let (rec, scan) = self.outer_iteration()?;
            say(&format!(
                "optimizer_steps_this_outer={} (expected {}) samples_per_step={}",
                rec.optimizer_steps, rec.expected_optimizer_steps, rec.samples_per_step
            ));
            bar.set_message(format!(
                "σ̄ {:.3} train success {:.2}",
                rec.sigma_mean, rec.train_success_rate
            ));
            bar.inc(1);
            if let Some(s) = scan {
                let (k, n) = s
                    .tasks
                    .iter()
                    .fold((0, 0), |(k, n), t| (k + t.successes, n + t.episodes));
                say(&format!(
                    "scan at iteration {}: {k}/{n} = {:.3}",
                    s.iteration,
                    k as f64 / n.max(1) as f64
                ));
                last_scan = Some(s);
            }
        }
        bar.finish_and_clear();
        Ok(TrainOutcome {
            iterations: self.state.iteration,
            seconds: start.elapsed().as_secs_f64(),
            last_scan,
            stopped,
        })
    }
}
