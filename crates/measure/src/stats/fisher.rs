//! Two-sided Fisher exact test for a 2×2 table (the seed-level test, docs/measure.md).
//!
//! The p-value is the total probability, under the hypergeometric null with all margins fixed,
//! of the tables no more likely than the observed one. "No more likely" is read with a relative
//! tolerance of 1e-7 (R's `fisher.test`), so tables that tie the observed one up to rounding are
//! counted.
//!
//! The work is bounded whatever the counts: weights are built outwards from the mode by the
//! ratio recurrence in log space (exact integer ratios, so no log-gamma function and no
//! cancellation), and a side stops once its weights fall below e^-745 of the mode's, where they
//! no longer change a double (at most N·e^-745 < 10^-311 of probability is left out). The tables
//! a side visits are then about 20·√N, and N = a + b + c + d is refused above [`MAX_TOTAL`]
//! (2^40, about 2·10^7 steps, well under a second) rather than run for minutes (docs/measure.md).

use serde::Serialize;

use crate::error::{Error, Result};

/// Relative tolerance for "no more likely than the observed table".
pub const REL_TOL: f64 = 1e-7;

/// Largest table total the exact test is computed for.
pub const MAX_TOTAL: u64 = 1 << 40;

/// Largest row total [`fisher_min_attainable`] scans.
pub const MAX_UNITS: u64 = 10_000;

/// Log weights below the mode's by more than this underflow a double: the walk stops there.
const CUT: f64 = -745.0;

/// The table [[a, b], [c, d]] and its two-sided p.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FisherResult {
    pub table: [[u64; 2]; 2],
    pub p: f64,
}

/// The margins of a table and the support of its top-left cell.
struct Margins {
    r1: u128,
    r2: u128,
    c1: u128,
    lo: u128,
    hi: u128,
}

impl Margins {
    fn of(a: u64, b: u64, c: u64, d: u64) -> Result<Margins> {
        let (a, b, c, d) = (a as u128, b as u128, c as u128, d as u128);
        let n = a + b + c + d;
        if n > MAX_TOTAL as u128 {
            return Err(Error::domain(
                "fisher",
                format!(
                    "the table's total {n} is more than {MAX_TOTAL} (2^40), the largest the exact \
                     test is computed for"
                ),
            ));
        }
        let (r1, r2, c1) = (a + b, c + d, a + c);
        Ok(Margins {
            r1,
            r2,
            c1,
            lo: c1.saturating_sub(r2),
            hi: r1.min(c1),
        })
    }

    /// ln pmf(x+1)/pmf(x) = ln[(r1−x)(c1−x) / ((x+1)(r2−c1+x+1))], for lo ≤ x < hi. The ratio is
    /// formed exactly in integers and its logarithm taken as ln_1p of (num − den)/den, so a ratio
    /// near 1 (large tables near their mode) keeps its digits.
    fn step(&self, x: u128) -> f64 {
        let num = (self.r1 - x) * (self.c1 - x);
        let den = (x + 1) * (self.r2 + x + 1 - self.c1);
        let diff = num as i128 - den as i128;
        (diff as f64 / den as f64).ln_1p()
    }

    /// The most likely top-left cell: ⌊(r1+1)(c1+1)/(N+2)⌋.
    fn mode(&self) -> u128 {
        ((self.r1 + 1) * (self.c1 + 1) / (self.r1 + self.r2 + 2)).clamp(self.lo, self.hi)
    }

    /// Calls `f(x, log weight relative to the mode)` for every x of the support whose weight is
    /// within [`CUT`] of the mode's, walking outwards from it; compensated sums keep the log
    /// weights exact to a few ulps over millions of steps.
    fn walk(&self, mut f: impl FnMut(u128, f64)) {
        let m = self.mode();
        f(m, 0.0);
        let (mut lw, mut comp) = (0.0f64, 0.0f64);
        let mut x = m;
        while x < self.hi {
            kahan(&mut lw, &mut comp, self.step(x));
            x += 1;
            if lw < CUT {
                break;
            }
            f(x, lw);
        }
        let (mut lw, mut comp) = (0.0f64, 0.0f64);
        let mut x = m;
        while x > self.lo {
            x -= 1;
            kahan(&mut lw, &mut comp, -self.step(x));
            if lw < CUT {
                break;
            }
            f(x, lw);
        }
    }
}

