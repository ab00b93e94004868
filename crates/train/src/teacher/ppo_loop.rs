//! The teacher's PPO (CleanRL's `ppo_continuous_action.py`) on flowgate's operators: GAE
//! ([`crate::ppo::gae`]), the clipped surrogate ([`crate::ppo::policy_loss`]) and the clipped
//! value loss ([`crate::ppo::value_loss`], whose Huber branch is never reached at the δ used
//! here, so it is CleanRL's ½·max of squares). As in CleanRL: observations normalised by a
//! running mean/std and clipped, rewards scaled by the running SD of the discounted return and
//! clipped, advantages normalised per minibatch, one loss `pg − c_ent·H + c_v·L_V`, global
//! gradient clip, Adam (eps 1e-5) with a linearly annealed rate. One deviation: a time-limit
//! truncation bootstraps from V(final observation) (flowgate's truncation compensation)
//! instead of counting as a terminal state.

use std::collections::VecDeque;
use std::path::Path;
use std::time::Instant;

use envs::{EpisodeId, StepOut, Suite};
use indicatif::{ProgressBar, ProgressStyle};
use policy::optim::{AdamW, AdamWConfig, Precision};
use rand::seq::SliceRandom;
use rand::RngCore;
use serde::Serialize;
use serde_json::json;
use tch::{Kind, Tensor};

use super::episodes::{mean_sd, run_episodes};
use super::{target_of, GaussianPolicy, RunningMeanStd, Teacher, TeacherConfig, TEACHER_JSON};
use crate::config::Config;
use crate::error::{Result, TrainError};
use crate::ppo;
use crate::rollout::{compensate_truncations, time_limit_truncations};
use crate::suites::build_suite;
use crate::{rng, rundir};

/// δ of the value loss's Huber: far above any normalised return, so the loss is quadratic.
const QUADRATIC: f64 = 1e6;
/// Finished training episodes the stopping rule averages.
const RECENT: usize = 20;

/// One iteration's line of the return curve.
#[derive(Debug, Clone, Serialize)]
pub struct CurvePoint {
    pub iteration: u64,
    pub env_steps: u64,
    /// Mean return of the last (up to) 20 finished training episodes.
    pub train_return: Option<f64>,
    pub episodes_finished: u64,
    pub eval_return: Option<f64>,
    pub approx_kl: f64,
}

/// What `flowgate teacher train` did.
#[derive(Debug, Clone, Serialize)]
pub struct TeacherOutcome {
    pub target_return: f64,
    pub target_source: String,
    pub reached: bool,
    pub env_steps: u64,
    pub iterations: u64,
    /// The confirming (or last) evaluation: its episodes' returns, mean and SD.
    pub eval_returns: Vec<f64>,
    pub eval_mean: f64,
    pub eval_sd: f64,
    pub curve: Vec<CurvePoint>,
    pub seconds: f64,
}

/// One iteration's batch, `[T][N]` per slot, observations already normalised.
struct Batch {
    obs: Vec<Tensor>,
    actions: Vec<Tensor>,
    logprob: Vec<Tensor>,
    values: Vec<Vec<f32>>,
    rewards: Vec<Vec<f32>>,
    dones: Vec<Vec<bool>>,
    last_values: Vec<f32>,
}

/// The training loop's state that lives across iterations.
struct Loop {
    env: Box<dyn envs::VecEnv>,
    net: GaussianPolicy,
    obs_rms: RunningMeanStd,
    ret_rms: RunningMeanStd,
    /// Discounted return per slot for reward scaling (gymnasium's `NormalizeReward`).
    disc: Vec<f64>,
    /// Raw return of each slot's current episode.
    ep_ret: Vec<f64>,
    recent: VecDeque<f64>,
    finished: u64,
    noise: rand_chacha::ChaCha8Rng,
    episode_seed: u64,
    next_episode: u64,
}

