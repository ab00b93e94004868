//! SigLIP (transformers' SmolVLM vision transformer) and the pixel-shuffle connector: an image
//! `[B, 3, S, S]` in [-1, 1] → `[B, (S/p)²/r², text width]` tokens.

use tch::Tensor;

use crate::config::{SmolVlaConfig, VisionConfig};
use crate::error::{expect_shape, invalid, Result};
use crate::layers::{LayerNorm, Linear, Params};
use crate::spec::VLM;

#[derive(Debug)]
struct EncoderLayer {
    ln1: LayerNorm,
    q: Linear,
    k: Linear,
    v: Linear,
    out: Linear,
    ln2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
}

/// The vision tower.
#[derive(Debug)]
pub struct Vision {
    patch_w: Tensor,
    patch_b: Tensor,
    pos: Tensor,
    layers: Vec<EncoderLayer>,
    post: LayerNorm,
    cfg: VisionConfig,
}

impl Vision {
    pub fn new(p: &Params, cfg: &VisionConfig) -> Result<Vision> {
        let vm = format!("{VLM}.vision_model");
        let eps = cfg.layer_norm_eps;
        let layers = (0..cfg.num_hidden_layers)
            .map(|i| {
                let l = format!("{vm}.encoder.layers.{i}");
                let lin = |n: &str| Linear::new(p, &format!("{l}.{n}"), true);
                Ok(EncoderLayer {
                    ln1: LayerNorm::new(p, &format!("{l}.layer_norm1"), eps)?,
                    q: lin("self_attn.q_proj")?,
                    k: lin("self_attn.k_proj")?,
                    v: lin("self_attn.v_proj")?,
                    out: lin("self_attn.out_proj")?,
                    ln2: LayerNorm::new(p, &format!("{l}.layer_norm2"), eps)?,
                    fc1: lin("mlp.fc1")?,
                    fc2: lin("mlp.fc2")?,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Vision {
            patch_w: p.get(&format!("{vm}.embeddings.patch_embedding.weight"))?,
            patch_b: p.get(&format!("{vm}.embeddings.patch_embedding.bias"))?,
            pos: p.get(&format!("{vm}.embeddings.position_embedding.weight"))?,
            layers,
            post: LayerNorm::new(p, &format!("{vm}.post_layernorm"), eps)?,
            cfg: cfg.clone(),
        })
    }

    /// `[B, 3, S, S]` → last hidden state `[B, N, width]`. With every patch valid (SmolVLA never
    /// passes a patch mask) the position ids are 0..N and no attention mask applies.
    pub fn forward(&self, pixels: &Tensor) -> Result<Tensor> {
        let c = &self.cfg;
        let b = pixels.size()[0];
        let s = c.image_size as i64;
        expect_shape("vision input", pixels, &[b, 3, s, s])?;
        let p = c.patch_size as i64;
        let x = pixels.to_kind(self.patch_w.kind()).conv2d(
            &self.patch_w,
            Some(&self.patch_b),
            [p, p],
            [0, 0],
            [1, 1],
            1,
        );
        let mut h = x.flatten(2, 3).transpose(1, 2) + self.pos.unsqueeze(0);
        for l in &self.layers {
            let r = h.shallow_clone();
            let a = self.attention(l, &l.ln1.forward(&h))?;
            h = r + a;
            let r = h.shallow_clone();
            let m = l
                .fc2
                .forward(&l.fc1.forward(&l.ln2.forward(&h)).gelu("tanh"));
            h = r + m;
        }
        Ok(self.post.forward(&h))
    }

    fn attention(&self, l: &EncoderLayer, x: &Tensor) -> Result<Tensor> {
        let (b, n, w) = x
            .size3()
            .map_err(|e| invalid("vision attention", e.to_string()))?;
        let heads = self.cfg.num_attention_heads as i64;
        let d = w / heads;
        let split = |t: Tensor| t.view([b, n, heads, d]).transpose(1, 2);
        let q = split(l.q.forward(x));
        let k = split(l.k.forward(x));
        let v = split(l.v.forward(x));
        // transformers runs SigLIP through SDPA by default (no mask, scale head_dim^-0.5).
        let o = Tensor::scaled_dot_product_attention(
            &q,
            &k,
            &v,
            None::<Tensor>,
            0.0,
            false,
            (d as f64).powf(-0.5),
            false,
        );
        let o = o.transpose(1, 2).reshape([b, n, w]);
        Ok(l.out.forward(&o))
    }
}

/// Idefics3's pixel shuffle (`scale_factor` r): `[B, N, D]` → `[B, N/r², D·r²]`.
pub fn pixel_shuffle(x: &Tensor, r: i64) -> Result<Tensor> {
    let (b, seq, d) = x
        .size3()
        .map_err(|e| invalid("pixel shuffle", e.to_string()))?;
    let side = (seq as f64).sqrt() as i64;
    if side * side != seq || side % r != 0 {
        return Err(invalid(
            "pixel shuffle",
            format!("{seq} tokens are not a square grid divisible by {r}"),
        ));
    }
    let x = x.view([b, side, side, d]);
    let x = x.view([b, side, side / r, d * r]);
    let x = x.permute([0, 2, 1, 3]);
    let x = x.reshape([b, side / r, side / r, d * r * r]);
    let x = x.permute([0, 2, 1, 3]);
    Ok(x.reshape([b, seq / (r * r), d * r * r]))
}

/// The connector: pixel shuffle then a bias-free Linear to the text width.
#[derive(Debug)]
pub struct Connector {
    proj: Linear,
    scale: i64,
}

impl Connector {
    pub fn new(p: &Params, cfg: &SmolVlaConfig) -> Result<Connector> {
        Ok(Connector {
            proj: Linear::new(
                p,
                &format!("{VLM}.connector.modality_projection.proj"),
                false,
            )?,
            scale: cfg.vlm.scale_factor as i64,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self.proj.forward(&pixel_shuffle(x, self.scale)?))
    }
}
