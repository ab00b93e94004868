//! The exploration-noise arms (paper §3.3–§3.4; docs/controller.md). They differ in one live
//! variable, the SDE noise level σ used during data collection, and read features and values
//! only: nothing says which problem a slot is bound to, and every statistic is pooled over
//! slots.
//!
//! The crate owns the arms: the [`Arm`] trait the rollout calls, [`ArmKind`] and [`ArmConfig`]
//! (adding an arm is a variant there plus its module), and what each arm saves. It depends only on
//! `policy` (for [`policy::Sigma`] and tensors) and must not depend on `envs` or `train`: an arm
//! never sees which benchmark problem a slot is bound to.
//!
//! - [`Fixed`] (F) and [`Learned`] (R) in [`arm`];
//! - the uncertainty-gated controller (K), [`Controller`] in [`controller`]. Its rule is alone in
//!   [`rule`] (Eq. 1–3); its readings come from [`novelty`] (random network distillation),
//!   [`ensemble`] (the controller's own value heads) and [`stats`] (pooled EMA statistics);
//! - [`WarmUp`] in [`warmup`]: F or K behind a learned-noise warm-up that sets their constant;
//! - [`OnEuler`] in [`transition`]: F or K with σ as the std of ReinFlow's Euler transition
//!   instead of a Flow-SDE level (the ReinFlow re-run).
pub mod arm;
pub mod config;
pub mod controller;
pub mod ensemble;
pub mod kind;
pub mod novelty;
pub mod rule;
mod saved;
pub mod stats;
pub mod transition;
pub mod warmup;

pub use arm::{Arm, ArmError, Fixed, Learned, StepView, UpdateView};
pub use config::{ControllerConfig, RuleTable};
pub use controller::{Controller, StepRecord};
pub use kind::{ArmConfig, ArmKind};
pub use transition::{OnEuler, Transition};
pub use warmup::WarmUp;
