//! Running statistics of the controller: exponentially weighted mean and variance, updated one
//! sample at a time and held once for the whole pool of slots (paper, appendix "Controller":
//! "How the readings are standardized").
//!
//! Initialisation (the paper gives only the decay d = 0.99; this is our choice): the weights are
//! normalised. After n samples the mean is Σₖ dⁿ⁻ᵏ·xₖ / W with W = Σₖ dⁿ⁻ᵏ, and the variance is
//! the same weighted mean of squared deviations. The first sample sets the mean exactly and the
//! variance to zero, and as W approaches 1/(1−d) = 100 the update becomes exactly the textbook
//! recurrence μ ← μ + (1−d)(x−μ), σ² ← d·(σ² + (1−d)(x−μ)²) at the paper's decay. Why: features,
//! values and scores come in arbitrary units, so a fixed prior (μ = 0, σ² = 1) would bias the
//! first few hundred standardizations by an amount that depends on those units, while seeding the
//! plain recurrence with the first sample would give that one sample a hundred times the weight
//! of each of the next ones.

/// Exponentially weighted mean and variance of a scalar stream.
#[derive(Debug, Clone, PartialEq)]
pub struct Ema {
    decay: f64,
    /// W = Σ dⁿ⁻ᵏ over the samples seen.
    weight: f64,
    mean: f64,
    var: f64,
    count: u64,
}

impl Ema {
    pub fn new(decay: f64) -> Self {
        Ema {
            decay,
            weight: 0.0,
            mean: 0.0,
            var: 0.0,
            count: 0,
        }
    }

    /// Takes in one sample. West's weighted update: old weights shrink by d, the new one is 1;
    /// S = W·σ² becomes d·S + δ·(x − μ_new).
    pub fn push(&mut self, x: f64) {
        let s_old = self.weight * self.var;
        self.weight = self.decay * self.weight + 1.0;
        let delta = x - self.mean;
        self.mean += delta / self.weight;
        self.var = (self.decay * s_old + delta * (x - self.mean)) / self.weight;
        self.count += 1;
    }

    pub fn mean(&self) -> f64 {
        self.mean
    }
    pub fn var(&self) -> f64 {
        self.var
    }
    pub fn sd(&self) -> f64 {
        self.var.sqrt()
    }
    /// Samples seen (for the novelty statistic this is the paper's m).
    pub fn count(&self) -> u64 {
        self.count
    }
    pub fn weight(&self) -> f64 {
        self.weight
    }

    /// `(x − μ)/sqrt(σ² + eps)`; 0 before any sample, when there is nothing to compare with.
    pub fn standardize(&self, x: f64, eps: f64) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            (x - self.mean) / (self.var + eps).sqrt()
        }
    }

    /// `min(x, μ + k·σ)`; `x` itself before any sample.
    pub fn capped(&self, x: f64, k: f64) -> f64 {
        if self.count == 0 {
            x
        } else {
            x.min(self.mean + k * self.sd())
        }
    }

    /// `[W, μ, σ²]` and the count, for a checkpoint.
    pub fn state(&self) -> ([f64; 3], u64) {
        ([self.weight, self.mean, self.var], self.count)
    }

    pub fn from_state(decay: f64, s: [f64; 3], count: u64) -> Self {
        Ema {
            decay,
            weight: s[0],
            mean: s[1],
            var: s[2],
            count,
        }
    }
}

/// The value and spread order: the step's samples enter first (slot order), then each is
/// standardized against the statistics that now include the whole step.
pub fn enter_then_standardize(ema: &mut Ema, xs: &[f64], eps: f64) -> Vec<f64> {
    for &x in xs {
        ema.push(x);
    }
    xs.iter().map(|&x| ema.standardize(x, eps)).collect()
}

/// The novelty order: every sample of the step is standardized against earlier steps only, then
/// they enter in slot order, each capped at μ + k·σ of the statistics as they stand just before
/// it enters, so a burst of novel states cannot widen the scale meant to flag it.
pub fn standardize_then_enter_capped(ema: &mut Ema, xs: &[f64], k: f64, eps: f64) -> Vec<f64> {
    let z = xs.iter().map(|&x| ema.standardize(x, eps)).collect();
    for &x in xs {
        let c = ema.capped(x, k);
        ema.push(c);
    }
    z
}

/// Per-dimension exponentially weighted mean and variance (the RND input whitening). Every
/// dimension sees the same samples, so the weight and count are shared.
#[derive(Debug, Clone, PartialEq)]
pub struct EmaVec {
    decay: f64,
    weight: f64,
    count: u64,
    mean: Vec<f64>,
    var: Vec<f64>,
}

