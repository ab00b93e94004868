//! One module per group of subcommands.

pub mod bench;
pub mod campaign;
pub mod ckpt;
pub mod measure;
pub mod policy;
pub mod report;
pub mod run;
pub mod suite;
pub mod teacher;
