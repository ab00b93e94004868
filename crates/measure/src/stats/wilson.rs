//! Wilson score interval for a binomial rate: the one-scan ruler of paper §4 "Two rulers" and the
//! pooled interval of the plateau-pool table (§5.2).

use serde::Serialize;

use crate::error::{Error, Result};

/// The two-sided 95% normal quantile the paper uses for every Wilson interval.
pub const Z95: f64 = 1.959964;

/// A Wilson score interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Wilson {
    /// Observed rate k/n.
    pub rate: f64,
    pub lo: f64,
    pub hi: f64,
    /// (hi − lo)/2: the interval is not symmetric about `rate`, so this is half its width.
    pub half_width: f64,
    pub n: u64,
    pub z: f64,
}

/// Wilson interval of `successes` out of `n` trials.
pub fn wilson(successes: u64, n: u64, z: f64) -> Result<Wilson> {
    if successes > n {
        return Err(Error::domain(
            "wilson",
            format!("successes {successes} exceed trials {n}"),
        ));
    }
    if n == 0 {
        return Err(Error::domain("wilson", "no trials (n = 0)"));
    }
    wilson_at_rate(successes as f64 / n as f64, n, z)
}

/// Wilson interval of an observed rate over `n` trials. Used where the rate is a pooled one and
/// the question is the width a single scan of `n` episodes would have there.
pub fn wilson_at_rate(rate: f64, n: u64, z: f64) -> Result<Wilson> {
    if !(0.0..=1.0).contains(&rate) {
        return Err(Error::domain(
            "wilson",
            format!("rate {rate} is not in [0, 1]"),
        ));
    }
    if n == 0 {
        return Err(Error::domain("wilson", "no trials (n = 0)"));
    }
    if !(z.is_finite() && z > 0.0) {
        return Err(Error::domain(
            "wilson",
            format!("z must be positive and finite, got {z}"),
        ));
    }
    // (p + z²/2n ± z·√(p(1−p)/n + z²/4n²)) / (1 + z²/n): the Wilson score interval (§4).
    let nf = n as f64;
    let z2 = z * z;
    let denom = 1.0 + z2 / nf;
    let centre = (rate + z2 / (2.0 * nf)) / denom;
    let spread = z / denom * (rate * (1.0 - rate) / nf + z2 / (4.0 * nf * nf)).sqrt();
    // Clamp rounding at the ends: at k = 0 the lower bound is 0 exactly, not −1e-17, and the
    // interval always holds the rate (at k = n the upper bound rounds to 1 − 2e-16 otherwise).
    let lo = (centre - spread).max(0.0).min(rate);
    let hi = (centre + spread).min(1.0).max(rate);
    Ok(Wilson {
        rate,
        lo,
        hi,
        half_width: (hi - lo) / 2.0,
        n,
        z,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upper_bound_below_the_rate_at_k_equal_n() {
        // 1153/1153: the formula's upper bound rounds to 0.9999999999999998 < 1.
        let w = wilson(1153, 1153, Z95).unwrap();
        assert_eq!((w.rate, w.hi), (1.0, 1.0));
        assert!(w.lo < 1.0 && w.lo > 0.99);
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn published_vectors() {
        // Paper: pooled windows of 1050 episodes and the published 71/100 tare figure.
        for (k, n, lo, hi) in [
            (614, 1050, 0.5547, 0.6142),
            (297, 1050, 0.2564, 0.3109),
            (90, 1050, 0.0703, 0.1042),
            (71, 100, 0.6146, 0.7899),
        ] {
            let w = wilson(k, n, Z95).unwrap();
            assert!(close(w.lo, lo, 5e-5), "{k}/{n}: lo {} vs {lo}", w.lo);
            assert!(close(w.hi, hi, 5e-5), "{k}/{n}: hi {} vs {hi}", w.hi);
        }
        // The published half-width of 71/100 is 0.0876.
        assert!(close(
            wilson(71, 100, Z95).unwrap().half_width,
            0.0876,
            5e-5
        ));
    }

    #[test]
    fn single_scan_half_width_is_about_0_067() {
        // Paper: a 210-episode scan near the campaign tare has half-width about 0.067.
        let w = wilson(136, 210, Z95).unwrap();
        assert!(close(w.half_width, 0.0641, 1e-4), "{}", w.half_width);
        let w = wilson(105, 210, Z95).unwrap();
        assert!(close(w.half_width, 0.0670, 1e-4), "{}", w.half_width);
    }

    #[test]
    fn ends_are_exact() {
        let w = wilson(0, 30, Z95).unwrap();
        assert_eq!(w.lo, 0.0);
        let w = wilson(30, 30, Z95).unwrap();
        assert_eq!(w.hi, 1.0);
    }

    #[test]
    fn domain_errors() {
        assert!(wilson(3, 2, Z95).is_err());
        assert!(wilson(0, 0, Z95).is_err());
        assert!(wilson(1, 2, -1.0).is_err());
        assert!(wilson_at_rate(f64::NAN, 10, Z95).is_err());
    }
}
