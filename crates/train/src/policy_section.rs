//! The `[policy]` section of a run configuration: which policy class (`policy.kind`), and its
//! settings. `mlp` is the flow policy of `policy::PolicyConfig` (its keys sit directly under
//! `[policy]`, as they always have); `smolvla` is LeRobot's SmolVLA (`crates/smolvla`), made
//! from a preset (`policy.smolvla.preset = "tiny"` for CPU and CI, `"default"` for the
//! 450M architecture) or loaded from a LeRobot directory (`policy.checkpoint = DIR`), with its
//! own keys under `[policy.smolvla]`. The keys both classes read — `exec_steps`, `logprob`,
//! `block_rows`, `value_hidden`, `noise` — are the section's own (docs/training.md).

use serde::{Deserialize, Deserializer, Serialize};
use smolvla::ValueInput;

use policy::PolicyConfig;

/// The policy class a run trains.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PolicyKind {
    /// The state MLP flow policy (`policy::FlowPolicy`).
    #[default]
    Mlp,
    /// LeRobot's SmolVLA (`smolvla::VlaPolicy`): camera images, instruction tokens, state.
    Smolvla,
}

impl PolicyKind {
    pub fn as_str(self) -> &'static str {
        match self {
            PolicyKind::Mlp => "mlp",
            PolicyKind::Smolvla => "smolvla",
        }
    }
}

/// The architecture of a SmolVLA made from scratch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SmolvlaPreset {
    /// `SmolVlaConfig::tiny()`: 2 kept text layers of 64, 2 expert layers of 48, a 64² SigLIP
    /// of 2 layers (4 tokens per camera), vocabulary 96 — seconds per iteration on a CPU.
    #[default]
    Tiny,
    /// LeRobot's defaults over SmolVLM2-500M (450,046,176 parameters).
    Default,
}

/// `[policy.smolvla]`: the SmolVLA policy's own settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SmolvlaSection {
    /// The architecture when `policy.checkpoint` is empty (ignored with a checkpoint).
    pub preset: SmolvlaPreset,
    /// LoRA rank on q/k/v/o of the kept text layers (0: none; the paper: 8).
    pub lora_rank: usize,
    pub lora_alpha: f64,
    /// What the critic reads: `features` (the expert's chunk-averaged output, the paper's) or
    /// `prefix` (the pooled VLM prefix).
    pub value_input: ValueInput,
    /// LeRobot's `train_expert_only` (none: the preset's or the checkpoint's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub train_expert_only: Option<bool>,
    /// LeRobot's `freeze_vision_encoder` (none: the preset's or the checkpoint's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub freeze_vision_encoder: Option<bool>,
}

impl Default for SmolvlaSection {
    fn default() -> Self {
        let v = smolvla::VlaPolicyConfig::default();
        SmolvlaSection {
            preset: SmolvlaPreset::Tiny,
            lora_rank: v.lora_rank,
            lora_alpha: v.lora_alpha,
            value_input: v.value_input,
            train_expert_only: None,
            freeze_vision_encoder: None,
        }
    }
}

/// `[policy]`: the class, its SmolVLA settings, and the flow policy's keys (which also hold
/// the settings both classes share). Reads as the [`PolicyConfig`] it holds (`Deref`), so
/// `cfg.policy.exec_steps` means what it always meant.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PolicySection {
    pub kind: PolicyKind,
    /// A LeRobot `save_pretrained` directory to start SmolVLA from (empty: the preset, with
    /// weights from the run's seed).
    pub checkpoint: String,
    pub smolvla: SmolvlaSection,
    #[serde(flatten)]
    pub mlp: PolicyConfig,
}

impl std::ops::Deref for PolicySection {
    type Target = PolicyConfig;
    fn deref(&self) -> &PolicyConfig {
        &self.mlp
    }
}

impl std::ops::DerefMut for PolicySection {
    fn deref_mut(&mut self) -> &mut PolicyConfig {
        &mut self.mlp
    }
}

/// Deserializes `v` as `T`, an error naming the key path below `prefix`.
fn part<T: serde::de::DeserializeOwned, E: serde::de::Error>(
    prefix: &str,
    v: serde_json::Value,
) -> Result<T, E> {
    serde_path_to_error::deserialize(v).map_err(|e| {
        let path = e.path().to_string();
        let msg = e.into_inner().to_string();
        let key = match (prefix.is_empty(), path.as_str()) {
            (true, ".") => return E::custom(msg),
            (true, p) => p.to_string(),
            (false, ".") => prefix.to_string(),
            (false, p) => format!("{prefix}.{p}"),
        };
        E::custom(format!("{key}: {msg}"))
    })
}

// By hand because `deny_unknown_fields` does not reach through `serde(flatten)`: the class's
// keys are taken out, and the rest must be exactly the flow policy's.
impl<'de> Deserialize<'de> for PolicySection {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let mut map = serde_json::Map::<String, serde_json::Value>::deserialize(d)?;
        let kind = match map.remove("kind") {
            Some(v) => part("kind", v)?,
            None => PolicyKind::default(),
        };
        let checkpoint = match map.remove("checkpoint") {
            Some(v) => part("checkpoint", v)?,
            None => String::new(),
        };
        let smolvla = match map.remove("smolvla") {
            Some(v) => part("smolvla", v)?,
            None => SmolvlaSection::default(),
        };
        let mlp = part("", serde_json::Value::Object(map))?;
        Ok(PolicySection {
            kind,
            checkpoint,
            smolvla,
            mlp,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_mlp_section_reads_as_before_and_the_class_keys_default() {
        let text = "exec_steps = 4\nlogprob = \"single\"\n";
        let p: PolicySection = toml::from_str(text).unwrap();
        assert_eq!(p.kind, PolicyKind::Mlp);
        assert_eq!(p.exec_steps, 4);
        assert_eq!(p.checkpoint, "");
        assert_eq!(p.smolvla, SmolvlaSection::default());
        // The flow policy's own serialization (what model files record) is untouched.
        let mlp_json = serde_json::to_value(&p.mlp).unwrap();
        assert!(mlp_json.get("kind").is_none() && mlp_json.get("smolvla").is_none());
        // A round trip through JSON (config.json) gives the same section.
        let back: PolicySection =
            serde_json::from_value(serde_json::to_value(&p).unwrap()).unwrap();
        assert_eq!(back, p);
    }

    #[test]
    fn unknown_and_mistyped_keys_are_named() {
        let e = toml::from_str::<PolicySection>("hiden = 3\n").unwrap_err();
        assert!(e.to_string().contains("hiden"), "{e}");
        let e = toml::from_str::<PolicySection>("[smolvla]\nlora_rnk = 3\n").unwrap_err();
        assert!(e.to_string().contains("lora_rnk"), "{e}");
        let e = toml::from_str::<PolicySection>("[smolvla]\nlora_rank = \"x\"\n").unwrap_err();
        assert!(e.to_string().contains("smolvla.lora_rank"), "{e}");
        let e = toml::from_str::<PolicySection>("kind = \"vla\"\n").unwrap_err();
        assert!(e.to_string().contains("kind"), "{e}");
    }
}
