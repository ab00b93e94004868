//! `flowgate policy info | sample | export`: what a policy class holds (parameters by group,
//! trainable and frozen), one loaded LeRobot SmolVLA run on given inputs, and a fine-tuned
//! SmolVLA written back as a LeRobot directory (docs/smolvla.md).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use smolvla::spec::{count_by_group, tensor_specs};
use smolvla::SmolVlaConfig;
use tch::{nn::VarStore, Device, Kind, Tensor};

use super::run::ConfigArgs;

#[derive(Debug, Subcommand)]
pub enum PolicyCommand {
    /// Parameter count by group (trainable vs frozen) of a policy class: `policy.kind = "mlp"`
    /// (the flow policy of the built-in suite, default) or `"smolvla"` (LeRobot's SmolVLA:
    /// `policy.smolvla.preset = default|tiny`, `policy.smolvla.<field>`, or
    /// `policy.checkpoint = DIR` of a LeRobot directory)
    Info(InfoArgs),
    /// Run a LeRobot SmolVLA directory on given inputs: preprocessed inputs, intermediates and
    /// the chunk out (tensor names in docs/smolvla.md)
    Sample(SampleArgs),
    /// Write a SmolVLA checkpoint of a run as a LeRobot directory, LoRA adapters merged into
    /// the projections (docs/smolvla.md, "In the trainer")
    Export(ExportArgs),
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// A checkpoint directory (`RUN/ckpt/iter_NNNNNN`) or an exported model file
    #[arg(long, value_name = "DIR|FILE")]
    pub ckpt: PathBuf,
    /// The LeRobot directory to write (must not hold a model.safetensors)
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// The run's configuration (its suite gives a preset model's camera and state features)
    #[command(flatten)]
    pub config: ConfigArgs,
}

#[derive(Debug, Args)]
pub struct InfoArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Print JSON
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct SampleArgs {
    /// A LeRobot `save_pretrained` directory (config.json, model.safetensors, processors)
    #[arg(long, value_name = "DIR")]
    pub checkpoint: PathBuf,
    /// safetensors with `image.<camera>`, optional `image_mask.<camera>`, `state`, `noise`, and
    /// `lang_tokens` + `lang_masks` or a `tasks` metadata entry (JSON list of instructions)
    #[arg(long, value_name = "IN.safetensors")]
    pub inputs: PathBuf,
    /// Where to write the preprocessed inputs, intermediates and the chunk
    #[arg(long, value_name = "OUT.safetensors")]
    pub out: PathBuf,
    /// Compare every tensor of OUT with the same name in this file (e.g. a LeRobot fixture) and
    /// fail above --tol
    #[arg(long, value_name = "FILE")]
    pub compare: Option<PathBuf>,
    #[arg(long, default_value_t = 1e-5)]
    pub tol: f64,
    /// Intra-op threads
    #[arg(long, default_value_t = 1)]
    pub threads: i32,
    /// Parameter kind: fp32 or bf16
    #[arg(long, default_value = "fp32")]
    pub precision: String,
}

pub fn run(c: PolicyCommand) -> Result<()> {
    match c {
        PolicyCommand::Info(a) => info(a),
        PolicyCommand::Sample(a) => sample(a),
        PolicyCommand::Export(a) => export(a),
    }
}

fn export(a: ExportArgs) -> Result<()> {
    let m = ckpt::open_model(&a.ckpt)?;
    let bytes = std::fs::read(&m.model_file)
        .with_context(|| format!("reading {}", m.model_file.display()))?;
    let label = m.model_file.display().to_string();
    let (agent, _) = train::agent::Agent::from_bytes(&bytes, &label, None)?;
    let train::agent::Agent::Vla(model) = agent else {
        bail!("{label}: an MLP policy (policy.kind = \"mlp\") has no LeRobot form");
    };
    let cfg = a.config.resolve()?;
    let suite = train::suites::build_suite(&cfg.suite)?;
    let files = train::vla::export::export_lerobot(&model, suite.spec(), &a.out)?;
    println!("wrote {} ({})", a.out.display(), files.join(", "));
    if matches!(model.origin, train::vla::Origin::Preset { .. }) {
        println!(
            "note: a preset model has no LeRobot processors or tokenizer; the directory holds \
             its weights and config only"
        );
    }
    Ok(())
}

/// One group of a parameter table.
#[derive(Debug, Serialize)]
struct Row {
    group: String,
    tensors: usize,
    params: i64,
    trainable: i64,
    frozen: i64,
}

