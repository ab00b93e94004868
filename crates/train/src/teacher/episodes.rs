//! Whole episodes of a teacher: the evaluation that confirms its target and the rollout that
//! records a dataset. Episode `e` has identity (task 0, `e`, seed) and its own action-noise
//! stream, so what an episode does does not depend on how many run side by side.

use std::collections::BTreeMap;
use std::path::Path;

use envs::{EpisodeId, StepOut, Suite};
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
    let spec = suite.spec().clone();
    let (od, ad) = (spec.obs_dim, spec.act_dim);
    let slots = SLOTS.min(episodes);
    let mut env = suite.make(&vec![0; slots])?;
    let mut traces: Vec<Trace> = (0..episodes).map(|_| Trace::default()).collect();
    // Slot → (episode, its noise stream).
    let mut live: Vec<Option<(usize, ChaCha8Rng)>> = vec![None; slots];
    let mut next = 0usize;
    let start =
        |env: &mut Box<dyn envs::VecEnv>, s: usize, e: usize| -> Result<(usize, ChaCha8Rng)> {
            env.reset(
                s,
                EpisodeId {
                    task: 0,
                    index: e as u64,
                    seed,
                },
            )?;
            Ok((e, rng::stream(seed, "teacher-episode-noise", e as u64)))
        };
    for (s, l) in live.iter_mut().enumerate() {
        *l = Some(start(&mut env, s, next)?);
        next += 1;
    }
    let mut obs = vec![0f32; slots * od];
    let mut outs = vec![StepOut::default(); slots];
    loop {
        let active: Vec<usize> = (0..slots).filter(|&s| live[s].is_some()).collect();
        if active.is_empty() {
            break;
        }
        let m = active.len();
        for (j, &s) in active.iter().enumerate() {
            env.observe(s, &mut obs[j * od..(j + 1) * od])?;
        }
        let mut z = Vec::with_capacity(m * ad);
        for &s in &active {
            z.extend(rng::normals(&mut live[s].as_mut().expect("active").1, ad));
        }
        let raw = &obs[..m * od];
        let act = tch::no_grad(|| {
            let o = teacher.normalize(raw);
            teacher
                .net
                .sample(&o, &Tensor::from_slice(&z).view([m as i64, ad as i64]))
        });
        let act: Vec<f32> = Vec::<f32>::try_from(act.contiguous().view([-1]))
            .expect("f32")
            .into_iter()
            .map(|a| a.clamp(-1.0, 1.0))
            .collect();
        env.step(&active, &act, &mut outs[..m])?;
        for (j, &s) in active.iter().enumerate() {
            let e = live[s].as_ref().expect("active").0;
            let tr = &mut traces[e];
            if record {
                tr.obs.extend_from_slice(&raw[j * od..(j + 1) * od]);
                tr.actions.extend_from_slice(&act[j * ad..(j + 1) * ad]);
                tr.rewards.push(outs[j].reward as f32);
            }
            tr.ret += outs[j].reward;
            if outs[j].done() {
                tr.terminal = outs[j].env_terminal || (outs[j].terminated && !outs[j].failed);
                live[s] = None;
                if next < episodes {
                    live[s] = Some(start(&mut env, s, next)?);
                    next += 1;
                }
            }
        }
    }
    let returns = traces.iter().map(|t| t.ret).collect();
    let data = record.then(|| {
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
        for t in &traces {
            let n = t.rewards.len();
            d.observations.extend_from_slice(&t.obs);
            d.actions.extend_from_slice(&t.actions);
            d.rewards.extend_from_slice(&t.rewards);
            d.terminals.extend((0..n).map(|i| t.terminal && i + 1 == n));
            d.timeouts.extend((0..n).map(|i| !t.terminal && i + 1 == n));
        }
        d
    });
    Ok((returns, data))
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
