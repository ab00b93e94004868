//! The frozen instruction encoder: a hashed bag of words over a fixed random embedding table.
//!
//! It stands in for a pretrained language model: the policy is conditioned on the instruction
//! string, never on a task index, and the table never changes (it is the null-control group of
//! the movement instrument, `instr.`).

use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::{nn, Kind, Tensor};

use crate::layers::frozen_from;

#[derive(Debug)]
pub struct InstructionEncoder {
    pub table: Tensor,
    vocab: usize,
    dim: usize,
}

/// Lower-cased alphanumeric words of `text`.
pub fn tokens(text: &str) -> Vec<String> {
    text.split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(|w| w.to_lowercase())
        .collect()
}

/// FNV-1a, so that bucket ids are stable across builds and platforms.
fn fnv1a(s: &str) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for b in s.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

impl InstructionEncoder {
    pub fn new(path: nn::Path, vocab: usize, dim: usize, rng: &mut ChaCha8Rng) -> Self {
        let scale = 1.0 / (dim as f32).sqrt();
        let values: Vec<f32> = (0..vocab * dim)
            .map(|_| {
                let z: f32 = StandardNormal.sample(rng);
                z * scale
            })
            .collect();
        let table = frozen_from(&path, "embed", &[vocab as i64, dim as i64], &values);
        InstructionEncoder { table, vocab, dim }
    }

    /// Mean of the word embeddings of each instruction, `[n, dim]` in f32.
    pub fn encode(&self, instructions: &[String]) -> Tensor {
        let rows: Vec<Tensor> = instructions
            .iter()
            .map(|text| {
                let ids: Vec<i64> = tokens(text)
                    .iter()
                    .map(|w| (fnv1a(w) % self.vocab as u64) as i64)
                    .collect();
                if ids.is_empty() {
                    return Tensor::zeros([self.dim as i64], (Kind::Float, self.table.device()));
                }
                let idx = Tensor::from_slice(&ids).to_device(self.table.device());
                self.table
                    .index_select(0, &idx)
                    .to_kind(Kind::Float)
                    .mean_dim(0, false, Kind::Float)
            })
            .collect();
        Tensor::stack(&rows, 0)
    }
}
