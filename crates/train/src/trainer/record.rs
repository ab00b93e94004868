//! The iteration record: one [`IterationLog`] line of `log.jsonl` per outer iteration, and the
//! log file's reading and writing on the trainer's side.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::Write;
use std::path::Path;

use measure::log::{parse_line, IterationLog, PhaseSeconds, LOG_FILE};
use tch::Tensor;

use crate::error::{Result, TrainError};
use crate::ppo::{Batch, UpdateStats};
use crate::rollout::{BufferData, EpisodeStats};

/// What one outer iteration did, as its record needs it.
pub struct Iteration<'a> {
    pub iteration: u64,
    pub buffers: &'a [BufferData],
    pub batch: &'a Batch,
    pub update: &'a UpdateStats,
    pub episodes: &'a EpisodeStats,
    /// Task of each env slot.
    pub slot_tasks: &'a [usize],
    pub tasks: usize,
    /// The arm's diagnostics of the iteration.
    pub arm: serde_json::Map<String, serde_json::Value>,
    pub seconds: PhaseSeconds,
}

/// The record of one iteration.
pub fn iteration_log(it: Iteration) -> IterationLog {
    let up = it.update;
    let st = it.episodes;
    let samples = it.batch.len() as usize;
    let sigma = applied_sigma(it.buffers, it.slot_tasks, it.tasks);
    let (ret_var, resid_var) = tch::no_grad(|| {
        let r = &it.batch.returns;
        (
            r.var(true).double_value(&[]),
            (r - &it.batch.old_value).var(true).double_value(&[]),
        )
    });
    let reward_sum: f64 = it
        .buffers
        .iter()
        .flat_map(|b| b.rewards.iter().flatten())
        .map(|&r| r as f64)
        .sum();
    IterationLog {
        iteration: it.iteration,
        sigma_mean: sigma.mean,
        sigma_per_task: sigma.per_task,
        sigma_per_slot: sigma.per_slot,
        sigma_hist: sigma.hist,
        samples,
        optimizer_steps: up.optimizer_steps,
        expected_optimizer_steps: up.expected_optimizer_steps,
        samples_per_step: up.samples_per_step.first().copied().unwrap_or(0),
        policy_loss: up.policy_loss,
        value_loss: up.value_loss,
        approx_kl: up.approx_kl_per_epoch.last().copied().unwrap_or(0.0),
        approx_kl_per_epoch: up.approx_kl_per_epoch.clone(),
        clip_frac: up.clip_frac_per_epoch.last().copied().unwrap_or(0.0),
        clip_frac_per_epoch: up.clip_frac_per_epoch.clone(),
        ratio_first: up.ratio_first_mean,
        ratio_first_max_dev: up.ratio_first_max_dev,
        rollout_logprob_max_dev: up.rollout_logprob_max_dev,
        explained_variance: if ret_var > 0.0 {
            1.0 - resid_var / ret_var
        } else {
            f64::NAN
        },
        actor_grad_norm: up.actor_grad_norm.clone(),
        critic_grad_norm: up.critic_grad_norm.clone(),
        nonfinite: up.nonfinite.clone(),
        episodes_finished: st.finished,
        episodes_truncated: st.truncated,
        episodes_failed: st.failed,
        episodes_env_terminal: st.env_terminal,
        train_success_rate: if st.finished > 0 {
            st.successes as f64 / st.finished as f64
        } else {
            f64::NAN
        },
        episodes_per_task: st.per_task_finished.clone(),
        successes_per_task: st.per_task_successes.clone(),
        mean_reward: reward_sum / samples as f64,
        arm: it.arm,
        seconds: it.seconds,
    }
}

/// σ of one iteration as applied, per slot and, only after the fact from the slot binding,
/// per task (the arm never sees tasks).
struct AppliedSigma {
    mean: f64,
    per_slot: Vec<f64>,
    per_task: Vec<f64>,
    hist: BTreeMap<String, f64>,
}

fn applied_sigma(buffers: &[BufferData], slot_tasks: &[usize], tasks: usize) -> AppliedSigma {
    let per_row = buffers[0].sigma_steps[0].size()[1] as usize;
    let applied: Vec<f32> = buffers
        .iter()
        .flat_map(|b| b.sigma_steps.iter().flat_map(floats))
        .collect();
    let (mean, per_slot, hist) = sigma_summary(&applied, per_row, slot_tasks.len());
    let mut per_task = vec![0f64; tasks];
    let mut per_task_n = vec![0f64; tasks];
    for (slot, &t) in slot_tasks.iter().enumerate() {
        per_task[t] += per_slot[slot];
        per_task_n[t] += 1.0;
    }
    per_task
        .iter_mut()
        .zip(&per_task_n)
        .for_each(|(x, n)| *x /= n.max(1.0));
    AppliedSigma {
        mean,
        per_slot,
        per_task,
        hist,
    }
}

fn floats(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.contiguous().view([-1])).expect("σ is f32")
}

