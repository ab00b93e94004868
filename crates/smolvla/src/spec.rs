//! Every parameter of the model, by LeRobot's state-dict name, with its shape, its group and
//! whether LeRobot's defaults train it. The model is built from this list, checkpoints are
//! checked against it, and `flowgate policy info` counts it.

use serde::Serialize;

use crate::config::{expert_intermediate, SmolVlaConfig};

/// Where a tensor belongs (the groups of `flowgate policy info` and docs/smolvla.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Group {
    /// SigLIP: patch and position embeddings, encoder layers, post-LayerNorm.
    Vision,
    /// Pixel shuffle + the bias-free projection to the text width.
    Connector,
    /// The text tower's token embedding.
    TokenEmbeddings,
    /// The kept text layers and the text tower's final RMSNorm.
    TextLayers,
    /// The VLM's language-model head: in the state dict, never used by SmolVLA.
    LmHead,
    /// The action expert's layers and final norm.
    Expert,
    /// state_proj, action_in_proj, action_out_proj, action_time_mlp_in/out (the flow head).
    Projections,
}

impl Group {
    pub const ALL: [Group; 7] = [
        Group::Vision,
        Group::Connector,
        Group::TokenEmbeddings,
        Group::TextLayers,
        Group::LmHead,
        Group::Expert,
        Group::Projections,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Group::Vision => "vision",
            Group::Connector => "connector",
            Group::TokenEmbeddings => "token_embeddings",
            Group::TextLayers => "text_layers",
            Group::LmHead => "lm_head",
            Group::Expert => "expert",
            Group::Projections => "projections",
        }
    }
}

/// How a parameter is initialised when it is not loaded (LeRobot's module defaults in spirit:
/// norms at one, biases at zero, weights random).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InitKind {
    Weight,
    Bias,
    NormWeight,
}

#[derive(Debug, Clone)]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<i64>,
    pub group: Group,
    /// Trained under LeRobot's defaults (`freeze_vision_encoder`, `train_expert_only`,
    /// `train_state_proj`), as its `set_requires_grad` leaves `requires_grad`.
    pub trainable: bool,
    pub init: InitKind,
}

impl TensorSpec {
    pub fn numel(&self) -> i64 {
        self.shape.iter().product()
    }
}

/// LeRobot's prefixes: the policy's `model.` then `vlm_with_expert.`.
pub const VLM: &str = "model.vlm_with_expert.vlm.model";
pub const LM_HEAD: &str = "model.vlm_with_expert.vlm.lm_head";
pub const EXPERT: &str = "model.vlm_with_expert.lm_expert";

struct Builder {
    out: Vec<TensorSpec>,
    group: Group,
    trainable: bool,
}

impl Builder {
    fn push(&mut self, name: String, shape: &[usize], init: InitKind) {
        self.out.push(TensorSpec {
            name,
            shape: shape.iter().map(|&d| d as i64).collect(),
            group: self.group,
            trainable: self.trainable,
            init,
        });
    }
    fn linear(&mut self, name: &str, inp: usize, out: usize, bias: bool) {
        self.push(format!("{name}.weight"), &[out, inp], InitKind::Weight);
        if bias {
            self.push(format!("{name}.bias"), &[out], InitKind::Bias);
        }
    }
    fn layer_norm(&mut self, name: &str, n: usize) {
        self.push(format!("{name}.weight"), &[n], InitKind::NormWeight);
        self.push(format!("{name}.bias"), &[n], InitKind::Bias);
    }
    fn rms_norm(&mut self, name: &str, n: usize) {
        self.push(format!("{name}.weight"), &[n], InitKind::NormWeight);
    }
}

/// The layers LeRobot freezes when `train_expert_only` is false (its `set_requires_grad`):
/// the last kept text layer (and the one before when the expert has fewer layers), the text
/// norm and the lm_head.
fn frozen_text_layers(cfg: &SmolVlaConfig) -> Vec<usize> {
    let (nv, ne) = (cfg.vlm_layers(), cfg.expert_layers());
    let mut v = vec![nv - 1];
    if nv != ne && nv % ne == 0 && nv >= 2 {
        v.push(nv - 2);
    }
    v
}

