//! A fine-tuned SmolVLA written back as a LeRobot `save_pretrained` directory: LeRobot has no
//! adapters, so each adapted projection is written merged, `W + (α/r)·B·A`
//! (`smolvla::lora::Lora::merged`'s formula), with every other tensor of the model as it is,
//! under LeRobot's names; `config.json` and `vlm_config.json` as `smolvla::checkpoint::
//! save_config` writes them. A model loaded from a LeRobot directory also gets that directory's
//! processor pipelines (their statistics are the ones it was trained with) and tokenizer files
//! copied beside it. A model made from a preset gets processors written from its own
//! statistics (the demonstrations' state mean and SD; no action statistics: its chunks are in
//! the env's units) and a `tokenizer.json` that gives every word of the suite's instructions
//! the id [`super::tokens::hashed`] gives it, so LeRobot's own pre-processor feeds the model
//! what flowgate fed it.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use smolvla::checkpoint::{Feature, Features, Io};
use smolvla::lora::TARGETS;
use smolvla::normalize::NormMode;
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
///
/// Every file is written into a staging folder inside `dir` first and then moved into place,
/// the weights last: a killed or failed export leaves no half-written file under a LeRobot name
/// (at most a hidden `.export.tmp-PID` folder after a kill), and a directory that holds
/// `model.safetensors` holds the whole export. Files of an earlier, unfinished export are
/// replaced.
pub fn export_lerobot(model: &VlaModel, spec: &envs::SuiteSpec, dir: &Path) -> Result<Vec<String>> {
    let weights_file = dir.join(WEIGHTS);
    if weights_file.exists() {
        return Err(TrainError::File {
            path: weights_file,
            reason: "already exists; export into a new directory".into(),
        });
    }
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let stage = dir.join(format!(".export.tmp-{}", std::process::id()));
    if stage.exists() {
        std::fs::remove_dir_all(&stage).map_err(io_err(&stage))?;
    }
    std::fs::create_dir(&stage).map_err(io_err(&stage))?;
    let result = write_export(model, spec, &stage).and_then(|written| {
        let (weights, rest): (Vec<&String>, Vec<&String>) =
            written.iter().partition(|n| n.as_str() == WEIGHTS);
        for name in rest.into_iter().chain(weights) {
            let (from, to) = (stage.join(name), dir.join(name));
            std::fs::rename(&from, &to).map_err(|e| TrainError::File {
                path: to.clone(),
                reason: format!("moving the exported file into place: {e}"),
            })?;
        }
        ckpt::atomic::sync_dir(dir).map_err(|e| TrainError::Run {
            op: "export",
            reason: e.to_string(),
        })?;
        Ok(written)
    });
    // The staging folder holds nothing a reader needs once the files moved (or failed to).
    let _ = std::fs::remove_dir_all(&stage);
    result
}

const WEIGHTS: &str = "model.safetensors";