impl Loop {
    fn observe(&mut self, od: usize, update: bool, clip: f64) -> Result<(Vec<f32>, Tensor)> {
        let n = self.ep_ret.len();
        let mut raw = vec![0f32; n * od];
        for s in 0..n {
            self.env.observe(s, &mut raw[s * od..(s + 1) * od])?;
        }
        if update {
            self.obs_rms
                .update(&raw.iter().map(|&x| x as f64).collect::<Vec<_>>());
        }
        let norm = self.obs_rms.normalize(&raw, clip);
        Ok((raw, Tensor::from_slice(&norm).view([n as i64, od as i64])))
    }

    fn reset(&mut self, s: usize) -> Result<()> {
        let e = EpisodeId {
            task: 0,
            index: self.next_episode,
            seed: self.episode_seed,
        };
        self.next_episode += 1;
        self.env.reset(s, e)?;
        Ok(())
    }

    /// `steps` steps of every slot.
    fn collect(&mut self, t: &TeacherConfig, od: usize, ad: usize) -> Result<Batch> {
        let n = self.ep_ret.len();
        let mut b = Batch {
            obs: Vec::new(),
            actions: Vec::new(),
            logprob: Vec::new(),
            values: Vec::new(),
            rewards: Vec::new(),
            dones: Vec::new(),
            last_values: Vec::new(),
        };
        let mut outs = vec![StepOut::default(); n];
        let slots: Vec<usize> = (0..n).collect();
        for _ in 0..t.steps {
            let (_, obs) = self.observe(od, true, t.clip_obs)?;
            let z = rng::normal_tensor(&mut self.noise, &[n as i64, ad as i64]);
            let (act, lp, v) = tch::no_grad(|| {
                let a = self.net.sample(&obs, &z);
                let (lp, _) = self.net.logprob_entropy(&obs, &a);
                (a, lp, self.net.value(&obs))
            });
            let exec: Vec<f32> = Vec::<f32>::try_from(act.contiguous().view([-1]))
                .expect("f32")
                .into_iter()
                .map(|a| a.clamp(-1.0, 1.0))
                .collect();
            self.env.step(&slots, &exec, &mut outs)?;
            let mut reward = vec![0f32; n];
            let mut done = vec![false; n];
            let mut ended = vec![None; n];
            for s in 0..n {
                let r = outs[s].reward;
                self.ep_ret[s] += r;
                // gymnasium's NormalizeReward: the discounted return restarts only at a terminal
                // state (a time limit does not reset it).
                let terminal = outs[s].env_terminal || (outs[s].terminated && !outs[s].failed);
                self.disc[s] = self.disc[s] * t.gamma * (1.0 - terminal as u8 as f64) + r;
                if outs[s].done() {
                    done[s] = true;
                    ended[s] = Some(outs[s]);
                }
            }
            self.ret_rms.update(&self.disc);
            let scale = (self.ret_rms.var[0] + 1e-8).sqrt();
            for s in 0..n {
                reward[s] = (outs[s].reward / scale).clamp(-t.clip_reward, t.clip_reward) as f32;
            }
            let trunc = time_limit_truncations(&ended);
            if !trunc.is_empty() {
                // V at the final observation, read before the slot is reset.
                let (_, fin) = self.observe(od, false, t.clip_obs)?;
                let rows = Tensor::from_slice(&trunc.iter().map(|&s| s as i64).collect::<Vec<_>>());
                let fv = tch::no_grad(|| self.net.value(&fin.index_select(0, &rows)));
                let fv = Vec::<f32>::try_from(&fv).expect("f32");
                compensate_truncations(&mut reward, &trunc, &fv, t.gamma);
            }
            for s in (0..n).filter(|&s| done[s]) {
                self.recent.push_back(self.ep_ret[s]);
                if self.recent.len() > RECENT {
                    self.recent.pop_front();
                }
                self.finished += 1;
                self.ep_ret[s] = 0.0;
                self.reset(s)?;
            }
            b.obs.push(obs);
            b.actions.push(act);
            b.logprob.push(lp);
            b.values.push(Vec::<f32>::try_from(&v).expect("f32"));
            b.rewards.push(reward);
            b.dones.push(done);
        }
        let (_, obs) = self.observe(od, false, t.clip_obs)?;
        b.last_values = Vec::<f32>::try_from(&tch::no_grad(|| self.net.value(&obs))).expect("f32");
        Ok(b)
    }
}

