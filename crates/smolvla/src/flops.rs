//! Matmul FLOPs of one `sample_actions` (the benchmark's "% of matmul peak"): every linear
//! layer, the patch convolution and the attention products, 2 FLOPs per multiply-add.
//! Elementwise work (norms, RoPE, softmax) is left out.

use crate::config::{expert_intermediate, SmolVlaConfig};

fn lin(rows: f64, inp: usize, out: usize) -> f64 {
    2.0 * rows * inp as f64 * out as f64
}

/// QKᵀ and PV for `heads` heads of width `d`, `l` queries over `s` keys.
fn attn(heads: usize, l: f64, s: f64, d: usize) -> f64 {
    2.0 * 2.0 * heads as f64 * l * s * d as f64
}

/// FLOPs of encoding the prefix: SigLIP and the connector per camera, then the text layers.
pub fn prefix_flops(cfg: &SmolVlaConfig, cameras: usize, lang_len: usize) -> f64 {
    let v = &cfg.vlm.vision_config;
    let t = &cfg.vlm.text_config;
    let n = ((v.image_size / v.patch_size) as f64).powi(2);
    let per_layer = 4.0 * lin(n, v.hidden_size, v.hidden_size)
        + lin(n, v.hidden_size, v.intermediate_size)
        + lin(n, v.intermediate_size, v.hidden_size)
        + attn(
            v.num_attention_heads,
            n,
            n,
            v.hidden_size / v.num_attention_heads,
        );
    let patch = lin(n, 3 * v.patch_size * v.patch_size, v.hidden_size);
    let shuffled = v.hidden_size * cfg.vlm.scale_factor.pow(2);
    let connector = lin(cfg.image_tokens() as f64, shuffled, t.hidden_size);
    let vision = cameras as f64 * (patch + v.num_hidden_layers as f64 * per_layer + connector);
    let p = (cameras * cfg.image_tokens() + lang_len + 1) as f64;
    let (q, kv) = (
        t.num_attention_heads * t.head_dim,
        t.num_key_value_heads * t.head_dim,
    );
    let text_layer = lin(p, t.hidden_size, q)
        + 2.0 * lin(p, t.hidden_size, kv)
        + lin(p, q, t.hidden_size)
        + 3.0 * lin(p, t.hidden_size, t.intermediate_size)
        + attn(t.num_attention_heads, p, p, t.head_dim);
    let state = lin(1.0, cfg.max_state_dim, t.hidden_size);
    vision + cfg.vlm_layers() as f64 * text_layer + state
}

/// FLOPs of one velocity evaluation over a prefix of `p` tokens.
pub fn step_flops(cfg: &SmolVlaConfig, p: usize) -> f64 {
    let t = &cfg.vlm.text_config;
    let c = cfg.chunk_size as f64;
    let e = cfg.expert_hidden();
    let ei = expert_intermediate(e);
    let (q, kv) = (
        t.num_attention_heads * t.head_dim,
        t.num_key_value_heads * t.head_dim,
    );
    let a = cfg.max_action_dim;
    let mut total = lin(c, a, e) + lin(c, 2 * e, e) + lin(c, e, e) + lin(c, e, a);
    for i in 0..cfg.vlm_layers() {
        if cfg.expert_index(i).is_none() {
            continue;
        }
        total += lin(c, e, q) + lin(c, q, e) + 3.0 * lin(c, e, ei);
        total += if cfg.is_self_attn(i) {
            2.0 * lin(c, e, kv) + attn(t.num_attention_heads, c, p as f64 + c, t.head_dim)
        } else {
            2.0 * lin(p as f64, kv, kv) + attn(t.num_attention_heads, c, p as f64, t.head_dim)
        };
    }
    total
}

/// FLOPs of `sample_actions` for one sample: the prefix once, `num_steps` velocity steps.
pub fn sample_flops(cfg: &SmolVlaConfig, cameras: usize, lang_len: usize) -> f64 {
    let p = cameras * cfg.image_tokens() + lang_len + 1;
    prefix_flops(cfg, cameras, lang_len) + cfg.num_steps as f64 * step_flops(cfg, p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_size_sample_is_about_a_third_of_a_teraflop() {
        // SigLIP at 1024 tokens ≈ 0.21 TFLOP, 16 text layers ≈ 35 GFLOP, 10 expert steps ≈ 0.1 TFLOP.
        let f = sample_flops(&SmolVlaConfig::default(), 1, 48);
        assert!((3.0e11..4.0e11).contains(&f), "{f:e}");
        let v = &SmolVlaConfig::default().vlm.vision_config;
        let layer = 4.0 * lin(1024.0, 768, 768) + 2.0 * lin(1024.0, 768, 3072);
        assert_eq!(layer, 2.0 * 1024.0 * 768.0 * (4.0 * 768.0 + 2.0 * 3072.0));
        assert_eq!(v.num_hidden_layers, 12);
    }
}
