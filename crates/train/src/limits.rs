//! Upper bounds on every size in a run configuration, and an estimate of the memory a run's
//! largest buffers need, both checked before any work (docs/training.md, "Limits").
//!
//! The bounds are far above anything the paper or a real suite uses (each is 10–1000× the
//! largest sensible value), so they only refuse values that would exhaust memory or run for
//! ever; the memory estimate catches sizes that are each within bounds but together are not.

use serde_json::Value;

use crate::config::Config;
use crate::error::{Result, TrainError};

/// The largest value of every size key, by dotted key. `name.*` covers the values of a map,
/// `name[]` the elements of a list.
pub const SIZE_LIMITS: &[(&str, u64)] = &[
    ("threads", 1024),
    ("suite.builtin.horizon", 1_000_000),
    ("suite.builtin.success_hold", 1_000_000),
    ("suite.bridge.workers", 1024),
    ("suite.bridge.horizon", 1_000_000),
    ("suite.bridge.success_hold", 1_000_000),
    ("suite.bridge.max_restarts", 1_000_000),
    ("suite.bridge.healthy_steps", 1_000_000_000),
    ("suite.bridge.variations", 1_000_000),
    ("suite.mujoco.horizon", 1_000_000),
    // Frames are also checked by their suites ([8, 1024] pixels); these keep the rule that
    // every integer key has a bound.
    ("suite.builtin.image_size[]", 1024),
    ("suite.libero.image_size[]", 1024),
    ("suite.libero.settle_steps", 100_000),
    ("suite.robomimic.image_size[]", 1024),
    ("policy.obs_dim", 1 << 24),
    ("policy.act_dim", 4096),
    ("policy.chunk", 1024),
    ("policy.pad_dim", 4096),
    ("policy.exec_steps", 1024),
    ("policy.denoise_steps", 1024),
    ("policy.hidden", 65_536),
    ("policy.depth", 1024),
    ("policy.prefix_dim", 65_536),
    ("policy.instr_vocab", 1 << 24),
    ("policy.instr_dim", 65_536),
    ("policy.time_freqs", 65_536),
    ("policy.value_hidden[]", 65_536),
    ("policy.noise.hidden", 65_536),
    ("policy.noise.step_embed", 65_536),
    ("policy.block_rows", 65_536),
    ("policy.shortcut.levels", 16),
    ("policy.shortcut.td_dim", 65_536),
    ("policy.smolvla.lora_rank", 65_536),
    ("bc.demos_per_task", 1_000_000),
    ("bc.demos_override.*", 1_000_000),
    ("bc.epochs", 1_000_000),
    ("bc.batch_size", 1 << 20),
    ("scan.episodes_per_task", 1_000_000),
    ("scan.envs", 4096),
    ("scan.threads", 1024),
    ("rollout.slots_per_task", 4096),
    ("rollout.steps", 100_000),
    ("rollout.accumulation", 1024),
    ("ppo.epochs", 10_000),
    ("ppo.micro_batch", 1 << 20),
    ("arm.learned_warmup", 10_000_000),
    ("arm.controller.novelty_min_count", 1 << 40),
    ("arm.controller.competence_warmup", 10_000_000),
    ("arm.controller.rnd_hidden", 65_536),
    ("arm.controller.rnd_out", 65_536),
    ("arm.controller.predictor_steps", 1_000_000),
    ("arm.controller.ensemble_size", 1024),
    ("arm.controller.ensemble_epochs", 1_000_000),
    ("arm.controller.ensemble_batch", 1 << 20),
    ("teacher.hidden[]", 65_536),
    ("teacher.envs", 4096),
    ("teacher.steps", 1_000_000),
    ("teacher.epochs", 10_000),
    ("teacher.minibatches", 1 << 20),
    ("teacher.max_steps", 1 << 40),
    ("teacher.eval_episodes", 1_000_000),
    ("teacher.rollout_episodes", 1_000_000),
    ("run.iterations", 10_000_000),
    ("run.scan_every", 10_000_000),
    ("run.checkpoint_every", 10_000_000),
    ("run.extra_checkpoints[]", 10_000_000),
];

/// Integer keys that are seeds, not sizes: any 64-bit value.
pub const SEED_KEYS: &[&str] = &[
    "seed",
    "bc.demo_seed",
    "scan.scan_seed",
    "scan.noise_seed",
    "suite.bridge.variation_seed",
    "teacher.rollout_seed",
];

