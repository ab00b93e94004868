//! SmolVLA's model file: flowgate's model format (`flowgate.model/1`) with metadata
//! `flowgate.policy_kind = "smolvla"`. Tensors: every variable of the policy under its own
//! name — the model's under LeRobot's state-dict names (`model.…`, so the file's base weights
//! are a LeRobot `model.safetensors` by name), the adapters under PEFT's (`….lora_A.weight`),
//! `value.*`, `noise.*` — plus LeRobot's statistics as `vla_norm.state.<feature>.<stat>` and
//! `vla_norm.action.<feature>.<stat>`, plus the arm's `controller.*`. Metadata:
//! `flowgate.smolvla.model` (LeRobot's `SmolVLAConfig` fields), `.vlm` (the backbone's sizes),
//! `.policy` (`VlaPolicyConfig`), `.origin`, `.cameras`, `.norms` (each statistic set's eps,
//! modes and feature types), `flowgate.precision`.

use std::collections::{BTreeMap, HashMap};

use policy::optim::Precision;
use policy::weights;
use serde_json::json;
use smolvla::config::VlmConfig;
use smolvla::normalize::{NormMode, Normalizer};
use smolvla::{Init, SmolVlaConfig, VlaPolicy, VlaPolicyConfig};
use tch::Tensor;

use super::{new_store, Origin, VlaModel};
use crate::error::{Result, TrainError};
use crate::model::{ARM_PREFIX, MODEL_FORMAT};

pub const KIND_KEY: &str = "flowgate.policy_kind";
const NORM_PREFIX: &str = "vla_norm.";

/// Whether a model file holds a SmolVLA (its metadata says so).
pub fn is_vla_file(bytes: &[u8], file: &str) -> Result<bool> {
    let (_, header) =
        safetensors::SafeTensors::read_metadata(bytes).map_err(|e| TrainError::File {
            path: file.into(),
            reason: format!("not a safetensors file: {e}"),
        })?;
    Ok(header
        .metadata()
        .as_ref()
        .and_then(|m| m.get(KIND_KEY))
        .is_some_and(|k| k == "smolvla"))
}

fn mode_name(m: NormMode) -> &'static str {
    match m {
        NormMode::Identity => "IDENTITY",
        NormMode::MeanStd => "MEAN_STD",
        NormMode::MinMax => "MIN_MAX",
    }
}

fn mode_of(s: &str) -> Option<NormMode> {
    match s {
        "IDENTITY" => Some(NormMode::Identity),
        "MEAN_STD" => Some(NormMode::MeanStd),
        "MIN_MAX" => Some(NormMode::MinMax),
        _ => None,
    }
}

fn sorted<V: Clone>(m: &HashMap<String, V>) -> BTreeMap<String, V> {
    m.iter().map(|(k, v)| (k.clone(), v.clone())).collect()
}

/// A normaliser's tensors (under `vla_norm.<set>.`) and its settings as JSON.
fn norm_out(set: &str, n: &Normalizer, named: &mut Vec<(String, Tensor)>) -> serde_json::Value {
    for (k, t) in &n.stats {
        named.push((format!("{NORM_PREFIX}{set}.{k}"), t.shallow_clone()));
    }
    let modes: BTreeMap<String, &str> = n
        .modes
        .iter()
        .map(|(k, m)| (k.clone(), mode_name(*m)))
        .collect();
    json!({ "eps": n.eps, "modes": modes, "types": sorted(&n.types) })
}

