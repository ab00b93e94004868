//! A fine-tuned SmolVLA written back as a LeRobot `save_pretrained` directory: LeRobot has no
//! adapters, so each adapted projection is written merged, `W + (α/r)·B·A`
//! (`smolvla::lora::Lora::merged`'s formula), with every other tensor of the model as it is,
//! under LeRobot's names; `config.json` and `vlm_config.json` as `smolvla::checkpoint::
//! save_config` writes them. A model loaded from a LeRobot directory also gets that directory's
//! processor pipelines (their statistics are the ones it was trained with) and tokenizer files
//! copied beside it; a model made from a preset has neither (no LeRobot tokenizer exists for
//! it), which the caller is told.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use smolvla::checkpoint::{Feature, Features, Io};
use smolvla::lora::TARGETS;
use smolvla::spec::tensor_specs;
use tch::{Kind, Tensor};

use super::{Origin, VlaModel};
use crate::error::{Result, TrainError};

/// The files of a LeRobot directory besides the weights and config that travel with it.
const CARRIED: &[&str] = &[
    "policy_preprocessor.json",
    "policy_postprocessor.json",
    "tokenizer.json",
    "tokenizer_config.json",
    "special_tokens_map.json",
];

fn io_err(file: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::File {
        path: file.into(),
        reason: e.to_string(),
    }
}

/// The model's tensors by LeRobot's names with the adapters merged in, in fp32.
pub fn merged_weights(model: &VlaModel) -> Result<Vec<(String, Tensor)>> {
    let vars = model.vs.variables();
    let c = &model.policy.cfg;
    let scale = if c.lora_rank > 0 {
        c.lora_alpha / c.lora_rank as f64
    } else {
        0.0
    };
    let adapted = |name: &str| -> Option<(Tensor, Tensor)> {
        let base = name.strip_suffix(".weight")?;
        TARGETS
            .iter()
            .find(|t| base.ends_with(&format!("self_attn.{t}")))?;
        let a = vars.get(&format!("{base}.lora_A.weight"))?;
        let b = vars.get(&format!("{base}.lora_B.weight"))?;
        Some((a.to_kind(Kind::Float), b.to_kind(Kind::Float)))
    };
    let mut out = Vec::new();
    for s in tensor_specs(&model.policy.model.cfg) {
        let w = vars.get(&s.name).ok_or_else(|| TrainError::Run {
            op: "export",
            reason: format!("the model has no variable {}", s.name),
        })?;
        let w = w.detach().to_kind(Kind::Float);
        let t = match adapted(&s.name) {
            Some((a, b)) => tch::no_grad(|| &w + b.matmul(&a) * scale),
            None => w,
        };
        out.push((s.name.clone(), t));
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out)
}

/// The features of a preset model on its suite: its cameras as `observation.images.<name>`,
/// the state and the action.
fn preset_io(model: &VlaModel, spec: &envs::SuiteSpec) -> Io {
    let feature = |kind: &str, shape: Vec<usize>| Feature {
        kind: kind.into(),
        shape,
    };
    let mut inputs: Vec<(String, Feature)> = spec
        .cameras
        .iter()
        .map(|c| {
            (
                format!("observation.images.{}", c.name),
                feature("VISUAL", vec![3, c.height, c.width]),
            )
        })
        .collect();
    inputs.push((
        "observation.state".into(),
        feature("STATE", vec![spec.obs_dim]),
    ));
    Io {
        cameras: inputs
            .iter()
            .filter(|(_, f)| f.kind == "VISUAL")
            .map(|(k, _)| k.clone())
            .collect(),
        state_dim: spec.obs_dim,
        action_dim: model.policy.cfg.act_dim,
        input_features: Features(inputs),
        output_features: Features(vec![(
            "action".into(),
            feature("ACTION", vec![model.policy.cfg.act_dim]),
        )]),
    }
}

/// Writes `model` as a LeRobot directory `dir` (created; must not hold a `model.safetensors`).
/// Returns the files written.
pub fn export_lerobot(model: &VlaModel, spec: &envs::SuiteSpec, dir: &Path) -> Result<Vec<String>> {
    let weights_file = dir.join("model.safetensors");
    if weights_file.exists() {
        return Err(TrainError::File {
            path: weights_file,
            reason: "already exists; export into a new directory".into(),
        });
    }
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let named = merged_weights(model)?;
    let meta = BTreeMap::from([("format".to_string(), "pt".to_string())]);
    let bytes = policy::weights::serialize(&named, &meta)?;
    std::fs::write(&weights_file, bytes).map_err(io_err(&weights_file))?;
    let mut written = vec!["model.safetensors".to_string()];
    let io = match &model.origin {
        Origin::Checkpoint { dir: src } => {
            let src = Path::new(src);
            let (_, io) = smolvla::checkpoint::read_config(src)
                .map_err(|e| TrainError::config("policy.checkpoint", e.to_string()))?;
            written.extend(copy_carried(src, dir)?);
            io
        }
        Origin::Preset { .. } => preset_io(model, spec),
    };
    smolvla::checkpoint::save_config(dir, &model.policy.model.cfg, &io).map_err(|e| {
        TrainError::Run {
            op: "export",
            reason: e.to_string(),
        }
    })?;
    written.extend(["config.json".to_string(), "vlm_config.json".to_string()]);
    Ok(written)
}

/// Copies the processor pipelines, the state files they name and the tokenizer files.
fn copy_carried(src: &Path, dst: &Path) -> Result<Vec<String>> {
    let mut names: Vec<String> = CARRIED.iter().map(|s| s.to_string()).collect();
    for pipeline in ["policy_preprocessor.json", "policy_postprocessor.json"] {
        let p = src.join(pipeline);
        let Ok(text) = std::fs::read_to_string(&p) else {
            continue;
        };
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| TrainError::File {
            path: p.clone(),
            reason: e.to_string(),
        })?;
        for step in v["steps"].as_array().into_iter().flatten() {
            if let Some(f) = step["state_file"].as_str() {
                names.push(f.to_string());
            }
        }
    }
    let mut copied = Vec::new();
    let mut seen = HashMap::new();
    for n in names {
        let from = src.join(&n);
        if seen.insert(n.clone(), ()).is_some() || !from.is_file() {
            continue;
        }
        std::fs::copy(&from, dst.join(&n)).map_err(io_err(&from))?;
        copied.push(n);
    }
    Ok(copied)
}
