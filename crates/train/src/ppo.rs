//! PPO on the two-layer MDP with the reference operators (paper §3.2; docs/training.md).
//!
//! Each operator is a small function with its equation beside the line that implements it, and
//! each is tested against hand-computed values below. The update itself ([`update`]) runs E
//! epochs, each exactly one optimizer step over the whole buffer, accumulating gradients over
//! micro-batches; it counts the steps and samples it actually took.

use policy::optim::AdamW;
use policy::Sigma;
use serde::Serialize;
use tch::{Kind, Tensor};

use crate::agent::{self, Acting, Cond, ObsRows};
use crate::config::PpoConfig;
use crate::error::{Result, TrainError};

/// Generalized advantage estimation over one buffer of chunk steps, per slot.
///
/// `rewards`, `values`, `dones` are `[T][N]`; `last_values` is V at the observation after the
/// last step. A done step (termination, or truncation whose bootstrap is already folded into its
/// reward by truncation compensation) does not bootstrap.
/// Returns (advantages, returns) `[T][N]`.
pub fn gae(
    rewards: &[Vec<f32>],
    values: &[Vec<f32>],
    dones: &[Vec<bool>],
    last_values: &[f32],
    gamma: f64,
    lambda: f64,
) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let t_len = rewards.len();
    let n = last_values.len();
    let mut adv = vec![vec![0f32; n]; t_len];
    let mut ret = vec![vec![0f32; n]; t_len];
    for i in 0..n {
        let mut next_adv = 0f64;
        let mut next_value = last_values[i] as f64;
        for t in (0..t_len).rev() {
            let nonterminal = if dones[t][i] { 0.0 } else { 1.0 };
            // δ_t = r_t + γ·V(s_{t+1})·(1 − d_t) − V(s_t)
            let delta =
                rewards[t][i] as f64 + gamma * next_value * nonterminal - values[t][i] as f64;
            // A_t = δ_t + γλ·(1 − d_t)·A_{t+1}
            next_adv = delta + gamma * lambda * nonterminal * next_adv;
            adv[t][i] = next_adv as f32;
            ret[t][i] = (next_adv + values[t][i] as f64) as f32;
            next_value = values[t][i] as f64;
        }
    }
    (adv, ret)
}

/// Clipped surrogate with dual clip, per sample (to be minimised):
/// `L = −min(r·A, clip(r, 1−ε, 1+ε)·A)`, and for `A < 0` the loss is capped at `−c·A`
/// (dual clip, c > 1; `c = 0` disables it).
pub fn policy_loss(ratio: &Tensor, adv: &Tensor, clip: f64, dual_clip: f64) -> Tensor {
    let surr1 = ratio * adv;
    let surr2 = ratio.clamp(1.0 - clip, 1.0 + clip) * adv;
    let clipped = -surr1.minimum(&surr2); // PPO clipped surrogate
    if dual_clip <= 0.0 {
        return clipped;
    }
    let cap = adv * -dual_clip; // −c·A
    let dual = clipped.minimum(&cap); // dual clip for negative advantages
    dual.where_self(&adv.lt(0.0), &clipped)
}

/// Huber loss with threshold δ: `½x²` for `|x| ≤ δ`, else `δ(|x| − ½δ)`.
pub fn huber(x: &Tensor, delta: f64) -> Tensor {
    let a = x.abs();
    let quad = x.square() * 0.5;
    let lin = (&a - 0.5 * delta) * delta;
    quad.where_self(&a.le(delta), &lin)
}

/// Clipped value loss, per sample: `max(H(V − R), H(V_old + clip(V − V_old, ±c) − R))` with
/// Huber H; `c = 0` disables the clipped branch.
pub fn value_loss(
    value: &Tensor,
    old_value: &Tensor,
    ret: &Tensor,
    value_clip: f64,
    delta: f64,
) -> Tensor {
    let unclipped = huber(&(value - ret), delta);
    if value_clip <= 0.0 {
        return unclipped;
    }
    let v_clipped = old_value + (value - old_value).clamp(-value_clip, value_clip);
    let clipped = huber(&(v_clipped - ret), delta);
    unclipped.maximum(&clipped)
}

