//! The ReinFlow re-run's warm-up of arms F and K (paper appendix, the state-based families): for
//! its first `iterations` outer iterations a run explores with the policy's learned noise head,
//! as arm R does; from then on its constant — F's fixed σ, K's base scale σ0 — is the mean σ the
//! learned head applied over those iterations, measured by each run from its own warm-up. F and
//! K therefore diverge from R at iteration `iterations` and still differ from each other in one
//! thing only: whether that constant is held fixed or gated.
//!
//! The wrapped arm sees every step and update of the warm-up too (K's statistics and networks
//! learn from them), but its σ is not used until the constant is taken.

use std::collections::HashMap;

use tch::Tensor;

use policy::Sigma;

use crate::arm::{Arm, ArmError, StepView, UpdateView};
use crate::kind::ArmKind;

/// Arm F or K behind a learned-noise warm-up.
pub struct WarmUp {
    inner: Box<dyn Arm>,
    iterations: u64,
    /// Iteration of the buffer being collected.
    iteration: u64,
    /// Σ of the per-iteration mean applied σ, and how many iterations it holds.
    sum: f64,
    count: u64,
    /// The constant, once taken.
    constant: Option<f64>,
}

const SUM: &str = "warmup.sigma_sum";
const COUNT: &str = "warmup.count";
const CONSTANT: &str = "warmup.constant";

fn err(reason: String) -> ArmError {
    ArmError::Other {
        arm: "warm-up",
        reason,
    }
}

impl WarmUp {
    /// `inner` must accept a constant ([`Arm::set_constant`]); `iterations` ≥ 1.
    pub fn new(inner: Box<dyn Arm>, iterations: u64) -> Result<WarmUp, ArmError> {
        if iterations == 0 {
            return Err(err("the warm-up needs at least one iteration".into()));
        }
        Ok(WarmUp {
            inner,
            iterations,
            iteration: 0,
            sum: 0.0,
            count: 0,
            constant: None,
        })
    }

    /// Whether iteration `it` explores with the learned noise head.
    pub fn learned_at(&self, it: u64) -> bool {
        it < self.iterations
    }

    /// The constant taken at the end of the warm-up, if it has ended.
    pub fn constant(&self) -> Option<f64> {
        self.constant
    }

    /// Takes the constant once every warm-up iteration has reported its σ.
    fn take_constant(&mut self) -> Result<(), ArmError> {
        if self.constant.is_some() {
            return Ok(());
        }
        if self.count != self.iterations {
            return Err(err(format!(
                "iteration {} begins with σ reported for {} of the {} warm-up iterations",
                self.iteration, self.count, self.iterations
            )));
        }
        let c = self.sum / self.count as f64;
        self.inner.set_constant(c)?;
        self.constant = Some(c);
        Ok(())
    }
}

impl Arm for WarmUp {
    fn kind(&self) -> ArmKind {
        self.inner.kind()
    }

    fn begin_buffer(&mut self, iteration: u64, slots: usize) -> Sigma {
        self.iteration = iteration;
        let sigma = self.inner.begin_buffer(iteration, slots);
        if self.learned_at(iteration) {
            Sigma::Learned
        } else {
            sigma
        }
    }

    fn observe(&mut self, step: StepView) -> Result<Sigma, ArmError> {
        let sigma = self.inner.observe(step)?;
        Ok(if self.learned_at(self.iteration) {
            Sigma::Learned
        } else {
            sigma
        })
    }

    fn update(&mut self, batch: UpdateView) -> Result<(), ArmError> {
        self.inner.update(batch)
    }

    fn applied_sigma(&mut self, iteration: u64, mean: f64) -> Result<(), ArmError> {
        if self.learned_at(iteration) {
            if iteration != self.count {
                return Err(err(format!(
                    "σ of warm-up iteration {iteration} reported after {} iterations",
                    self.count
                )));
            }
            if !mean.is_finite() || mean <= 0.0 {
                return Err(err(format!(
                    "learned σ of iteration {iteration} is {mean}: no constant can be taken"
                )));
            }
            self.sum += mean;
            self.count += 1;
            if self.count == self.iterations {
                self.take_constant()?;
            }
        }
        Ok(())
    }

    fn take_log(&mut self) -> serde_json::Map<String, serde_json::Value> {
        let mut m = self.inner.take_log();
        m.insert(
            "warmup_constant".into(),
            self.constant.map_or(serde_json::Value::Null, |c| c.into()),
        );
        m
    }

