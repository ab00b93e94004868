//! Mean and standard deviations. The sample SD (n − 1) is the rescoring ruler; the population
//! SD (n) is the strict screening rule's seed ruler. Both are computed, never confused.

use serde::Serialize;

use crate::error::{Error, Result};

/// Mean, sample SD and population SD of a set of values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Moments {
    pub n: usize,
    pub mean: f64,
    /// Sample SD with the n − 1 denominator; `None` for a single value.
    pub sample_sd: Option<f64>,
    /// Population SD with the n denominator.
    pub population_sd: f64,
}

fn check(op: &'static str, xs: &[f64]) -> Result<()> {
    if xs.is_empty() {
        return Err(Error::domain(op, "no values"));
    }
    if let Some((i, x)) = xs.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(Error::domain(op, format!("value {} is {x}", i + 1)));
    }
    Ok(())
}

/// Sum of squared deviations from the mean, two-pass for accuracy.
fn sum_sq_dev(xs: &[f64], m: f64) -> f64 {
    xs.iter().map(|x| (x - m) * (x - m)).sum()
}

/// Arithmetic mean.
pub fn mean(xs: &[f64]) -> Result<f64> {
    check("mean", xs)?;
    Ok(xs.iter().sum::<f64>() / xs.len() as f64)
}

/// Sample standard deviation (denominator n − 1); needs at least two values.
pub fn sample_sd(xs: &[f64]) -> Result<f64> {
    check("sample sd", xs)?;
    if xs.len() < 2 {
        return Err(Error::domain("sample sd", "needs at least two values"));
    }
    let m = xs.iter().sum::<f64>() / xs.len() as f64;
    Ok((sum_sq_dev(xs, m) / (xs.len() - 1) as f64).sqrt())
}

/// Population standard deviation (denominator n).
pub fn population_sd(xs: &[f64]) -> Result<f64> {
    check("population sd", xs)?;
    let m = xs.iter().sum::<f64>() / xs.len() as f64;
    Ok((sum_sq_dev(xs, m) / xs.len() as f64).sqrt())
}

/// All three at once.
pub fn moments(xs: &[f64]) -> Result<Moments> {
    check("moments", xs)?;
    let n = xs.len();
    let m = xs.iter().sum::<f64>() / n as f64;
    let ss = sum_sq_dev(xs, m);
    Ok(Moments {
        n,
        mean: m,
        sample_sd: (n >= 2).then(|| (ss / (n - 1) as f64).sqrt()),
        population_sd: (ss / n as f64).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rates(counts: &[u32]) -> Vec<f64> {
        counts.iter().map(|&k| k as f64 / 210.0).collect()
    }

    #[test]
    fn rescoring_published_vectors() {
        // Paper: four scans of the seed-3337 iteration-200 checkpoint, the three repeats alone,
        // and the four scans of seed 1337's checkpoint.
        let sd = sample_sd(&rates(&[127, 132, 118, 115])).unwrap();
        assert!((sd - 0.0375).abs() < 5e-5, "{sd}");
        let sd = sample_sd(&rates(&[132, 118, 115])).unwrap();
        assert!((sd - 0.0432).abs() < 5e-5, "{sd}");
        let sd = sample_sd(&rates(&[116, 115, 122, 118])).unwrap();
        assert!((sd - 0.0147).abs() < 5e-5, "{sd}");
    }

    #[test]
    fn kitchen_fixed_seeds_sample_and_population() {
        // Paper: fixed-arm Kitchen-complete returns 1.00, 1.98, 3.38 → sample SD 1.20,
        // population SD 0.98, mean 2.12.
        let m = moments(&[1.00, 1.98, 3.38]).unwrap();
        assert!((m.mean - 2.12).abs() < 1e-12);
        assert!((m.sample_sd.unwrap() - 1.1961).abs() < 1e-4);
        assert!((m.population_sd - 0.9767).abs() < 1e-4);
    }

    #[test]
    fn hand_values() {
        let m = moments(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]).unwrap();
        assert_eq!(m.mean, 5.0);
        assert_eq!(m.population_sd, 2.0);
        assert!((m.sample_sd.unwrap() - (32.0f64 / 7.0).sqrt()).abs() < 1e-15);
        let one = moments(&[3.0]).unwrap();
        assert_eq!(one.sample_sd, None);
        assert_eq!(one.population_sd, 0.0);
    }

    #[test]
    fn rejects_empty_and_non_finite() {
        assert!(mean(&[]).is_err());
        assert!(sample_sd(&[1.0]).is_err());
        let e = moments(&[1.0, f64::NAN]).unwrap_err().to_string();
        assert!(e.contains("value 2"), "{e}");
    }
}