/// Everything the update needs per sample, flattened over the buffer (`S` rows).
pub struct Batch {
    /// `[S, obs_dim]` state.
    pub obs: Tensor,
    /// `[S, image_bytes]` u8 camera frames, for a policy that reads them.
    pub images: Option<Tensor>,
    /// Each row's task conditioning (instruction embeddings or token ids).
    pub cond: Cond,
    /// The cameras the frames hold, in order (empty without frames).
    pub cameras: Vec<envs::CameraSpec>,
    pub chain: Tensor,
    /// σ of every row, as the arm gave it at collection.
    pub sigma: Sigma,
    /// `[S]` stochastic step (logprob = single), else None.
    pub stoch_step: Option<Tensor>,
    /// `[S]` the log-density the rollout's sampler recorded (compared with π_old in the
    /// update's geometry, [`UpdateStats::rollout_logprob_max_dev`]).
    pub old_logprob: Tensor,
    pub old_value: Tensor,
    pub advantages: Tensor,
    pub returns: Tensor,
}

impl Batch {
    pub fn len(&self) -> i64 {
        self.obs.size()[0]
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// What one update did.
#[derive(Debug, Clone, Serialize, Default)]
pub struct UpdateStats {
    pub optimizer_steps: usize,
    pub expected_optimizer_steps: usize,
    /// Samples that entered each optimizer step (all must equal the buffer size).
    pub samples_per_step: Vec<usize>,
    pub policy_loss: f64,
    pub value_loss: f64,
    /// Mean and largest |r − 1| of the ratio on the first micro-batch of the first epoch
    /// (1 and 0 by construction, see [`update`]).
    pub ratio_first_mean: f64,
    pub ratio_first_max_dev: f64,
    /// Largest |log π_old − the rollout's log π| over the buffer: the behaviour log-density in
    /// the update's geometry against the one the sampler recorded, the same weights in another
    /// numeric geometry (rounding only; 0 would mean the same geometry).
    pub rollout_logprob_max_dev: f64,
    pub approx_kl_per_epoch: Vec<f64>,
    pub clip_frac_per_epoch: Vec<f64>,
    pub actor_grad_norm: Vec<f64>,
    pub critic_grad_norm: Vec<f64>,
    /// Set when a non-finite loss or gradient stopped the update: the epoch it happened in takes
    /// no optimizer step (its gradients are dropped), the steps of the epochs before it stay
    /// applied, and nothing non-finite reaches the weights or the optimizer state.
    pub nonfinite: Option<String>,
}

/// E epochs of PPO, each exactly one optimizer step over the whole batch (gradients accumulated
/// over micro-batches of `cfg.micro_batch` rows).
///
/// The replay runs in the update's own geometry (each micro-batch, all K steps, as one pass of
/// `ChunkPolicy::evaluate`), not in the sampler's 16-row blocks. The behaviour log-density
/// `log π_old` is therefore taken in that geometry too: epoch 0 runs before any optimizer step,
/// under the weights that collected the buffer, so its forward *is* π_old, and its log-density,
/// detached, is the ratio's denominator for every epoch. The ratio at the first epoch is
/// exactly 1 by construction, with no extra forward.
pub fn update(
    model: &dyn Acting,
    actor: &mut AdamW,
    critic: &mut AdamW,
    batch: &Batch,
    cfg: &PpoConfig,
) -> Result<UpdateStats> {
    let s = batch.len();
    if s == 0 {
        return Err(TrainError::Run {
            op: "ppo",
            reason: "empty buffer".into(),
        });
    }
    let adv = if cfg.normalize_advantages {
        let (std, mean) = batch.advantages.std_mean(true);
        (&batch.advantages - mean) / (std + 1e-8)
    } else {
        batch.advantages.shallow_clone()
    };
    let mut st = UpdateStats {
        expected_optimizer_steps: cfg.epochs,
        ..Default::default()
    };
    let mb = cfg.micro_batch as i64;
    // log π_old per micro-batch, from epoch 0's forward (see above).
    let mut old_logprob: Vec<Tensor> = Vec::with_capacity(((s + mb - 1) / mb) as usize);
    'epochs: for epoch in 0..cfg.epochs {
        actor.zero_grad();
        critic.zero_grad();
        let mut sums = Sums::default();
        let mut start = 0;
        while start < s {
            let n = mb.min(s - start);
            let rows = Rows { epoch, start, n };
            let ctx = Ctx {
                model,
                batch,
                adv: &adv,
                cfg,
            };
            let Some(m) = micro_batch(&ctx, rows, &mut old_logprob, &mut st)? else {
                break 'epochs;
            };
            sums.add(&m);
            start += n;
        }
        let seen = sums.rows;
        let an = actor.clip_grad_norm(cfg.actor_max_grad_norm);
        let cn = critic.clip_grad_norm(cfg.critic_max_grad_norm);
        if !an.is_finite() || !cn.is_finite() {
            st.nonfinite = Some(format!(
                "epoch {epoch}: gradient norm actor {an}, critic {cn}"
            ));
            break;
        }
        actor.step();
        critic.step();
        st.optimizer_steps += 1;
        st.samples_per_step.push(seen);
        st.actor_grad_norm.push(an);
        st.critic_grad_norm.push(cn);
        st.approx_kl_per_epoch.push(sums.kl / seen as f64);
        st.clip_frac_per_epoch.push(sums.clipped / seen as f64);
        st.policy_loss = sums.pl / seen as f64;
        st.value_loss = sums.vl / seen as f64;
    }
    if st.nonfinite.is_some() {
        actor.zero_grad();
        critic.zero_grad();
    }
    Ok(st)
}

/// What every micro-batch of an update reads.
#[derive(Clone, Copy)]
struct Ctx<'a> {
    model: &'a dyn Acting,
    batch: &'a Batch,
    adv: &'a Tensor,
    cfg: &'a PpoConfig,
}