/// The bound of `key` (a dotted key as [`SIZE_LIMITS`] spells it).
pub fn limit(key: &str) -> Option<u64> {
    SIZE_LIMITS.iter().find(|(k, _)| *k == key).map(|l| l.1)
}

/// `value` of a command-line flag that sets `key` (e.g. `--envs` for `scan.envs`): at least 1 and
/// at most the key's bound.
pub fn check_flag(flag: &str, key: &str, value: u64) -> Result<()> {
    let max = limit(key).expect("flags set keys that have a bound");
    if value == 0 {
        return Err(TrainError::config(flag, "must be at least 1"));
    }
    if value > max {
        return Err(TrainError::config(
            flag,
            format!("{value} is too large (at most {max}, the bound of {key})"),
        ));
    }
    Ok(())
}

/// Every integer of the configuration within its bound, naming the first key past it.
pub fn check_sizes(cfg: &Config) -> Result<()> {
    let tree = serde_json::to_value(cfg).expect("config serializes");
    let mut leaves = Vec::new();
    integer_leaves(&tree, "", &mut leaves);
    for (key, pattern, v) in leaves {
        if let Some(max) = limit(&pattern) {
            if v > max {
                return Err(TrainError::config(
                    key,
                    format!("{v} is too large (at most {max})"),
                ));
            }
        }
    }
    Ok(())
}

/// (dotted key, its [`SIZE_LIMITS`] pattern, value) of every non-negative integer in `v`.
pub(crate) fn integer_leaves(v: &Value, key: &str, out: &mut Vec<(String, String, u64)>) {
    let join = |k: &str| {
        if key.is_empty() {
            k.to_string()
        } else {
            format!("{key}.{k}")
        }
    };
    match v {
        Value::Number(n) => {
            if let Some(x) = n.as_u64() {
                out.push((key.to_string(), pattern(key), x));
            }
        }
        Value::Object(m) => {
            for (k, x) in m {
                integer_leaves(x, &join(k), out);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                integer_leaves(x, &format!("{key}[{i}]"), out);
            }
        }
        _ => {}
    }
}

/// The [`SIZE_LIMITS`] pattern of a concrete key: list indices become `[]`, the task names of
/// `bc.demos_override` become `*`.
fn pattern(key: &str) -> String {
    if let Some(rest) = key.strip_prefix("bc.demos_override.") {
        if !rest.is_empty() {
            return "bc.demos_override.*".into();
        }
    }
    match key.find('[') {
        Some(i) => format!("{}[]", &key[..i]),
        None => key.to_string(),
    }
}

/// What a configuration is used for: each needs its own buffers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Use {
    /// Behaviour cloning and the tare scan.
    Pretrain,
    /// PPO fine-tuning with scans.
    Train,
    /// One scan of given weights.
    Eval,
}

/// One buffer of the estimate: what it is, the keys that size it, and its bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct Need {
    pub what: &'static str,
    pub keys: &'static str,
    pub bytes: f64,
}