impl EmaVec {
    pub fn new(decay: f64, dim: usize) -> Self {
        EmaVec {
            decay,
            weight: 0.0,
            count: 0,
            mean: vec![0.0; dim],
            var: vec![0.0; dim],
        }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }
    pub fn count(&self) -> u64 {
        self.count
    }
    pub fn weight(&self) -> f64 {
        self.weight
    }
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }
    pub fn var(&self) -> &[f64] {
        &self.var
    }

    /// Takes in one sample (one slot's feature vector); the same update as [`Ema::push`] per
    /// dimension.
    pub fn push(&mut self, row: &[f32]) {
        debug_assert_eq!(row.len(), self.mean.len());
        let w_old = self.weight;
        self.weight = self.decay * self.weight + 1.0;
        for ((mu, var), &x) in self.mean.iter_mut().zip(self.var.iter_mut()).zip(row) {
            let x = x as f64;
            let s_old = w_old * *var;
            let delta = x - *mu;
            *mu += delta / self.weight;
            *var = (self.decay * s_old + delta * (x - *mu)) / self.weight;
        }
        self.count += 1;
    }

    /// `[B, F]` → `clip((x − μ)/sqrt(σ² + eps), −c, c)` in f64, returned as f32. One function
    /// serves the per-step scores and the per-iteration predictor update, so both see the same
    /// input transform.
    pub fn whiten(&self, x: &tch::Tensor, clip: f64, eps: f64) -> tch::Tensor {
        let mean = tch::Tensor::from_slice(&self.mean);
        let sd = (tch::Tensor::from_slice(&self.var) + eps).sqrt();
        ((x.to_kind(tch::Kind::Double) - mean) / sd)
            .clamp(-clip, clip)
            .to_kind(tch::Kind::Float)
    }

    /// `(W, count, μ, σ²)` for a checkpoint.
    pub fn state(&self) -> (f64, u64, &[f64], &[f64]) {
        (self.weight, self.count, &self.mean, &self.var)
    }

    pub fn from_state(decay: f64, weight: f64, count: u64, mean: Vec<f64>, var: Vec<f64>) -> Self {
        EmaVec {
            decay,
            weight,
            count,
            mean,
            var,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()))
    }

    /// Three samples with d = 0.5 by hand: weights 0.25, 0.5, 1 (W = 1.75);
    /// x = 1, 3, 2 → μ = (0.25 + 1.5 + 2)/1.75 = 15/7;
    /// σ² = (0.25·(8/7)² + 0.5·(6/7)² + 1·(1/7)²)/1.75 = (16/49 + 18/49 + 1/49)/1.75 = 20/49.
    #[test]
    fn ema_matches_a_hand_computed_weighted_mean_and_variance() {
        let mut e = Ema::new(0.5);
        e.push(1.0);
        assert_eq!((e.mean(), e.var(), e.weight()), (1.0, 0.0, 1.0));
        e.push(3.0);
        // Weights 0.5, 1: μ = 3.5/1.5 = 7/3, σ² = (0.5·(4/3)² + (2/3)²)/1.5 = 8/9.
        assert!(close(e.mean(), 7.0 / 3.0));
        assert!(close(e.var(), 8.0 / 9.0));
        e.push(2.0);
        assert!(close(e.weight(), 1.75));
        assert!(close(e.mean(), 15.0 / 7.0));
        assert!(close(e.var(), 20.0 / 49.0));
        assert_eq!(e.count(), 3);
    }

    /// Once the window is full (W = 1/(1−d)), the update is the textbook EMA recurrence.
    #[test]
    fn ema_reduces_to_the_plain_recurrence_at_steady_state() {
        let d = 0.99;
        let mut e = Ema::new(d);
        for i in 0..5000 {
            e.push((i as f64 * 0.37).sin());
        }
        assert!(close(e.weight(), 100.0));
        let (mu, var) = (e.mean(), e.var());
        let x = 1.7;
        e.push(x);
        let delta = x - mu;
        let mu2 = mu + (1.0 - d) * delta;
        let var2 = d * (var + (1.0 - d) * delta * delta);
        assert!((e.mean() - mu2).abs() < 1e-12, "{} {}", e.mean(), mu2);
        assert!((e.var() - var2).abs() < 1e-12, "{} {}", e.var(), var2);
    }

    #[test]
    fn ema_vec_is_the_scalar_ema_per_dimension() {
        let rows = [[1.0f32, -2.0], [3.0, 0.5], [2.0, 4.0]];
        let mut v = EmaVec::new(0.5, 2);
        let mut a = Ema::new(0.5);
        let mut b = Ema::new(0.5);
        for r in rows {
            v.push(&r);
            a.push(r[0] as f64);
            b.push(r[1] as f64);
        }
        assert_eq!(v.mean(), &[a.mean(), b.mean()]);
        assert_eq!(v.var(), &[a.var(), b.var()]);
        assert_eq!(v.count(), 3);
    }

    #[test]
    fn whitening_standardizes_and_clips() {
        let mut v = EmaVec::new(0.5, 2);
        v.push(&[1.0, 5.0]);
        v.push(&[3.0, 5.0]);
        // dim 0: μ = 7/3, σ² = 8/9; dim 1 constant: σ² = 0.
        let x = tch::Tensor::from_slice(&[3.0f32, 5.0, 100.0, 6.0]).view([2, 2]);
        let w = Vec::<f32>::try_from(v.whiten(&x, 5.0, 1e-8).flatten(0, -1)).unwrap();
        let z0 = ((3.0 - 7.0 / 3.0) / (8.0f64 / 9.0 + 1e-8).sqrt()) as f32;
        assert_eq!(w, vec![z0, 0.0, 5.0, 5.0]);
    }
}