/// Which rows of which epoch a micro-batch is.
#[derive(Clone, Copy)]
struct Rows {
    epoch: usize,
    start: i64,
    n: i64,
}

/// Sums over an epoch's micro-batches (each micro-batch's own are one `Sums` of its rows).
#[derive(Default)]
struct Sums {
    rows: usize,
    pl: f64,
    vl: f64,
    /// k3 estimates of KL(old ‖ new), summed over rows.
    kl: f64,
    /// Rows whose ratio lies outside the clip range.
    clipped: f64,
}

impl Sums {
    fn add(&mut self, m: &Sums) {
        self.rows += m.rows;
        self.pl += m.pl;
        self.vl += m.vl;
        self.kl += m.kl;
        self.clipped += m.clipped;
    }
}

/// One micro-batch of [`update`]: replays its rows, takes the ratio against π_old (recorded
/// from this very forward at epoch 0), and back-propagates its share of the buffer-mean loss.
/// `None` when a loss is not finite (then `st.nonfinite` says where and nothing was
/// back-propagated). Long on purpose: the clipped surrogate, the value loss and their sum read
/// top to bottom as the paper's PPO objective, one line per term.
fn micro_batch(
    ctx: &Ctx,
    rows: Rows,
    old_logprob: &mut Vec<Tensor>,
    st: &mut UpdateStats,
) -> Result<Option<Sums>> {
    let Ctx {
        model,
        batch,
        adv,
        cfg,
    } = *ctx;
    let Rows { epoch, start, n } = rows;
    let s = batch.len();
    let sl = |t: &Tensor| t.narrow(0, start, n);
    let sigma = batch.sigma.narrow(start, n);
    let step = batch.stoch_step.as_ref().map(sl);
    let rows_obs = ObsRows {
        state: sl(&batch.obs),
        images: batch.images.as_ref().map(sl),
        cond: batch.cond.narrow(start, n),
    };
    let obs = agent::observation(&rows_obs, &batch.cameras);
    let ev = model
        .chunk()
        .evaluate(&obs, &sl(&batch.chain), &sigma, step.as_ref())?;
    let micro = (start / cfg.micro_batch as i64) as usize;
    if epoch == 0 {
        let old = ev.logprob.detach();
        let dev = (&old - sl(&batch.old_logprob))
            .abs()
            .max()
            .double_value(&[]);
        st.rollout_logprob_max_dev = st.rollout_logprob_max_dev.max(dev);
        old_logprob.push(old);
    }
    let log_ratio = &ev.logprob - &old_logprob[micro];
    let ratio = log_ratio.exp(); // r = π_θ(a|s) / π_old(a|s)
    if epoch == 0 && start == 0 {
        st.ratio_first_mean = ratio.mean(Kind::Float).double_value(&[]);
        st.ratio_first_max_dev = (&ratio - 1.0).abs().max().double_value(&[]);
    }
    let pl = policy_loss(&ratio, &sl(adv), cfg.clip, cfg.dual_clip).sum(Kind::Float);
    let vl = value_loss(
        &ev.value,
        &sl(&batch.old_value),
        &sl(&batch.returns),
        cfg.value_clip,
        cfg.huber_delta,
    )
    .sum(Kind::Float);
    let (plv, vlv) = (pl.double_value(&[]), vl.double_value(&[]));
    if !plv.is_finite() || !vlv.is_finite() {
        st.nonfinite = Some(format!(
            "epoch {epoch}: policy loss {plv}, value loss {vlv} on rows {start}..{}",
            start + n
        ));
        return Ok(None);
    }
    // Mean over the whole buffer: each micro-batch contributes its sum / S.
    ((pl + vl) / s as f64).backward();
    let (kl, clipped) = tch::no_grad(|| {
        // k3 estimator of KL(old ‖ new): (r − 1) − log r.
        let kl = ((&ratio - 1.0) - &log_ratio)
            .sum(Kind::Float)
            .double_value(&[]);
        let clipped = (&ratio - 1.0)
            .abs()
            .gt(cfg.clip)
            .to_kind(Kind::Float)
            .sum(Kind::Float)
            .double_value(&[]);
        (kl, clipped)
    });
    Ok(Some(Sums {
        rows: n as usize,
        pl: plv,
        vl: vlv,
        kl,
        clipped,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f32]) -> Tensor {
        Tensor::from_slice(v)
    }
    fn vals(x: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(x).unwrap()
    }

    #[test]
    fn gae_on_a_short_trajectory_with_a_truncation() {
        // One slot, 4 steps, γ = 0.9, λ = 0.8. Step 1 is a truncation whose reward already holds
        // the compensation γ·V(final obs) = 0.9·2 = 1.8 (raw reward 0); step 3 is the last of the
        // buffer, bootstrapped with V = 4.
        let rewards = vec![vec![1.0], vec![1.8], vec![0.0], vec![1.0]];
        let values = vec![vec![0.5], vec![1.0], vec![2.0], vec![3.0]];
        let dones = vec![vec![false], vec![true], vec![false], vec![false]];
        let (adv, ret) = gae(&rewards, &values, &dones, &[4.0], 0.9, 0.8);
        // t3: δ = 1 + 0.9·4 − 3 = 1.6;            A = 1.6
        // t2: δ = 0 + 0.9·3 − 2 = 0.7;            A = 0.7 + 0.72·1.6 = 1.852
        // t1: done: δ = 1.8 − 1 = 0.8;            A = 0.8
        // t0: δ = 1 + 0.9·1 − 0.5 = 1.4;          A = 1.4 + 0.72·0.8 = 1.976
        let want = [1.976, 0.8, 1.852, 1.6];
        for (i, w) in want.iter().enumerate() {
            assert!(
                (adv[i][0] - w).abs() < 1e-5,
                "A_{i} = {} want {w}",
                adv[i][0]
            );
            assert!((ret[i][0] - (w + values[i][0])).abs() < 1e-5);
        }
    }

    #[test]
    fn dual_clip_caps_the_loss_of_negative_advantages() {
        let ratio = t(&[5.0, 5.0, 0.5, 1.1]);
        let adv = t(&[-1.0, 1.0, -1.0, 2.0]);
        let l = vals(&policy_loss(&ratio, &adv, 0.2, 3.0));
        // r = 5, A = −1: −min(−5, −1.2) = 5, capped by −c·A = 3 → 3.
        assert!((l[0] - 3.0).abs() < 1e-6);
        // r = 5, A = +1: −min(5, 1.2) = −1.2 (no dual clip for A > 0).
        assert!((l[1] + 1.2).abs() < 1e-6);
        // r = 0.5, A = −1: −min(−0.5, −0.8) = 0.8, below the cap.
        assert!((l[2] - 0.8).abs() < 1e-6);
        // r = 1.1, A = 2: inside the clip: −2.2.
        assert!((l[3] + 2.2).abs() < 1e-6);
        let no_dual = vals(&policy_loss(&ratio, &adv, 0.2, 0.0));
        assert!((no_dual[0] - 5.0).abs() < 1e-6);
    }

    #[test]
    fn clipped_huber_value_loss() {
        // V_old = 1, R = 2, clip 0.2, δ = 10.
        // V = 1.5: unclipped H(−0.5) = 0.125; clipped V' = 1.2, H(−0.8) = 0.32 → max 0.32.
        // V = 0.9: unclipped H(−1.1) = 0.605; clipped V' = 0.9 → 0.605.
        // V = 15 (R = 2): unclipped |13| > δ: 10·(13 − 5) = 80; clipped V' = 1.2 → 0.32 → 80.
        let v = t(&[1.5, 0.9, 15.0]);
        let old = t(&[1.0, 1.0, 1.0]);
        let ret = t(&[2.0, 2.0, 2.0]);
        let l = vals(&value_loss(&v, &old, &ret, 0.2, 10.0));
        assert!((l[0] - 0.32).abs() < 1e-6, "{l:?}");
        assert!((l[1] - 0.605).abs() < 1e-6, "{l:?}");
        assert!((l[2] - 80.0).abs() < 1e-4, "{l:?}");
        assert!((vals(&huber(&t(&[10.0]), 10.0))[0] - 50.0).abs() < 1e-6);
        assert!((vals(&huber(&t(&[-12.0]), 10.0))[0] - 70.0).abs() < 1e-6);
    }
}
