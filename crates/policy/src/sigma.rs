//! The SDE noise level σ of a batch of rows, as one owned type from the arm to the loss.
//!
//! An exploration arm returns a [`Sigma`] for each environment step, the rollout buffer stores it
//! with the step's samples, and the PPO update replays each stored chain under it. Whether σ is
//! learned is decided once, by the arm that returns it: every later stage reads the variant.

use tch::Tensor;

use crate::error::{PolicyError, Result};

/// Where the per-row, per-step noise level comes from.
#[derive(Debug)]
pub enum Sigma {
    /// One σ per row (`[B]`, f32), the same at every denoising step (arms F and K).
    PerRow(Tensor),
    /// σ per row and step from the policy's learned noise head (arm R), with gradient.
    Learned,
}

impl Clone for Sigma {
    fn clone(&self) -> Self {
        match self {
            Sigma::PerRow(t) => Sigma::PerRow(t.shallow_clone()),
            Sigma::Learned => Sigma::Learned,
        }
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
            Sigma::PerRow(t) => Some(t),
            Sigma::Learned => None,
        }
    }

    pub fn is_learned(&self) -> bool {
        matches!(self, Sigma::Learned)
    }

    /// The level of the rows `index` (`[M]`, int64).
    pub fn rows(&self, index: &Tensor) -> Sigma {
        match self {
            Sigma::PerRow(t) => Sigma::PerRow(t.index_select(0, index)),
            Sigma::Learned => Sigma::Learned,
        }
    }

    /// The level of rows `start..start + len`.
    pub fn narrow(&self, start: i64, len: i64) -> Sigma {
        match self {
            Sigma::PerRow(t) => Sigma::PerRow(t.narrow(0, start, len)),
            Sigma::Learned => Sigma::Learned,
        }
    }

    /// The levels of consecutive groups of rows, joined in order. A learned level joins only
    /// learned levels.
    pub fn cat(parts: &[Sigma]) -> Result<Sigma> {
        let learned = parts.iter().filter(|p| p.is_learned()).count();
        if learned == parts.len() {
            return Ok(Sigma::Learned);
        }
        if learned > 0 {
            return Err(PolicyError::Invalid {
                op: "Sigma::cat",
                reason: format!(
                    "{learned} of {} parts are learned and the others per row: one arm decides \
                     whether σ is learned",
                    parts.len()
                ),
            });
        }
        let rows: Vec<&Tensor> = parts
            .iter()
            .map(|p| match p {
                Sigma::PerRow(t) => t,
                Sigma::Learned => unreachable!("counted above"),
            })
            .collect();
        Ok(Sigma::PerRow(Tensor::cat(&rows, 0)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(s: &Sigma) -> Vec<f32> {
        match s {
            Sigma::PerRow(t) => Vec::<f32>::try_from(t).unwrap(),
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
}