/// Every file of the export into `dir` (the staging folder).
fn write_export(model: &VlaModel, spec: &envs::SuiteSpec, dir: &Path) -> Result<Vec<String>> {
    let weights_file = dir.join(WEIGHTS);
    let named = merged_weights(model)?;
    let meta = BTreeMap::from([("format".to_string(), "pt".to_string())]);
    let bytes = policy::weights::serialize(&named, &meta)?;
    std::fs::write(&weights_file, bytes).map_err(io_err(&weights_file))?;
    let mut written = vec![WEIGHTS.to_string()];
    let io = match &model.origin {
        Origin::Checkpoint { dir: src } => {
            let src = Path::new(src);
            let (_, io) = smolvla::checkpoint::read_config(src)
                .map_err(|e| TrainError::config("policy.checkpoint", e.to_string()))?;
            written.extend(copy_carried(src, dir)?);
            io
        }
        Origin::Preset { .. } => {
            let io = preset_io(model, spec);
            written.extend(write_processors(model, &io, dir)?);
            written.extend(write_hash_tokenizer(model, spec, dir)?);
            io
        }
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

/// The statistics file both written pipelines name (LeRobot's own files hold every feature's
/// statistics in each).
const PRE_STATS: &str = "policy_preprocessor_step_5_normalizer_processor.safetensors";
const POST_STATS: &str = "policy_postprocessor_step_0_unnormalizer_processor.safetensors";

fn write_json(file: &Path, v: &serde_json::Value) -> Result<()> {
    let text = serde_json::to_string_pretty(v).expect("json") + "\n";
    std::fs::write(file, text).map_err(io_err(file))
}

/// `policy_preprocessor.json` / `policy_postprocessor.json` as LeRobot 0.6.1's
/// `make_smolvla_pre_post_processors` writes them, with the model's state statistics (and its
/// action statistics, where it has them) in both state files.
fn write_processors(model: &VlaModel, io: &Io, dir: &Path) -> Result<Vec<String>> {
    let c = &model.policy.model.cfg;
    let mut stats: Vec<(String, Tensor)> =
        [model.policy.normalizer.as_ref(), model.actions.as_ref()]
            .into_iter()
            .flatten()
            .flat_map(|n| {
                n.stats
                    .iter()
                    .map(|(k, t)| (k.clone(), t.to_kind(Kind::Float)))
            })
            .collect();
    stats.sort_by(|a, b| a.0.cmp(&b.0));
    let bytes = policy::weights::serialize(&stats, &BTreeMap::new())?;
    for f in [PRE_STATS, POST_STATS] {
        std::fs::write(dir.join(f), &bytes).map_err(io_err(&dir.join(f)))?;
    }
    let mut norm_map =
        serde_json::json!({"VISUAL": "IDENTITY", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"});
    for n in [model.policy.normalizer.as_ref(), model.actions.as_ref()]
        .into_iter()
        .flatten()
    {
        for (ty, mode) in &n.modes {
            norm_map[ty] = match mode {
                NormMode::Identity => "IDENTITY",
                NormMode::MeanStd => "MEAN_STD",
                NormMode::MinMax => "MIN_MAX",
            }
            .into();
        }
    }
    let feats = |f: &Features| {
        serde_json::Value::Object(
            f.0.iter()
                .map(|(k, v)| {
                    (
                        k.clone(),
                        serde_json::json!({"type": v.kind, "shape": v.shape}),
                    )
                })
                .collect(),
        )
    };
    let mut all = feats(&io.input_features);
    for (k, v) in feats(&io.output_features).as_object().expect("object") {
        all[k] = v.clone();
    }
    let device = serde_json::json!({"registry_name": "device_processor",
        "config": {"device": "cpu", "float_dtype": null}});
    let pre = serde_json::json!({"name": "policy_preprocessor", "steps": [
        {"registry_name": "rename_observations_processor", "config": {"rename_map": {}}},
        {"registry_name": "to_batch_processor", "config": {}},
        {"registry_name": "smolvla_new_line_processor", "config": {}},
        {"registry_name": "tokenizer_processor", "config": {"max_length": c.tokenizer_max_length,
            "task_key": "task", "padding_side": "right", "padding": c.pad_language_to,
            "truncation": true}},
        device.clone(),
        {"registry_name": "normalizer_processor", "config": {"eps": 1e-8, "features": all,
            "norm_map": norm_map.clone()}, "state_file": PRE_STATS},
    ]});
    let post = serde_json::json!({"name": "policy_postprocessor", "steps": [
        {"registry_name": "unnormalizer_processor", "config": {"eps": 1e-8,
            "features": feats(&io.output_features), "norm_map": norm_map},
            "state_file": POST_STATS},
        device,
    ]});
    write_json(&dir.join("policy_preprocessor.json"), &pre)?;
    write_json(&dir.join("policy_postprocessor.json"), &post)?;
    Ok([
        "policy_preprocessor.json",
        PRE_STATS,
        "policy_postprocessor.json",
        POST_STATS,
    ]
    .map(String::from)
    .to_vec())
}

/// The pad token of a written tokenizer: id 0, what [`super::tokens::hashed`] pads with.
const PAD: &str = "<pad>";

/// A `tokenizer.json` (WordLevel, lower-cased, split on every non-alphanumeric character, no
/// special tokens added) whose vocabulary maps each word of the suite's instructions to its
/// hashed id, and a `tokenizer_config.json` naming `<pad>` (id 0). Words whose hashes collide
/// are rewritten to the first of them by the normalizer (a WordLevel vocabulary holds one word
/// per id: transformers re-serialises it and drops the others). A word outside the suite's
/// instructions becomes the pad id (with a true mask), where the hash gives it an id of its own.
fn write_hash_tokenizer(
    model: &VlaModel,
    spec: &envs::SuiteSpec,
    dir: &Path,
) -> Result<Vec<String>> {
    let vocab_size = model.policy.model.cfg.vlm.text_config.vocab_size;
    let mut by_id: BTreeMap<i64, Vec<String>> = BTreeMap::new();
    for t in &spec.tasks {
        let words: Vec<String> = t
            .instruction
            .split(|c: char| !c.is_alphanumeric())
            .filter(|w| !w.is_empty())
            .map(str::to_lowercase)
            .collect();
        let (ids, _) = super::tokens::hashed(&[words.join(" ")], vocab_size, words.len(), true);
        let ids = Vec::<i64>::try_from(ids.view([-1])).expect("ids");
        for (w, id) in words.into_iter().zip(ids) {
            let group = by_id.entry(id).or_default();
            if !group.contains(&w) {
                group.push(w);
            }
        }
    }
    let mut vocab = serde_json::Map::new();
    vocab.insert(PAD.into(), 0.into());
    let mut normalizers = vec![serde_json::json!({"type": "Lowercase"})];
    for (id, mut words) in by_id {
        words.sort();
        for other in &words[1..] {
            normalizers.push(serde_json::json!({"type": "Replace",
                "pattern": {"Regex": format!("(?<![\\p{{L}}\\p{{N}}]){other}(?![\\p{{L}}\\p{{N}}])")},
                "content": words[0]}));
        }
        vocab.insert(words[0].clone(), id.into());
    }
    // Every other id gets a token no text can produce (the pre-tokenizer removes `<`, `>` and
    // `_`), so the vocabulary has no holes.
    let used: std::collections::HashSet<i64> = vocab.values().filter_map(|v| v.as_i64()).collect();
    for id in 0..vocab_size as i64 {
        if !used.contains(&id) {
            vocab.insert(format!("<unused_{id}>"), id.into());
        }
    }
    let tok = serde_json::json!({
        "version": "1.0", "truncation": null, "padding": null,
        "added_tokens": [{"id": 0, "content": PAD, "single_word": false, "lstrip": false,
            "rstrip": false, "normalized": false, "special": true}],
        "normalizer": {"type": "Sequence", "normalizers": normalizers},
        "pre_tokenizer": {"type": "Split", "pattern": {"Regex": "[^\\p{L}\\p{N}]+"},
            "behavior": "Removed", "invert": false},
        "post_processor": null, "decoder": null,
        "model": {"type": "WordLevel", "vocab": vocab, "unk_token": PAD},
    });
    let cfg = serde_json::json!({"backend": "tokenizers", "pad_token": PAD, "unk_token": PAD,
        "model_max_length": model.policy.model.cfg.tokenizer_max_length,
        "tokenizer_class": "PreTrainedTokenizerFast"});
    write_json(&dir.join("tokenizer.json"), &tok)?;
    write_json(&dir.join("tokenizer_config.json"), &cfg)?;
    Ok(vec![
        "tokenizer.json".into(),
        "tokenizer_config.json".into(),
    ])
}