#[derive(Debug, Serialize)]
struct Info {
    kind: String,
    groups: Vec<Row>,
    total: Row,
}

/// The keys `policy info` handles itself; the rest of `policy.*` is the MLP flow policy's.
#[derive(Debug, Default)]
struct PolicyKeys {
    kind: Option<String>,
    checkpoint: Option<PathBuf>,
    smolvla: Vec<(String, toml::Value)>,
}

fn literal(raw: &str) -> toml::Value {
    match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").expect("parsed"),
        Err(_) => toml::Value::String(raw.trim().to_string()),
    }
}

fn flatten(prefix: &str, v: &toml::Value, out: &mut Vec<(String, toml::Value)>) {
    match v {
        toml::Value::Table(t) => t
            .iter()
            .for_each(|(k, v)| flatten(&format!("{prefix}{k}."), v, out)),
        other => out.push((prefix.trim_end_matches('.').to_string(), other.clone())),
    }
}

/// Splits `policy.kind`, `policy.checkpoint` and `policy.smolvla.*` out of the file and the
/// overrides; returns them and the configuration arguments left for train's `Config`.
fn split_keys(a: &ConfigArgs) -> Result<(PolicyKeys, ConfigArgs, Option<String>)> {
    let mut keys = PolicyKeys::default();
    let mut take = |key: &str, v: toml::Value| -> Result<bool> {
        let s = || {
            v.as_str()
                .map(String::from)
                .unwrap_or_else(|| v.to_string())
        };
        match key {
            "policy.kind" => keys.kind = Some(s()),
            "policy.checkpoint" => keys.checkpoint = Some(PathBuf::from(s())),
            k if k.starts_with("policy.smolvla.") => {
                keys.smolvla
                    .push((k["policy.smolvla.".len()..].to_string(), v));
            }
            _ => return Ok(false),
        }
        Ok(true)
    };
    let mut text = None;
    if let Some(p) = &a.config {
        let raw = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        let mut t: toml::Table =
            toml::from_str(&raw).with_context(|| format!("parsing {}", p.display()))?;
        if let Some(toml::Value::Table(pol)) = t.get_mut("policy") {
            let mut flat = Vec::new();
            flatten("policy.", &toml::Value::Table(pol.clone()), &mut flat);
            for (k, v) in flat {
                if take(&k, v)? {
                    let top = k["policy.".len()..]
                        .split('.')
                        .next()
                        .unwrap_or("")
                        .to_string();
                    pol.remove(&top);
                }
            }
        }
        text = Some(toml::to_string(&t)?);
    }
    let mut rest = Vec::new();
    for s in &a.set {
        let (k, v) = s
            .split_once('=')
            .with_context(|| format!("--set {s}: must look like key=value"))?;
        if !take(k.trim(), literal(v))? {
            rest.push(s.clone());
        }
    }
    Ok((
        keys,
        ConfigArgs {
            config: None,
            set: rest,
        },
        text,
    ))
}

/// The keys of `[policy.smolvla]` that are the trainer's policy settings, not SmolVLA fields.
const POLICY_SETTINGS: &[&str] = &["lora_rank", "lora_alpha", "value_input"];

/// `policy.smolvla.lora_rank` (the trainer's key), or its default.
fn lora_rank(keys: &PolicyKeys) -> Result<usize> {
    match keys.smolvla.iter().find(|(k, _)| k == "lora_rank") {
        Some((_, v)) => v
            .as_integer()
            .and_then(|i| usize::try_from(i).ok())
            .with_context(|| format!("policy.smolvla.lora_rank = {v}: must be a count")),
        None => Ok(smolvla::VlaPolicyConfig::default().lora_rank),
    }
}

