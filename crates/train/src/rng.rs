//! Named, seeded random streams. Every draw of a run comes from a stream derived from the run
//! seed and a label, so adding a consumer never shifts another's numbers, and each stream's
//! position is saved with the checkpoint (ChaCha's word position).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::Tensor;

/// A ChaCha8 stream for (`seed`, `label`, `index`).
pub fn stream(seed: u64, label: &str, index: u64) -> ChaCha8Rng {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for b in label.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&h.to_le_bytes());
    key[16..24].copy_from_slice(&index.to_le_bytes());
    ChaCha8Rng::from_seed(key)
}

/// `n` standard normals.
pub fn normals(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| StandardNormal.sample(rng)).collect()
}

/// A tensor of standard normals with the given shape.
pub fn normal_tensor(rng: &mut ChaCha8Rng, shape: &[i64]) -> Tensor {
    let n: i64 = shape.iter().product();
    Tensor::from_slice(&normals(rng, n as usize)).view(shape)
}

/// Saved position of a stream: (seed bytes, stream id, word position).
pub fn state_of(rng: &ChaCha8Rng) -> ([u8; 32], u64, u128) {
    (rng.get_seed(), rng.get_stream(), rng.get_word_pos())
}

/// Restores a stream saved by [`state_of`].
pub fn restore(seed: [u8; 32], stream_id: u64, word_pos: u128) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::from_seed(seed);
    r.set_stream(stream_id);
    r.set_word_pos(word_pos);
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_independent_and_restorable() {
        let mut a = stream(1, "rollout", 0);
        let b = stream(1, "rollout", 1);
        let c = stream(1, "demos", 0);
        assert_ne!(a.get_seed(), b.get_seed());
        assert_ne!(a.get_seed(), c.get_seed());
        let _: u64 = a.random();
        let _ = normals(&mut a, 7);
        let (s, id, pos) = state_of(&a);
        let mut r = restore(s, id, pos);
        assert_eq!(normals(&mut a, 5), normals(&mut r, 5));
    }
}