/// One minibatch of the teacher's update.
struct Minibatch {
    obs: Tensor,
    actions: Tensor,
    old_logprob: Tensor,
    advantages: Tensor,
    old_value: Tensor,
    returns: Tensor,
}

/// CleanRL's loss on one minibatch: `pg − c_ent·H + c_v·L_V` with advantages normalised over
/// the minibatch; returns the loss, `log r` and `r`.
fn minibatch_loss(
    net: &GaussianPolicy,
    b: &Minibatch,
    t: &TeacherConfig,
    vclip: f64,
) -> (Tensor, Tensor, Tensor) {
    let (lp, ent) = net.logprob_entropy(&b.obs, &b.actions);
    let log_ratio = &lp - &b.old_logprob;
    let ratio = log_ratio.exp(); // r = π_θ(a|s) / π_old(a|s)
    let (sd, m) = b.advantages.std_mean(true);
    let a = (&b.advantages - m) / (sd + 1e-8);
    let pg = ppo::policy_loss(&ratio, &a, t.clip, 0.0).mean(Kind::Float);
    let v = net.value(&b.obs);
    let vl = ppo::value_loss(&v, &b.old_value, &b.returns, vclip, QUADRATIC).mean(Kind::Float);
    let loss = &pg - ent.mean(Kind::Float) * t.ent_coef + vl * t.vf_coef;
    (loss, log_ratio, ratio)
}

/// `epochs` passes of minibatch PPO over one batch; returns the last pass's mean approx KL.
fn update(
    net: &GaussianPolicy,
    opt: &mut AdamW,
    b: &Batch,
    t: &TeacherConfig,
    shuffle: &mut rand_chacha::ChaCha8Rng,
) -> Result<f64> {
    let (adv, ret) = ppo::gae(
        &b.rewards,
        &b.values,
        &b.dones,
        &b.last_values,
        t.gamma,
        t.gae_lambda,
    );
    let flat = |v: Vec<Vec<f32>>| Tensor::from_slice(&v.into_iter().flatten().collect::<Vec<_>>());
    let (adv, ret) = (flat(adv), flat(ret));
    let old_v = flat(b.values.clone());
    let obs = Tensor::cat(&b.obs, 0);
    let act = Tensor::cat(&b.actions, 0);
    let old_lp = Tensor::cat(&b.logprob, 0);
    let rows = obs.size()[0];
    let mb = rows / t.minibatches as i64;
    let vclip = if t.clip_vloss { t.clip } else { 0.0 };
    let mut order: Vec<i64> = (0..rows).collect();
    let mut kl = 0.0;
    for _ in 0..t.epochs {
        order.shuffle(shuffle);
        let (mut kl_sum, mut count) = (0.0, 0usize);
        for chunk in order.chunks(mb as usize).take(t.minibatches) {
            let idx = Tensor::from_slice(chunk);
            let pick = |x: &Tensor| x.index_select(0, &idx);
            let mb = Minibatch {
                obs: pick(&obs),
                actions: pick(&act),
                old_logprob: pick(&old_lp),
                advantages: pick(&adv),
                old_value: pick(&old_v),
                returns: pick(&ret),
            };
            let (loss, log_ratio, ratio) = minibatch_loss(net, &mb, t, vclip);
            let l = loss.double_value(&[]);
            if !l.is_finite() {
                return Err(TrainError::Run {
                    op: "teacher ppo",
                    reason: format!("non-finite loss {l}"),
                });
            }
            opt.zero_grad();
            loss.backward();
            opt.clip_grad_norm(t.max_grad_norm);
            opt.step();
            kl_sum += tch::no_grad(|| {
                ((&ratio - 1.0) - &log_ratio)
                    .mean(Kind::Float)
                    .double_value(&[])
            });
            count += 1;
        }
        kl = kl_sum / count.max(1) as f64;
    }
    Ok(kl)
}

