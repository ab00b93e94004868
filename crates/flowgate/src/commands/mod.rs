//! One module per group of subcommands.

pub mod ckpt;
pub mod measure;
pub mod run;
pub mod suite;
