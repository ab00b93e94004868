//! Settings of the gated controller (arm K). Every threshold, hold-off, table cell and decay is
//! here with the value the paper ran as its default (paper §3.4, appendix "Controller").

use serde::{Deserialize, Serialize};

/// The 2×2 multiplier table M[novelty, competence] applied to σ0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuleTable {
    /// Novel state, low competence: explore most.
    pub novel_low: f64,
    /// Novel state, high competence.
    pub novel_high: f64,
    /// Familiar state, low competence (1.2 as run; the design notes' table sets 0.7).
    pub familiar_low: f64,
    /// Familiar state, high competence: explore least.
    pub familiar_high: f64,
}

impl Default for RuleTable {
    fn default() -> Self {
        RuleTable {
            novel_low: 1.4,
            novel_high: 1.0,
            familiar_low: 1.2,
            familiar_high: 0.4,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Base scale σ0.
    pub sigma0: f64,
    /// Clip of the scale.
    pub clip_min: f64,
    pub clip_max: f64,
    pub table: RuleTable,
    /// Novelty flag: standardized RND score above this (Φ(1.28) ≈ 0.90).
    pub z_novel: f64,
    /// Novelty flag needs at least this many scores seen (m ≥ 512).
    pub novelty_min_count: u64,
    /// Low-competence flag: standardized critic value below this …
    pub v_lo: f64,
    /// … or standardized ensemble spread above this.
    pub s_hi: f64,
    /// Competence flag is held off before this outer iteration (0–7 off, live from 8).
    pub competence_warmup: u64,
    /// Decay of every exponential moving mean/variance.
    pub decay: f64,
    /// Whitened RND inputs are clipped to ±this.
    pub whiten_clip: f64,
    /// A novelty score enters its statistics capped at mean + this·SD.
    pub novelty_cap_sd: f64,
    /// RND networks: Linear(F, hidden) – ReLU – Linear(hidden, out).
    pub rnd_hidden: usize,
    pub rnd_out: usize,
    /// Full-batch Adam steps of the predictor per outer iteration.
    pub predictor_steps: usize,
    pub predictor_lr: f64,
    /// Value heads of the ensemble; 1 means s = |V_ppo − V_head|/2.
    pub ensemble_size: usize,
    /// Epochs of MSE regression of each head per outer iteration.
    pub ensemble_epochs: usize,
    pub ensemble_lr: f64,
    /// Probability that a sample enters a head's bootstrap mask.
    pub ensemble_mask_p: f64,
    /// Rows per ensemble mini-batch within an epoch (0 = the full batch).
    pub ensemble_batch: usize,
    /// Added to every variance before its square root when standardizing or whitening, so a
    /// statistic that has seen one sample (variance 0) gives finite readings.
    pub stat_eps: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            sigma0: 0.3,
            clip_min: 0.1,
            clip_max: 0.7,
            table: RuleTable::default(),
            z_novel: 1.28,
            novelty_min_count: 512,
            v_lo: -0.5,
            s_hi: 1.0,
            competence_warmup: 8,
            decay: 0.99,
            whiten_clip: 5.0,
            novelty_cap_sd: 5.0,
            rnd_hidden: 256,
            rnd_out: 128,
            predictor_steps: 4,
            predictor_lr: 1e-3,
            ensemble_size: 5,
            ensemble_epochs: 4,
            ensemble_lr: 3e-4,
            ensemble_mask_p: 0.5,
            ensemble_batch: 0,
            stat_eps: 1e-8,
        }
    }
}

impl ControllerConfig {
    /// Range checks; errors are (field, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let err = |k: &str, r: String| Err((k.to_string(), r));
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(self.sigma0) {
            return err("sigma0", format!("must be positive, got {}", self.sigma0));
        }
        if !(pos(self.clip_min) && self.clip_min < self.clip_max && self.clip_max.is_finite()) {
            return err(
                "clip_min",
                format!(
                    "need 0 < clip_min < clip_max, got {} and {}",
                    self.clip_min, self.clip_max
                ),
            );
        }
        let t = &self.table;
        for (k, v) in [
            ("table.novel_low", t.novel_low),
            ("table.novel_high", t.novel_high),
            ("table.familiar_low", t.familiar_low),
            ("table.familiar_high", t.familiar_high),
        ] {
            if !pos(v) {
                return err(k, format!("must be positive, got {v}"));
            }
        }
        if !(self.decay > 0.0 && self.decay < 1.0) {
            return err("decay", format!("must be in (0, 1), got {}", self.decay));
        }
        for (k, v) in [
            ("whiten_clip", self.whiten_clip),
            ("novelty_cap_sd", self.novelty_cap_sd),
            ("predictor_lr", self.predictor_lr),
            ("ensemble_lr", self.ensemble_lr),
            ("stat_eps", self.stat_eps),
        ] {
            if !pos(v) {
                return err(k, format!("must be positive, got {v}"));
            }
        }
        for (k, v) in [
            ("z_novel", self.z_novel),
            ("v_lo", self.v_lo),
            ("s_hi", self.s_hi),
        ] {
            if !v.is_finite() {
                return err(k, "must be finite".into());
            }
        }
        if self.rnd_hidden == 0 || self.rnd_out == 0 {
            return err("rnd_hidden", "RND widths must be positive".into());
        }
        if self.ensemble_size == 0 {
            return err("ensemble_size", "must be at least 1".into());
        }
        if !(self.ensemble_mask_p > 0.0 && self.ensemble_mask_p <= 1.0) {
            return err(
                "ensemble_mask_p",
                format!("must be in (0, 1], got {}", self.ensemble_mask_p),
            );
        }
        Ok(())
    }

    /// The σ the table gives for a (novel, low-competence) cell, clipped (paper Eq. 3).
    pub fn cell_sigma(&self, novel: bool, low: bool) -> f64 {
        let t = &self.table;
        // M[n_i, ℓ_i] of Eq. 3, the cell of the 2×2 table the two flags of Eq. 1–2 index.
        let m = match (novel, low) {
            (true, true) => t.novel_low,
            (true, false) => t.novel_high,
            (false, true) => t.familiar_low,
            (false, false) => t.familiar_high,
        };
        // Eq. 3: σ_i^(t+1) = clip(σ0 · M[n_i, ℓ_i], 0.1, 0.7).
        (self.sigma0 * m).clamp(self.clip_min, self.clip_max)
    }
}
