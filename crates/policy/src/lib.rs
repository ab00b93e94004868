//! The flow-matching policy of flowgate (paper §3.1; docs/training.md), over libtorch through
//! `tch`.
//!
//! It owns the model and its sampler — the policy's tensors, Flow-SDE sampling with exact
//! log-densities, the noise level [`Sigma`] that arms hand it — and the optimizer; it depends on
//! no other crate of the workspace (no environments, no arms, no run directories). See
//! docs/architecture.md for the map.
//!
//! - [`sde`]: the grid, the ODE step and the Flow-SDE Gaussian transition with its log-density.
//! - [`FlowPolicy`]: instruction-conditioned velocity field ([`net::VelocityNet`], an MLP to
//!   start), value head on detached features, learned noise head, `sample`/`evaluate` over a fixed
//!   row-block geometry, and the behaviour-cloning loss.
//! - [`weights`]: safetensors I/O with stable tensor names.
//! - [`optim`]: AdamW with saveable state, in the three precision regimes.
//!
//! All initial values and all sampling noise come from generators the caller passes in.
pub mod config;
pub mod error;
pub mod heads;
pub mod instr;
pub mod layers;
pub mod net;
pub mod optim;
pub mod policy;
pub mod sde;
pub mod sigma;
pub mod weights;

pub use config::{LogProbMode, NoiseHeadConfig, PolicyConfig};
pub use error::{PolicyError, Result};
pub use policy::{Evaluation, FlowPolicy, Sample};
pub use sigma::Sigma;
