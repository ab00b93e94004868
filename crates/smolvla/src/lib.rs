//! LeRobot 0.6.1's SmolVLA on tch, flowgate's vision-language-action policy class
//! (docs/smolvla.md).
//!
//! - [`config`]: LeRobot's `SmolVLAConfig` fields and the SmolVLM backbone's sizes.
//! - [`spec`]: every parameter by LeRobot's state-dict name, shape, group and trainability.
//! - [`model::SmolVla`]: SigLIP → pixel shuffle → SmolLM2 prefix, encoded once into a
//!   [`model::PrefixCache`]; the action expert's velocity `v(x_t, t | cache)`.
//! - [`flow`]: Euler sampling and the flow-matching loss over any [`flow::PrefixVelocity`].
//! - [`vla::VlaPolicy`]: the model as a policy PPO can train — Flow-SDE sampling with
//!   log-densities (`policy::sde`, `policy::chain`), replay of stored chains, BC loss, value
//!   and noise heads, LoRA adapters ([`lora`]) and the paper's trainable surface; it
//!   implements `policy::ChunkPolicy`, the trait the trainer holds either policy class by.
pub mod checkpoint;
pub mod config;
pub mod decoder;
pub mod error;
pub mod flops;
pub mod flow;
pub mod layers;
pub mod lora;
pub mod model;
pub mod normalize;
pub mod pipeline;
pub mod preprocess;
pub mod sample;
pub mod spec;
pub mod tokenize;
pub mod vision;
pub mod vla;
pub mod vla_config;

pub use config::SmolVlaConfig;
pub use error::{Result, SmolVlaError};
pub use flow::{PrefixVelocity, Trajectory};
pub use layers::Init;
pub use model::{PrefixCache, PrefixInputs, SmolVla, Velocity};
pub use vla::{TrainGroup, ValueInput, VlaPolicy, VlaPolicyConfig};
