//! Task-collapse instruments: the measurement half of flowgate (SPEC §5–§6).
//!
//! Everything here works on scan records — flowgate's own `scans/*.json` or the interchange CSV
//! that other trainers' logs convert to — and has no deep-learning dependency, so it builds in
//! seconds and can audit any trainer.
pub mod scan;
