//! The exploration-noise arms (paper §3.3–§3.4, SPEC §4). They differ in one live variable, the
//! SDE noise level σ used during data collection, and read features and values only: nothing
//! says which problem a slot is bound to, and every statistic is pooled over slots.
//!
//! - [`Fixed`] (F) and [`Learned`] (R) in [`arm`];
//! - the uncertainty-gated controller (K), [`Controller`] in [`controller`]. Its rule is alone in
//!   [`rule`] (Eq. 1–3); its readings come from [`novelty`] (random network distillation),
//!   [`ensemble`] (the controller's own value heads) and [`stats`] (pooled EMA statistics);
//! - [`WarmUp`] in [`warmup`]: F or K behind a learned-noise warm-up that sets their constant.
pub mod arm;
pub mod config;
pub mod controller;
pub mod ensemble;
pub mod novelty;
pub mod rule;
mod saved;
pub mod stats;
pub mod warmup;

pub use arm::{Arm, ArmError, Fixed, Learned, SigmaPlan, StepView, UpdateView};
pub use config::{ControllerConfig, RuleTable};
pub use controller::{Controller, StepRecord};
pub use warmup::WarmUp;
