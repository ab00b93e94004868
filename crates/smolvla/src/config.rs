//! Configuration: LeRobot's `SmolVLAConfig` (the fields that shape the model, read from a
//! `save_pretrained` directory's `config.json`) and the SmolVLM backbone's sizes, which LeRobot
//! takes from the hub by `vlm_model_name` and which we write out (`vlm_config.json`, the
//! `SmolVLMConfig.to_dict()` layout) or know for SmolVLM2-500M.

use serde::{Deserialize, Serialize};

use crate::error::{Result, SmolVlaError};

/// The SmolLM2 text tower (a Llama decoder).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TextConfig {
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub num_key_value_heads: usize,
    pub head_dim: usize,
    pub intermediate_size: usize,
    pub vocab_size: usize,
    pub rms_norm_eps: f64,
}

/// The SigLIP vision tower.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct VisionConfig {
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub intermediate_size: usize,
    pub image_size: usize,
    pub patch_size: usize,
    pub layer_norm_eps: f64,
    pub hidden_act: String,
}

/// The backbone: vision tower, pixel-shuffle connector, text tower.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct VlmConfig {
    pub text_config: TextConfig,
    pub vision_config: VisionConfig,
    pub scale_factor: usize,
}

impl Default for TextConfig {
    /// SmolVLM2-500M's text tower.
    fn default() -> Self {
        TextConfig {
            hidden_size: 960,
            num_hidden_layers: 32,
            num_attention_heads: 15,
            num_key_value_heads: 5,
            head_dim: 64,
            intermediate_size: 2560,
            vocab_size: 49280,
            rms_norm_eps: 1e-5,
        }
    }
}

impl Default for VisionConfig {
    /// SmolVLM2-500M's SigLIP.
    fn default() -> Self {
        VisionConfig {
            hidden_size: 768,
            num_hidden_layers: 12,
            num_attention_heads: 12,
            intermediate_size: 3072,
            image_size: 512,
            patch_size: 16,
            layer_norm_eps: 1e-6,
            hidden_act: "gelu_pytorch_tanh".into(),
        }
    }
}

impl Default for VlmConfig {
    fn default() -> Self {
        VlmConfig {
            text_config: TextConfig::default(),
            vision_config: VisionConfig::default(),
            scale_factor: 4,
        }
    }
}

/// The backbone LeRobot's default `vlm_model_name` names; its sizes are [`VlmConfig::default`].
pub const SMOLVLM2_500M: &str = "HuggingFaceTB/SmolVLM2-500M-Video-Instruct";

/// The fields of LeRobot's `SmolVLAConfig` that shape the model and its inputs (names and
/// defaults as in lerobot 0.6.1's `configuration_smolvla.py`); the others in a `config.json`
/// are kept out of the way by `serde(default)` and ignored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SmolVlaConfig {
    pub chunk_size: usize,
    pub n_action_steps: usize,
    pub max_state_dim: usize,
    pub max_action_dim: usize,
    /// (width, height) as LeRobot stores it.
    pub resize_imgs_with_padding: Option<(usize, usize)>,
    pub empty_cameras: usize,
    pub tokenizer_max_length: usize,
    /// `longest` or `max_length`.
    pub pad_language_to: String,
    pub num_steps: usize,
    pub use_cache: bool,
    pub freeze_vision_encoder: bool,
    pub train_expert_only: bool,
    pub train_state_proj: bool,
    pub vlm_model_name: String,
    pub add_image_special_tokens: bool,
    pub attention_mode: String,
    pub prefix_length: i64,
    pub num_expert_layers: i64,
    pub num_vlm_layers: i64,
    pub self_attn_every_n_layers: i64,
    pub expert_width_multiplier: f64,
    pub min_period: f64,
    pub max_period: f64,
    /// Not a LeRobot field: the backbone's sizes (from `vlm_config.json`, or the SmolVLM2-500M
    /// defaults when `vlm_model_name` names it).
    #[serde(skip)]
    pub vlm: VlmConfig,
}

impl Default for SmolVlaConfig {
    fn default() -> Self {
        SmolVlaConfig {
            chunk_size: 50,
            n_action_steps: 50,
            max_state_dim: 32,
            max_action_dim: 32,
            resize_imgs_with_padding: Some((512, 512)),
            empty_cameras: 0,
            tokenizer_max_length: 48,
            pad_language_to: "longest".into(),
            num_steps: 10,
            use_cache: true,
            freeze_vision_encoder: true,
            train_expert_only: true,
            train_state_proj: true,
            vlm_model_name: SMOLVLM2_500M.into(),
            add_image_special_tokens: false,
            attention_mode: "cross_attn".into(),
            prefix_length: -1,
            num_expert_layers: -1,
            num_vlm_layers: 16,
            self_attn_every_n_layers: 2,
            expert_width_multiplier: 0.75,
            min_period: 4e-3,
            max_period: 4.0,
            vlm: VlmConfig::default(),
        }
    }
}

