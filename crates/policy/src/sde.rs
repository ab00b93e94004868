//! The Flow-SDE sampler's arithmetic (paper §3.1), on plain tensors.
//!
//! Convention (LeRobot/openpi): `x_t = t·ε + (1−t)·a`, velocity target `u = ε − a`; `t = 1` is
//! noise and `t = 0` the action. The grid is `t_i = 1 − i/K`, `i = 0..K−1`, step `Δ = 1/K`.
//! Both the rollout and the update go through [`sde_transition`] and [`gaussian_logp`], so a
//! stored chain's log-density is recomputed by the very same operations that produced it.

use tch::{Kind, Tensor};

/// The denoising grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    pub steps: usize,
}

impl Grid {
    pub fn new(steps: usize) -> Self {
        Grid { steps }
    }
    /// `Δ = 1/K`.
    pub fn delta(&self) -> f64 {
        1.0 / self.steps as f64
    }
    /// `t_i = 1 − i/K`.
    pub fn t(&self, i: usize) -> f64 {
        1.0 - i as f64 / self.steps as f64
    }
}

/// Deterministic (ODE) Euler step toward the action: `x ← x − Δ·v`.
pub fn ode_step(x: &Tensor, v: &Tensor, delta: f64) -> Tensor {
    x - v * delta
}

/// The Gaussian transition `x_{t−Δ} ~ N(mean, std²)` of one Flow-SDE step.
pub struct Transition {
    /// `[B, C, D]`
    pub mean: Tensor,
    /// `[B, 1, 1]`, broadcast over the chunk.
    pub std: Tensor,
}

/// One Flow-SDE step at time `t` with noise level `sigma` (`[B]`, one per row), paper §3.1:
/// `x̂0 = x − t·v`, `x̂1 = x + (1−t)·v`, `s = σ·sqrt(t/(1−t))` with `t = 1` replaced by `1 − Δ`
/// in the denominator, `mean = x̂0·(1−(t−Δ)) + x̂1·((t−Δ) − s²Δ/(2t))`, `std = s·sqrt(Δ)`.
pub fn sde_transition(x: &Tensor, v: &Tensor, t: f64, delta: f64, sigma: &Tensor) -> Transition {
    let x0_hat = x - v * t; // predicted action
    let x1_hat = x + v * (1.0 - t); // predicted noise
    let t_den = if t >= 1.0 { 1.0 - delta } else { t };
    let s = sigma.to_kind(Kind::Float).view([-1, 1, 1]) * (t / (1.0 - t_den)).sqrt();
    let t_next = t - delta;
    let mean = x0_hat * (1.0 - t_next) + x1_hat * (s.square() * (-delta / (2.0 * t)) + t_next);
    let std = s * delta.sqrt();
    Transition { mean, std }
}

