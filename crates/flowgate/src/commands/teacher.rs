//! `teacher train|rollout`: a PPO teacher on an in-process environment and the dataset it
//! rolls out, for `pretrain --dataset` (docs/datasets.md).

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};

use super::run::ConfigArgs;

#[derive(Subcommand, Debug)]
pub enum TeacherCommand {
    /// PPO (CleanRL's recipe) until the documented target return or `teacher.max_steps`
    Train(TrainTeacherArgs),
    /// Record episodes of a teacher into a dataset file
    Rollout(RolloutArgs),
}

#[derive(Args, Debug)]
pub struct TrainTeacherArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// The teacher directory to write (`teacher.safetensors`, `teacher.json`).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Args, Debug)]
pub struct RolloutArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// A teacher directory written by `flowgate teacher train`.
    #[arg(long, value_name = "DIR")]
    pub teacher: PathBuf,
    /// The dataset file to write (flowgate's safetensors format).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Episodes to record (default `teacher.rollout_episodes`).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Seed of the recorded episodes' identities (default `teacher.rollout_seed`).
    #[arg(long)]
    pub seed: Option<u64>,
}

pub fn run(c: TeacherCommand) -> Result<()> {
    match c {
        TeacherCommand::Train(a) => {
            let cfg = a.config.resolve()?;
            let o = train::teacher::train(&cfg, &a.out, !a.quiet)?;
            println!(
                "teacher {}: {} after {} env steps ({} iterations, {:.1} s); evaluation over {} \
                 episodes: mean return {:.1} (SD {:.1}); target {:.0} ({})",
                a.out.display(),
                if o.reached {
                    "reached its target"
                } else {
                    "did NOT reach its target"
                },
                o.env_steps,
                o.iterations,
                o.seconds,
                o.eval_returns.len(),
                o.eval_mean,
                o.eval_sd,
                o.target_return,
                o.target_source
            );
            Ok(())
        }
        TeacherCommand::Rollout(a) => {
            let cfg = a.config.resolve()?;
            tch::set_num_threads(cfg.threads as i32);
            let suite = train::suites::build_suite(&cfg.suite)?;
            let episodes = a.episodes.unwrap_or(cfg.teacher.rollout_episodes);
            let seed = a.seed.unwrap_or(cfg.teacher.rollout_seed);
            let o = train::teacher::rollout(&a.teacher, suite.as_ref(), episodes, seed, &a.out)?;
            println!(
                "dataset {}: {} episodes, {} steps; return mean {:.1} (SD {:.1}, min {:.1}, max {:.1})",
                a.out.display(),
                o.episodes,
                o.steps,
                o.mean_return,
                o.sd_return,
                o.min_return,
                o.max_return
            );
            Ok(())
        }
    }
}

/// Mean return of a task's episodes in a scan, where recorded.
pub fn mean_return(t: &measure::scan::TaskOutcome) -> Option<f64> {
    let r: Vec<f64> = t.outcomes.iter().filter_map(|o| o.episode_return).collect();
    (!r.is_empty() && r.len() == t.outcomes.len()).then(|| r.iter().sum::<f64>() / r.len() as f64)
}