/// The full list, in LeRobot's module order.
pub fn tensor_specs(cfg: &SmolVlaConfig) -> Vec<TensorSpec> {
    let t = &cfg.vlm.text_config;
    let v = &cfg.vlm.vision_config;
    let vlm_trains = !cfg.train_expert_only;
    let mut b = Builder {
        out: Vec::new(),
        group: Group::Vision,
        trainable: vlm_trains && !cfg.freeze_vision_encoder,
    };
    vision_specs(&mut b, v);
    b.group = Group::Connector;
    b.trainable = vlm_trains;
    let shuffled = v.hidden_size * cfg.vlm.scale_factor * cfg.vlm.scale_factor;
    b.linear(
        &format!("{VLM}.connector.modality_projection.proj"),
        shuffled,
        t.hidden_size,
        false,
    );

    b.group = Group::TokenEmbeddings;
    b.push(
        format!("{VLM}.text_model.embed_tokens.weight"),
        &[t.vocab_size, t.hidden_size],
        InitKind::Weight,
    );
    b.group = Group::TextLayers;
    let frozen = frozen_text_layers(cfg);
    let kv = t.num_key_value_heads * t.head_dim;
    let q = t.num_attention_heads * t.head_dim;
    for i in 0..cfg.vlm_layers() {
        b.trainable = vlm_trains && !frozen.contains(&i);
        let l = format!("{VLM}.text_model.layers.{i}");
        llama_layer(
            &mut b,
            &l,
            t.hidden_size,
            q,
            t.hidden_size,
            kv,
            t.intermediate_size,
        );
    }
    b.trainable = false;
    b.rms_norm(&format!("{VLM}.text_model.norm"), t.hidden_size);
    b.group = Group::LmHead;
    b.linear(LM_HEAD, t.hidden_size, t.vocab_size, false);

    b.group = Group::Expert;
    b.trainable = true;
    let eh = cfg.expert_hidden();
    let ei = expert_intermediate(eh);
    for i in 0..cfg.expert_layers() {
        // Cross-attention layers read the VLM's K/V (width kv), so their k/v take kv inputs.
        let kv_in = if cfg.is_self_attn(i) { eh } else { kv };
        llama_layer(
            &mut b,
            &format!("{EXPERT}.layers.{i}"),
            eh,
            q,
            kv_in,
            kv,
            ei,
        );
    }
    b.rms_norm(&format!("{EXPERT}.norm"), eh);

    b.group = Group::Projections;
    b.trainable = cfg.train_state_proj;
    b.linear("model.state_proj", cfg.max_state_dim, t.hidden_size, true);
    b.trainable = true;
    b.linear("model.action_in_proj", cfg.max_action_dim, eh, true);
    b.linear("model.action_out_proj", eh, cfg.max_action_dim, true);
    b.linear("model.action_time_mlp_in", 2 * eh, eh, true);
    b.linear("model.action_time_mlp_out", eh, eh, true);
    b.out
}

/// SigLIP's tensors (transformers' SmolVLM vision transformer).
fn vision_specs(b: &mut Builder, v: &crate::config::VisionConfig) {
    let vm = format!("{VLM}.vision_model");
    let patches = (v.image_size / v.patch_size).pow(2);
    b.push(
        format!("{vm}.embeddings.patch_embedding.weight"),
        &[v.hidden_size, 3, v.patch_size, v.patch_size],
        InitKind::Weight,
    );
    b.push(
        format!("{vm}.embeddings.patch_embedding.bias"),
        &[v.hidden_size],
        InitKind::Bias,
    );
    b.push(
        format!("{vm}.embeddings.position_embedding.weight"),
        &[patches, v.hidden_size],
        InitKind::Weight,
    );
    for i in 0..v.num_hidden_layers {
        let l = format!("{vm}.encoder.layers.{i}");
        for p in ["k_proj", "v_proj", "q_proj", "out_proj"] {
            b.linear(
                &format!("{l}.self_attn.{p}"),
                v.hidden_size,
                v.hidden_size,
                true,
            );
        }
        b.layer_norm(&format!("{l}.layer_norm1"), v.hidden_size);
        b.linear(
            &format!("{l}.mlp.fc1"),
            v.hidden_size,
            v.intermediate_size,
            true,
        );
        b.linear(
            &format!("{l}.mlp.fc2"),
            v.intermediate_size,
            v.hidden_size,
            true,
        );
        b.layer_norm(&format!("{l}.layer_norm2"), v.hidden_size);
    }
    b.layer_norm(&format!("{vm}.post_layernorm"), v.hidden_size);
}

