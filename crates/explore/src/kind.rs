//! Which arm a run uses and its settings, and the one place an arm is built.
//!
//! Adding an arm is a variant of [`ArmKind`] (its name and its case in [`ArmKind::build`]) plus
//! the module that implements [`Arm`] for it; its settings, if it has any, are a field of
//! [`ArmConfig`]. Nothing else in the workspace matches on the arm.

use serde::{Deserialize, Serialize};

use crate::arm::{Arm, ArmError, Fixed, Learned};
use crate::config::ControllerConfig;
use crate::controller::Controller;
use crate::transition::{OnEuler, Transition};
use crate::warmup::WarmUp;

/// The exploration-noise arms of the paper (§3.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum ArmKind {
    /// One fixed σ everywhere (paper: 0.25; ablations 0.18 and 0.15).
    F,
    /// σ from the policy's learned noise head, in the style of ReinFlow.
    R,
    /// The uncertainty-gated controller (paper §3.4, Eq. 1–3).
    K,
}

impl ArmKind {
    pub const ALL: [ArmKind; 3] = [ArmKind::F, ArmKind::R, ArmKind::K];

    /// The arm's name in configurations, scan records and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            ArmKind::F => "F",
            ArmKind::R => "R",
            ArmKind::K => "K",
        }
    }

    /// Builds the arm. `feature_dim` is F of the policy's controller features, `value_hidden`
    /// the PPO value head's hidden widths, `seed` the run's seed.
    pub fn build(
        self,
        cfg: &ArmConfig,
        feature_dim: usize,
        value_hidden: &[usize],
        seed: u64,
    ) -> Result<Box<dyn Arm>, ArmError> {
        Ok(match self {
            ArmKind::F => Box::new(Fixed::new(cfg.fixed_sigma)),
            ArmKind::R => Box::new(Learned),
            ArmKind::K => Box::new(Controller::new(
                &cfg.controller,
                feature_dim,
                value_hidden,
                seed,
            )?),
        })
    }
}

impl std::fmt::Display for ArmKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The `[arm]` section of a run configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmConfig {
    /// `F` (fixed), `R` (learned noise head) or `K` (uncertainty-gated controller).
    pub kind: ArmKind,
    /// σ of arm F (paper: 0.25; ablations 0.18, 0.15).
    pub fixed_sigma: f64,
    /// Settings of arm K.
    pub controller: ControllerConfig,
    /// Arms F and K only: explore with the learned noise head (as R) for this many first outer
    /// iterations, then take their constant (F's σ, K's σ0) from the mean σ it applied
    /// (ReinFlow re-run, [`crate::warmup`]); 0 = off (the LIBERO campaign), 8 in `reinflow-gym`.
    pub learned_warmup: u64,
    /// Arms F and K only: which transition their σ drives, `flow-sde` (the level the Flow-SDE
    /// factor scales, paper §3.1; default) or `euler` (the std around the Euler step, as
    /// ReinFlow's noise; the ReinFlow re-run, [`crate::transition`]). Arm R always runs the
    /// Euler transition. Left out of config.json at its default, so older runs read alike.
    #[serde(skip_serializing_if = "Transition::is_flow_sde")]
    pub transition: Transition,
}

impl Default for ArmConfig {
    fn default() -> Self {
        ArmConfig {
            kind: ArmKind::F,
            fixed_sigma: 0.25,
            controller: ControllerConfig::default(),
            learned_warmup: 0,
            transition: Transition::FlowSde,
        }
    }
}

