//! The memory a SmolVLA run's largest buffers need ([`crate::limits::memory_needs`] for
//! `policy.kind = "smolvla"`), computed from the architecture without building the model: the
//! parameters by LeRobot's tensor table (`smolvla::spec`) plus the adapters and heads, each at
//! the precision regime's bytes, the gradients and AdamW state of the trainable ones, the
//! camera frames every buffered sample keeps (u8), and the prefix caches (every kept text
//! layer's K and V).

use envs::SuiteSpec;
use policy::optim::Precision;
use smolvla::spec::tensor_specs;
use smolvla::{SmolVlaConfig, ValueInput};

use crate::config::Config;
use crate::limits::{Need, Use};

/// Parameters of the policy `VlaPolicy::new` builds: (total, trainable).
pub fn param_counts(cfg: &Config, m: &SmolVlaConfig) -> (f64, f64) {
    let specs = tensor_specs(m);
    let total: i64 = specs.iter().map(|s| s.numel()).sum();
    let trainable: i64 = specs
        .iter()
        .filter(|s| s.trainable)
        .map(|s| s.numel())
        .sum();
    let lora = smolvla::lora::param_count(m, cfg.policy.smolvla.lora_rank);
    let mlp = |w: &[usize]| -> usize { w.windows(2).map(|p| p[0] * p[1] + p[1]).sum() };
    let text = m.vlm.text_config.hidden_size;
    let mut value = vec![match cfg.policy.smolvla.value_input {
        ValueInput::Features => m.expert_hidden(),
        ValueInput::Prefix => text,
    }];
    value.extend(&cfg.policy.value_hidden);
    value.push(1);
    let n = &cfg.policy.noise;
    let noise = m.num_steps * n.step_embed
        + mlp(&[
            n.step_embed + text,
            n.hidden,
            n.hidden,
            m.chunk_size * m.max_action_dim,
        ]);
    let heads = (mlp(&value) + noise) as i64;
    (
        (total + lora + heads) as f64,
        (trainable + lora + heads) as f64,
    )
}

/// Bytes per parameter the regime keeps: (the weight itself, a trainable one's gradient and
/// optimizer state: two AdamW moments, and the fp32 master of `fp32-master`).
fn bytes_per_param(p: Precision) -> (f64, f64) {
    match p {
        Precision::Fp32 => (4.0, 4.0 + 8.0),
        Precision::Bf16Inplace => (2.0, 2.0 + 4.0),
        Precision::Fp32Master => (2.0, 2.0 + 8.0 + 4.0),
    }
}

/// One row's prefix cache: K and V of every kept text layer over the prefix (each camera's
/// image tokens, the instruction, the state token), in the parameters' kind.
fn cache_bytes(m: &SmolVlaConfig, cameras: usize, p: Precision) -> f64 {
    let t = &m.vlm.text_config;
    let prefix = cameras.max(1) * m.image_tokens() + m.tokenizer_max_length + 1;
    let (w, _) = bytes_per_param(p);
    (m.vlm_layers() * 2 * prefix * t.num_key_value_heads * t.head_dim) as f64 * w
}

