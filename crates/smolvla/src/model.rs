//! LeRobot's `VLAFlowMatching`: the prefix (images, language, state) through the kept SmolLM2
//! layers once, its K/V kept in a [`PrefixCache`]; the action expert's velocity
//! `v(x_t, t | cache)` over a chunk; Euler sampling and the flow-matching loss are in
//! `flow.rs`.

use tch::{nn, Device, Kind, Tensor};

use crate::config::SmolVlaConfig;
use crate::decoder::DecoderLayer;
use crate::error::{expect_shape, invalid, Result};
use crate::layers::{apply_rope, eager_attention, rope_tables, Init, Linear, Params, RmsNorm};
use crate::spec::{tensor_specs, EXPERT, VLM};
use crate::vision::{Connector, Vision};

/// The model's inputs after preprocessing (`preprocess.rs`): what LeRobot's
/// `VLAFlowMatching.sample_actions` takes.
#[derive(Debug)]
pub struct PrefixInputs {
    /// One `[B, 3, S, S]` image in [-1, 1] per camera (resized with padding).
    pub images: Vec<Tensor>,
    /// One `[B]` bool mask per camera (false: the camera is absent for that row).
    pub image_masks: Vec<Tensor>,
    /// `[B, L]` int64 token ids and their `[B, L]` bool attention mask.
    pub lang_tokens: Tensor,
    pub lang_masks: Tensor,
    /// `[B, max_state_dim]` normalised, zero-padded state (f32).
    pub state: Tensor,
}

/// The prefix as embedded (LeRobot's `embed_prefix`).
#[derive(Debug)]
pub struct PrefixEmbedding {
    /// `[B, P, W]`.
    pub embs: Tensor,
    /// `[B, P]` bool: valid tokens.
    pub pad_masks: Tensor,
    /// `[B, P]` bool: 1 where later tokens may not be seen by earlier ones (the state token).
    pub att_masks: Tensor,
}

/// The prefix encoded once: every kept text layer's post-RoPE K/V, for all denoising steps.
#[derive(Debug)]
pub struct PrefixCache {
    /// Per text layer, `[B, P, KV heads, head_dim]`, RoPE applied.
    pub keys: Vec<Tensor>,
    pub values: Vec<Tensor>,
    /// `[B, P]` bool.
    pub pad_masks: Tensor,
    /// `[B]` int64: valid prefix tokens per row (the suffix's first position).
    pub offsets: Tensor,
    /// `[B, W]` f32: the text tower's final-norm output averaged over valid prefix tokens (the
    /// pooled VLM prefix the value and noise heads read).
    pub pooled: Tensor,
}

/// One velocity evaluation.
#[derive(Debug)]
pub struct Velocity {
    /// `[B, C, D]` f32.
    pub v: Tensor,
    /// `[B, C, expert width]` f32: the expert's final-norm output, the input of
    /// `action_out_proj` (the controller features are its mean over C).
    pub hidden: Tensor,
}

/// SmolVLA. Tensor names are LeRobot's state-dict names (`spec.rs`).
#[derive(Debug)]
pub struct SmolVla {
    pub cfg: SmolVlaConfig,
    pub vision: Vision,
    pub connector: Connector,
    pub embed_tokens: Tensor,
    pub text_layers: Vec<DecoderLayer>,
    pub text_norm: RmsNorm,
    pub expert_layers: Vec<DecoderLayer>,
    pub expert_norm: RmsNorm,
    pub state_proj: Linear,
    pub action_in_proj: Linear,
    pub action_out_proj: Linear,
    pub action_time_mlp_in: Linear,
    pub action_time_mlp_out: Linear,
}

fn size(t: &Tensor, op: &'static str, dims: usize) -> Result<Vec<i64>> {
    let s = t.size();
    if s.len() != dims {
        return Err(invalid(
            op,
            format!("expected {dims} dimensions, got shape {s:?}"),
        ));
    }
    Ok(s)
}

