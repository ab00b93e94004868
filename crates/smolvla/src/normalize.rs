//! State and action normalisation with the statistics LeRobot 0.6.1's processors save:
//! `policy_preprocessor.json` names a `normalizer_processor` step whose `state_file`
//! (`policy_preprocessor_step_<i>_normalizer_processor.safetensors`) holds `<feature>.<stat>`
//! tensors; `policy_postprocessor.json`'s `unnormalizer_processor` holds the same for the
//! action. MEAN_STD: (x − mean)/(std + eps), inverse x·std + mean; MIN_MAX: 2(x − min)/(max −
//! min) − 1 (eps where max = min); IDENTITY: unchanged.

use std::collections::HashMap;
use std::path::Path;

use tch::{Kind, Tensor};

use crate::error::{Result, SmolVlaError};

fn err(file: &Path, reason: impl Into<String>) -> SmolVlaError {
    SmolVlaError::Checkpoint {
        file: file.display().to_string(),
        reason: reason.into(),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NormMode {
    Identity,
    MeanStd,
    MinMax,
}

/// One processor step's statistics and modes.
#[derive(Debug)]
pub struct Normalizer {
    pub eps: f64,
    /// Feature type (`STATE`, `ACTION`, `VISUAL`) → mode.
    pub modes: HashMap<String, NormMode>,
    /// Feature name → its type.
    pub types: HashMap<String, String>,
    /// `<feature>.<stat>` → f32 tensor.
    pub stats: HashMap<String, Tensor>,
}

impl Normalizer {
    /// Reads the step registered as `registry` (`normalizer_processor` or
    /// `unnormalizer_processor`) of `dir/pipeline` and its state file.
    pub fn from_pipeline(dir: &Path, pipeline: &str, registry: &str) -> Result<Normalizer> {
        let file = dir.join(pipeline);
        let text = std::fs::read_to_string(&file).map_err(|source| SmolVlaError::Io {
            file: file.display().to_string(),
            source,
        })?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| err(&file, e.to_string()))?;
        let steps = v["steps"]
            .as_array()
            .ok_or_else(|| err(&file, "no steps list"))?;
        let step = steps
            .iter()
            .find(|s| s["registry_name"] == registry)
            .ok_or_else(|| err(&file, format!("no {registry} step")))?;
        let c = &step["config"];
        let eps = c["eps"].as_f64().unwrap_or(1e-8);
        let mut modes = HashMap::new();
        for (ty, m) in c["norm_map"].as_object().into_iter().flatten() {
            let mode = match m.as_str() {
                Some("IDENTITY") => NormMode::Identity,
                Some("MEAN_STD") => NormMode::MeanStd,
                Some("MIN_MAX") => NormMode::MinMax,
                other => {
                    return Err(err(&file, format!("norm_map.{ty} = {other:?}: only IDENTITY, MEAN_STD and MIN_MAX are implemented")))
                }
            };
            modes.insert(ty.clone(), mode);
        }
        let types = c["features"]
            .as_object()
            .into_iter()
            .flatten()
            .filter_map(|(k, f)| f["type"].as_str().map(|t| (k.clone(), t.to_string())))
            .collect();
        let state_file = step["state_file"]
            .as_str()
            .ok_or_else(|| err(&file, format!("the {registry} step names no state_file")))?;
        let sfile = dir.join(state_file);
        let bytes = std::fs::read(&sfile).map_err(|source| SmolVlaError::Io {
            file: sfile.display().to_string(),
            source,
        })?;
        let (named, _) = policy::weights::deserialize(&bytes, &sfile.display().to_string())
            .map_err(|e| err(&sfile, e.to_string()))?;
        let stats = named
            .into_iter()
            .map(|(n, t)| (n, t.to_kind(Kind::Float)))
            .collect();
        Ok(Normalizer {
            eps,
            modes,
            types,
            stats,
        })
    }

    fn stat(&self, key: &str, name: &str) -> Result<Tensor> {
        self.stats
            .get(&format!("{key}.{name}"))
            .map(|t| t.shallow_clone())
            .ok_or_else(|| SmolVlaError::Invalid {
                op: "normalize",
                reason: format!("no statistic {key}.{name}"),
            })
    }

    fn mode(&self, key: &str) -> NormMode {
        self.types
            .get(key)
            .and_then(|t| self.modes.get(t))
            .copied()
            .unwrap_or(NormMode::Identity)
    }

    /// Normalises feature `key` (`observation.state`, `action`), or inverts it.
    pub fn apply(&self, key: &str, x: &Tensor, inverse: bool) -> Result<Tensor> {
        let mode = self.mode(key);
        // LeRobot skips features without statistics.
        if mode == NormMode::Identity
            || !self.stats.keys().any(|k| k.starts_with(&format!("{key}.")))
        {
            return Ok(x.shallow_clone());
        }
        let x = x.to_kind(Kind::Float);
        Ok(match mode {
            NormMode::MeanStd => {
                let (mean, std) = (self.stat(key, "mean")?, self.stat(key, "std")?);
                if inverse {
                    x * std + mean
                } else {
                    (x - mean) / (std + self.eps)
                }
            }
            NormMode::MinMax => {
                let (lo, hi) = (self.stat(key, "min")?, self.stat(key, "max")?);
                let d = &hi - &lo;
                let d = d.full_like(self.eps).where_self(&d.eq(0.0), &d);
                if inverse {
                    (x + 1.0) / 2.0 * d + lo
                } else {
                    (x - lo) * 2.0 / d - 1.0
                }
            }
            NormMode::Identity => unreachable!("handled above"),
        })
    }
}