/// σ statistics of one iteration from the σ applied at each sample's stochastic denoising
/// steps: `values` holds `per_row` values per sample, samples in (buffer, step, slot) order over
/// `slots` slots. Returns the mean over all applied values, the mean per slot, and the histogram
/// (values rounded to 0.01 → samples, each sample's `per_row` values counting 1/`per_row` each,
/// so a sample whose σ is constant over its steps — arms F and K — counts 1 in its bin).
pub(crate) fn sigma_summary(
    values: &[f32],
    per_row: usize,
    slots: usize,
) -> (f64, Vec<f64>, BTreeMap<String, f64>) {
    let per_row = per_row.max(1);
    let rows = values.len() / per_row;
    let mut per_slot = vec![0f64; slots];
    let mut sum = 0f64;
    // Counted by bit pattern, then binned once per distinct value (arm R's per-element σ gives
    // K·C·D values per sample).
    let mut by_bits: HashMap<u32, usize> = HashMap::new();
    for (r, row) in values.chunks(per_row).enumerate() {
        // The row's mean, exactly its value when σ is constant over its steps.
        let v0 = row[0] as f64;
        let m = v0 + row.iter().map(|&v| v as f64 - v0).sum::<f64>() / per_row as f64;
        per_slot[r % slots] += m;
        sum += m;
        for &v in row {
            *by_bits.entry(v.to_bits()).or_insert(0) += 1;
        }
    }
    let mut pairs: BTreeMap<String, usize> = BTreeMap::new();
    for (bits, c) in by_bits {
        *pairs
            .entry(format!("{:.2}", f32::from_bits(bits)))
            .or_insert(0) += c;
    }
    let steps = (rows / slots.max(1)).max(1) as f64;
    per_slot.iter_mut().for_each(|x| *x /= steps);
    let hist = pairs
        .into_iter()
        .map(|(k, c)| (k, c as f64 / per_row as f64))
        .collect();
    (sum / rows.max(1) as f64, per_slot, hist)
}

/// Appends one record to `log.jsonl` (a single write, then fsync).
pub fn append(run: &Path, rec: &IterationLog) -> Result<()> {
    let path = run.join(LOG_FILE);
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(TrainError::io(&path))?;
    f.write_all(rec.to_line().as_bytes())
        .map_err(TrainError::io(&path))?;
    f.sync_data().map_err(TrainError::io(&path))?;
    Ok(())
}

/// Keeps the log lines of iterations before `iteration` (and drops a torn last line).
pub fn truncate(run: &Path, iteration: u64) -> Result<()> {
    let path = run.join(LOG_FILE);
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(());
    };
    let mut kept = String::new();
    for line in text.lines() {
        if parse_line(line).is_ok_and(|r| r.iteration < iteration) {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    ckpt::atomic_write(&path, kept.as_bytes())?;
    Ok(())
}

/// The iterations `log.jsonl` holds a well-formed line for.
pub fn logged(run: &Path) -> BTreeSet<u64> {
    measure::log::read_wellformed(run)
        .into_iter()
        .map(|r| r.iteration)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigma_summary_counts_constant_rows_once_and_spreads_varying_rows() {
        // Two slots, two steps, three stochastic denoising steps per sample. Rows 0–2 hold a
        // constant σ (arms F/K); row 3 varies over its steps (arm R).
        let values = [
            0.25, 0.25, 0.25, // step 0, slot 0
            0.5, 0.5, 0.5, // step 0, slot 1
            0.25, 0.25, 0.25, // step 1, slot 0
            0.1, 0.5, 0.9, // step 1, slot 1
        ];
        let (mean, per_slot, hist) = sigma_summary(&values, 3, 2);
        assert_eq!(per_slot[0], 0.25);
        assert!((per_slot[1] - 0.5).abs() < 1e-7, "{per_slot:?}");
        assert!((mean - 0.375).abs() < 1e-7, "{mean}");
        assert_eq!(hist["0.25"], 2.0);
        assert_eq!(hist["0.50"], 1.0 + 1.0 / 3.0);
        assert_eq!(hist["0.10"], 1.0 / 3.0);
        assert_eq!(hist["0.90"], 1.0 / 3.0);
        assert_eq!(hist.len(), 4);
    }

    #[test]
    fn sigma_summary_of_constant_rows_equals_the_per_row_levels() {
        // σ constant per row: the numbers are those of the rows' σ, whatever the step count.
        let rows = [0.3f32, 0.7, 0.3, 0.3, 0.1, 0.7];
        let per_row: Vec<f32> = rows.iter().flat_map(|&r| [r; 10]).collect();
        let (m1, s1, h1) = sigma_summary(&rows, 1, 2);
        let (m10, s10, h10) = sigma_summary(&per_row, 10, 2);
        assert_eq!(m1, m10);
        assert_eq!(s1, s10);
        assert_eq!(h1, h10);
        assert_eq!(h1["0.30"], 3.0);
        let old_mean = rows.iter().map(|&x| x as f64).sum::<f64>() / rows.len() as f64;
        assert_eq!(m1, old_mean);
    }
}