/// The largest buffers a `usage` of `cfg` on `spec` holds at once, in bytes. A lower estimate:
/// only the buffers that grow with the configuration are counted (f32 throughout, biases,
/// libtorch's workspace and the code left out), so a run it refuses could never have fitted.
/// A SmolVLA's are [`crate::vla::memory::needs`] (its weights at the regime's bytes, camera
/// frames, prefix caches); none where its checkpoint's config does not read (the load says why).
pub fn memory_needs(cfg: &Config, spec: &envs::SuiteSpec, usage: Use) -> Vec<Need> {
    if cfg.policy.kind == crate::config::PolicyKind::Smolvla {
        return match crate::vla::architecture(cfg, spec.obs_dim) {
            Some(m) => crate::vla::memory::needs(cfg, &m, spec, usage),
            None => Vec::new(),
        };
    }
    let p = &cfg.policy;
    let f = |x: usize| x as f64;
    let (tasks, obs) = (f(spec.tasks.len()), f(spec.obs_dim));
    let (k, h) = (f(p.denoise_steps), f(p.hidden));
    let chain = (k + 1.0) * f(p.chunk) * f(p.pad_dim);
    let weights = policy_weights(p, spec.obs_dim);
    let s = &cfg.scan;
    let mut needs = vec![
        match usage {
            Use::Eval => Need {
                what: "the policy's parameters",
                keys: "policy.hidden, policy.depth, policy.instr_vocab",
                bytes: 4.0 * weights,
            },
            // Weights, their gradients and two Adam moments.
            _ => Need {
                what: "the policy's parameters, gradients and optimizer moments",
                keys: "policy.hidden, policy.depth, policy.instr_vocab",
                bytes: 16.0 * weights,
            },
        },
        Need {
            what: "the scan's lanes and outcomes",
            keys: "scan.envs, scan.episodes_per_task",
            bytes: 4.0 * f(s.envs) * (chain + obs) + 64.0 * tasks * f(s.episodes_per_task),
        },
    ];
    match usage {
        Use::Eval => {}
        Use::Pretrain => needs.push(Need {
            // Every demonstration step: its observation and the expert's action chunk.
            what: "the demonstrations",
            keys: "bc.demos_per_task",
            bytes: 4.0
                * tasks
                * f(cfg.bc.demos_per_task)
                * f(spec.horizon)
                * (obs + f(p.chunk) * f(spec.act_dim)),
        }),
        Use::Train => {
            let r = &cfg.rollout;
            let samples = tasks * f(r.slots_per_task) * f(r.steps) * f(r.accumulation);
            let micro = f(cfg.ppo.micro_batch).min(samples);
            needs.extend([
                Need {
                    // Per sample: the observation, the whole denoising chain (replayed by the
                    // update), σ per step, the controller features and a few scalars.
                    what: "the rollout buffer",
                    keys: "rollout.slots_per_task × rollout.steps × rollout.accumulation",
                    bytes: 4.0 * samples * (obs + chain + 2.0 * k + h + 8.0),
                },
                Need {
                    what: "the update's activations of one micro-batch",
                    keys: "ppo.micro_batch",
                    bytes: 4.0 * micro * k * h * f(p.depth),
                },
            ]);
        }
    }
    needs
}

/// The weights of a policy of configuration `p` on `obs_dim`-long observations, biases left out:
/// a lower bound on the values its variables hold (biases at most double it), computed without
/// building it. The layer widths are those of `FlowPolicy::new`: the instruction table, the
/// observation normaliser and encoder, the velocity trunk and head, the value and noise heads.
pub fn policy_weights(p: &policy::PolicyConfig, obs_dim: usize) -> f64 {
    let f = |x: usize| x as f64;
    let (h, pre, cd) = (f(p.hidden), f(p.prefix_dim), f(p.chunk) * f(p.pad_dim));
    let chain = |widths: &[f64]| widths.windows(2).map(|w| w[0] * w[1]).sum::<f64>();
    let mut value = vec![h];
    value.extend(p.value_hidden.iter().map(|&w| f(w)));
    value.push(1.0);
    let nh = f(p.noise.hidden);
    // The first trunk layer reads [x ; time input ; prefix]: the time embedding itself for a
    // ReFlow field; for a ShortCut one the output of its `td` MLP over the (t, d) embeddings.
    let (time_width, td_mlp) = match p.flow {
        policy::FlowKind::Reflow => (2.0 * f(p.time_freqs), 0.0),
        policy::FlowKind::Shortcut => {
            let td = f(p.shortcut.td_dim);
            (td, chain(&[4.0 * f(p.time_freqs), td, td]))
        }
    };
    f(p.instr_vocab) * f(p.instr_dim)
        + 2.0 * f(obs_dim)
        + chain(&[f(obs_dim + p.instr_dim), pre, pre])
        + (cd + time_width + pre) * h
        + td_mlp
        + f(p.depth.saturating_sub(1)) * h * h
        + h * cd
        + chain(&value)
        + f(p.denoise_steps) * f(p.noise.step_embed)
        + chain(&[f(p.noise.step_embed) + pre, nh, nh, cd])
}

/// Physical memory of this machine in bytes (`MemTotal` of /proc/meminfo), where known.
pub fn physical_memory() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024.0)
}

fn gib(bytes: f64) -> String {
    format!("{:.1} GiB", bytes / (1u64 << 30) as f64)
}

/// Refuses a configuration whose estimated memory ([`memory_needs`]) is more than `available`
/// bytes, naming the keys of the largest buffer and the estimate.
pub fn check_memory_within(
    cfg: &Config,
    spec: &envs::SuiteSpec,
    usage: Use,
    available: f64,
) -> Result<()> {
    let needs = memory_needs(cfg, spec, usage);
    let total: f64 = needs.iter().map(|n| n.bytes).sum();
    if total <= available {
        return Ok(());
    }
    let big = needs
        .iter()
        .max_by(|a, b| a.bytes.total_cmp(&b.bytes))
        .expect("a total above zero has a buffer");
    Err(TrainError::config(
        big.keys,
        format!(
            "the run needs an estimated {} ({} alone: {}), more than the {} of memory here",
            gib(total),
            big.what,
            gib(big.bytes),
            gib(available)
        ),
    ))
}

