//! The exploration-noise arms (paper §3.3–§3.4, SPEC §4). They differ in one live variable, the
//! SDE noise level σ used during data collection, and read features and values only: no task
//! identity enters this crate.
//!
//! - [`Fixed`] (F) and [`Learned`] (R) in [`arm`];
//! - the uncertainty-gated controller (K) in `controller` — its rule is `rule.rs`, Eq. 1–3.
pub mod arm;
pub mod config;

pub use arm::{Arm, ArmError, Fixed, Learned, SigmaPlan, StepView, UpdateView};
pub use config::{ControllerConfig, RuleTable};