/// Neumaier's compensated addition of `v` to `sum`.
fn kahan(sum: &mut f64, comp: &mut f64, v: f64) {
    let t = *sum + v;
    if sum.abs() >= v.abs() {
        *comp += (*sum - t) + v;
    } else {
        *comp += (v - t) + *sum;
    }
    *sum = t;
}

/// Two-sided Fisher exact p for [[a, b], [c, d]]; refused when a + b + c + d > [`MAX_TOTAL`].
/// The paper's seed-level test on the pooled definition (§5.3; appendix "Collapse definitions").
pub fn fisher_two_sided(a: u64, b: u64, c: u64, d: u64) -> Result<f64> {
    let m = Margins::of(a, b, c, d)?;
    if m.lo == m.hi {
        return Ok(1.0);
    }
    // The observed table's weight; when the walk never reaches it, it is below e^-745 of the
    // mode's, and so is everything the p-value adds up: p underflows to 0.
    let obs = a as u128;
    let mut obs_lw = None;
    m.walk(|x, lw| {
        if x == obs {
            obs_lw = Some(lw);
        }
    });
    let Some(obs_lw) = obs_lw else {
        return Ok(0.0);
    };
    let cut = obs_lw + REL_TOL.ln_1p();
    let (mut total, mut tail) = (0.0f64, 0.0f64);
    m.walk(|_, lw| {
        let w = lw.exp();
        total += w;
        if lw <= cut {
            tail += w;
        }
    });
    Ok((tail / total).min(1.0))
}

