//! Task-collapse instruments: the measurement half of flowgate (paper §4–§5; docs/measure.md).
//!
//! Everything here works on scan records — flowgate's own `scans/*.json` or the interchange CSV
//! that other trainers' logs convert to — and has no deep-learning dependency, so it builds in
//! seconds and can audit any trainer.
//!
//! Inputs are loaded by [`input::load`] into one model (runs → scans → per-task counts) with
//! incomplete scans marked; [`tare`] supplies thresholds; [`collapse`], [`survival`],
//! [`rescoring`] and [`allocation`] read that model; [`screen`] reads return-valued results;
//! [`stats`] holds the plain statistics and [`plot`] the figures; [`report`] assembles all of
//! them into a campaign's `report.md`/`report.html`. [`scan`] and [`log`] are the on-disk records
//! of a run (a scan, an iteration), written by the trainer and read only through this crate.
//!
//! Of the workspace it uses only `ckpt` (the report's parameter-movement section reads
//! checkpoints); it must never depend on libtorch or on the trainer.
pub mod allocation;
pub mod collapse;
pub mod error;
pub mod input;
pub mod log;
pub mod plot;
pub mod report;
pub mod rescoring;
pub mod returns;
pub mod scan;
pub mod screen;
pub mod seeds;
pub mod stats;
pub mod survival;
pub mod table;
pub mod tare;
pub mod target;

pub use error::{Error, Result};
