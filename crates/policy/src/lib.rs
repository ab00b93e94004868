//! The flow-matching policy of flowgate (paper §3.1, SPEC §2), over libtorch through `tch`.
//!
//! - [`sde`]: the grid, the ODE step and the Flow-SDE Gaussian transition with its log-density.
//! - [`FlowPolicy`]: instruction-conditioned velocity field ([`net::VelocityNet`], an MLP to
//!   start), value head on detached features, learned noise head, `sample`/`evaluate` over a fixed
//!   row-block geometry, and the behaviour-cloning loss.
//! - [`shortcut`]: the ShortCut flow (`policy.flow = "shortcut"`), a velocity field
//!   conditioned on the step size, and its self-consistency loss.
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
pub mod shortcut;
pub mod weights;

pub use config::{FlowKind, LogProbMode, NoiseHeadConfig, PolicyConfig, ShortcutConfig};
pub use error::{PolicyError, Result};
pub use policy::{Evaluation, FlowPolicy, Sample, Sigma};
