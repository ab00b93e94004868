//! The Flow-SDE sampler's arithmetic (paper §3.1), on plain tensors.
//!
//! Convention (LeRobot/openpi): `x_t = t·ε + (1−t)·a`, velocity target `u = ε − a`; `t = 1` is
//! noise and `t = 0` the action. The grid is `t_i = 1 − i/K`, `i = 0..K−1`, step `Δ = 1/K`.
//! The sampler and the update's replay both use [`StepTable::coefficients`] (the step as
//! `α·x + β·v` with its std) and [`gaussian_logp`]: one formula, whether the K steps run one after the other
//! (sampling) or all at once (replaying a stored chain).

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
    /// `[t_0, …, t_{K−1}]`.
    pub fn times(&self) -> Vec<f64> {
        (0..self.steps).map(|i| self.t(i)).collect()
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

/// The Flow-SDE step written as an affine map of the state and the velocity:
/// `mean = α·x + β·v`, with `std` (paper §3.1). The coefficients depend only on the grid time,
/// Δ and σ, so for a whole chain they are computed once, `[B, K]` each, before any velocity
/// ([`StepTable::coefficients`]).
pub struct Coefficients {
    pub alpha: Tensor,
    pub beta: Tensor,
    pub std: Tensor,
}

/// `t_den` of the noise scale: `t`, with `t = 1` read as `1 − Δ` (the scale is finite there).
fn t_den(t: f64, delta: f64) -> f64 {
    if t >= 1.0 {
        1.0 - delta
    } else {
        t
    }
}

/// The per-step constants of [`Coefficients`] for a set of times, `[1, K]` f32 each, computed
/// once per policy (they depend on the grid only):
/// `x̂0 = x − t·v`, `x̂1 = x + (1−t)·v`, `s = σ·sqrt(t/(1−t_den))`,
/// `mean = x̂0·(1−(t−Δ)) + x̂1·c` with `c = (t−Δ) − s²Δ/(2t)`, so `α = (1 − (t−Δ)) + c` and
/// `β = (1−t)·c − t·(1−(t−Δ))`; `std = s·sqrt(Δ)`.
#[derive(Debug)]
pub struct StepTable {
    scale: Tensor,
    s2: Tensor,
    t_next: Tensor,
    alpha0: Tensor,
    one_minus_t: Tensor,
    beta0: Tensor,
    sqrt_delta: f64,
    delta: f64,
}

impl StepTable {
    /// The table of the steps at `times` with step `delta`.
    pub fn new(times: &[f64], delta: f64) -> Self {
        let col = |f: &dyn Fn(f64) -> f64| {
            let v: Vec<f32> = times.iter().map(|&t| f(t) as f32).collect();
            Tensor::from_slice(&v).unsqueeze(0)
        };
        StepTable {
            scale: col(&|t| (t / (1.0 - t_den(t, delta))).sqrt()),
            s2: col(&|t| -delta / (2.0 * t)),
            t_next: col(&|t| t - delta),
            alpha0: col(&|t| 1.0 - (t - delta)),
            one_minus_t: col(&|t| 1.0 - t),
            beta0: col(&|t| t * (1.0 - (t - delta))),
            sqrt_delta: delta.sqrt(),
            delta,
        }
    }

    /// The step Δ.
    pub fn delta(&self) -> f64 {
        self.delta
    }

    /// The table of a grid's K steps.
    pub fn of_grid(g: Grid) -> Self {
        StepTable::new(&g.times(), g.delta())
    }

    /// The coefficients for σ `[B, K]` (f32).
    pub fn coefficients(&self, sigma: &Tensor) -> Coefficients {
        let s = sigma.to_kind(Kind::Float) * &self.scale;
        let c = (s.square() * &self.s2).g_add_(&self.t_next); // (t−Δ) − s²Δ/(2t)
        let alpha = &c + &self.alpha0;
        let beta = (c * &self.one_minus_t).g_sub_(&self.beta0);
        Coefficients {
            alpha,
            beta,
            std: s * self.sqrt_delta,
        }
    }
}

/// One Flow-SDE step at time `t` with noise level `sigma` (`[B]`, one per row): the affine form
/// of [`StepTable::coefficients`] applied to `x` and `v` (`[B, C, D]`).
pub fn sde_transition(x: &Tensor, v: &Tensor, t: f64, delta: f64, sigma: &Tensor) -> Transition {
    let co = StepTable::new(&[t], delta).coefficients(&sigma.view([-1, 1]));
    let col = |c: &Tensor| c.view([-1, 1, 1]);
    let mean = x * col(&co.alpha) + v * col(&co.beta);
    Transition {
        mean,
        std: col(&co.std),
    }
}

/// `log N(x; mean, std²)` summed over the executed slice `[.., :h, :d]` of the chunk (the last two
/// dims): `[B, C, D]` → `[B]`, or `[B, K, C, D]` (a whole chain) → `[B, K]`. `std` broadcasts
/// (`[B, 1, 1]` or `[B, K, 1, 1]`) or holds one std per element (`[B, C, D]` or `[B, K, C, D]`,
/// sliced like `x`). Rows whose `std` is zero (a deterministic step) must be masked by the caller.
pub fn gaussian_logp(x: &Tensor, mean: &Tensor, std: &Tensor, h: i64, d: i64) -> Tensor {
    let slice = |t: &Tensor| t.narrow(-2, 0, h).narrow(-1, 0, d);
    let (xs, ms) = (slice(x), slice(mean));
    let per_element = std.size().iter().rev().take(2).any(|&n| n > 1);
    let std = if per_element {
        slice(std)
    } else {
        std.shallow_clone()
    };
    let z = (xs - ms) / &std;
    let per = z.square() * -0.5 - std.log() - 0.5 * (2.0 * std::f64::consts::PI).ln();
    per.sum_dim_intlist([-2i64, -1].as_slice(), false, Kind::Float)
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
    fn coefficients_of_a_whole_grid_equal_each_steps_transition() {
        // σ varies by row and step (arm R): the K-column coefficients give each step's mean/std.
        tch::manual_seed(3);
        let g = Grid::new(5);
        let sigma = Tensor::rand([4, 5], (Kind::Float, Device::Cpu)) * 0.3 + 0.05;
        let x = Tensor::randn([4, 2, 3], (Kind::Float, Device::Cpu));
        let v = Tensor::randn([4, 2, 3], (Kind::Float, Device::Cpu));
        let co = StepTable::of_grid(g).coefficients(&sigma);
        for i in 0..5 {
            let tr = sde_transition(&x, &v, g.t(i), g.delta(), &sigma.select(1, i as i64));
            let col = |c: &Tensor| c.select(1, i as i64).view([-1, 1, 1]);
            let mean = &x * col(&co.alpha) + &v * col(&co.beta);
            assert_eq!((mean - &tr.mean).abs().max().double_value(&[]), 0.0);
            assert_eq!((col(&co.std) - &tr.std).abs().max().double_value(&[]), 0.0);
        }
    }

    #[test]
    fn gaussian_logp_of_a_chain_is_the_per_step_logp() {
        tch::manual_seed(4);
        let x = Tensor::randn([3, 4, 5, 2], (Kind::Float, Device::Cpu));
        let m = Tensor::randn([3, 4, 5, 2], (Kind::Float, Device::Cpu));
        let std = Tensor::rand([3, 4, 1, 1], (Kind::Float, Device::Cpu)) + 0.1;
        let all = gaussian_logp(&x, &m, &std, 3, 1);
        assert_eq!(all.size(), vec![3, 4]);
        for k in 0..4 {
            let one = gaussian_logp(&x.select(1, k), &m.select(1, k), &std.select(1, k), 3, 1);
            assert_eq!((one - all.select(1, k)).abs().max().double_value(&[]), 0.0);
        }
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