fn norm_in(
    set: &str,
    v: &serde_json::Value,
    tensors: &mut HashMap<String, Tensor>,
    bad: &dyn Fn(String) -> TrainError,
) -> Result<Normalizer> {
    let what = format!("metadata flowgate.smolvla.norms.{set}");
    let mut modes = HashMap::new();
    for (k, m) in v["modes"].as_object().into_iter().flatten() {
        let mode = m
            .as_str()
            .and_then(mode_of)
            .ok_or_else(|| bad(format!("{what}: mode {m} of {k} is unknown")))?;
        modes.insert(k.clone(), mode);
    }
    let types = v["types"]
        .as_object()
        .into_iter()
        .flatten()
        .map(|(k, t)| (k.clone(), t.as_str().unwrap_or_default().to_string()))
        .collect();
    let prefix = format!("{NORM_PREFIX}{set}.");
    let keys: Vec<String> = tensors
        .keys()
        .filter(|k| k.starts_with(&prefix))
        .cloned()
        .collect();
    let stats = keys
        .into_iter()
        .map(|k| {
            let t = tensors.remove(&k).expect("listed");
            (k[prefix.len()..].to_string(), t.to_kind(tch::Kind::Float))
        })
        .collect();
    Ok(Normalizer {
        eps: v["eps"]
            .as_f64()
            .ok_or_else(|| bad(format!("{what}: eps is missing")))?,
        modes,
        types,
        stats,
    })
}

/// What the metadata says the model is.
struct Meta {
    mcfg: SmolVlaConfig,
    vcfg: VlaPolicyConfig,
    origin: Origin,
    cameras: Vec<String>,
}

/// The `flowgate.smolvla.*` entries (through `get`, which names a missing or malformed one).
fn read_meta(
    get: &dyn Fn(&str) -> Result<serde_json::Value>,
    bad: &dyn Fn(String) -> TrainError,
) -> Result<Meta> {
    fn typed<T: serde::de::DeserializeOwned>(
        get: &dyn Fn(&str) -> Result<serde_json::Value>,
        bad: &dyn Fn(String) -> TrainError,
        k: &str,
    ) -> Result<T> {
        serde_json::from_value(get(k)?)
            .map_err(|e| bad(format!("metadata flowgate.smolvla.{k}: {e}")))
    }
    let mut mcfg: SmolVlaConfig = typed(get, bad, "model")?;
    mcfg.vlm = typed::<VlmConfig>(get, bad, "vlm")?;
    mcfg.validate().map_err(|e| bad(e.to_string()))?;
    Ok(Meta {
        mcfg,
        vcfg: typed(get, bad, "policy")?,
        origin: typed(get, bad, "origin")?,
        cameras: typed(get, bad, "cameras")?,
    })
}

impl VlaModel {
    /// The model file: every policy tensor, the statistics, and `extra` (the arm's).
    pub fn to_bytes(&self, extra: &[(String, Tensor)]) -> Result<Vec<u8>> {
        let mut named = weights::named_variables(&self.vs);
        let mut norms = serde_json::Map::new();
        if let Some(n) = &self.policy.normalizer {
            norms.insert("state".into(), norm_out("state", n, &mut named));
        }
        if let Some(n) = &self.actions {
            norms.insert("action".into(), norm_out("action", n, &mut named));
        }
        named.extend(extra.iter().map(|(n, t)| (n.clone(), t.shallow_clone())));
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let js = |v: serde_json::Value| v.to_string();
        let m = &self.policy.model.cfg;
        let meta = BTreeMap::from([
            ("flowgate.format".to_string(), MODEL_FORMAT.to_string()),
            (KIND_KEY.to_string(), "smolvla".to_string()),
            ("flowgate.smolvla.model".into(), js(json!(m))),
            ("flowgate.smolvla.vlm".into(), js(json!(m.vlm))),
            ("flowgate.smolvla.policy".into(), js(json!(self.policy.cfg))),
            ("flowgate.smolvla.origin".into(), js(json!(self.origin))),
            ("flowgate.smolvla.cameras".into(), js(json!(self.cameras))),
            ("flowgate.smolvla.norms".into(), js(json!(norms))),
            (
                "flowgate.precision".to_string(),
                self.precision.as_str().to_string(),
            ),
        ]);
        Ok(weights::serialize(&named, &meta)?)
    }

