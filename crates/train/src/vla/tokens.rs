//! Instruction token ids for a SmolVLA made from a preset, which has no vocabulary file: each
//! lower-cased alphanumeric word hashes (FNV-1a, 64 bit) to an id in `1..vocab`, id 0 pads. The
//! ids are a pure function of the text, so every process gives every task the same tokens; a
//! model loaded from a LeRobot directory uses the directory's tokenizer instead.

use tch::{Kind, Tensor};

fn fnv1a(word: &str) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for b in word.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// One row per instruction: ids `[T, L]` (int64) and mask `[T, L]` (bool), truncated to
/// `max_len` and right-padded with 0 to the longest row (or to `max_len`). `L ≥ 1`.
pub fn hashed(
    instructions: &[String],
    vocab: usize,
    max_len: usize,
    pad_to_max: bool,
) -> (Tensor, Tensor) {
    let rows: Vec<Vec<i64>> = instructions
        .iter()
        .map(|s| {
            s.split(|c: char| !c.is_alphanumeric())
                .filter(|w| !w.is_empty())
                .take(max_len)
                .map(|w| 1 + (fnv1a(&w.to_lowercase()) % (vocab as u64 - 1)) as i64)
                .collect()
        })
        .collect();
    let longest = rows.iter().map(Vec::len).max().unwrap_or(0);
    let l = if pad_to_max { max_len } else { longest }.max(1);
    let mut ids = Vec::with_capacity(rows.len() * l);
    let mut mask = Vec::with_capacity(rows.len() * l);
    for r in &rows {
        for i in 0..l {
            ids.push(r.get(i).copied().unwrap_or(0));
            mask.push(i < r.len());
        }
    }
    let shape = [rows.len() as i64, l as i64];
    (
        Tensor::from_slice(&ids).view(shape),
        Tensor::from_slice(&mask).view(shape).to_kind(Kind::Bool),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn words_hash_into_the_vocabulary_and_rows_pad_to_the_longest() {
        let (ids, mask) = hashed(&["Open the drawer".into(), "push".into()], 96, 10, false);
        assert_eq!(ids.size(), vec![2, 3]);
        let ids = Vec::<i64>::try_from(ids.view([-1])).unwrap();
        let mask = Vec::<bool>::try_from(mask.view([-1])).unwrap();
        assert_eq!(mask, vec![true, true, true, true, false, false]);
        // "push" hashes the same wherever it sits, case aside; pads are 0; ids in 1..96.
        assert_eq!(ids[3], 1 + (fnv1a("push") % 95) as i64);
        assert_eq!(ids[0], 1 + (fnv1a("open") % 95) as i64);
        assert_eq!(&ids[4..], &[0, 0]);
        assert!(ids.iter().all(|&i| (0..96).contains(&i)));
        let (ids, _) = hashed(&["a b c d".into()], 96, 2, true);
        assert_eq!(ids.size(), vec![1, 2]);
    }
}
