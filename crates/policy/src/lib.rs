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
//!   start), value head on detached features, learned noise head, `sample` over a fixed row-block
//!   geometry, `evaluate` replaying stored chains as one pass, and the behaviour-cloning loss.
//! - [`shortcut`]: the ShortCut flow (`policy.flow = "shortcut"`), a velocity field
//!   conditioned on the step size, and its self-consistency loss.
//! - [`agent::ChunkPolicy`]: what the trainer calls on any policy class (this one, SmolVLA);
//!   [`chain`]: the step masks, σ and log-densities every class shares.
//! - [`weights`]: safetensors I/O with stable tensor names.
//! - [`optim`]: AdamW with saveable state, in the three precision regimes.
//! - [`cpu`]: process-wide CPU settings: the answer to MKL's vendor check that gives AMD
//!   processors its AVX-512 kernels, and glibc's allocator thresholds.
//!
//! All initial values and all sampling noise come from generators the caller passes in.
pub mod agent;
pub mod chain;
pub mod config;
pub mod cpu;
pub mod error;
pub mod heads;
pub mod instr;
pub mod layers;
pub mod net;
pub mod optim;
pub mod packed;
pub mod policy;
pub mod sde;
pub mod shortcut;
pub mod sigma;
pub mod weights;

pub use config::{FlowKind, LogProbMode, NoiseHeadConfig, PolicyConfig, ShortcutConfig};

/// The sampler's arithmetic, as part of a scan instrument's name: the same weights give the same
/// per-episode outcomes only under the same sampler, so this changes whenever its operations do
/// (`s2`: the hoisted first layer and the affine step form of issue 14).
pub const SAMPLER_REVISION: &str = "s2";
pub use agent::{ChainGeometry, ChunkPolicy, Observation};
pub use error::{PolicyError, Result};
pub use policy::{Evaluation, FlowPolicy, Sample};
pub use sigma::Sigma;
