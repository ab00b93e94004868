//! Whole episodes of a teacher: the evaluation that confirms its target and the rollout that
//! records a dataset. Episode `e` has identity (task 0, `e`, seed) and its own action-noise
//! stream, so what an episode does does not depend on how many run side by side.

use std::collections::BTreeMap;
use std::path::Path;

use envs::{EpisodeId, StepOut, Suite, VecEnv};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::Tensor;

use super::Teacher;
use crate::dataset::Dataset;
use crate::error::{Result, TrainError};
use crate::rng;

/// Episodes stepped side by side.
const SLOTS: usize = 16;

/// One recorded episode.
#[derive(Default)]
struct Trace {
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    ret: f64,
    terminal: bool,
}

/// Runs episodes `0..episodes` of identity seed `seed` with the teacher's stochastic policy
/// (its actions clipped to [-1, 1], as the envs would); returns each episode's return and, with
/// `record`, the dataset of their transitions in episode order.
pub fn run_episodes(
    teacher: &Teacher,
    suite: &dyn Suite,
    episodes: usize,
    seed: u64,
    record: bool,
) -> Result<(Vec<f64>, Option<Dataset>)> {
    let spec = suite.spec();
    let (od, ad) = (spec.obs_dim, spec.act_dim);
    let slots = SLOTS.min(episodes);
    let mut run = Runner {
        teacher,
        env: suite.make(&vec![0; slots])?,
        episodes,
        seed,
        record,
        od,
        ad,
        traces: (0..episodes).map(|_| Trace::default()).collect(),
        live: vec![None; slots],
        next: 0,
        obs: vec![0f32; slots * od],
        outs: vec![StepOut::default(); slots],
    };
    for s in 0..slots {
        run.start_next(s)?;
    }
    loop {
        let active: Vec<usize> = (0..slots).filter(|&s| run.live[s].is_some()).collect();
        if active.is_empty() {
            break;
        }
        let act = run.act(&active)?;
        let m = active.len();
        run.env.step(&active, &act, &mut run.outs[..m])?;
        run.record_step(&active, &act)?;
    }
    let returns = run.traces.iter().map(|t| t.ret).collect();
    let data = record.then(|| dataset_of(&run.traces, od, ad));
    Ok((returns, data))
}

/// The episodes of [`run_episodes`] in flight on the env's slots.
struct Runner<'a> {
    teacher: &'a Teacher,
    env: Box<dyn VecEnv>,
    episodes: usize,
    seed: u64,
    record: bool,
    od: usize,
    ad: usize,
    traces: Vec<Trace>,
    /// Slot → (episode, its noise stream).
    live: Vec<Option<(usize, ChaCha8Rng)>>,
    /// The next episode to start.
    next: usize,
    /// The active slots' observations, row by row.
    obs: Vec<f32>,
    outs: Vec<StepOut>,
}

impl Runner<'_> {
    /// Starts the next episode on slot `s`, or leaves it idle once all have started.
    fn start_next(&mut self, s: usize) -> Result<()> {
        self.live[s] = None;
        if self.next < self.episodes {
            let e = self.next;
            self.env.reset(
                s,
                EpisodeId {
                    task: 0,
                    index: e as u64,
                    seed: self.seed,
                },
            )?;
            self.live[s] = Some((e, rng::stream(self.seed, "teacher-episode-noise", e as u64)));
            self.next += 1;
        }
        Ok(())
    }

    /// The teacher's clipped actions on the `active` slots, each noised from its episode's
    /// stream (the observations are left in `self.obs`).
    fn act(&mut self, active: &[usize]) -> Result<Vec<f32>> {
        let (od, ad, m) = (self.od, self.ad, active.len());
        for (j, &s) in active.iter().enumerate() {
            self.env.observe(s, &mut self.obs[j * od..(j + 1) * od])?;
        }
        let mut z = Vec::with_capacity(m * ad);
        for &s in active {
            z.extend(rng::normals(
                &mut self.live[s].as_mut().expect("active").1,
                ad,
            ));
        }
        let raw = &self.obs[..m * od];
        let act = tch::no_grad(|| {
            let o = self.teacher.normalize(raw);
            self.teacher
                .net
                .sample(&o, &Tensor::from_slice(&z).view([m as i64, ad as i64]))
        });
        Ok(Vec::<f32>::try_from(act.contiguous().view([-1]))
            .expect("f32")
            .into_iter()
            .map(|a| a.clamp(-1.0, 1.0))
            .collect())
    }

    /// Adds the step to each active slot's trace; an ended episode makes way for the next.
    fn record_step(&mut self, active: &[usize], act: &[f32]) -> Result<()> {
        let (od, ad) = (self.od, self.ad);
        for (j, &s) in active.iter().enumerate() {
            let e = self.live[s].as_ref().expect("active").0;
            let out = self.outs[j];
            let tr = &mut self.traces[e];
            if self.record {
                tr.obs.extend_from_slice(&self.obs[j * od..(j + 1) * od]);
                tr.actions.extend_from_slice(&act[j * ad..(j + 1) * ad]);
                tr.rewards.push(out.reward as f32);
            }
            tr.ret += out.reward;
            if out.done() {
                tr.terminal = out.env_terminal || (out.terminated && !out.failed);
                self.start_next(s)?;
            }
        }
        Ok(())
    }
}