/// A SmolVLA configuration from a preset, a LeRobot directory and `policy.smolvla.*` fields.
fn smolvla_config(keys: &PolicyKeys) -> Result<SmolVlaConfig> {
    let mut cfg = match &keys.checkpoint {
        Some(dir) => smolvla::checkpoint::read_config(dir)?.0,
        None => SmolVlaConfig::default(),
    };
    let mut fields = serde_json::to_value(&cfg)?;
    let mut vlm = serde_json::to_value(&cfg.vlm)?;
    for (k, v) in &keys.smolvla {
        if POLICY_SETTINGS.contains(&k.as_str()) {
            continue;
        }
        if k == "preset" {
            cfg = match v.as_str() {
                Some("default") => SmolVlaConfig::default(),
                Some("tiny") => SmolVlaConfig::tiny(),
                _ => bail!("policy.smolvla.preset = {v}: must be \"default\" or \"tiny\""),
            };
            fields = serde_json::to_value(&cfg)?;
            vlm = serde_json::to_value(&cfg.vlm)?;
            continue;
        }
        let json = serde_json::to_value(v)?;
        let (root, path) = match k.strip_prefix("vlm.") {
            Some(rest) => (&mut vlm, rest),
            None => (&mut fields, k.as_str()),
        };
        let mut node = root;
        for part in path.split('.') {
            node = node
                .get_mut(part)
                .with_context(|| format!("policy.smolvla.{k}: no such SmolVLA field"))?;
        }
        *node = json;
    }
    let mut out: SmolVlaConfig =
        serde_json::from_value(fields).context("policy.smolvla: a field has the wrong type")?;
    out.vlm =
        serde_json::from_value(vlm).context("policy.smolvla.vlm: a field has the wrong type")?;
    out.validate()?;
    Ok(out)
}

fn smolvla_info(cfg: &SmolVlaConfig, value_hidden: &[usize], lora_rank: usize) -> Info {
    let mut groups: Vec<Row> = count_by_group(&tensor_specs(cfg))
        .into_iter()
        .map(|(g, c)| Row {
            group: g.name().to_string(),
            tensors: c.tensors,
            params: c.params,
            trainable: c.trainable,
            frozen: c.frozen,
        })
        .collect();
    // The paper's LoRA adapters (rank 8 on q/k/v/o of the kept text layers, smolvla::vla's
    // default), then the heads flowgate attaches: the value head on the expert's features, the
    // learned noise head on the pooled VLM prefix (all trainable).
    let lora = smolvla::lora::param_count(cfg, lora_rank);
    groups.push(Row {
        group: "lora".into(),
        tensors: if lora_rank > 0 {
            8 * cfg.vlm_layers()
        } else {
            0
        },
        params: lora,
        trainable: lora,
        frozen: 0,
    });
    let vs = VarStore::new(Device::Cpu);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let nh = policy::NoiseHeadConfig::default();
    let _value = policy::heads::ValueHead::new(
        vs.root() / "value",
        cfg.expert_hidden(),
        value_hidden,
        &mut rng,
    );
    let _noise = policy::heads::NoiseHead::new(
        vs.root() / "noise",
        cfg.num_steps,
        cfg.vlm.text_config.hidden_size,
        cfg.chunk_size,
        cfg.max_action_dim,
        &nh,
        &mut rng,
    );
    groups.extend(
        rows_by_prefix(&vs, &["value", "noise"])
            .into_iter()
            .map(|mut r| {
                r.group = format!("heads.{}", r.group);
                r
            }),
    );
    finish("smolvla".into(), groups)
}

/// Rows by the first component of each variable name, in `order`.
fn rows_by_prefix(vs: &VarStore, order: &[&str]) -> Vec<Row> {
    let mut by: BTreeMap<String, Row> = BTreeMap::new();
    for (name, t) in vs.variables() {
        let g = name.split('.').next().unwrap_or("").to_string();
        let r = by.entry(g.clone()).or_insert(Row {
            group: g,
            tensors: 0,
            params: 0,
            trainable: 0,
            frozen: 0,
        });
        let n = t.numel() as i64;
        r.tensors += 1;
        r.params += n;
        if t.requires_grad() {
            r.trainable += n;
        } else {
            r.frozen += n;
        }
    }
    let mut rows: Vec<Row> = order.iter().filter_map(|g| by.remove(*g)).collect();
    rows.extend(by.into_values());
    rows
}

fn finish(kind: String, groups: Vec<Row>) -> Info {
    let total = Row {
        group: "total".into(),
        tensors: groups.iter().map(|r| r.tensors).sum(),
        params: groups.iter().map(|r| r.params).sum(),
        trainable: groups.iter().map(|r| r.trainable).sum(),
        frozen: groups.iter().map(|r| r.frozen).sum(),
    };
    Info {
        kind,
        groups,
        total,
    }
}