/// `flowgate teacher train`: PPO until the evaluation return reaches the target or
/// `teacher.max_steps` runs out; writes the teacher into `out`.
pub fn train(cfg: &Config, out: &Path, progress: bool) -> Result<TeacherOutcome> {
    let start = Instant::now();
    let t = cfg.teacher.clone();
    t.validate()?;
    if out.join(super::TEACHER_FILE).exists() {
        return Err(TrainError::File {
            path: out.into(),
            reason: "already holds a teacher; choose another --out".into(),
        });
    }
    tch::set_num_threads(cfg.threads as i32);
    let suite = build_suite(&cfg.suite)?;
    let spec = suite.spec().clone();
    if spec.tasks.len() != 1 {
        return Err(TrainError::config(
            "suite.name",
            format!(
                "a teacher learns one task; {} has {}",
                spec.name,
                spec.tasks.len()
            ),
        ));
    }
    let (target, source) = target_of(&t, &spec.name)?;
    let mut run = Run::start(cfg, t, suite.as_ref(), target)?;
    let bar = progress_bar(progress, run.iterations);
    while run.it < run.iterations && !run.reached {
        let point = run.iteration()?;
        bar.set_message(format!(
            "return {} (target {target})",
            point.train_return.map_or("—".into(), |r| format!("{r:.0}"))
        ));
        bar.inc(1);
        run.curve.push(point);
    }
    bar.finish_and_clear();
    let t = run.t.clone();
    let (teacher, outcome) = run.finish(source, start)?;
    rundir::write_json(
        &out.join(TEACHER_JSON),
        &json!({
            "kind": "teacher",
            "code_version": crate::scan::code_version(),
            "suite": spec.name,
            "seed": cfg.seed,
            "teacher": t,
            "outcome": outcome,
        }),
    )?;
    teacher.save(out, &t.hidden)?;
    Ok(outcome)
}

/// The teacher's training run: the loop's state, its optimiser, and how far it has come.
struct Run<'a> {
    t: TeacherConfig,
    suite: &'a dyn Suite,
    lp: Loop,
    opt: AdamW,
    shuffle: rand_chacha::ChaCha8Rng,
    od: usize,
    ad: usize,
    /// Env steps per iteration.
    per_iter: u64,
    iterations: u64,
    eval_seed: u64,
    target: f64,
    /// Iterations done.
    it: u64,
    reached: bool,
    /// The latest evaluation's returns.
    eval: Vec<f64>,
    curve: Vec<CurvePoint>,
}

impl<'a> Run<'a> {
    /// A fresh actor-critic and optimiser, and every slot's first episode started.
    fn start(cfg: &Config, t: TeacherConfig, suite: &'a dyn Suite, target: f64) -> Result<Self> {
        let spec = suite.spec();
        let (od, ad) = (spec.obs_dim, spec.act_dim);
        let net = GaussianPolicy::new(od, ad, &t.hidden, cfg.seed);
        let params = policy::weights::named_variables(&net.vs);
        let opt = AdamW::new(
            params,
            AdamWConfig {
                lr: t.lr,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-5,
                weight_decay: 0.0,
            },
            Precision::Fp32,
        )?;
        let mut lp = Loop {
            env: suite.make(&vec![0; t.envs])?,
            net,
            obs_rms: RunningMeanStd::new(od),
            ret_rms: RunningMeanStd::new(1),
            disc: vec![0.0; t.envs],
            ep_ret: vec![0.0; t.envs],
            recent: VecDeque::new(),
            finished: 0,
            noise: rng::stream(cfg.seed, "teacher-rollout", 0),
            episode_seed: rng::stream(cfg.seed, "teacher-episodes", 0).next_u64(),
            next_episode: 0,
        };
        for s in 0..t.envs {
            lp.reset(s)?;
        }
        let per_iter = (t.envs * t.steps) as u64;
        Ok(Run {
            suite,
            lp,
            opt,
            shuffle: rng::stream(cfg.seed, "teacher-minibatch", 0),
            od,
            ad,
            per_iter,
            iterations: t.max_steps / per_iter,
            eval_seed: rng::stream(cfg.seed, "teacher-eval", 0).next_u64(),
            target,
            it: 0,
            reached: false,
            eval: Vec::new(),
            curve: Vec::new(),
            t,
        })
    }

