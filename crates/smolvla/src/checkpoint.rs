//! LeRobot `save_pretrained` directories in and out (docs/smolvla.md):
//! - `config.json`: the policy's `SmolVLAConfig` (`"type": "smolvla"`), its input/output features
//!   in LeRobot's order (camera order = the order of the image features);
//! - `vlm_config.json` (ours; LeRobot takes the backbone's config from the hub by
//!   `vlm_model_name`): `SmolVLMConfig.to_dict()`. Without it, `vlm_model_name` must be
//!   SmolVLM2-500M, whose sizes are built in;
//! - `model.safetensors` by LeRobot's state-dict names, every name and shape checked;
//! - `policy_preprocessor.json` / `policy_postprocessor.json` and the safetensors their
//!   `normalizer_processor` / `unnormalizer_processor` steps name (`<feature>.<stat>` tensors).

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::Path;

use serde::de::{Deserializer, MapAccess, Visitor};
use serde::Deserialize;
use tch::{nn::VarStore, Tensor};

use crate::config::{SmolVlaConfig, VlmConfig, SMOLVLM2_500M};
use crate::error::{Result, SmolVlaError};
use crate::spec::tensor_specs;

fn err(file: &Path, reason: impl Into<String>) -> SmolVlaError {
    SmolVlaError::Checkpoint {
        file: file.display().to_string(),
        reason: reason.into(),
    }
}

fn read(file: &Path) -> Result<Vec<u8>> {
    std::fs::read(file).map_err(|source| SmolVlaError::Io {
        file: file.display().to_string(),
        source,
    })
}

fn read_json(file: &Path) -> Result<serde_json::Value> {
    let bytes = read(file)?;
    serde_json::from_slice(&bytes).map_err(|e| err(file, e.to_string()))
}

/// One input or output feature of a LeRobot config.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
pub struct Feature {
    #[serde(rename = "type")]
    pub kind: String,
    pub shape: Vec<usize>,
}

/// Features in the order the JSON object lists them (LeRobot iterates its dicts in that order;
/// serde_json's map would sort them).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Features(pub Vec<(String, Feature)>);

impl<'de> Deserialize<'de> for Features {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Features;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a map of features")
            }
            fn visit_map<A: MapAccess<'de>>(
                self,
                mut m: A,
            ) -> std::result::Result<Features, A::Error> {
                let mut v = Vec::new();
                while let Some((k, f)) = m.next_entry::<String, Feature>()? {
                    v.push((k, f));
                }
                Ok(Features(v))
            }
        }
        d.deserialize_map(V)
    }
}

#[derive(Deserialize)]
struct PolicyHeader {
    #[serde(rename = "type")]
    kind: String,
    #[serde(default)]
    input_features: Features,
    #[serde(default)]
    output_features: Features,
}

/// What a directory's config says about the inputs.
#[derive(Debug, Clone)]
pub struct Io {
    /// Image feature names, in camera order.
    pub cameras: Vec<String>,
    /// `observation.state` width.
    pub state_dim: usize,
    /// `action` width.
    pub action_dim: usize,
    pub input_features: Features,
    pub output_features: Features,
}

/// Reads `config.json` (+ `vlm_config.json`): the model configuration and the features.
pub fn read_config(dir: &Path) -> Result<(SmolVlaConfig, Io)> {
    let file = dir.join("config.json");
    let bytes = read(&file)?;
    let head: PolicyHeader =
        serde_json::from_slice(&bytes).map_err(|e| err(&file, e.to_string()))?;
    if head.kind != "smolvla" {
        return Err(err(
            &file,
            format!("type = {:?}, expected \"smolvla\"", head.kind),
        ));
    }
    let mut cfg: SmolVlaConfig =
        serde_json::from_slice(&bytes).map_err(|e| err(&file, e.to_string()))?;
    let vfile = dir.join("vlm_config.json");
    cfg.vlm = if vfile.exists() {
        serde_json::from_value::<VlmConfig>(read_json(&vfile)?)
            .map_err(|e| err(&vfile, e.to_string()))?
    } else if cfg.vlm_model_name == SMOLVLM2_500M {
        VlmConfig::default()
    } else {
        return Err(err(
            &vfile,
            format!(
                "missing: vlm_model_name {:?} is not {SMOLVLM2_500M}, so the backbone's sizes must be written out",
                cfg.vlm_model_name
            ),
        ));
    };
    cfg.validate().map_err(|e| err(&file, e.to_string()))?;
    let width = |fs: &Features, key: &str| {
        fs.0.iter()
            .find(|(k, _)| k == key)
            .and_then(|(_, f)| f.shape.first().copied())
            .ok_or_else(|| err(&file, format!("no feature {key} with a shape")))
    };
    let io = Io {
        cameras: head
            .input_features
            .0
            .iter()
            .filter(|(_, f)| f.kind == "VISUAL")
            .map(|(k, _)| k.clone())
            .collect(),
        state_dim: width(&head.input_features, "observation.state")?,
        action_dim: width(&head.output_features, "action")?,
        input_features: head.input_features,
        output_features: head.output_features,
    };
    Ok((cfg, io))
}