/// One Llama decoder layer: q/k/v/o without bias, SwiGLU, two RMSNorms. `kv_in` is the input
/// width of k_proj and v_proj (the layer's own width, or the VLM's K/V width when it
/// cross-attends).
fn llama_layer(
    b: &mut Builder,
    l: &str,
    hidden: usize,
    q: usize,
    kv_in: usize,
    kv: usize,
    inter: usize,
) {
    b.linear(&format!("{l}.self_attn.q_proj"), hidden, q, false);
    b.linear(&format!("{l}.self_attn.k_proj"), kv_in, kv, false);
    b.linear(&format!("{l}.self_attn.v_proj"), kv_in, kv, false);
    b.linear(&format!("{l}.self_attn.o_proj"), q, hidden, false);
    b.linear(&format!("{l}.mlp.gate_proj"), hidden, inter, false);
    b.linear(&format!("{l}.mlp.up_proj"), hidden, inter, false);
    b.linear(&format!("{l}.mlp.down_proj"), inter, hidden, false);
    b.rms_norm(&format!("{l}.input_layernorm"), hidden);
    b.rms_norm(&format!("{l}.post_attention_layernorm"), hidden);
}

/// Parameter counts of one group.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct GroupCount {
    pub tensors: usize,
    pub params: i64,
    pub trainable: i64,
    pub frozen: i64,
}

/// Counts by group, in [`Group::ALL`] order.
pub fn count_by_group(specs: &[TensorSpec]) -> Vec<(Group, GroupCount)> {
    Group::ALL
        .iter()
        .map(|&g| {
            let mut c = GroupCount::default();
            for s in specs.iter().filter(|s| s.group == g) {
                c.tensors += 1;
                c.params += s.numel();
                if s.trainable {
                    c.trainable += s.numel();
                } else {
                    c.frozen += s.numel();
                }
            }
            (g, c)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn group(specs: &[TensorSpec], g: Group) -> GroupCount {
        count_by_group(specs)
            .into_iter()
            .find(|(x, _)| *x == g)
            .unwrap()
            .1
    }

    /// The measured facts of lerobot 0.6.1's default SmolVLA with random weights (450,046,176
    /// parameters; 99,880,992 trainable under its defaults), group by group.
    #[test]
    fn default_parameter_count_is_lerobots() {
        let specs = tensor_specs(&SmolVlaConfig::default());
        let total: i64 = specs.iter().map(|s| s.numel()).sum();
        eprintln!("{:?}", count_by_group(&specs));
        assert_eq!(group(&specs, Group::Vision).params, 86_433_024);
        assert_eq!(group(&specs, Group::Connector).params, 11_796_480);
        assert_eq!(group(&specs, Group::TokenEmbeddings).params, 47_308_800);
        assert_eq!(group(&specs, Group::TextLayers).params, 157_317_120 + 960);
        assert_eq!(group(&specs, Group::LmHead).params, 47_308_800);
        assert_eq!(group(&specs, Group::Expert).params, 98_245_840);
        assert_eq!(group(&specs, Group::Projections).params, 1_635_152);
        let trainable: i64 = specs
            .iter()
            .filter(|s| s.trainable)
            .map(|s| s.numel())
            .sum();
        assert_eq!(trainable, 99_880_992);
        // The paper's frozen side (VLM body) is everything else: 350,165,184.
        assert_eq!(total - trainable, 350_165_184);
        assert_eq!(total, 450_046_176);
        // The paper's expert body has 145 tensors.
        assert_eq!(group(&specs, Group::Expert).tensors, 145);
    }

    #[test]
    fn names_are_unique() {
        let specs = tensor_specs(&SmolVlaConfig::default());
        let mut names: Vec<&str> = specs.iter().map(|s| s.name.as_str()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), specs.len());
    }

    #[test]
    fn train_expert_only_false_freezes_lerobots_last_layer_norm_and_head() {
        let cfg = SmolVlaConfig {
            train_expert_only: false,
            freeze_vision_encoder: false,
            ..Default::default()
        };
        let specs = tensor_specs(&cfg);
        for s in &specs {
            let frozen = s.name.contains("text_model.layers.15.")
                || s.name.ends_with("text_model.norm.weight")
                || s.name == format!("{LM_HEAD}.weight");
            assert_eq!(s.trainable, !frozen, "{}", s.name);
        }
    }
}