/// The traces' transitions in episode order; an episode's last row is its terminal or, if it
/// did not end in a terminal state, its timeout.
fn dataset_of(traces: &[Trace], od: usize, ad: usize) -> Dataset {
    let mut d = Dataset {
        obs_dim: od,
        act_dim: ad,
        observations: Vec::new(),
        actions: Vec::new(),
        rewards: Vec::new(),
        terminals: Vec::new(),
        timeouts: Vec::new(),
        meta: BTreeMap::new(),
    };
    for t in traces {
        let n = t.rewards.len();
        d.observations.extend_from_slice(&t.obs);
        d.actions.extend_from_slice(&t.actions);
        d.rewards.extend_from_slice(&t.rewards);
        d.terminals.extend((0..n).map(|i| t.terminal && i + 1 == n));
        d.timeouts.extend((0..n).map(|i| !t.terminal && i + 1 == n));
    }
    d
}

/// What a rollout recorded.
#[derive(Debug, Clone, Serialize)]
pub struct RolloutOutcome {
    pub episodes: usize,
    pub steps: usize,
    pub mean_return: f64,
    pub sd_return: f64,
    pub min_return: f64,
    pub max_return: f64,
}

/// Mean and population SD.
pub(crate) fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt(),
    )
}

/// `flowgate teacher rollout`: records `episodes` episodes of the teacher in `teacher_dir` on
/// `suite` into the dataset file `out`.
pub fn rollout(
    teacher_dir: &Path,
    suite: &dyn Suite,
    episodes: usize,
    seed: u64,
    out: &Path,
) -> Result<RolloutOutcome> {
    let teacher = Teacher::load(teacher_dir)?;
    let spec = suite.spec();
    if teacher.suite != spec.name
        || teacher.net.obs_dim != spec.obs_dim
        || teacher.net.act_dim != spec.act_dim
    {
        return Err(TrainError::File {
            path: teacher_dir.into(),
            reason: format!(
                "the teacher was trained on {} ({} → {}), not on {} ({} → {})",
                teacher.suite,
                teacher.net.obs_dim,
                teacher.net.act_dim,
                spec.name,
                spec.obs_dim,
                spec.act_dim
            ),
        });
    }
    let (returns, data) = run_episodes(&teacher, suite, episodes, seed, true)?;
    let mut data = data.expect("recorded");
    let (mean, sd) = mean_sd(&returns);
    let sha = ckpt::checkpoint::sha256_hex(
        &std::fs::read(teacher_dir.join(super::TEACHER_FILE))
            .map_err(TrainError::io(teacher_dir.join(super::TEACHER_FILE)))?,
    );
    data.meta = BTreeMap::from([
        ("suite".into(), spec.name.clone()),
        ("teacher_sha256".into(), sha),
        ("episode_seed".into(), seed.to_string()),
        ("episodes".into(), episodes.to_string()),
        ("mean_return".into(), format!("{mean}")),
    ]);
    data.write(out)?;
    Ok(RolloutOutcome {
        episodes,
        steps: data.len(),
        mean_return: mean,
        sd_return: sd,
        min_return: returns.iter().copied().fold(f64::INFINITY, f64::min),
        max_return: returns.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    })
}