fn bad(field: &'static str, value: impl ToString, reason: &str) -> SmolVlaError {
    SmolVlaError::Config {
        field,
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

/// LeRobot's `get_intermediate_size` for the expert's SwiGLU (Llama's 8/3 rule, rounded up to 256).
pub fn expert_intermediate(hidden: usize) -> usize {
    let h = (2 * hidden) / 3;
    let h = 4 * h;
    256 * h.div_ceil(256)
}

impl SmolVlaConfig {
    /// A small variant for tests and CI: 2 of 4 text layers kept, 2 expert layers (one
    /// self-attention, one cross-attention), a 64² SigLIP with 16 patches → 4 tokens per image.
    pub fn tiny() -> Self {
        SmolVlaConfig {
            resize_imgs_with_padding: Some((64, 64)),
            tokenizer_max_length: 10,
            num_vlm_layers: 2,
            vlm: VlmConfig {
                text_config: TextConfig {
                    hidden_size: 64,
                    num_hidden_layers: 4,
                    num_attention_heads: 4,
                    num_key_value_heads: 2,
                    head_dim: 16,
                    intermediate_size: 128,
                    vocab_size: 96,
                    rms_norm_eps: 1e-5,
                },
                vision_config: VisionConfig {
                    hidden_size: 32,
                    num_hidden_layers: 2,
                    num_attention_heads: 2,
                    intermediate_size: 64,
                    image_size: 64,
                    patch_size: 16,
                    layer_norm_eps: 1e-6,
                    hidden_act: "gelu_pytorch_tanh".into(),
                },
                scale_factor: 2,
            },
            ..Default::default()
        }
    }

    /// Text layers kept (the first `num_vlm_layers`).
    pub fn vlm_layers(&self) -> usize {
        let all = self.vlm.text_config.num_hidden_layers;
        if self.num_vlm_layers > 0 {
            (self.num_vlm_layers as usize).min(all)
        } else {
            all
        }
    }

    pub fn expert_layers(&self) -> usize {
        if self.num_expert_layers > 0 {
            self.num_expert_layers as usize
        } else {
            self.vlm_layers()
        }
    }

    pub fn expert_hidden(&self) -> usize {
        (self.vlm.text_config.hidden_size as f64 * self.expert_width_multiplier) as usize
    }

    /// Whether text layer `i` is a self-attention layer of the expert (the others cross-attend
    /// onto the VLM's cached K/V).
    pub fn is_self_attn(&self, i: usize) -> bool {
        self.self_attn_every_n_layers > 0
            && i.is_multiple_of(self.self_attn_every_n_layers as usize)
    }

    /// The expert layer paired with text layer `i`, if any (LeRobot's `get_model_layers`).
    pub fn expert_index(&self, i: usize) -> Option<usize> {
        match self
            .vlm_layers()
            .checked_div(self.expert_layers())
            .unwrap_or(0)
        {
            0 => Some(i),
            every if i > 0 && !i.is_multiple_of(every) => None,
            every => Some(i / every),
        }
    }

    /// Tokens per image after the pixel shuffle.
    pub fn image_tokens(&self) -> usize {
        let v = &self.vlm.vision_config;
        let side = v.image_size / v.patch_size;
        side * side / (self.vlm.scale_factor * self.vlm.scale_factor)
    }

    /// (height, width) images are resized to (LeRobot stores (width, height)).
    pub fn image_hw(&self) -> (usize, usize) {
        match self.resize_imgs_with_padding {
            Some((w, h)) => (h, w),
            None => (
                self.vlm.vision_config.image_size,
                self.vlm.vision_config.image_size,
            ),
        }
    }

    /// Checks what this implementation supports; every error names the field.
    pub fn validate(&self) -> Result<()> {
        self.check_supported_modes()?;
        self.check_text_sizes()?;
        self.check_vision()?;
        self.check_layers()
    }

    /// Options of LeRobot's configuration this implementation does not have.
    fn check_supported_modes(&self) -> Result<()> {
        if self.attention_mode != "cross_attn" {
            return Err(bad(
                "attention_mode",
                &self.attention_mode,
                "only \"cross_attn\" (LeRobot's default) is implemented",
            ));
        }
        if self.add_image_special_tokens {
            return Err(bad(
                "add_image_special_tokens",
                true,
                "needs the SmolVLM processor's special-token ids; not implemented",
            ));
        }
        if self.prefix_length > 0 {
            return Err(bad(
                "prefix_length",
                self.prefix_length,
                "only -1 is implemented",
            ));
        }
        if !matches!(self.pad_language_to.as_str(), "longest" | "max_length") {
            return Err(bad(
                "pad_language_to",
                &self.pad_language_to,
                "must be \"longest\" or \"max_length\"",
            ));
        }
        Ok(())
    }

    /// Every size positive, and the text model's heads and RoPE dimensions consistent.
    fn check_text_sizes(&self) -> Result<()> {
        let t = &self.vlm.text_config;
        let v = &self.vlm.vision_config;
        for (field, n) in [
            ("chunk_size", self.chunk_size),
            ("max_state_dim", self.max_state_dim),
            ("max_action_dim", self.max_action_dim),
            ("num_steps", self.num_steps),
            ("tokenizer_max_length", self.tokenizer_max_length),
            ("text_config.hidden_size", t.hidden_size),
            ("text_config.num_attention_heads", t.num_attention_heads),
            ("text_config.num_key_value_heads", t.num_key_value_heads),
            ("text_config.head_dim", t.head_dim),
            ("vision_config.num_attention_heads", v.num_attention_heads),
            ("vision_config.patch_size", v.patch_size),
            ("scale_factor", self.vlm.scale_factor),
        ] {
            if n == 0 {
                return Err(bad(field, n, "must be positive"));
            }
        }
        if !t.num_attention_heads.is_multiple_of(t.num_key_value_heads) {
            return Err(bad(
                "text_config.num_key_value_heads",
                t.num_key_value_heads,
                "must divide num_attention_heads",
            ));
        }
        if !t.head_dim.is_multiple_of(2) {
            return Err(bad(
                "text_config.head_dim",
                t.head_dim,
                "must be even (RoPE)",
            ));
        }
        Ok(())
    }

    /// The vision tower: head split, activation, and an image side the pixel shuffle divides.
    fn check_vision(&self) -> Result<()> {
        let v = &self.vlm.vision_config;
        if !v.hidden_size.is_multiple_of(v.num_attention_heads) {
            return Err(bad(
                "vision_config.hidden_size",
                v.hidden_size,
                "must be a multiple of num_attention_heads",
            ));
        }
        if v.hidden_act != "gelu_pytorch_tanh" {
            return Err(bad(
                "vision_config.hidden_act",
                &v.hidden_act,
                "only gelu_pytorch_tanh is implemented",
            ));
        }
        let side = v.image_size / v.patch_size;
        if side * v.patch_size != v.image_size || !side.is_multiple_of(self.vlm.scale_factor) {
            return Err(bad(
                "vision_config.image_size",
                v.image_size,
                "must be patch_size × a multiple of scale_factor",
            ));
        }
        if self.image_hw() != (v.image_size, v.image_size) {
            return Err(bad(
                "resize_imgs_with_padding",
                format!("{:?}", self.resize_imgs_with_padding),
                "must equal the vision tower's image_size",
            ));
        }
        Ok(())
    }

    /// The expert's width and its layers against the VLM's (LeRobot's interleaving).
    fn check_layers(&self) -> Result<()> {
        if !self.expert_hidden().is_multiple_of(2) || self.expert_hidden() == 0 {
            return Err(bad(
                "expert_width_multiplier",
                self.expert_width_multiplier,
                "must give a positive, even expert width",
            ));
        }
        let (nv, ne) = (self.vlm_layers(), self.expert_layers());
        if nv == 0 {
            return Err(bad(
                "text_config.num_hidden_layers",
                self.vlm.text_config.num_hidden_layers,
                "must be positive",
            ));
        }
        if ne > nv || !nv.is_multiple_of(ne) {
            return Err(bad(
                "num_expert_layers",
                self.num_expert_layers,
                "must divide the number of VLM layers",
            ));
        }
        // With a cache, LeRobot fails at a self-attention layer that has no expert layer.
        if let Some(i) = (0..nv).find(|&i| self.is_self_attn(i) && self.expert_index(i).is_none()) {
            return Err(bad(
                "num_expert_layers",
                self.num_expert_layers,
                &format!("self-attention layer {i} would have no expert layer"),
            ));
        }
        if self.n_action_steps > self.chunk_size {
            return Err(bad(
                "n_action_steps",
                self.n_action_steps,
                "must be ≤ chunk_size",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expert_intermediate_matches_lerobot() {
        // get_intermediate_size(720) = 2048 (SmolVLA's expert SwiGLU), (48) = 256.
        assert_eq!(expert_intermediate(720), 2048);
        assert_eq!(expert_intermediate(48), 256);
    }

    #[test]
    fn default_and_tiny_validate() {
        let d = SmolVlaConfig::default();
        d.validate().unwrap();
        assert_eq!(d.image_tokens(), 64);
        assert_eq!(d.expert_hidden(), 720);
        SmolVlaConfig::tiny().validate().unwrap();
        assert_eq!(SmolVlaConfig::tiny().image_tokens(), 4);
    }

    #[test]
    fn refuses_unsupported_attention_mode_naming_the_field() {
        let c = SmolVlaConfig {
            attention_mode: "self_attn".into(),
            ..Default::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("attention_mode"), "{e}");
    }
}