/// `log N(x; mean, std²)` summed over the executed slice `[:, :h, :d]` of the chunk; `[B]`.
/// Rows whose `std` is zero (a deterministic step) must be masked by the caller.
pub fn gaussian_logp(x: &Tensor, mean: &Tensor, std: &Tensor, h: i64, d: i64) -> Tensor {
    let xs = x.narrow(1, 0, h).narrow(2, 0, d);
    let ms = mean.narrow(1, 0, h).narrow(2, 0, d);
    let z = (xs - ms) / std;
    let per = z.square() * -0.5 - std.log() - 0.5 * (2.0 * std::f64::consts::PI).ln();
    per.sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn t3(v: &[f32], shape: [i64; 3]) -> Tensor {
        Tensor::from_slice(v).view(shape)
    }

    #[test]
    fn grid_matches_spec() {
        let g = Grid::new(10);
        assert_eq!(g.delta(), 0.1);
        assert_eq!(g.t(0), 1.0);
        assert!((g.t(9) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn sde_step_with_zero_sigma_is_the_ode_step() {
        tch::manual_seed(1);
        let x = Tensor::randn([3, 4, 2], (Kind::Float, Device::Cpu));
        let v = Tensor::randn([3, 4, 2], (Kind::Float, Device::Cpu));
        for &(t, delta) in &[(1.0, 0.1), (0.5, 0.1), (0.1, 0.1), (0.7, 0.05)] {
            let tr = sde_transition(
                &x,
                &v,
                t,
                delta,
                &Tensor::zeros([3], (Kind::Float, Device::Cpu)),
            );
            let ode = ode_step(&x, &v, delta);
            let diff = (tr.mean - ode).abs().max().double_value(&[]);
            assert!(diff < 1e-6, "t={t}: {diff}");
            assert_eq!(tr.std.abs().max().double_value(&[]), 0.0);
        }
    }

    #[test]
    fn sde_step_tends_to_the_ode_step_as_sigma_shrinks() {
        let x = t3(&[0.3, -0.2], [1, 1, 2]);
        let v = t3(&[1.0, 0.5], [1, 1, 2]);
        let ode = ode_step(&x, &v, 0.1);
        let mut last = f64::INFINITY;
        for &s in &[0.5f32, 0.1, 0.01, 0.001] {
            let tr = sde_transition(&x, &v, 0.6, 0.1, &Tensor::from_slice(&[s]));
            let d = (&tr.mean - &ode).abs().max().double_value(&[]);
            assert!(d < last);
            last = d;
        }
        assert!(last < 1e-6);
    }

    #[test]
    fn sde_transition_matches_hand_computation() {
        // x = 0.3, v = 1.0, t = 0.6, Δ = 0.1, σ = 0.25:
        // x̂0 = 0.3 − 0.6 = −0.3; x̂1 = 0.3 + 0.4 = 0.7; s = 0.25·sqrt(0.6/0.4) = 0.306186;
        // mean = −0.3·0.5 + 0.7·(0.5 − s²·0.1/1.2) = −0.15 + 0.7·(0.5 − 0.0078125) = 0.1945312;
        // std = s·sqrt(0.1) = 0.0968246.
        let tr = sde_transition(
            &t3(&[0.3], [1, 1, 1]),
            &t3(&[1.0], [1, 1, 1]),
            0.6,
            0.1,
            &Tensor::from_slice(&[0.25f32]),
        );
        assert!((tr.mean.double_value(&[0, 0, 0]) - 0.194_531_25).abs() < 1e-6);
        assert!((tr.std.double_value(&[0, 0, 0]) - 0.096_824_6).abs() < 1e-6);
        // At t = 1 the denominator uses 1 − Δ: s = σ·sqrt(1/0.1).
        let tr1 = sde_transition(
            &t3(&[0.0], [1, 1, 1]),
            &t3(&[0.0], [1, 1, 1]),
            1.0,
            0.1,
            &Tensor::from_slice(&[0.25f32]),
        );
        let s1 = 0.25 * 10f64.sqrt();
        assert!((tr1.std.double_value(&[0, 0, 0]) - s1 * 0.1f64.sqrt()).abs() < 1e-6);
    }

    #[test]
    fn gaussian_logp_matches_hand_computation_over_the_executed_slice() {
        // Two executed elements (h = 1, d = 2) of a 2×3 chunk; the rest must not count.
        let x = t3(&[0.5, -1.0, 9.0, 9.0, 9.0, 9.0], [1, 2, 3]);
        let m = t3(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [1, 2, 3]);
        let std = t3(&[0.5], [1, 1, 1]);
        let lp = gaussian_logp(&x, &m, &std, 1, 2).double_value(&[0]);
        // z = (1, −2): −0.5·(1 + 4) − 2·ln 0.5 − ln(2π) = −2.5 + 1.3862944 − 1.8378771 = −2.9515827
        assert!((lp - (-2.951_582_7)).abs() < 1e-6, "{lp}");
    }
}