impl SmolVla {
    /// Creates every parameter under `root` (in `root.kind()`, on its device) and the model over
    /// them. `Init::Zeros` is free and meant for loading a checkpoint into.
    pub fn new(root: &nn::Path, cfg: &SmolVlaConfig, init: Init) -> Result<SmolVla> {
        cfg.validate()?;
        let p = Params::new(root, &tensor_specs(cfg), init);
        let t = &cfg.vlm.text_config;
        let eps = t.rms_norm_eps;
        let text_layers = (0..cfg.vlm_layers())
            .map(|i| {
                DecoderLayer::new(&p, &format!("{VLM}.text_model.layers.{i}"), eps, t.head_dim)
            })
            .collect::<Result<_>>()?;
        let expert_layers = (0..cfg.expert_layers())
            .map(|i| DecoderLayer::new(&p, &format!("{EXPERT}.layers.{i}"), eps, t.head_dim))
            .collect::<Result<_>>()?;
        Ok(SmolVla {
            cfg: cfg.clone(),
            vision: Vision::new(&p, &cfg.vlm.vision_config)?,
            connector: Connector::new(&p, cfg)?,
            embed_tokens: p.get(&format!("{VLM}.text_model.embed_tokens.weight"))?,
            text_layers,
            text_norm: RmsNorm::new(&p, &format!("{VLM}.text_model.norm"), eps)?,
            expert_layers,
            expert_norm: RmsNorm::new(&p, &format!("{EXPERT}.norm"), eps)?,
            state_proj: Linear::new(&p, "model.state_proj", true)?,
            action_in_proj: Linear::new(&p, "model.action_in_proj", true)?,
            action_out_proj: Linear::new(&p, "model.action_out_proj", true)?,
            action_time_mlp_in: Linear::new(&p, "model.action_time_mlp_in", true)?,
            action_time_mlp_out: Linear::new(&p, "model.action_time_mlp_out", true)?,
        })
    }

    fn device(&self) -> Device {
        self.embed_tokens.device()
    }

    /// One camera's tokens: SigLIP → connector, `[B, image tokens, W]` (before the √W scale).
    pub fn embed_image(&self, image: &Tensor) -> Result<Tensor> {
        self.connector.forward(&self.vision.forward(image)?)
    }

    /// LeRobot's `embed_prefix`: per camera its tokens × √W, then language embeddings × √W,
    /// then the state token (not scaled); image and language tokens have att mask 0, the state 1.
    pub fn embed_prefix(&self, inp: &PrefixInputs) -> Result<PrefixEmbedding> {
        let b = size(&inp.state, "state", 2)?[0];
        expect_shape("state", &inp.state, &[b, self.cfg.max_state_dim as i64])?;
        if inp.images.is_empty() || inp.images.len() != inp.image_masks.len() {
            return Err(invalid(
                "embed_prefix",
                format!(
                    "{} images and {} image masks (need at least one, one mask each)",
                    inp.images.len(),
                    inp.image_masks.len()
                ),
            ));
        }
        let l = size(&inp.lang_tokens, "lang_tokens", 2)?[1];
        expect_shape("lang_tokens", &inp.lang_tokens, &[b, l])?;
        expect_shape("lang_masks", &inp.lang_masks, &[b, l])?;
        let dev = self.device();
        let (mut embs, mut pads, mut atts) = (Vec::new(), Vec::new(), Vec::new());
        for (img, mask) in inp.images.iter().zip(&inp.image_masks) {
            expect_shape("image mask", mask, &[b])?;
            let e = self.embed_image(&img.to_device(dev))?;
            let (n, w) = (e.size()[1], e.size()[2]);
            embs.push(&e * (w as f64).sqrt());
            pads.push(
                mask.to_device(dev)
                    .to_kind(Kind::Bool)
                    .unsqueeze(1)
                    .expand([b, n], false),
            );
            atts.push(Tensor::zeros([b, n], (Kind::Bool, dev)));
        }
        let lang = Tensor::embedding(
            &self.embed_tokens,
            &inp.lang_tokens.to_device(dev),
            -1,
            false,
            false,
        );
        let w = lang.size()[2];
        embs.push(lang * (w as f64).sqrt());
        pads.push(inp.lang_masks.to_device(dev).to_kind(Kind::Bool));
        atts.push(Tensor::zeros([b, l], (Kind::Bool, dev)));
        let state = self
            .state_proj
            .forward(&inp.state.to_device(dev))
            .unsqueeze(1);
        embs.push(state.to_kind(self.embed_tokens.kind()));
        pads.push(Tensor::ones([b, 1], (Kind::Bool, dev)));
        atts.push(Tensor::ones([b, 1], (Kind::Bool, dev)));
        Ok(PrefixEmbedding {
            embs: Tensor::cat(&embs, 1),
            pad_masks: Tensor::cat(&pads, 1),
            att_masks: Tensor::cat(&atts, 1),
        })
    }

