//! The teacher's Gaussian MLP actor-critic and its normalisers (CleanRL's
//! `ppo_continuous_action.py`): actor mean `obs → 64 → 64 → act` (tanh), a state-independent
//! log-std, critic `obs → 64 → 64 → 1` (tanh), orthogonal initialisation (gain √2 for hidden
//! layers, 0.01 for the actor's output, 1 for the critic's), zero biases.

use rand_chacha::ChaCha8Rng;
use tch::{nn, Device, Kind, Tensor};

use policy::layers::{Activation, Mlp};

use crate::rng;

/// An orthogonal `[rows, cols]` matrix times `gain` (PyTorch's `orthogonal_`): Gram–Schmidt in
/// f64 over standard normals from `rng`, so it is a pure function of the generator.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut ChaCha8Rng) -> Vec<f32> {
    // Orthonormal vectors of length `long`, `short` of them; transposed when rows < cols.
    let (short, long) = (rows.min(cols), rows.max(cols));
    let raw = rng::normals(rng, short * long);
    let mut q: Vec<Vec<f64>> = Vec::with_capacity(short);
    for i in 0..short {
        let mut v: Vec<f64> = raw[i * long..(i + 1) * long]
            .iter()
            .map(|&x| x as f64)
            .collect();
        for _ in 0..2 {
            // Twice, for orthogonality to working precision.
            for u in &q {
                let dot: f64 = v.iter().zip(u).map(|(a, b)| a * b).sum();
                v.iter_mut().zip(u).for_each(|(a, b)| *a -= dot * b);
            }
        }
        let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt().max(1e-300);
        v.iter_mut().for_each(|a| *a /= norm);
        q.push(v);
    }
    let mut out = vec![0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let x = if rows >= cols { q[c][r] } else { q[r][c] };
            out[r * cols + c] = (gain * x) as f32;
        }
    }
    out
}

/// Re-initialises `mlp` orthogonally: hidden layers with gain √2, the last with `last_gain`.
fn orthogonal_init(mlp: &Mlp, last_gain: f64, rng: &mut ChaCha8Rng) {
    let n = mlp.layers.len();
    tch::no_grad(|| {
        for (i, l) in mlp.layers.iter().enumerate() {
            let s = l.weight.size();
            let gain = if i + 1 == n { last_gain } else { 2f64.sqrt() };
            let w = orthogonal(s[0] as usize, s[1] as usize, gain, rng);
            let mut wt = l.weight.shallow_clone();
            wt.copy_(&Tensor::from_slice(&w).view([s[0], s[1]]));
            let mut b = l.bias.shallow_clone();
            let _ = b.zero_();
        }
    });
}

/// The actor-critic. Variables: `actor.l*`, `actor_logstd`, `critic.l*`.
pub struct GaussianPolicy {
    pub vs: nn::VarStore,
    pub actor: Mlp,
    pub logstd: Tensor,
    pub critic: Mlp,
    pub obs_dim: usize,
    pub act_dim: usize,
}

impl GaussianPolicy {
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], seed: u64) -> Self {
        let vs = nn::VarStore::new(Device::Cpu);
        let root = vs.root();
        let mut r = rng::stream(seed, "teacher-init", 0);
        let widths = |out: usize| {
            let mut w = vec![obs_dim as i64];
            w.extend(hidden.iter().map(|&h| h as i64));
            w.push(out as i64);
            w
        };
        let actor = Mlp::new(
            &root / "actor",
            &widths(act_dim),
            Activation::Tanh,
            false,
            &mut r,
        );
        let critic = Mlp::new(
            &root / "critic",
            &widths(1),
            Activation::Tanh,
            false,
            &mut r,
        );
        orthogonal_init(&actor, 0.01, &mut r);
        orthogonal_init(&critic, 1.0, &mut r);
        let logstd = root.var_copy(
            "actor_logstd",
            &Tensor::zeros([act_dim as i64], (Kind::Float, Device::Cpu)),
        );
        GaussianPolicy {
            vs,
            actor,
            logstd,
            critic,
            obs_dim,
            act_dim,
        }
    }

    /// Action means `[B, act]` of normalised observations `[B, obs]`.
    pub fn mean(&self, obs: &Tensor) -> Tensor {
        self.actor.forward(obs)
    }

    /// Values `[B]`.
    pub fn value(&self, obs: &Tensor) -> Tensor {
        self.critic.forward(obs).squeeze_dim(1)
    }

    /// `log π(a|o)` summed over action dimensions and the entropy, both `[B]`.
    pub fn logprob_entropy(&self, obs: &Tensor, actions: &Tensor) -> (Tensor, Tensor) {
        let mean = self.mean(obs);
        let logstd = self.logstd.unsqueeze(0).expand_as(&mean);
        let std = logstd.exp();
        let z = (actions - &mean) / &std;
        let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
        let lp = (z.square() * -0.5 - &logstd - half_log_2pi).sum_dim_intlist(
            [1i64].as_slice(),
            false,
            Kind::Float,
        );
        let ent =
            (&logstd + 0.5 + half_log_2pi).sum_dim_intlist([1i64].as_slice(), false, Kind::Float);
        (lp, ent)
    }

    /// Samples actions `mean + std·z` for standard normals `z` `[B, act]` (unclipped).
    pub fn sample(&self, obs: &Tensor, z: &Tensor) -> Tensor {
        self.mean(obs) + self.logstd.exp().unsqueeze(0) * z
    }
}