/// Smallest two-sided p attainable by any table whose rows hold `n1` and `n2` units (e.g. the
/// seed counts of two arms), whatever the split into the two columns: the resolution limit of a
/// seed-level test of that size (paper §5.3: 0.100 at three seeds per arm). For each column margin the least likely table is at an end of
/// the support (the hypergeometric is unimodal), and its p is the smallest of that margin.
///
/// It takes one exact test per column margin, so the rows are bounded by [`MAX_UNITS`] together
/// (seed counts are tens).
pub fn fisher_min_attainable(n1: u64, n2: u64) -> Result<f64> {
    let n = n1.saturating_add(n2);
    if n > MAX_UNITS {
        return Err(Error::domain(
            "fisher",
            format!(
                "the smallest attainable p is computed for at most {MAX_UNITS} units in the two \
                 rows together, got {n1} + {n2}"
            ),
        ));
    }
    let mut best = 1.0f64;
    for c1 in 0..=n {
        // Top-left cell at the two ends of the support of this column margin.
        let lo = c1.saturating_sub(n2);
        let hi = n1.min(c1);
        for x in [lo, hi] {
            best = best.min(fisher_two_sided(x, n1 - x, c1 - x, n2 - (c1 - x))?);
        }
        if best == 0.0 {
            break;
        }
    }
    Ok(best)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(a: u64, b: u64, c: u64, d: u64) -> f64 {
        fisher_two_sided(a, b, c, d).unwrap()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * b.max(1e-300)
    }

    #[test]
    fn published_seed_level_vectors() {
        // Paper: 2/3 against 0/3 → 0.400; 3/3 against 0/3 → 0.100; 2/3 against 3/3 → 1.000.
        assert!(close(p(2, 1, 0, 3), 0.4));
        assert!(close(p(3, 0, 0, 3), 0.1));
        assert!(close(p(2, 1, 3, 0), 1.0));
        assert!(close(fisher_min_attainable(3, 3).unwrap(), 0.1));
    }

    #[test]
    fn hand_derived_values() {
        // Lady tasting tea: [[3,1],[1,3]] → 34/70 two-sided.
        assert!(close(p(3, 1, 1, 3), 34.0 / 70.0));
        // [[1,9],[11,3]], a textbook case: two-sided 0.002759...
        let v = p(1, 9, 11, 3);
        assert!((v - 0.0027594561852200836).abs() < 1e-15, "{v}");
        // Empty and degenerate margins.
        assert_eq!(p(0, 0, 0, 0), 1.0);
        assert_eq!(p(5, 0, 7, 0), 1.0);
        // 1 vs 1 seed: nothing can be resolved.
        assert_eq!(fisher_min_attainable(1, 1).unwrap(), 1.0);
    }

    #[test]
    fn symmetric_under_transpose_and_row_swap() {
        for (a, b, c, d) in [(2, 7, 5, 1), (0, 4, 9, 3), (10, 10, 3, 20)] {
            let v = p(a, b, c, d);
            assert!(close(p(c, d, a, b), v));
            assert!(close(p(a, c, b, d), v));
        }
    }

    #[test]
    fn large_table_does_not_overflow() {
        let v = p(5000, 5000, 4000, 6000);
        assert!(v > 0.0 && v < 1e-40, "{v}");
        let v = p(500, 500, 500, 500);
        assert!((v - 1.0).abs() < 1e-12, "{v}");
    }

    /// Issue 12 item 5: `stats fisher` with counts of 1e9 looped over 10^9 tables (and panicked
    /// in debug on the margins' sums); it now answers within the walk's bound.
    #[test]
    fn fisher_with_counts_of_1e9_does_not_hang() {
        let t0 = std::time::Instant::now();
        let v = p(1_000_000_000, 1_000_000_000, 1_000_000_000, 1_000_000_000);
        assert!((v - 1.0).abs() < 1e-9, "{v}");
        // scipy.stats.fisher_exact: 0.0015651473694444282 (tests/oracle.rs).
        let v = p(1_000_000_000, 999_900_000, 999_900_000, 1_000_000_000);
        assert!((v / 0.0015651473694444282 - 1.0).abs() < 1e-6, "{v}");
        assert!(t0.elapsed().as_secs_f64() < 30.0, "{:?}", t0.elapsed());
        let e = fisher_two_sided(u64::MAX, u64::MAX, 1, 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("2^40"), "{e}");
        let e = fisher_min_attainable(u64::MAX, 3).unwrap_err().to_string();
        assert!(e.contains("at most 10000"), "{e}");
    }

    /// Tables of 10^9 whose tails nearly tie: pmf(20) = pmf(10)·(1 − 1.0e-7) in the first, so
    /// x = 20 is in the two-sided tail. Values from the same walk in 34-digit decimal arithmetic
    /// (Python `decimal`); scipy 1.17 gives 0.0708 and 0.125, its log-beta weights misordering
    /// the tails by their ~1e-7 error.
    #[test]
    fn near_ties_of_large_tables_match_high_precision_values() {
        let g = 1_000_000_000;
        let v = p(10, g, 20, g);
        assert!((v / 0.098_737_144_187_045_12 - 1.0).abs() < 1e-12, "{v}");
        let v = p(3, g, 0, g);
        assert!((v / 0.249_999_999_625 - 1.0).abs() < 1e-12, "{v}");
    }

    #[test]
    fn min_attainable_matches_the_search_over_every_table() {
        for (n1, n2) in [(0, 0), (1, 1), (3, 3), (2, 5), (6, 4), (1, 9)] {
            let mut brute = 1.0f64;
            for x1 in 0..=n1 {
                for x2 in 0..=n2 {
                    brute = brute.min(p(x1, n1 - x1, x2, n2 - x2));
                }
            }
            assert!(
                close(fisher_min_attainable(n1, n2).unwrap(), brute),
                "{n1} {n2}"
            );
        }
    }
}