    /// Runs the prefix through the kept text layers once and keeps each layer's K/V: LeRobot's
    /// prefill with `use_cache` (the rest of `sample_actions` reuses it for every step).
    pub fn encode_prefix(&self, inp: &PrefixInputs) -> Result<PrefixCache> {
        self.encode_embedded(&self.embed_prefix(inp)?)
    }

    /// [`Self::encode_prefix`] from an already embedded prefix.
    pub fn encode_embedded(&self, pre: &PrefixEmbedding) -> Result<PrefixCache> {
        let mask = make_att_2d_masks(&pre.pad_masks, &pre.att_masks);
        let positions = pre.pad_masks.cumsum(1, Kind::Int64) - 1;
        let head_dim = self.cfg.vlm.text_config.head_dim as i64;
        let (cos, sin) = rope_tables(&positions, head_dim);
        let mut h = pre.embs.shallow_clone();
        let (mut keys, mut values) = (Vec::new(), Vec::new());
        for layer in &self.text_layers {
            let (q, k, v) = layer.qkv(&h);
            let q = apply_rope(&q, &cos, &sin);
            let k = apply_rope(&k, &cos, &sin);
            let att = eager_attention(&q, &k, &v, &mask)?;
            h = layer.finish(&att, &h);
            keys.push(k);
            values.push(v);
        }
        let out = self.text_norm.forward(&h).to_kind(Kind::Float);
        let valid = pre.pad_masks.to_kind(Kind::Float).unsqueeze(-1);
        let pooled = (out * &valid).sum_dim_intlist(1, false, Kind::Float)
            / valid.sum_dim_intlist(1, false, Kind::Float).clamp_min(1.0);
        Ok(PrefixCache {
            keys,
            values,
            pad_masks: pre.pad_masks.shallow_clone(),
            offsets: pre.pad_masks.sum_dim_intlist(1, false, Kind::Int64),
            pooled,
        })
    }

    /// LeRobot's `embed_suffix`: action_in_proj(x) beside the sinusoidal time embedding (fp64,
    /// then the actions' kind) → Linear → SiLU → Linear, `[B, C, expert width]`.
    pub fn embed_suffix(&self, x: &Tensor, t: &Tensor) -> Tensor {
        let a = self.action_in_proj.forward(x);
        let (b, c, w) = (a.size()[0], a.size()[1], a.size()[2]);
        let te = self.time_embedding(t, w).to_kind(a.kind());
        let te = te.unsqueeze(1).expand([b, c, w], false);
        let h = self
            .action_time_mlp_in
            .forward(&Tensor::cat(&[a, te], 2))
            .silu();
        self.action_time_mlp_out.forward(&h)
    }

    /// `create_sinusoidal_pos_embedding`: periods min_period·(max/min)^(i/(n−1)), sin then cos,
    /// computed in fp64 as LeRobot does.
    pub fn time_embedding(&self, t: &Tensor, width: i64) -> Tensor {
        let dev = t.device();
        let half = width / 2;
        let (lo, hi) = (self.cfg.min_period, self.cfg.max_period);
        let fraction = Tensor::linspace(0.0, 1.0, half, (Kind::Double, dev));
        let period = Tensor::pow_scalar(hi / lo, &fraction) * lo;
        let scaling = period.reciprocal() * 2.0 * std::f64::consts::PI;
        let arg = scaling.unsqueeze(0) * t.to_kind(Kind::Double).unsqueeze(1);
        Tensor::cat(&[arg.sin(), arg.cos()], 1)
    }