/// Running mean and variance over batches (gymnasium's `RunningMeanStd`, Chan et al.'s
/// parallel update), in f64.
#[derive(Debug, Clone, PartialEq)]
pub struct RunningMeanStd {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub count: f64,
}

impl RunningMeanStd {
    /// gymnasium starts at mean 0, variance 1 and count 1e-4.
    pub fn new(dim: usize) -> Self {
        RunningMeanStd {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
        }
    }

    /// Folds a batch of `rows` rows of `dim` values in.
    pub fn update(&mut self, batch: &[f64]) {
        let dim = self.mean.len();
        let n = (batch.len() / dim) as f64;
        if n == 0.0 {
            return;
        }
        for i in 0..dim {
            let col = batch.iter().skip(i).step_by(dim);
            let bm = col.clone().sum::<f64>() / n;
            let bv = col.map(|x| (x - bm).powi(2)).sum::<f64>() / n;
            let delta = bm - self.mean[i];
            let tot = self.count + n;
            let m_a = self.var[i] * self.count;
            let m_b = bv * n;
            self.mean[i] += delta * n / tot;
            self.var[i] = (m_a + m_b + delta * delta * self.count * n / tot) / tot;
        }
        self.count += n;
    }

    /// `clip((x − mean)/sqrt(var + 1e-8), ±clip)`, row by row.
    pub fn normalize(&self, x: &[f32], clip: f64) -> Vec<f32> {
        let dim = self.mean.len();
        x.iter()
            .enumerate()
            .map(|(k, &v)| {
                let i = k % dim;
                ((v as f64 - self.mean[i]) / (self.var[i] + 1e-8).sqrt()).clamp(-clip, clip) as f32
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orthogonal_rows_or_columns_are_orthonormal_times_the_gain() {
        let mut r = rng::stream(1, "t", 0);
        for (rows, cols) in [(64, 11), (3, 64), (8, 8)] {
            let w = orthogonal(rows, cols, 2.0, &mut r);
            let (short, by_rows) = if rows < cols {
                (rows, true)
            } else {
                (cols, false)
            };
            for a in 0..short {
                for b in 0..short {
                    let dot: f64 = if by_rows {
                        (0..cols)
                            .map(|c| w[a * cols + c] as f64 * w[b * cols + c] as f64)
                            .sum()
                    } else {
                        (0..rows)
                            .map(|k| w[k * cols + a] as f64 * w[k * cols + b] as f64)
                            .sum()
                    };
                    let want = if a == b { 4.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-5, "{rows}x{cols} ({a},{b}): {dot}");
                }
            }
        }
    }

    #[test]
    fn running_mean_std_matches_the_pooled_moments() {
        // Two batches of a 1-d stream: 1, 2, 3 then 4, 5. Pooled with the prior (mean 0, var 1,
        // count 1e-4) the result is within 1e-4 of the plain moments: mean 3, var 2.
        let mut s = RunningMeanStd::new(1);
        s.update(&[1.0, 2.0, 3.0]);
        s.update(&[4.0, 5.0]);
        assert!(
            (s.mean[0] - 3.0).abs() < 1e-3 && (s.var[0] - 2.0).abs() < 1e-3,
            "{s:?}"
        );
        assert!((s.count - 5.0001).abs() < 1e-12);
        let n = s.normalize(&[3.0, 100.0], 10.0);
        assert!(n[0].abs() < 1e-3 && n[1] == 10.0);
    }

    #[test]
    fn gaussian_logprob_and_entropy_match_the_closed_form() {
        let p = GaussianPolicy::new(3, 2, &[8, 8], 5);
        tch::no_grad(|| {
            let mut ls = p.logstd.shallow_clone();
            ls.copy_(&Tensor::from_slice(&[0.5f32, -1.0]));
        });
        let obs = Tensor::from_slice(&[0.1f32, -0.2, 0.3]).view([1, 3]);
        let mean = Vec::<f32>::try_from(p.mean(&obs).view([-1])).unwrap();
        let a = Tensor::from_slice(&[mean[0] + 1.0, mean[1] - 0.5]).view([1, 2]);
        let (lp, ent) = p.logprob_entropy(&obs, &a);
        // z = (1/e^0.5, −0.5/e^−1); log N = −z²/2 − logσ − ½ln2π per dimension.
        let l2p = (2.0 * std::f64::consts::PI).ln();
        let z0 = 1.0 / 0.5f64.exp();
        let z1 = -0.5 / (-1.0f64).exp();
        let want = -0.5 * (z0 * z0 + z1 * z1) - (0.5 - 1.0) - l2p;
        assert!((lp.double_value(&[0]) - want).abs() < 1e-5);
        assert!((ent.double_value(&[0]) - ((0.5 - 1.0) + 1.0 + l2p)).abs() < 1e-5);
    }
}