    /// One PPO iteration; once the recent training episodes average the target, an
    /// evaluation decides whether it is reached.
    fn iteration(&mut self) -> Result<CurvePoint> {
        let t = &self.t;
        if t.anneal_lr {
            self.opt.cfg.lr = (1.0 - self.it as f64 / self.iterations as f64) * t.lr;
        }
        let batch = self.lp.collect(t, self.od, self.ad)?;
        let kl = update(&self.lp.net, &mut self.opt, &batch, t, &mut self.shuffle)?;
        self.it += 1;
        let recent = &self.lp.recent;
        let train_ret =
            (!recent.is_empty()).then(|| recent.iter().sum::<f64>() / recent.len() as f64);
        let mut eval_ret = None;
        if recent.len() >= RECENT.min(5) && train_ret.is_some_and(|r| r >= self.target) {
            let teacher = Teacher {
                net: clone_net(&self.lp.net, &t.hidden)?,
                obs_rms: self.lp.obs_rms.clone(),
                clip_obs: t.clip_obs,
                suite: self.suite.spec().name.clone(),
            };
            let (r, _) =
                run_episodes(&teacher, self.suite, t.eval_episodes, self.eval_seed, false)?;
            let (m, _) = mean_sd(&r);
            eval_ret = Some(m);
            self.reached = m >= self.target;
            self.eval = r;
        }
        Ok(CurvePoint {
            iteration: self.it,
            env_steps: self.it * self.per_iter,
            train_return: train_ret,
            episodes_finished: self.lp.finished,
            eval_return: eval_ret,
            approx_kl: kl,
        })
    }

    /// The trained teacher and what the run did; a run that did not reach its target is
    /// evaluated once more, where it stopped.
    fn finish(self, source: String, start: Instant) -> Result<(Teacher, TeacherOutcome)> {
        let t = &self.t;
        let teacher = Teacher {
            net: self.lp.net,
            obs_rms: self.lp.obs_rms,
            clip_obs: t.clip_obs,
            suite: self.suite.spec().name.clone(),
        };
        let mut eval = self.eval;
        if !self.reached {
            eval = run_episodes(&teacher, self.suite, t.eval_episodes, self.eval_seed, false)?.0;
        }
        let (eval_mean, eval_sd) = mean_sd(&eval);
        let outcome = TeacherOutcome {
            target_return: self.target,
            target_source: source,
            reached: self.reached,
            env_steps: self.it * self.per_iter,
            iterations: self.it,
            eval_returns: eval,
            eval_mean,
            eval_sd,
            curve: self.curve,
            seconds: start.elapsed().as_secs_f64(),
        };
        Ok((teacher, outcome))
    }
}

/// The iteration bar on stderr (hidden without `progress`).
fn progress_bar(progress: bool, iterations: u64) -> ProgressBar {
    let bar = if progress {
        ProgressBar::new(iterations)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(
            "teacher {bar:30} {pos}/{len} iterations  {msg}  [{elapsed}<{eta}]",
        )
        .expect("template"),
    );
    bar
}

