//! The SDE noise level σ of a batch of rows, as one owned type from the arm to the loss.
//!
//! An exploration arm returns a [`Sigma`] for each environment step, the rollout buffer stores it
//! with the step's samples, and the PPO update replays each stored chain under it. Whether σ is
//! learned is decided once, by the arm that returns it: every later stage reads the variant.

use tch::Tensor;

use crate::error::{PolicyError, Result};

/// Where the per-row, per-step noise level comes from, and which transition it drives.
#[derive(Debug)]
pub enum Sigma {
    /// One Flow-SDE level per row (`[B]`, f32), the same at every denoising step (arms F and K):
    /// the step's std is σ·sqrt(t/(1−t))·sqrt(Δ) around the Flow-SDE mean (paper §3.1).
    PerRow(Tensor),
    /// One std per row (`[B]`, f32) applied directly around the deterministic Euler step, as
    /// ReinFlow's fixed noise is (arms F and K with `arm.transition = euler`, the ReinFlow
    /// re-run, where their constant comes from the learned head's std).
    EulerPerRow(Tensor),
    /// σ per row, step and element from the policy's learned noise head (arm R), with gradient,
    /// around the Euler step.
    Learned,
}

impl Clone for Sigma {
    fn clone(&self) -> Self {
        self.map_rows(|t| t.shallow_clone())
    }
}

impl Sigma {
    /// One σ per row.
    pub fn per_row(values: &[f32]) -> Sigma {
        Sigma::PerRow(Tensor::from_slice(values))
    }

    /// The same σ for each of `rows` rows.
    pub fn constant(sigma: f32, rows: usize) -> Sigma {
        Sigma::per_row(&vec![sigma; rows])
    }

    /// The per-row levels `[B]`, or `None` when the noise head gives them.
    pub fn levels(&self) -> Option<&Tensor> {
        match self {
            Sigma::PerRow(t) | Sigma::EulerPerRow(t) => Some(t),
            Sigma::Learned => None,
        }
    }

    pub fn is_learned(&self) -> bool {
        matches!(self, Sigma::Learned)
    }

    /// The same variant over `f` of the per-row levels (a learned σ stays learned).
    pub fn map_rows(&self, f: impl FnOnce(&Tensor) -> Tensor) -> Sigma {
        match self {
            Sigma::PerRow(t) => Sigma::PerRow(f(t)),
            Sigma::EulerPerRow(t) => Sigma::EulerPerRow(f(t)),
            Sigma::Learned => Sigma::Learned,
        }
    }

    /// The level of the rows `index` (`[M]`, int64).
    pub fn rows(&self, index: &Tensor) -> Sigma {
        self.map_rows(|t| t.index_select(0, index))
    }

    /// The level of rows `start..start + len`.
    pub fn narrow(&self, start: i64, len: i64) -> Sigma {
        self.map_rows(|t| t.narrow(0, start, len))
    }

    /// The variant's name in errors.
    fn name(&self) -> &'static str {
        match self {
            Sigma::PerRow(_) => "Flow-SDE per row",
            Sigma::EulerPerRow(_) => "Euler per row",
            Sigma::Learned => "learned",
        }
    }

    /// The levels of consecutive groups of rows, joined in order. Only parts of one variant
    /// join: one arm decides which transition σ drives.
    pub fn cat(parts: &[Sigma]) -> Result<Sigma> {
        let Some(first) = parts.first() else {
            return Err(PolicyError::Invalid {
                op: "Sigma::cat",
                reason: "no parts to join".into(),
            });
        };
        if let Some(other) = parts
            .iter()
            .find(|p| std::mem::discriminant(*p) != std::mem::discriminant(first))
        {
            let same = parts
                .iter()
                .filter(|p| std::mem::discriminant(*p) == std::mem::discriminant(first))
                .count();
            return Err(PolicyError::Invalid {
                op: "Sigma::cat",
                reason: format!(
                    "{same} of {} parts are {} and another is {}: one arm decides whether σ is \
                     learned and which transition it drives",
                    parts.len(),
                    first.name(),
                    other.name()
                ),
            });
        }
        let rows: Vec<Tensor> = parts
            .iter()
            .filter_map(|p| p.levels().map(|t| t.shallow_clone()))
            .collect();
        Ok(first.map_rows(|_| Tensor::cat(&rows, 0)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(s: &Sigma) -> Vec<f32> {
        match s {
            Sigma::PerRow(t) | Sigma::EulerPerRow(t) => Vec::<f32>::try_from(t).unwrap(),
            Sigma::Learned => panic!("learned"),
        }
    }

    #[test]
    fn per_row_levels_select_narrow_and_join_in_row_order() {
        let s = Sigma::per_row(&[0.1, 0.2, 0.3, 0.4]);
        assert_eq!(values(&s.rows(&Tensor::from_slice(&[3i64, 1]))), [0.4, 0.2]);
        assert_eq!(values(&s.narrow(1, 2)), [0.2, 0.3]);
        let levels = Vec::<f32>::try_from(s.levels().unwrap()).unwrap();
        assert_eq!(levels, [0.1, 0.2, 0.3, 0.4]);
        assert!(Sigma::Learned.levels().is_none());
        let j = Sigma::cat(&[s.narrow(2, 2), Sigma::constant(0.25, 2)]).unwrap();
        assert_eq!(values(&j), [0.3, 0.4, 0.25, 0.25]);
    }

    #[test]
    fn learned_stays_learned_and_never_joins_a_per_row_level() {
        let l = Sigma::Learned;
        assert!(l.rows(&Tensor::from_slice(&[0i64])).is_learned());
        assert!(l.narrow(0, 1).is_learned());
        assert!(Sigma::cat(&[Sigma::Learned, Sigma::Learned])
            .unwrap()
            .is_learned());
        let e = Sigma::cat(&[Sigma::Learned, Sigma::constant(0.2, 1)]).unwrap_err();
        assert!(e.to_string().contains("one arm decides"), "{e}");
    }

    #[test]
    fn euler_levels_keep_their_variant_and_never_join_flow_sde_levels() {
        let e = Sigma::EulerPerRow(Tensor::from_slice(&[0.1f32, 0.2, 0.3]));
        let picked = e.rows(&Tensor::from_slice(&[2i64, 0]));
        assert!(matches!(picked, Sigma::EulerPerRow(_)));
        assert_eq!(values(&picked), [0.3, 0.1]);
        let j = Sigma::cat(&[e.narrow(0, 1), e.clone()]).unwrap();
        assert!(matches!(j, Sigma::EulerPerRow(_)));
        assert_eq!(values(&j), [0.1, 0.1, 0.2, 0.3]);
        let err = Sigma::cat(&[e, Sigma::constant(0.2, 1)]).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("Euler per row") && msg.contains("Flow-SDE per row"),
            "{msg}"
        );
    }
}