    /// Rebuilds a SmolVLA from its model file, in `precision` (the file's own when `None`);
    /// returns it and the arm's tensors. Every variable must be in the file with its shape;
    /// a tensor that is neither the policy's, its statistics nor an arm's is an error.
    pub fn from_bytes(
        bytes: &[u8],
        file: &str,
        precision: Option<Precision>,
    ) -> Result<(VlaModel, Vec<(String, Tensor)>)> {
        let (named, meta) = weights::deserialize(bytes, file)?;
        let bad = |reason: String| TrainError::File {
            path: file.into(),
            reason,
        };
        let get = |k: &str| -> Result<serde_json::Value> {
            let full = format!("flowgate.smolvla.{k}");
            let s = meta
                .get(&full)
                .ok_or_else(|| bad(format!("metadata {full} is missing")))?;
            serde_json::from_str(s).map_err(|e| bad(format!("metadata {full}: {e}")))
        };
        let Meta {
            mcfg,
            vcfg,
            origin,
            cameras,
        } = read_meta(&get, &bad)?;
        let file_precision = meta
            .get("flowgate.precision")
            .and_then(|p| Precision::parse(p))
            .ok_or_else(|| bad("metadata flowgate.precision is missing or unknown".into()))?;
        check_size(&named, &mcfg, &bad)?;
        let precision = precision.unwrap_or(file_precision);
        let vs = new_store(precision);
        let mut policy = VlaPolicy::new(&vs.root(), &mcfg, &vcfg, Init::Zeros, 0)
            .map_err(|e| bad(e.to_string()))?;
        let unused = weights::load_into(&vs, &named, file, &[""])?;
        let (mut rest, extra) = sort_unused(named, &unused, &bad)?;
        let norms = get("norms")?;
        if let Some(v) = norms.get("state") {
            policy.normalizer = Some(norm_in("state", v, &mut rest, &bad)?);
        }
        let actions = match norms.get("action") {
            Some(v) => Some(norm_in("action", v, &mut rest, &bad)?),
            None => None,
        };
        if let Some(n) = rest.keys().next() {
            return Err(bad(format!("tensor {n} belongs to no statistics set")));
        }
        let model = VlaModel {
            vs,
            policy,
            precision,
            origin,
            cameras,
            actions,
        };
        Ok((model, extra))
    }
}

/// The metadata sizes the model built here: it must not ask for more weights than the file
/// holds values (a forged header could ask for any amount of memory).
fn check_size(
    named: &[(String, Tensor)],
    mcfg: &SmolVlaConfig,
    bad: &dyn Fn(String) -> TrainError,
) -> Result<()> {
    let have: f64 = named.iter().map(|(_, t)| t.numel() as f64).sum();
    let need: f64 = smolvla::spec::tensor_specs(mcfg)
        .iter()
        .map(|s| s.numel() as f64)
        .sum();
    if need > have {
        return Err(bad(format!(
            "metadata flowgate.smolvla.model describes a model of {need} weights, but the \
             file holds {have} values"
        )));
    }
    Ok(())
}

/// The file's tensors the policy did not take (`unused`), sorted: statistics tensors by name,
/// and the arm's in file order; any other is an error.
fn sort_unused(
    named: Vec<(String, Tensor)>,
    unused: &[String],
    bad: &dyn Fn(String) -> TrainError,
) -> Result<(HashMap<String, Tensor>, weights::Named)> {
    let mut rest: HashMap<String, Tensor> = HashMap::new();
    let mut extra = Vec::new();
    for (n, t) in named {
        if !unused.contains(&n) {
            continue;
        }
        if n.starts_with(ARM_PREFIX) {
            extra.push((n, t));
        } else if n.starts_with(NORM_PREFIX) {
            rest.insert(n, t);
        } else {
            return Err(bad(format!(
                "tensor {n} is not a variable of this policy, its statistics nor an arm's \
                 ({ARM_PREFIX}*) tensor: the file holds another model's tensors"
            )));
        }
    }
    Ok((rest, extra))
}
