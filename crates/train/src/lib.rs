//! Training: behaviour cloning, rollouts, PPO, canonical scans, the trainer, and run directories.
//!
//! The crate owns the run configuration ([`Config`]), everything that runs tensors to make or
//! score weights — [`pretrain`] (demonstrations → [`bc`]), [`rollout`] and [`chunk`] (one sample
//! per slot and chunk step), [`ppo`], [`scan`], the [`trainer`] loop and its checkpoints — and the
//! run directory ([`rundir`], its [`lock`]) and stop signals ([`stop`]). It builds on `policy`,
//! `smolvla` (the second policy class, [`vla`]; [`agent`] holds either class), `explore`,
//! `envs`, `ckpt` and `measure` (whose record types it writes) and must not depend on
//! `campaign` or the CLI. docs/architecture.md has the map, docs/training.md the details.
pub mod agent;
pub mod bc;
pub mod bench;
pub mod chunk;
pub mod config;
pub mod dataset;
pub mod demos;
pub mod error;
pub mod limits;
pub mod lock;
pub mod model;
pub mod policy_section;
pub mod ppo;
pub mod pretrain;
pub mod rng;
pub mod rollout;
pub mod rundir;
pub mod scan;
pub mod stop;
pub mod suites;
pub mod teacher;
pub mod trainer;
pub mod vla;

pub use config::Config;
pub use error::{Result, TrainError};
