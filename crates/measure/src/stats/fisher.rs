//! Two-sided Fisher exact test for a 2×2 table (the seed-level test, paper §5.4).
//!
//! The p-value is the total probability, under the hypergeometric null with all margins fixed,
//! of the tables no more likely than the observed one. "No more likely" is read with a relative
//! tolerance of 1e-7 (R's `fisher.test`), so tables that tie the observed one up to rounding are
//! counted. Weights are built by the ratio recurrence in log space, so large tables neither
//! overflow nor need a log-gamma function.

use serde::Serialize;

/// Relative tolerance for "no more likely than the observed table".
pub const REL_TOL: f64 = 1e-7;

/// The table [[a, b], [c, d]] and its two-sided p.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FisherResult {
    pub table: [[u64; 2]; 2],
    pub p: f64,
}

/// Two-sided Fisher exact p for [[a, b], [c, d]].
pub fn fisher_two_sided(a: u64, b: u64, c: u64, d: u64) -> f64 {
    let r1 = a + b;
    let r2 = c + d;
    let c1 = a + c;
    // Support of the top-left cell given the margins.
    let lo = c1.saturating_sub(r2);
    let hi = r1.min(c1);
    if lo == hi {
        return 1.0;
    }
    // log weight of x relative to x = lo, by pmf(x+1)/pmf(x) = (r1−x)(c1−x) / ((x+1)(r2−c1+x+1)).
    let step = |x: u64| -> f64 {
        let (x, r1, r2, c1) = (x as f64, r1 as f64, r2 as f64, c1 as f64);
        (r1 - x).ln() + (c1 - x).ln() - (x + 1.0).ln() - (r2 - c1 + x + 1.0).ln()
    };
    let mut lw = 0.0f64;
    let mut max_lw = 0.0f64;
    let mut obs_lw = if a == lo { 0.0 } else { f64::NAN };
    for x in lo..hi {
        lw += step(x);
        max_lw = max_lw.max(lw);
        if x + 1 == a {
            obs_lw = lw;
        }
    }
    let cut = obs_lw + REL_TOL.ln_1p();
    let (mut total, mut tail) = (0.0f64, 0.0f64);
    let mut lw = 0.0f64;
    for x in lo..=hi {
        if x > lo {
            lw += step(x - 1);
        }
        let w = (lw - max_lw).exp();
        total += w;
        if lw <= cut {
            tail += w;
        }
    }
    (tail / total).min(1.0)
}

/// Smallest two-sided p attainable by any table whose rows hold `n1` and `n2` units (e.g. the
/// seed counts of two arms), whatever the split into the two columns: the resolution limit of a
/// seed-level test of that size.
pub fn fisher_min_attainable(n1: u64, n2: u64) -> f64 {
    let mut best = 1.0f64;
    for x1 in 0..=n1 {
        for x2 in 0..=n2 {
            best = best.min(fisher_two_sided(x1, n1 - x1, x2, n2 - x2));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * b.max(1e-300)
    }

    #[test]
    fn published_seed_level_vectors() {
        // Paper: 2/3 against 0/3 → 0.400; 3/3 against 0/3 → 0.100; 2/3 against 3/3 → 1.000.
        assert!(close(fisher_two_sided(2, 1, 0, 3), 0.4));
        assert!(close(fisher_two_sided(3, 0, 0, 3), 0.1));
        assert!(close(fisher_two_sided(2, 1, 3, 0), 1.0));
        assert!(close(fisher_min_attainable(3, 3), 0.1));
    }

    #[test]
    fn hand_derived_values() {
        // Lady tasting tea: [[3,1],[1,3]] → 34/70 two-sided.
        assert!(close(fisher_two_sided(3, 1, 1, 3), 34.0 / 70.0));
        // [[1,9],[11,3]], a textbook case: two-sided 0.002759...
        let p = fisher_two_sided(1, 9, 11, 3);
        assert!((p - 0.0027594561852200836).abs() < 1e-15, "{p}");
        // Empty and degenerate margins.
        assert_eq!(fisher_two_sided(0, 0, 0, 0), 1.0);
        assert_eq!(fisher_two_sided(5, 0, 7, 0), 1.0);
        // 1 vs 1 seed: nothing can be resolved.
        assert_eq!(fisher_min_attainable(1, 1), 1.0);
    }

    #[test]
    fn symmetric_under_transpose_and_row_swap() {
        for (a, b, c, d) in [(2, 7, 5, 1), (0, 4, 9, 3), (10, 10, 3, 20)] {
            let p = fisher_two_sided(a, b, c, d);
            assert!(close(fisher_two_sided(c, d, a, b), p));
            assert!(close(fisher_two_sided(a, c, b, d), p));
        }
    }

    #[test]
    fn large_table_does_not_overflow() {
        let p = fisher_two_sided(5000, 5000, 4000, 6000);
        assert!(p > 0.0 && p < 1e-40, "{p}");
        let p = fisher_two_sided(500, 500, 500, 500);
        assert!((p - 1.0).abs() < 1e-12, "{p}");
    }
}
