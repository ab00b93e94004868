//! Data collection over N env slots (paper §3.2): one sample per slot and chunk step.
//!
//! One sample from the environment to the loss:
//! 1. [`Collector::collect`] reads slot i's observation o_t and draws its chain's standard
//!    normals from the run's rollout stream;
//! 2. the arm's σ for this step (computed from step t−1, or σ0 at the buffer's first step)
//!    drives the policy's `ChunkPolicy::sample` (the MLP's over state and instruction, SmolVLA's
//!    over state, camera frames and instruction tokens), which returns the chain, its log-density, the critic value and
//!    the controller features;
//! 3. the arm observes the features and values and returns σ for step t+1;
//! 4. the first H actions of the chunk run open loop ([`crate::chunk::execute`], shared with the
//!    scans); their rewards sum to r_t, and a time-limit truncation adds γ·V(final observation)
//!    (truncation compensation);
//! 5. the sample is stored as is (chain and σ included) in [`BufferData`]; `ppo::gae` turns r and
//!    V into advantages and returns; `ppo::update` replays the chain through
//!    `ChunkPolicy::evaluate` under the same σ for the ratio of the clipped surrogate and the value
//!    loss.
//!
//! Episodes run across buffers and iterations: a slot is reset only when its episode ends. To
//! resume a run exactly, each slot's current episode is kept as its identity plus the actions
//! taken since its reset, and replayed on resume.

use envs::{EpisodeId, StepOut, Suite, VecEnv};
use explore::{Arm, StepView};
use policy::{LogProbMode, Sample, Sigma};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use crate::agent::{self, Acting, Cond, ObsRows};
use crate::chunk::{self, ChunkLayout, Executed};
use crate::error::{Result, TrainError};
use crate::rng;

/// A slot's current episode: its identity and the actions executed since its reset.
#[derive(Debug, Clone, PartialEq)]
pub struct SlotTrack {
    pub episode: EpisodeId,
    pub actions: Vec<f32>,
}

/// One rollout buffer, `[T]` steps of `[N]` slots.
pub struct BufferData {
    /// `[N, S]` state of each step.
    pub obs: Vec<Tensor>,
    /// `[N, image_bytes]` u8 camera frames of each step (empty for a state-only policy): the
    /// update replays the chains on exactly what the sampler saw.
    pub images: Vec<Tensor>,
    /// Each slot's task conditioning (instruction embeddings or token ids), the same every step.
    pub slot_cond: Cond,
    /// The cameras `images` hold, in order.
    pub cameras: Vec<envs::CameraSpec>,
    pub chain: Vec<Tensor>,
    /// σ of each step's rows as the arm gave it (the update replays the chains under it).
    pub sigma: Vec<Sigma>,
    /// `[N, S]` σ applied at each row's stochastic denoising steps (S = K in `joint` mode, 1 in
    /// `single` mode; times C·D under arm R, whose std is per element): constant per row for
    /// arms F/K, per step and element for arm R.
    pub sigma_steps: Vec<Tensor>,
    pub stoch_step: Vec<Tensor>,
    pub logprob: Vec<Tensor>,
    pub value: Vec<Tensor>,
    pub features: Vec<Tensor>,
    pub rewards: Vec<Vec<f32>>,
    /// The episode ended on this step, for whatever reason (no bootstrap past it).
    pub dones: Vec<Vec<bool>>,
    /// The episode ended on this step at its time limit (see [`time_limit_truncations`]): the
    /// steps truncation compensation applies to.
    pub truncated: Vec<Vec<bool>>,
    /// V at the observation after the buffer's last step, per slot.
    pub last_values: Vec<f32>,
}

impl BufferData {
    fn with_capacity(steps: usize, slot_cond: Cond, cameras: Vec<envs::CameraSpec>) -> BufferData {
        BufferData {
            obs: Vec::with_capacity(steps),
            images: Vec::with_capacity(steps),
            slot_cond,
            cameras,
            chain: Vec::with_capacity(steps),
            sigma: Vec::with_capacity(steps),
            sigma_steps: Vec::with_capacity(steps),
            stoch_step: Vec::with_capacity(steps),
            logprob: Vec::with_capacity(steps),
            value: Vec::with_capacity(steps),
            features: Vec::with_capacity(steps),
            rewards: Vec::with_capacity(steps),
            dones: Vec::with_capacity(steps),
            truncated: Vec::with_capacity(steps),
            last_values: Vec::new(),
        }
    }
}