    fn model_tensors(&self) -> Vec<(String, Tensor)> {
        self.inner.model_tensors()
    }

    fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut v = self.inner.state_tensors();
        v.push((SUM.into(), Tensor::from_slice(&[self.sum])));
        v.push((COUNT.into(), Tensor::from_slice(&[self.count as i64])));
        v.push((
            CONSTANT.into(),
            Tensor::from_slice(&[self.constant.unwrap_or(f64::NAN)]),
        ));
        v
    }

    fn load(
        &mut self,
        model: &HashMap<String, Tensor>,
        state: &HashMap<String, Tensor>,
    ) -> Result<(), ArmError> {
        let scalar_f = |name: &str| -> Result<f64, ArmError> {
            let t = state.get(name).ok_or_else(|| ArmError::State {
                arm: "warm-up",
                name: name.into(),
            })?;
            Ok(t.to_kind(tch::Kind::Double).double_value(&[0]))
        };
        let (sum, count, constant) = (scalar_f(SUM)?, scalar_f(COUNT)?, scalar_f(CONSTANT)?);
        self.inner.load(model, state)?;
        self.sum = sum;
        self.count = count as u64;
        self.constant = None;
        if constant.is_finite() {
            self.inner.set_constant(constant)?;
            self.constant = Some(constant);
        }
        Ok(())
    }

    fn set_constant(&mut self, sigma: f64) -> Result<(), ArmError> {
        self.inner.set_constant(sigma)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::Fixed;

    /// σ per row, or `None` for the learned head.
    fn rows(s: &Sigma) -> Option<Vec<f32>> {
        s.levels().map(|t| Vec::<f32>::try_from(t).unwrap())
    }

    fn feed(w: &mut WarmUp, sigmas: &[f64]) {
        for (it, &s) in sigmas.iter().enumerate() {
            let it = it as u64;
            assert_eq!(
                rows(&w.begin_buffer(it, 2)),
                if it < 8 {
                    None
                } else {
                    Some(vec![w.constant().unwrap() as f32; 2])
                }
            );
            w.applied_sigma(it, s).unwrap();
        }
    }

    #[test]
    fn fixed_arm_takes_the_mean_learned_sigma_of_its_first_eight_iterations() {
        let mut w = WarmUp::new(Box::new(Fixed::new(0.25)), 8).unwrap();
        let s = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8];
        feed(&mut w, &s);
        // (0.1 + … + 0.8) / 8 = 3.6 / 8 = 0.45, not the configured 0.25.
        assert!((w.constant().unwrap() - 0.45).abs() < 1e-12);
        assert_eq!(rows(&w.begin_buffer(8, 3)), Some(vec![0.45f32; 3]));
        // Later iterations' σ does not move the constant.
        w.applied_sigma(8, 0.9).unwrap();
        assert!((w.constant().unwrap() - 0.45).abs() < 1e-12);
    }

    #[test]
    fn warm_up_state_round_trips_mid_warm_up_and_after() {
        for n in [3usize, 9] {
            let mut w = WarmUp::new(Box::new(Fixed::new(0.25)), 8).unwrap();
            let s: Vec<f64> = (0..n).map(|i| 0.2 + 0.01 * i as f64).collect();
            feed(&mut w, &s);
            let state: HashMap<String, Tensor> = w.state_tensors().into_iter().collect();
            let mut back = WarmUp::new(Box::new(Fixed::new(0.25)), 8).unwrap();
            back.load(&HashMap::new(), &state).unwrap();
            assert_eq!(
                (back.sum, back.count, back.constant),
                (w.sum, w.count, w.constant)
            );
            assert_eq!(
                rows(&back.begin_buffer(n as u64, 1)),
                rows(&w.begin_buffer(n as u64, 1))
            );
        }
    }

    #[test]
    fn a_missing_or_out_of_order_report_is_refused() {
        let mut w = WarmUp::new(Box::new(Fixed::new(0.25)), 8).unwrap();
        assert!(w.applied_sigma(1, 0.2).is_err());
        assert!(w.applied_sigma(0, f64::NAN).is_err());
        assert!(WarmUp::new(Box::new(Fixed::new(0.25)), 0).is_err());
        assert!(crate::arm::Learned.set_constant(0.3).is_err());
    }
}