/// A copy of the actor-critic (for an evaluation while training goes on).
fn clone_net(net: &GaussianPolicy, hidden: &[usize]) -> Result<GaussianPolicy> {
    let c = GaussianPolicy::new(net.obs_dim, net.act_dim, hidden, 0);
    let named = policy::weights::named_variables(&net.vs);
    policy::weights::load_into(&c.vs, &named, "teacher", &["actor", "critic"])?;
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(t: &Tensor) -> Vec<f64> {
        Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1))
            .unwrap()
            .into_iter()
            .map(f64::from)
            .collect()
    }

    /// The loss against CleanRL's `ppo_continuous_action.py` written out in scalars:
    /// `pg = mean(max(−A·r, −A·clip(r, 1±ε)))` with `A` normalised by the minibatch's mean and
    /// unbiased SD, `v = ½·mean(max((V−R)², (V_old + clip(V−V_old, ±ε) − R)²))`, entropy bonus.
    #[test]
    fn teacher_loss_is_cleanrl_clipped_surrogate_value_and_entropy() {
        let net = GaussianPolicy::new(3, 2, &[8, 8], 5);
        let obs = Tensor::from_slice(&[
            0.1f32, -0.4, 0.7, 1.0, 0.2, -0.3, -0.8, 0.5, 0.0, 0.3, 0.3, 0.3,
        ])
        .view([4, 3]);
        let actions =
            Tensor::from_slice(&[0.2f32, -0.1, 0.9, 0.4, -0.6, 0.0, 0.05, -0.7]).view([4, 2]);
        let (lp, ent) = tch::no_grad(|| net.logprob_entropy(&obs, &actions));
        // Old log-probs chosen so the ratios straddle both clip edges.
        let shifts = [0.5f32, -0.5, 0.05, -0.1];
        let old_logprob = &lp - Tensor::from_slice(&shifts);
        let values = v(&tch::no_grad(|| net.value(&obs)));
        let b = Minibatch {
            obs,
            actions,
            old_logprob,
            advantages: Tensor::from_slice(&[1.5f32, -2.0, 0.5, 3.0]),
            old_value: Tensor::from_slice(&[0.3f32, -0.5, 0.0, 1.0]),
            returns: Tensor::from_slice(&[1.0f32, -1.0, 0.2, 0.0]),
        };
        let t = TeacherConfig {
            ent_coef: 0.01,
            ..TeacherConfig::default()
        };
        let (loss, _, ratio) = tch::no_grad(|| minibatch_loss(&net, &b, &t, t.clip));

        let adv = [1.5, -2.0, 0.5, 3.0];
        let m = adv.iter().sum::<f64>() / 4.0;
        let sd = (adv.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / 3.0).sqrt();
        let eps = t.clip;
        let (old_v, ret) = ([0.3, -0.5, 0.0, 1.0], [1.0, -1.0, 0.2, 0.0]);
        let (mut pg, mut vl) = (0.0, 0.0);
        for i in 0..4 {
            let r = f64::from(shifts[i]).exp();
            let a = (adv[i] - m) / (sd + 1e-8);
            pg += (-a * r).max(-a * r.clamp(1.0 - eps, 1.0 + eps)) / 4.0;
            let vc = old_v[i] + (values[i] - old_v[i]).clamp(-eps, eps);
            vl += 0.5 * (values[i] - ret[i]).powi(2).max((vc - ret[i]).powi(2)) / 4.0;
        }
        let h = v(&ent).iter().sum::<f64>() / 4.0;
        let want = pg - 0.01 * h + t.vf_coef * vl;
        let got = loss.double_value(&[]);
        assert!(
            (got - want).abs() < 1e-5 * want.abs().max(1.0),
            "{got} vs {want}"
        );
        // The ratios really hit both clip edges (e^0.5 > 1.2, e^-0.5 < 0.8) and the inside (e^0.05).
        let r = v(&ratio);
        assert!(r[0] > 1.0 + eps && r[1] < 1.0 - eps && (r[2] - 0.05f64.exp()).abs() < 1e-5);
    }
}