/// Counts of the episodes that ended during collection.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct EpisodeStats {
    pub finished: usize,
    pub successes: usize,
    /// Episodes that ended at their time limit (not a failed worker, not the env's own terminal
    /// state).
    pub truncated: usize,
    /// Episodes whose worker failed.
    pub failed: usize,
    /// Episodes the env itself ended in a terminal state that is not a success.
    pub env_terminal: usize,
    pub per_task_finished: Vec<usize>,
    pub per_task_successes: Vec<usize>,
}

impl EpisodeStats {
    /// Counts one ended episode of `task`.
    fn count(&mut self, task: usize, o: &StepOut) {
        self.finished += 1;
        self.per_task_finished[task] += 1;
        if o.success() {
            self.successes += 1;
            self.per_task_successes[task] += 1;
        }
        if o.failed {
            self.failed += 1;
        } else if o.env_terminal {
            self.env_terminal += 1;
        } else if o.truncated {
            self.truncated += 1;
        }
    }
}

/// What every step of one [`Collector::collect`] call reads.
struct Pass<'a> {
    model: &'a dyn Acting,
    /// Each slot's task conditioning.
    slot_cond: Cond,
    /// The suite's cameras (what the sampler is given).
    cameras: Vec<envs::CameraSpec>,
    layout: ChunkLayout,
    logprob: LogProbMode,
    gamma: f64,
    truncation_compensation: bool,
}

pub struct Collector {
    pub env: Box<dyn VecEnv>,
    pub slot_tasks: Vec<usize>,
    pub tracks: Vec<SlotTrack>,
    /// Next training-episode index per task.
    pub next_episode: Vec<u64>,
    /// Seed of the training episodes' identities.
    pub episode_seed: u64,
    /// The rollout noise stream.
    pub rng: ChaCha8Rng,
}

/// Draws the noise of `n` chains (and stochastic steps in `single` mode) and samples them at
/// `sigma`; returns the sample and each row's stochastic step (zeros in `joint` mode).
pub fn sample_rows(
    model: &dyn Acting,
    rows: &ObsRows,
    cameras: &[envs::CameraSpec],
    sigma: &Sigma,
    rng: &mut ChaCha8Rng,
) -> Result<(Sample, Tensor)> {
    let c = model.geometry();
    let n = rows.state.size()[0];
    let noise = rng::normal_tensor(rng, &c.chain_shape(n));
    let steps: Vec<i64> = match c.logprob {
        LogProbMode::Single => (0..n)
            .map(|_| rng.random_range(0..c.denoise_steps as i64))
            .collect(),
        LogProbMode::Joint => vec![0; n as usize],
    };
    let steps = Tensor::from_slice(&steps);
    if let Some(rows) = sigma.levels() {
        if rows.size() != [n] {
            return Err(TrainError::Run {
                op: "rollout",
                reason: format!("arm gave σ of shape {:?} for {n} rows", rows.size()),
            });
        }
    }
    let stoch = (c.logprob == LogProbMode::Single).then_some(&steps);
    let obs = agent::observation(rows, cameras);
    let sample = tch::no_grad(|| model.chunk().sample(&obs, sigma, &noise, stoch))?;
    Ok((sample, steps))
}

/// The slots whose episode ended at its time limit on this step: truncated, and neither a failed
/// worker nor the env's own terminal state. Truncation compensation applies to these only.
pub fn time_limit_truncations(ended: &[Option<StepOut>]) -> Vec<usize> {
    ended
        .iter()
        .enumerate()
        .filter(|(_, o)| o.is_some_and(|o| o.truncated && !o.failed && !o.env_terminal))
        .map(|(s, _)| s)
        .collect()
}

/// Truncation compensation: `r_t += γ·V(final observation)` on each slot of `slots`, with
/// `final_values[j]` the value at slot `slots[j]`'s final observation.
pub fn compensate_truncations(
    reward: &mut [f32],
    slots: &[usize],
    final_values: &[f32],
    gamma: f64,
) {
    assert_eq!(
        slots.len(),
        final_values.len(),
        "one value per truncated slot"
    );
    for (&s, &v) in slots.iter().zip(final_values) {
        reward[s] += (gamma * v as f64) as f32;
    }
}