/// [`check_memory_within`] this machine's physical memory, before any work; on a system that
/// does not say how much it has, only the per-key bounds apply.
pub fn check_memory(cfg: &Config, spec: &envs::SuiteSpec, usage: Use) -> Result<()> {
    match physical_memory() {
        Some(m) => check_memory_within(cfg, spec, usage, m),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every integer key of the configuration is a seed or has a bound: a size added later
    /// without one fails here.
    #[test]
    fn every_integer_key_has_a_bound_or_is_a_seed() {
        let mut cfg = Config::default();
        cfg.bc.demos_override.insert("t0".into(), 5);
        cfg.run.extra_checkpoints = vec![3];
        let mut leaves = Vec::new();
        integer_leaves(&serde_json::to_value(&cfg).unwrap(), "", &mut leaves);
        assert!(leaves.len() > 40, "{}", leaves.len());
        for (key, pattern, _) in &leaves {
            assert!(
                limit(pattern).is_some() || SEED_KEYS.contains(&key.as_str()),
                "{key} has no bound in SIZE_LIMITS and is not a seed"
            );
        }
        for (k, _) in SIZE_LIMITS {
            assert!(
                leaves.iter().any(|l| &l.1 == k),
                "SIZE_LIMITS names {k}, which is not a key"
            );
        }
    }

    #[test]
    fn the_paper_geometry_needs_little_and_a_huge_one_is_refused_naming_the_key() {
        let suite = envs::builtin::BuiltinSuite::new(Default::default()).unwrap();
        let spec = envs::Suite::spec(&suite).clone();
        let cfg = Config::default();
        for usage in [Use::Pretrain, Use::Train, Use::Eval] {
            let total: f64 = memory_needs(&cfg, &spec, usage)
                .iter()
                .map(|n| n.bytes)
                .sum();
            assert!(total < 1e9, "{usage:?}: {total}");
            assert!(check_memory_within(&cfg, &spec, usage, 24e9).is_ok());
        }
        let mut big = cfg.clone();
        big.rollout.slots_per_task = 4096;
        big.rollout.steps = 100_000;
        let e = check_memory_within(&big, &spec, Use::Train, 24e9)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("rollout.slots_per_task")
                && e.contains("GiB")
                && e.contains("rollout buffer"),
            "{e}"
        );
        // A scan of those weights does not hold the rollout buffer.
        assert!(check_memory_within(&big, &spec, Use::Eval, 24e9).is_ok());
        let mut wide = cfg.clone();
        wide.policy.hidden = 65_536;
        wide.policy.depth = 64;
        let e = check_memory_within(&wide, &spec, Use::Eval, 24e9)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("policy.hidden") && e.contains("parameters"),
            "{e}"
        );
    }

    /// The weights counted without building the policy are its variables' values less the
    /// biases: never more than the policy really holds, and at least half of it, for both
    /// flows (the ShortCut field's `td` MLP once made the bound too high, and every ShortCut
    /// checkpoint was refused when reloaded).
    #[test]
    fn policy_weights_bound_the_built_policy() {
        let flows = [policy::FlowKind::Reflow, policy::FlowKind::Shortcut];
        for ((hidden, depth), flow) in [(16, 1), (32, 3), (8, 2)]
            .into_iter()
            .flat_map(|g| flows.map(|f| (g, f)))
        {
            let cfg = policy::PolicyConfig {
                flow,
                obs_dim: 5,
                act_dim: 2,
                hidden,
                depth,
                prefix_dim: 8,
                value_hidden: vec![8, 4],
                ..Default::default()
            };
            let m =
                crate::model::PolicyModel::new(&cfg, policy::optim::Precision::Fp32, 1).unwrap();
            let have: f64 = m.named().iter().map(|(_, t)| t.numel() as f64).sum();
            let w = policy_weights(&cfg, 5);
            assert!(
                w <= have && 2.0 * w >= have,
                "{flow:?} {hidden}x{depth}: {w} vs {have}"
            );
            // What the bound guards: the model file of this policy loads back.
            let bytes = m.to_bytes(&[]).unwrap();
            crate::model::PolicyModel::from_bytes(&bytes, "model.safetensors", None).unwrap();
        }
    }
}