impl ArmConfig {
    /// Builds the configured arm (see [`ArmKind::build`]); for an arm with a constant σ (F, K),
    /// on the Euler transition ([`OnEuler`]) when `transition` says so, and behind the
    /// learned-noise warm-up ([`WarmUp`]) when `learned_warmup` is set. The arm it builds
    /// decides, step by step, whether σ is learned and which transition it drives: nothing
    /// downstream reads these settings.
    pub fn build(
        &self,
        feature_dim: usize,
        value_hidden: &[usize],
        seed: u64,
    ) -> Result<Box<dyn Arm>, ArmError> {
        let mut arm = self.kind.build(self, feature_dim, value_hidden, seed)?;
        if self.kind == ArmKind::R {
            return Ok(arm);
        }
        if self.transition == Transition::Euler {
            arm = Box::new(OnEuler::new(arm));
        }
        if self.learned_warmup == 0 {
            return Ok(arm);
        }
        Ok(Box::new(WarmUp::new(arm, self.learned_warmup)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use policy::Sigma;

    #[test]
    fn arm_kinds_read_and_write_as_their_letters() {
        for k in ArmKind::ALL {
            let json = serde_json::to_string(&k).unwrap();
            assert_eq!(json, format!("\"{}\"", k.as_str()));
            assert_eq!(serde_json::from_str::<ArmKind>(&json).unwrap(), k);
        }
        let e = serde_json::from_str::<ArmKind>("\"Z\"")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown variant") && e.contains("`K`"), "{e}");
    }

    #[test]
    fn each_kind_builds_the_arm_that_names_itself_so() {
        for k in ArmKind::ALL {
            let cfg = ArmConfig {
                kind: k,
                ..ArmConfig::default()
            };
            let arm = cfg.build(8, &[16], 1).unwrap();
            assert_eq!(arm.kind(), k);
        }
    }

    #[test]
    fn the_learned_warm_up_wraps_f_and_k_and_leaves_r_alone() {
        for k in ArmKind::ALL {
            let cfg = ArmConfig {
                kind: k,
                learned_warmup: 2,
                ..ArmConfig::default()
            };
            let mut arm = cfg.build(8, &[16], 1).unwrap();
            assert_eq!(arm.kind(), k);
            // Iterations 0 and 1 are the warm-up: every arm routes to the learned head.
            assert!(arm.begin_buffer(0, 3).is_learned());
            arm.applied_sigma(0, 0.2).unwrap();
            arm.applied_sigma(1, 0.4).unwrap();
            // Then F and K explore with their own σ again (its constant taken from 0.2, 0.4).
            assert_eq!(arm.begin_buffer(2, 3).is_learned(), k == ArmKind::R, "{k}");
        }
    }

    #[test]
    fn the_euler_transition_carries_f_and_ks_constant_after_the_warm_up() {
        for k in [ArmKind::F, ArmKind::K] {
            for warm in [2, 0] {
                let cfg = ArmConfig {
                    kind: k,
                    learned_warmup: warm,
                    transition: Transition::Euler,
                    ..ArmConfig::default()
                };
                let mut arm = cfg.build(8, &[16], 1).unwrap();
                if warm > 0 {
                    assert!(arm.begin_buffer(0, 3).is_learned());
                    arm.applied_sigma(0, 0.2).unwrap();
                    arm.applied_sigma(1, 0.4).unwrap();
                }
                let s = arm.begin_buffer(warm, 3);
                let Sigma::EulerPerRow(rows) = &s else {
                    panic!("{k}: {s:?}");
                };
                let rows = Vec::<f32>::try_from(rows).unwrap();
                // F's σ is the warm-up's mean (0.3) or its own 0.25; K's σ0 is scaled per
                // row by its table, so only F's is pinned here.
                if k == ArmKind::F {
                    let want = if warm > 0 { 0.3 } else { 0.25 };
                    assert!(rows.iter().all(|&r| (r - want).abs() < 1e-6), "{rows:?}");
                }
            }
        }
        // R ignores the setting (its transition is always the Euler one); the default is
        // Flow-SDE.
        let r = ArmConfig {
            kind: ArmKind::R,
            transition: Transition::Euler,
            ..ArmConfig::default()
        };
        assert!(r
            .build(8, &[16], 1)
            .unwrap()
            .begin_buffer(0, 3)
            .is_learned());
        let f = ArmConfig::default()
            .build(8, &[16], 1)
            .unwrap()
            .begin_buffer(0, 3);
        assert!(matches!(f, Sigma::PerRow(_)));
    }

    #[test]
    fn the_transition_reads_as_kebab_case_and_is_left_out_of_json_at_its_default() {
        let cfg: ArmConfig = serde_json::from_str(r#"{"transition": "euler"}"#).unwrap();
        assert_eq!(cfg.transition, Transition::Euler);
        let json = serde_json::to_string(&ArmConfig::default()).unwrap();
        assert!(!json.contains("transition"), "{json}");
        let e = serde_json::from_str::<ArmConfig>(r#"{"transition": "sde"}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("flow-sde") && e.contains("euler"), "{e}");
    }
}