/// `[N, S]` σ applied at each row's stochastic steps, from the sampler's σ (zero at
/// deterministic steps): all K steps in `joint` mode, the row's `stoch_step` in `single` mode.
/// Per-row levels (`[N, K]`, arms F/K) give one value per step; arm R's per-element std
/// (`[N, K, C, D]`) gives the C·D values of each step.
fn applied_sigma(sigma: &Tensor, mode: LogProbMode, stoch: &Tensor) -> Tensor {
    let s = sigma.to_kind(Kind::Float);
    let n = s.size()[0];
    match mode {
        LogProbMode::Joint => s.reshape([n, -1]),
        LogProbMode::Single => {
            // The index `[N, 1, …]`, expanded over the elements of a per-element σ.
            let mut shape = s.size();
            shape[1] = 1;
            let mut one = vec![1i64; shape.len()];
            one[0] = n;
            let idx = stoch
                .to_kind(Kind::Int64)
                .view(one.as_slice())
                .expand(shape.as_slice(), false);
            s.gather(1, &idx, false).reshape([n, -1])
        }
    }
}

impl Collector {
    /// A fresh collector: every slot starts its first training episode.
    pub fn new(
        suite: &dyn Suite,
        slot_tasks: Vec<usize>,
        episode_seed: u64,
        rng: ChaCha8Rng,
    ) -> Result<Self> {
        let tasks = suite.spec().tasks.len();
        let mut env = suite.make(&slot_tasks)?;
        let mut next_episode = vec![0u64; tasks];
        let mut tracks = Vec::with_capacity(slot_tasks.len());
        for (slot, &task) in slot_tasks.iter().enumerate() {
            let episode = EpisodeId {
                task,
                index: next_episode[task],
                seed: episode_seed,
            };
            next_episode[task] += 1;
            env.reset(slot, episode)?;
            tracks.push(SlotTrack {
                episode,
                actions: Vec::new(),
            });
        }
        Ok(Collector {
            env,
            slot_tasks,
            tracks,
            next_episode,
            episode_seed,
            rng,
        })
    }

    /// Rebuilds a collector from saved tracks by resetting each slot and replaying its actions.
    pub fn restore(
        suite: &dyn Suite,
        slot_tasks: Vec<usize>,
        tracks: Vec<SlotTrack>,
        next_episode: Vec<u64>,
        episode_seed: u64,
        rng: ChaCha8Rng,
    ) -> Result<Self> {
        let ad = suite.spec().act_dim;
        let mut env = suite.make(&slot_tasks)?;
        let mut out = [StepOut::default()];
        for (slot, tr) in tracks.iter().enumerate() {
            env.reset(slot, tr.episode)?;
            for a in tr.actions.chunks(ad) {
                env.step(&[slot], a, &mut out)?;
                if out[0].done() {
                    return Err(TrainError::Run {
                        op: "resume",
                        reason: format!(
                            "replaying slot {slot}'s episode ended it early: the env is not \
                             deterministic"
                        ),
                    });
                }
            }
        }
        Ok(Collector {
            env,
            slot_tasks,
            tracks,
            next_episode,
            episode_seed,
            rng,
        })
    }

    /// Every slot's observation (frames only for a policy that reads them).
    fn observe_all(&self, model: &dyn Acting, slot_cond: &Cond) -> Result<ObsRows> {
        let slots: Vec<usize> = (0..self.slot_tasks.len()).collect();
        let (state, images) = agent::observe(self.env.as_ref(), &slots, model.needs_images())?;
        Ok(ObsRows {
            state,
            images,
            cond: slot_cond.narrow(0, slots.len() as i64),
        })
    }