/// The buffers of a SmolVLA run of architecture `m`, largest first in no particular order.
pub fn needs(cfg: &Config, m: &SmolVlaConfig, spec: &SuiteSpec, usage: Use) -> Vec<Need> {
    let f = |x: usize| x as f64;
    let (total, trainable) = param_counts(cfg, m);
    let (w, train) = bytes_per_param(cfg.precision);
    let frames: f64 = spec.cameras.iter().map(|c| f(c.height * c.width * 3)).sum();
    let (k, obs, tasks) = (f(m.num_steps), f(spec.obs_dim), f(spec.tasks.len()));
    let chain = (k + 1.0) * f(m.chunk_size) * f(m.max_action_dim);
    let cache = cache_bytes(m, spec.cameras.len(), cfg.precision);
    let keys = "policy.smolvla.preset, policy.checkpoint, precision";
    let s = &cfg.scan;
    let mut needs = vec![
        match usage {
            Use::Eval => Need {
                what: "the SmolVLA's parameters",
                keys,
                bytes: w * total,
            },
            _ => Need {
                what: "the SmolVLA's parameters, gradients and optimizer state",
                keys,
                bytes: w * total + train * trainable,
            },
        },
        Need {
            what: "the scan's lanes, frames and outcomes",
            keys: "scan.envs, scan.episodes_per_task",
            bytes: f(s.envs) * (4.0 * (chain + obs) + frames)
                + 64.0 * tasks * f(s.episodes_per_task),
        },
        Need {
            what: "the prefix cache of one block of rows",
            keys: "policy.block_rows",
            bytes: f(cfg.policy.block_rows) * cache,
        },
    ];
    match usage {
        Use::Eval => {}
        Use::Pretrain => needs.push(Need {
            // Every demonstration step: its observation, frames and the expert's chunk.
            what: "the demonstrations with their frames",
            keys: "bc.demos_per_task",
            bytes: tasks
                * f(cfg.bc.demos_per_task)
                * f(spec.horizon)
                * (4.0 * (obs + f(m.chunk_size) * f(spec.act_dim)) + frames),
        }),
        Use::Train => {
            let r = &cfg.rollout;
            let samples = tasks * f(r.slots_per_task) * f(r.steps) * f(r.accumulation);
            let micro = f(cfg.ppo.micro_batch).min(samples);
            needs.extend([
                Need {
                    // Per sample: the observation and its frames, the chain, σ per step, the
                    // expert features and a few scalars.
                    what: "the rollout buffer with its frames",
                    keys: "rollout.slots_per_task × rollout.steps × rollout.accumulation",
                    bytes: samples
                        * (4.0 * (obs + chain + 2.0 * k + f(m.expert_hidden()) + 8.0) + frames),
                },
                Need {
                    // The replay: one prefix cache per row and the expert's K steps, one
                    // activation per layer kept for the backward.
                    what: "the update's prefix caches and activations of one micro-batch",
                    keys: "ppo.micro_batch",
                    bytes: micro
                        * (cache
                            + w * k
                                * f(m.chunk_size)
                                * f(m.expert_hidden())
                                * f(m.expert_layers())),
                },
            ]);
        }
    }
    needs
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{PolicyKind, SmolvlaPreset};

    fn smolvla_cfg(preset: SmolvlaPreset, precision: Precision) -> Config {
        let mut c = Config::default();
        c.policy.kind = PolicyKind::Smolvla;
        c.policy.smolvla.preset = preset;
        c.precision = precision;
        c
    }

    fn builtin() -> SuiteSpec {
        let suite = envs::builtin::BuiltinSuite::new(Default::default()).unwrap();
        envs::Suite::spec(&suite).clone()
    }

    fn bytes(needs: &[Need], what: &str) -> f64 {
        needs
            .iter()
            .find(|n| n.what.starts_with(what))
            .unwrap()
            .bytes
    }

    /// The counts without building are those of the built policy (every variable: the model,
    /// the adapters, both heads), at both presets' tiny geometry.
    #[test]
    fn param_counts_are_the_built_policys() {
        let spec = builtin();
        for rank in [0, 8] {
            let mut cfg = smolvla_cfg(SmolvlaPreset::Tiny, Precision::Fp32);
            cfg.policy.smolvla.lora_rank = rank;
            let m = crate::vla::VlaModel::build(&cfg, &spec, Precision::Fp32, 1).unwrap();
            let vars = m.vs.variables();
            let total: i64 = vars.values().map(|t| t.numel() as i64).sum();
            let frozen: i64 = vars
                .values()
                .filter(|t| !t.requires_grad())
                .map(|t| t.numel() as i64)
                .sum();
            let arch = crate::vla::architecture(&cfg, spec.obs_dim).unwrap();
            let (t, tr) = param_counts(&cfg, &arch);
            assert_eq!((t as i64, (t - tr) as i64), (total, frozen), "rank {rank}");
        }
    }

    /// The tiny preset on the built-in suite (state 32, two 128² cameras), by hand from its
    /// architecture: frozen 136,800 = SigLIP 42,272 + connector 8,192 + token table 6,144 +
    /// 2 text layers 73,984 and their norm 64 + lm_head 6,144; trainable 315,201 = expert
    /// 91,376 + flow head 12,272 + LoRA (rank 8) 7,168 + value head (48 → 512 → 128 → 1)
    /// 90,881 + noise head (10·16 + 80·64+64 + 64·64+64 + 64·1600+1600) 113,504; total 452,001.
    #[test]
    fn tiny_preset_needs_the_hand_computed_bytes() {
        let spec = builtin();
        assert_eq!(spec.cameras.len(), 2);
        let arch = |c: &Config| crate::vla::architecture(c, spec.obs_dim).unwrap();
        let cfg = smolvla_cfg(SmolvlaPreset::Tiny, Precision::Fp32);
        assert_eq!(param_counts(&cfg, &arch(&cfg)), (452_001.0, 315_201.0));
        // Weights 4 B each; trainable ones also a gradient and two moments (12 B), or in
        // bf16: 2 B, +6 B; fp32-master: 2 B, +2 +8 (moments) +4 (master).
        for (p, want) in [
            (Precision::Fp32, 4 * 452_001 + 12 * 315_201),
            (Precision::Bf16Inplace, 2 * 452_001 + 6 * 315_201),
            (Precision::Fp32Master, 2 * 452_001 + 14 * 315_201),
        ] {
            let c = smolvla_cfg(SmolvlaPreset::Tiny, p);
            let n = crate::limits::memory_needs(&c, &spec, Use::Train);
            assert_eq!(bytes(&n, "the SmolVLA's parameters"), want as f64, "{p:?}");
        }
        let n = crate::limits::memory_needs(&cfg, &spec, Use::Eval);
        assert_eq!(bytes(&n, "the SmolVLA's parameters"), 4.0 * 452_001.0);
        // One row's cache: 2 layers × (K, V) × (2 cameras × 4 tokens + 10 + 1) × 2 heads × 16
        // × 4 B = 9,728 B.
        assert_eq!(
            bytes(&n, "the prefix cache"),
            cfg.policy.block_rows as f64 * 9_728.0
        );
        // The rollout buffer: per sample 2 frames of 128·128·3 B beside the f32 state (32),
        // chain (11·50·32), σ per step (2·10), features (48) and 8 scalars.
        let n = crate::limits::memory_needs(&cfg, &spec, Use::Train);
        let r = &cfg.rollout;
        let samples = (8 * r.slots_per_task * r.steps * r.accumulation) as f64;
        let per = 2.0 * 128.0 * 128.0 * 3.0 + 4.0 * (32.0 + 17_600.0 + 20.0 + 48.0 + 8.0);
        assert_eq!(bytes(&n, "the rollout buffer"), samples * per);
    }

    /// LeRobot's 450,046,176 parameters plus the adapters (819,200) and heads (434,945 +
    /// 170,848): 1.81 GB of weights in fp32, 0.90 GB in bf16, 3.02 GB with the trainable
    /// 101.3M's gradients and AdamW state.
    #[test]
    fn default_preset_needs_gigabytes_of_weights() {
        let spec = builtin();
        let cfg = smolvla_cfg(SmolvlaPreset::Default, Precision::Fp32);
        let (t, tr) = param_counts(&cfg, &crate::vla::architecture(&cfg, 32).unwrap());
        assert_eq!(t, (450_046_176 + 819_200 + 434_945 + 170_848) as f64);
        assert_eq!(tr, (99_880_992 + 819_200 + 434_945 + 170_848) as f64);
        let w = |p, u| {
            bytes(
                &crate::limits::memory_needs(&smolvla_cfg(SmolvlaPreset::Default, p), &spec, u),
                "the SmolVLA's parameters",
            )
        };
        assert!((1.80e9..1.81e9).contains(&w(Precision::Fp32, Use::Eval)));
        assert!((0.90e9..0.91e9).contains(&w(Precision::Bf16Inplace, Use::Eval)));
        assert!((3.02e9..3.03e9).contains(&w(Precision::Fp32, Use::Train)));
        // The default run fits 24 GB; a thousand slots per task of 128² frames do not, and
        // the refusal names the buffer.
        assert!(crate::limits::check_memory_within(&cfg, &spec, Use::Train, 24e9).is_ok());
        let mut big = cfg.clone();
        big.rollout.slots_per_task = 1000;
        let e = crate::limits::check_memory_within(&big, &spec, Use::Train, 24e9)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("rollout.slots_per_task") && e.contains("frames"),
            "{e}"
        );
    }
}
