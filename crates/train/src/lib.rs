//! Behaviour cloning, rollout, PPO, canonical scans, run directories and campaigns.
pub mod bc;
pub mod bench;
pub mod campaign;
pub mod config;
pub mod dataset;
pub mod demos;
pub mod error;
pub mod limits;
pub mod model;
pub mod ppo;
pub mod pretrain;
pub mod rng;
pub mod rollout;
pub mod rundir;
pub mod scan;
pub mod suites;
pub mod teacher;
pub mod trainer;

pub use config::Config;
pub use error::{Result, TrainError};