    /// Collects one rollout buffer of `steps` chunk steps.
    // Eight arguments: the loop's inputs are the model, the arm, and the three numbers of the
    // rollout and PPO sections it reads; a struct for them would only rename them.
    #[allow(clippy::too_many_arguments)]
    pub fn collect(
        &mut self,
        model: &dyn Acting,
        task_cond: &Cond,
        arm: &mut dyn Arm,
        iteration: u64,
        steps: usize,
        gamma: f64,
        truncation_compensation: bool,
        stats: &mut EpisodeStats,
    ) -> Result<BufferData> {
        let spec = self.env.spec().clone();
        let n = self.slot_tasks.len();
        let idx: Vec<i64> = self.slot_tasks.iter().map(|&t| t as i64).collect();
        let slot_cond = task_cond.select(&Tensor::from_slice(&idx));
        if stats.per_task_finished.is_empty() {
            stats.per_task_finished = vec![0; spec.tasks.len()];
            stats.per_task_successes = vec![0; spec.tasks.len()];
        }
        let geometry = model.geometry();
        let buffer_cameras = if model.needs_images() {
            spec.cameras.clone()
        } else {
            Vec::new()
        };
        let mut buf =
            BufferData::with_capacity(steps, slot_cond.narrow(0, n as i64), buffer_cameras);
        let pass = Pass {
            model,
            slot_cond,
            cameras: spec.cameras,
            layout: ChunkLayout::of_geometry(&geometry, spec.act_dim),
            logprob: geometry.logprob,
            gamma,
            truncation_compensation,
        };
        let mut sigma = arm.begin_buffer(iteration, n);
        for _t in 0..steps {
            sigma = self.collect_step(&pass, arm, sigma, stats, &mut buf)?;
        }
        // Bootstrap: V at the observation after the last step.
        let obs = self.observe_all(model, &pass.slot_cond)?;
        let (last, _) = sample_rows(model, &obs, &pass.cameras, &sigma, &mut self.rng)?;
        buf.last_values = Vec::<f32>::try_from(&last.value).expect("f32 values");
        Ok(buf)
    }

    /// One chunk step of every slot at `sigma` (steps 1–5 of the module doc), stored in `buf`;
    /// returns the arm's σ for the next step.
    fn collect_step(
        &mut self,
        pass: &Pass,
        arm: &mut dyn Arm,
        sigma: Sigma,
        stats: &mut EpisodeStats,
        buf: &mut BufferData,
    ) -> Result<Sigma> {
        let model = pass.model;
        let obs = self.observe_all(model, &pass.slot_cond)?;
        let (sample, stoch) = sample_rows(model, &obs, &pass.cameras, &sigma, &mut self.rng)?;
        let next_sigma = arm
            .observe(StepView {
                features: &sample.features,
                values: &sample.value,
            })
            .map_err(|e| TrainError::Run {
                op: "arm",
                reason: e.to_string(),
            })?;
        let action = model.actions(&sample)?;
        let slots: Vec<usize> = (0..self.slot_tasks.len()).collect();
        let tracks = &mut self.tracks;
        let ran = chunk::execute(self.env.as_mut(), &slots, &action, pass.layout, |s, a| {
            tracks[s].actions.extend_from_slice(a)
        })?;
        let (reward, trunc) = self.chunk_rewards(pass, &sigma, &ran)?;
        let done = self.end_episodes(&ran.ended, stats)?;
        buf.sigma_steps
            .push(applied_sigma(&sample.sigma, pass.logprob, &stoch));
        buf.obs.push(obs.state);
        buf.images.extend(obs.images);
        buf.chain.push(sample.chain);
        buf.sigma.push(sigma);
        buf.stoch_step.push(stoch);
        buf.logprob.push(sample.logprob);
        buf.value.push(sample.value);
        buf.features.push(sample.features);
        buf.rewards.push(reward);
        buf.dones.push(done);
        buf.truncated.push(trunc);
        Ok(next_sigma)
    }

    /// r_t of each slot, and which slots were truncated at their time limit.
    fn chunk_rewards(
        &mut self,
        pass: &Pass,
        sigma: &Sigma,
        ran: &Executed,
    ) -> Result<(Vec<f32>, Vec<bool>)> {
        // r_t: the executed steps' rewards summed in f32, step by step.
        let mut reward: Vec<f32> = ran
            .rewards
            .iter()
            .map(|r| r.iter().fold(0f32, |sum, &x| sum + x as f32))
            .collect();
        // Truncation compensation: r_t += γ·V(final observation) at a time-limit truncation
        // (not when a worker died, nor at the env's own terminal state).
        let truncated = time_limit_truncations(&ran.ended);
        if pass.truncation_compensation && !truncated.is_empty() {
            let fv = self.final_values(pass.model, &pass.slot_cond, sigma, &truncated)?;
            compensate_truncations(&mut reward, &truncated, &fv, pass.gamma);
        }
        let mut trunc = vec![false; reward.len()];
        for &s in &truncated {
            trunc[s] = true;
        }
        Ok((reward, trunc))
    }

