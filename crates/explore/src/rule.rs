//! The controller's rule, paper §3.4, Eq. 1–3. Per slot i, from the readings of step t:
//!
//! ```text
//! (1)  n_i = 1[z_i > 1.28] ∧ 1[m ≥ 512]                         novel
//! (2)  ℓ_i = (1[v_i < −0.5] ∨ 1[s_i > 1.0]) ∧ 1[o ≥ 8]           low competence
//! (3)  σ_i^(t+1) = clip(σ0 · M[n_i, ℓ_i], 0.1, 0.7)              applied at step t+1
//! ```
//!
//! with σ0 = 0.3 and M[novel,low] = 1.4, M[novel,high] = 1.0, M[familiar,low] = 1.2,
//! M[familiar,high] = 0.4, so σ ∈ {0.42, 0.30, 0.36, 0.12} and the clip alters none of them.
//! z_i is the standardized novelty score, m the number of scores the novelty statistic has seen,
//! v_i and s_i the standardized critic value and ensemble spread, o the outer iteration. Every
//! number above is a field of [`ControllerConfig`] with the paper's value as its default.

use crate::config::ControllerConfig;

/// Eq. 1. `m` counts the scores the novelty statistic had seen when `z` was standardized: the
/// earlier steps' scores, not the current one (which enters only after standardizing).
pub fn novel(z: f64, m: u64, cfg: &ControllerConfig) -> bool {
    z > cfg.z_novel && m >= cfg.novelty_min_count
}

/// Eq. 2. `iteration` is the outer iteration o of the rollout buffer being collected.
pub fn low_competence(v: f64, s: f64, iteration: u64, cfg: &ControllerConfig) -> bool {
    (v < cfg.v_lo || s > cfg.s_hi) && iteration >= cfg.competence_warmup
}

/// Eq. 3: the table cell times σ0, clipped.
pub fn sigma(novel: bool, low: bool, cfg: &ControllerConfig) -> f64 {
    cfg.cell_sigma(novel, low)
}

/// The four cells of M, for the logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Cell {
    NovelLow,
    NovelHigh,
    FamiliarLow,
    FamiliarHigh,
}

impl Cell {
    pub const ALL: [Cell; 4] = [
        Cell::NovelLow,
        Cell::NovelHigh,
        Cell::FamiliarLow,
        Cell::FamiliarHigh,
    ];

    pub fn of(novel: bool, low: bool) -> Cell {
        match (novel, low) {
            (true, true) => Cell::NovelLow,
            (true, false) => Cell::NovelHigh,
            (false, true) => Cell::FamiliarLow,
            (false, false) => Cell::FamiliarHigh,
        }
    }

    pub fn flags(self) -> (bool, bool) {
        match self {
            Cell::NovelLow => (true, true),
            Cell::NovelHigh => (true, false),
            Cell::FamiliarLow => (false, true),
            Cell::FamiliarHigh => (false, false),
        }
    }

    pub fn index(self) -> usize {
        self as usize
    }

    /// The log key, the same words as the [`crate::RuleTable`] fields.
    pub fn name(self) -> &'static str {
        match self {
            Cell::NovelLow => "novel_low",
            Cell::NovelHigh => "novel_high",
            Cell::FamiliarLow => "familiar_low",
            Cell::FamiliarHigh => "familiar_high",
        }
    }
}

/// σ of every cell, in [`Cell::ALL`] order: the values Eq. 3 can produce.
pub fn reachable(cfg: &ControllerConfig) -> [f64; 4] {
    Cell::ALL.map(|c| {
        let (n, l) = c.flags();
        sigma(n, l, cfg)
    })
}