/// Copies `file`'s tensors into the variables of `vs` (built by `SmolVla::new` on the store's
/// root), casting to the variables' kind. Every missing, unexpected or wrongly shaped tensor is
/// named in the error.
pub fn load_weights(vs: &VarStore, cfg: &SmolVlaConfig, file: &Path) -> Result<()> {
    let bytes = read(file)?;
    let fname = file.display().to_string();
    let (named, _) =
        policy::weights::deserialize(&bytes, &fname).map_err(|e| err(file, e.to_string()))?;
    let specs = tensor_specs(cfg);
    let by_name: HashMap<&str, &Tensor> = named.iter().map(|(n, t)| (n.as_str(), t)).collect();
    let wanted: HashMap<&str, &[i64]> = specs
        .iter()
        .map(|s| (s.name.as_str(), s.shape.as_slice()))
        .collect();
    let mut problems = Vec::new();
    for s in &specs {
        match by_name.get(s.name.as_str()) {
            None => problems.push(format!("missing tensor {}", s.name)),
            Some(t) if t.size() != s.shape => problems.push(format!(
                "tensor {} has shape {:?}, the model needs {:?}",
                s.name,
                t.size(),
                s.shape
            )),
            _ => {}
        }
    }
    for (n, _) in &named {
        if !wanted.contains_key(n.as_str()) {
            problems.push(format!("unexpected tensor {n}"));
        }
    }
    if !problems.is_empty() {
        let n = problems.len();
        problems.truncate(20);
        return Err(err(
            file,
            format!("{n} problem(s): {}", problems.join("; ")),
        ));
    }
    let vars = vs.variables();
    for s in &specs {
        let var = vars.get(&s.name).ok_or_else(|| {
            err(
                file,
                format!(
                    "the model has no variable {} (built under a sub-path?)",
                    s.name
                ),
            )
        })?;
        let mut dst = var.shallow_clone();
        let src = by_name[s.name.as_str()];
        tch::no_grad(|| dst.copy_(&src.to_kind(var.kind()).to_device(var.device())));
    }
    Ok(())
}

/// Writes the model's parameters by LeRobot's names (safetensors `{"format": "pt"}`, sorted).
pub fn save_weights(vs: &VarStore, cfg: &SmolVlaConfig, file: &Path) -> Result<()> {
    let vars = vs.variables();
    let mut named = Vec::new();
    for s in tensor_specs(cfg) {
        let t = vars
            .get(&s.name)
            .ok_or_else(|| err(file, format!("the model has no variable {}", s.name)))?;
        named.push((s.name.clone(), t.shallow_clone()));
    }
    named.sort_by(|a, b| a.0.cmp(&b.0));
    let meta: BTreeMap<String, String> = [("format".to_string(), "pt".to_string())].into();
    let bytes = policy::weights::serialize(&named, &meta).map_err(|e| err(file, e.to_string()))?;
    std::fs::write(file, bytes).map_err(|source| SmolVlaError::Io {
        file: file.display().to_string(),
        source,
    })
}

/// Writes a LeRobot-loadable `config.json` (type, features, the model fields) and our
/// `vlm_config.json` beside the weights.
pub fn save_config(dir: &Path, cfg: &SmolVlaConfig, io: &Io) -> Result<()> {
    let feats = |f: &Features| {
        serde_json::Value::Object(
            f.0.iter()
                .map(|(k, v)| (k.clone(), serde_json::to_value(v).expect("feature")))
                .collect(),
        )
    };
    let mut v = serde_json::to_value(cfg).expect("config serializes");
    let obj = v.as_object_mut().expect("object");
    obj.insert("type".into(), "smolvla".into());
    obj.insert("input_features".into(), feats(&io.input_features));
    obj.insert("output_features".into(), feats(&io.output_features));
    let vlm = serde_json::to_value(&cfg.vlm).expect("vlm config serializes");
    for (name, value) in [("config.json", v), ("vlm_config.json", vlm)] {
        let file = dir.join(name);
        let text = serde_json::to_string_pretty(&value).expect("json") + "\n";
        std::fs::write(&file, text).map_err(|source| SmolVlaError::Io {
            file: file.display().to_string(),
            source,
        })?;
    }
    Ok(())
}