    /// V at the final observation of each slot of `truncated` (before their reset), sampled at
    /// their σ from the rollout stream.
    fn final_values(
        &mut self,
        model: &dyn Acting,
        slot_cond: &Cond,
        sigma: &Sigma,
        truncated: &[usize],
    ) -> Result<Vec<f32>> {
        let rows = Tensor::from_slice(&truncated.iter().map(|&s| s as i64).collect::<Vec<_>>());
        let final_obs = self.observe_all(model, slot_cond)?.select(&rows);
        let cameras = self.env.spec().cameras.clone();
        let (fs, _) = sample_rows(
            model,
            &final_obs,
            &cameras,
            &sigma.rows(&rows),
            &mut self.rng,
        )?;
        Ok(Vec::<f32>::try_from(&fs.value).expect("f32 values"))
    }

    /// Counts the episodes that ended and starts each slot's next one; returns the done flags.
    fn end_episodes(
        &mut self,
        ended: &[Option<StepOut>],
        stats: &mut EpisodeStats,
    ) -> Result<Vec<bool>> {
        let mut done = vec![false; ended.len()];
        for (s, o) in ended.iter().enumerate() {
            let Some(o) = o else { continue };
            done[s] = true;
            let task = self.slot_tasks[s];
            stats.count(task, o);
            let episode = EpisodeId {
                task,
                index: self.next_episode[task],
                seed: self.episode_seed,
            };
            self.next_episode[task] += 1;
            self.env.reset(s, episode)?;
            self.tracks[s] = SlotTrack {
                episode,
                actions: Vec::new(),
            };
        }
        Ok(done)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn out(truncated: bool, terminated: bool, failed: bool, env_terminal: bool) -> StepOut {
        StepOut {
            reward: 0.0,
            terminated,
            truncated,
            failed,
            env_terminal,
        }
    }

    #[test]
    fn applied_sigma_keeps_each_rows_stochastic_steps_per_step_or_per_element() {
        // Two rows, K = 3; per-row levels (arms F/K) and a per-element std over a 1 × 2 chunk.
        let rows = Tensor::from_slice(&[0.1f32, 0.2, 0.3, 0.4, 0.5, 0.6]).view([2, 3]);
        let elems = Tensor::arange(12, (Kind::Float, tch::Device::Cpu)).view([2, 3, 1, 2]);
        let stoch = Tensor::from_slice(&[2i64, 0]);
        let vals = |t: Tensor| Vec::<f32>::try_from(t.flatten(0, -1)).unwrap();
        let joint = applied_sigma(&rows, LogProbMode::Joint, &stoch);
        assert_eq!(joint.size(), vec![2, 3]);
        assert_eq!(vals(joint), [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]);
        assert_eq!(
            vals(applied_sigma(&rows, LogProbMode::Single, &stoch)),
            [0.3, 0.4]
        );
        let joint = applied_sigma(&elems, LogProbMode::Joint, &stoch);
        assert_eq!(joint.size(), vec![2, 6]);
        let single = applied_sigma(&elems, LogProbMode::Single, &stoch);
        assert_eq!(single.size(), vec![2, 2]);
        // Row 0's step 2 holds elements 4, 5; row 1's step 0 holds 6, 7.
        assert_eq!(vals(single), [4.0, 5.0, 6.0, 7.0]);
    }

    #[test]
    fn truncation_compensation_adds_gamma_times_the_final_value_on_time_limits_only() {
        // Six slots: still running, time limit, success, failed worker, env terminal, time limit.
        let ended = [
            None,
            Some(out(true, false, false, false)),
            Some(out(false, true, false, false)),
            Some(out(true, false, true, false)),
            Some(out(true, false, false, true)),
            Some(out(true, false, false, false)),
        ];
        let slots = time_limit_truncations(&ended);
        assert_eq!(slots, vec![1, 5]);
        let before = [0.25f32, 0.0, 1.0, 0.0, 0.0, 0.5];
        let mut reward = before;
        // V(final obs) of slots 1 and 5; γ = 0.5: increments 0.5·3 = 1.5 and 0.5·(−0.75) = −0.375.
        compensate_truncations(&mut reward, &slots, &[3.0, -0.75], 0.5);
        assert_eq!(reward, [0.25, 1.5, 1.0, 0.0, 0.0, 0.125]);
        // γ = 0.99, V = 2: the increment is exactly (0.99·2) rounded once to f32.
        let mut reward = before;
        compensate_truncations(&mut reward, &slots, &[2.0, 0.0], 0.99);
        assert_eq!(reward[1], 1.98f32);
        assert_eq!(reward[1] - before[1], (0.99f64 * 2.0) as f32);
        for s in [0, 2, 3, 4, 5] {
            assert_eq!(reward[s], before[s], "slot {s} must not change");
        }
    }
}
