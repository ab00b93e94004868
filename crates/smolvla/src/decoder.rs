//! One Llama decoder layer as LeRobot's `SmolVLMWithExpertModel.forward` runs it: the
//! attention part is split out (`qkv` / `project_kv`) because the prefix and the action expert
//! meet inside it (shared K/V), and the rest (o_proj, residual, RMSNorm, SwiGLU, residual) is
//! `finish`.

use tch::Tensor;

use crate::error::Result;
use crate::layers::{Linear, Params, RmsNorm, SwiGlu};

#[derive(Debug)]
pub struct DecoderLayer {
    pub input_norm: RmsNorm,
    pub q: Linear,
    pub k: Linear,
    pub v: Linear,
    pub o: Linear,
    pub post_norm: RmsNorm,
    pub mlp: SwiGlu,
    pub head_dim: i64,
}

impl DecoderLayer {
    pub fn new(p: &Params, name: &str, eps: f64, head_dim: usize) -> Result<DecoderLayer> {
        let lin = |n: &str| Linear::new(p, &format!("{name}.{n}"), false);
        Ok(DecoderLayer {
            input_norm: RmsNorm::new(p, &format!("{name}.input_layernorm"), eps)?,
            q: lin("self_attn.q_proj")?,
            k: lin("self_attn.k_proj")?,
            v: lin("self_attn.v_proj")?,
            o: lin("self_attn.o_proj")?,
            post_norm: RmsNorm::new(p, &format!("{name}.post_attention_layernorm"), eps)?,
            mlp: SwiGlu::new(p, &format!("{name}.mlp"))?,
            head_dim: head_dim as i64,
        })
    }

    fn heads(&self, t: Tensor) -> Tensor {
        let s = t.size();
        t.view([s[0], s[1], -1, self.head_dim])
    }

    /// Input RMSNorm then q, k, v as `[B, L, heads, head_dim]` (no RoPE yet).
    pub fn qkv(&self, x: &Tensor) -> (Tensor, Tensor, Tensor) {
        let h = self.input_norm.forward(x);
        (
            self.heads(self.q.forward(&h)),
            self.heads(self.k.forward(&h)),
            self.heads(self.v.forward(&h)),
        )
    }

    /// Input RMSNorm then q only (a cross-attention layer's query).
    pub fn query(&self, x: &Tensor) -> Tensor {
        self.heads(self.q.forward(&self.input_norm.forward(x)))
    }

    /// A cross-attention layer's k/v: its own projections of the VLM's (post-RoPE) K and V,
    /// `[B, S, KVH, D]` each, flattened to the VLM's K/V width first.
    pub fn project_kv(&self, k: &Tensor, v: &Tensor) -> (Tensor, Tensor) {
        let flat = |t: &Tensor| {
            let s = t.size();
            t.reshape([s[0], s[1], -1])
        };
        (
            self.heads(self.k.forward(&flat(k))),
            self.heads(self.v.forward(&flat(v))),
        )
    }

    /// `att` `[B, L, H·D]` → o_proj + residual, post RMSNorm, SwiGLU + residual.
    pub fn finish(&self, att: &Tensor, residual: &Tensor) -> Tensor {
        let att = att.to_kind(self.o.weight.kind());
        let h = self.o.forward(&att) + residual;
        let m = self.mlp.forward(&self.post_norm.forward(&h));
        m + h
    }
}