fn info(a: InfoArgs) -> Result<()> {
    let (keys, rest, text) = split_keys(&a.config)?;
    let cfg = train::Config::resolve(
        text.as_deref().map(|t| {
            (
                a.config
                    .config
                    .as_ref()
                    .map_or("config", |p| p.to_str().unwrap_or("config")),
                t,
            )
        }),
        &rest.set,
    )?;
    let kind = keys.kind.clone().unwrap_or_else(|| {
        if keys.checkpoint.is_some() || !keys.smolvla.is_empty() {
            "smolvla"
        } else {
            "mlp"
        }
        .into()
    });
    let out = match kind.as_str() {
        "smolvla" => smolvla_info(
            &smolvla_config(&keys)?,
            &cfg.policy.value_hidden,
            lora_rank(&keys)?,
        ),
        "mlp" => {
            if keys.checkpoint.is_some() || !keys.smolvla.is_empty() {
                bail!("policy.checkpoint and policy.smolvla.* need policy.kind = \"smolvla\"");
            }
            let suite = train::suites::build_suite(&cfg.suite)?;
            let pc = train::pretrain::resolved_policy(&cfg, suite.spec())?;
            let vs = VarStore::new(Device::Cpu);
            let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
            let _p = policy::FlowPolicy::new(&vs.root(), &pc, &mut rng)?;
            let order = ["instr", "norm", "obs", "trunk", "head", "value", "noise"];
            finish("mlp".into(), rows_by_prefix(&vs, &order))
        }
        other => bail!("policy.kind = {other:?}: must be \"mlp\" or \"smolvla\""),
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!("policy: {}", out.kind);
    println!(
        "{:<22} {:>7} {:>13} {:>13} {:>13}",
        "group", "tensors", "params", "trainable", "frozen"
    );
    for r in out.groups.iter().chain(std::iter::once(&out.total)) {
        println!(
            "{:<22} {:>7} {:>13} {:>13} {:>13}",
            r.group, r.tensors, r.params, r.trainable, r.frozen
        );
    }
    Ok(())
}

fn sample(a: SampleArgs) -> Result<()> {
    tch::set_num_threads(a.threads);
    let kind = match a.precision.as_str() {
        "fp32" => Kind::Float,
        "bf16" => Kind::BFloat16,
        other => bail!("--precision {other}: must be fp32 or bf16"),
    };
    let loaded = smolvla::pipeline::Loaded::from_dir(&a.checkpoint, Device::Cpu, kind)?;
    let bytes =
        std::fs::read(&a.inputs).with_context(|| format!("reading {}", a.inputs.display()))?;
    let (named, meta) = policy::weights::deserialize(&bytes, &a.inputs.display().to_string())?;
    let t: HashMap<String, Tensor> = named.into_iter().collect();
    let out = smolvla::sample::run(&loaded, &t, &meta)
        .with_context(|| format!("{}", a.inputs.display()))?;
    write(&a.out, &out)?;
    println!("wrote {} ({} tensors)", a.out.display(), out.len());
    if let Some(c) = &a.compare {
        compare(&out, c, a.tol)?;
    }
    Ok(())
}

fn write(file: &Path, named: &[(String, Tensor)]) -> Result<()> {
    let meta = BTreeMap::new();
    let bytes = policy::weights::serialize(named, &meta)?;
    let tmp = file.with_extension("safetensors.tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, file).with_context(|| format!("renaming to {}", file.display()))?;
    Ok(())
}

fn compare(out: &[(String, Tensor)], file: &Path, tol: f64) -> Result<()> {
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let (named, _) = policy::weights::deserialize(&bytes, &file.display().to_string())?;
    let reference: HashMap<String, Tensor> = named.into_iter().collect();
    let mut worst = 0.0f64;
    let mut n = 0;
    println!("{:<24} {:>12}", "tensor", "max abs diff");
    for (name, t) in out {
        let Some(r) = reference.get(name) else {
            continue;
        };
        if r.size() != t.size() {
            bail!(
                "{name}: shape {:?} here, {:?} in {}",
                t.size(),
                r.size(),
                file.display()
            );
        }
        let d = (t.to_kind(Kind::Double) - r.to_kind(Kind::Double))
            .abs()
            .max()
            .double_value(&[]);
        println!("{name:<24} {d:>12.3e}");
        worst = worst.max(d);
        n += 1;
    }
    if n == 0 {
        bail!("{}: no tensor in common", file.display());
    }
    if worst > tol {
        bail!("{n} tensors compared: max abs diff {worst:e} > {tol:e}");
    }
    println!("{n} tensors compared: max abs diff {worst:.3e} ≤ {tol:e}");
    Ok(())
}