    /// `v(x_t, t | cache)`: LeRobot's `denoise_step`. `x` `[B, C, D]` f32, `t` `[B]` f32.
    pub fn velocity(&self, x: &Tensor, t: &Tensor, cache: &PrefixCache) -> Result<Velocity> {
        let (b, c, d) = x.size3().map_err(|e| invalid("velocity", e.to_string()))?;
        expect_shape(
            "velocity x",
            x,
            &[
                b,
                self.cfg.chunk_size as i64,
                self.cfg.max_action_dim as i64,
            ],
        )?;
        expect_shape("velocity t", t, &[b])?;
        let p = cache.pad_masks.size()[1];
        expect_shape("velocity cache", &cache.pad_masks, &[b, p])?;
        let dev = self.device();
        let mut h = self.embed_suffix(&x.to_device(dev), &t.to_device(dev));
        // Suffix tokens see every valid prefix token and the chunk causally.
        let causal = Tensor::ones([c, c], (Kind::Bool, dev)).tril(0);
        let prefix_mask = cache.pad_masks.unsqueeze(1).expand([b, c, p], false);
        let full = Tensor::cat(
            &[prefix_mask.shallow_clone(), causal.expand([b, c, c], false)],
            2,
        );
        let head_dim = self.cfg.vlm.text_config.head_dim as i64;
        let steps = Tensor::arange(c, (Kind::Int64, dev)).unsqueeze(0);
        let (cos_s, sin_s) = rope_tables(&(cache.offsets.unsqueeze(1) + &steps), head_dim);
        let (cos_x, sin_x) = rope_tables(&steps.expand([b, c], false), head_dim);
        for i in 0..self.text_layers.len() {
            let Some(e) = self.cfg.expert_index(i) else {
                continue; // no expert layer here: the suffix passes through unchanged
            };
            let layer = &self.expert_layers[e];
            let att = if self.cfg.is_self_attn(i) {
                let (q, k, v) = layer.qkv(&h);
                let q = apply_rope(&q, &cos_s, &sin_s);
                let k = apply_rope(&k, &cos_s, &sin_s);
                let k = Tensor::cat(&[cache.keys[i].to_kind(k.kind()), k], 1);
                let v = Tensor::cat(&[cache.values[i].to_kind(v.kind()), v], 1);
                eager_attention(&q, &k, &v, &full)?
            } else {
                // Cross-attention onto the cached (post-RoPE) prefix K/V; the queries sit at
                // positions 0..C and the keys get no RoPE of their own.
                let q = apply_rope(&layer.query(&h), &cos_x, &sin_x);
                let (k, v) = layer.project_kv(&cache.keys[i], &cache.values[i]);
                eager_attention(&q, &k, &v, &prefix_mask)?
            };
            h = layer.finish(&att, &h);
        }
        let hidden = self.expert_norm.forward(&h).to_kind(Kind::Float);
        let v = self.action_out_proj.forward(&hidden).to_kind(Kind::Float);
        expect_shape("velocity out", &v, &[b, c, d])?;
        Ok(Velocity { v, hidden })
    }
}

/// big_vision's `make_att_2d_masks`: token i sees token j when j is valid, i is valid and
/// cumsum(att)[j] ≤ cumsum(att)[i]. `[B, N]` → `[B, N, N]` bool.
pub fn make_att_2d_masks(pad: &Tensor, att: &Tensor) -> Tensor {
    let c = att.to_kind(Kind::Int64).cumsum(1, Kind::Int64);
    let att2 = c.unsqueeze(1).le_tensor(&c.unsqueeze(2));
    let pad2 = pad.unsqueeze(1).logical_and(&pad.unsqueeze(2));
    att2.logical_and(&pad2)
}
