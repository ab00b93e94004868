//! Spearman rank correlation with average ranks for ties (tare against allocated σ, paper appendix "Noise allocation").

use crate::error::{Error, Result};

/// Ranks 1..=n, tied values sharing the mean of the ranks they span.
pub fn average_ranks(xs: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..xs.len()).collect();
    order.sort_by(|&i, &j| xs[i].total_cmp(&xs[j]));
    let mut ranks = vec![0.0; xs.len()];
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && xs[order[end]] == xs[order[start]] {
            end += 1;
        }
        // Positions start..end hold ranks start+1..=end; their mean is (start+1+end)/2.
        let r = (start + 1 + end) as f64 / 2.0;
        for &i in &order[start..end] {
            ranks[i] = r;
        }
        start = end;
    }
    ranks
}

fn check_pair(op: &'static str, x: &[f64], y: &[f64]) -> Result<()> {
    if x.len() != y.len() {
        return Err(Error::domain(
            op,
            format!("x has {} values, y has {}", x.len(), y.len()),
        ));
    }
    if x.len() < 2 {
        return Err(Error::domain(op, "needs at least two pairs"));
    }
    for (name, v) in [("x", x), ("y", y)] {
        if let Some((i, val)) = v.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(Error::domain(
                op,
                format!("{name} value {} is {val}", i + 1),
            ));
        }
    }
    Ok(())
}

/// Pearson correlation. A constant input has no correlation and is an error, not a zero.
pub fn pearson(x: &[f64], y: &[f64]) -> Result<f64> {
    check_pair("pearson", x, y)?;
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    if sxx == 0.0 || syy == 0.0 {
        let which = if sxx == 0.0 { "x" } else { "y" };
        return Err(Error::domain(
            "pearson",
            format!("{which} is constant; correlation is undefined"),
        ));
    }
    Ok((sxy / (sxx * syy).sqrt()).clamp(-1.0, 1.0))
}

/// Spearman's ρ: Pearson correlation of the average ranks (tare against mean allocated σ, paper
/// appendix "Noise allocation across tasks: how it was read").
pub fn spearman(x: &[f64], y: &[f64]) -> Result<f64> {
    check_pair("spearman", x, y)?;
    pearson(&average_ranks(x), &average_ranks(y)).map_err(|e| match e {
        Error::Domain { reason, .. } => Error::domain("spearman", reason),
        other => other,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranks_average_ties() {
        assert_eq!(
            average_ranks(&[10.0, 20.0, 20.0, 5.0, 20.0]),
            vec![2.0, 4.0, 4.0, 1.0, 4.0]
        );
    }

    #[test]
    fn hand_values() {
        // Perfect monotone (not linear) relation.
        let r = spearman(&[1.0, 2.0, 3.0, 4.0], &[1.0, 8.0, 27.0, 64.0]).unwrap();
        assert!((r - 1.0).abs() < 1e-15);
        let r = spearman(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]).unwrap();
        assert!((r + 1.0).abs() < 1e-15);
        // Seven tasks, one discordant adjacent pair: 1 − 6·2/(7·48) = 0.9642857…
        let r = spearman(
            &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0],
            &[1.0, 2.0, 3.0, 5.0, 4.0, 6.0, 7.0],
        )
        .unwrap();
        assert!((r - (1.0 - 12.0 / 336.0)).abs() < 1e-14, "{r}");
        // The paper's −0.857 and −0.929 over seven points are 1 − 6·104/336 and 1 − 6·108/336.
        let x = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
        let r = spearman(&x, &[5.0, 6.0, 7.0, 4.0, 3.0, 2.0, 1.0]).unwrap();
        assert!((r + 0.8571428571428572).abs() < 1e-14, "{r}");
        let r = spearman(&x, &[7.0, 5.0, 6.0, 4.0, 3.0, 1.0, 2.0]).unwrap();
        assert!((r + 0.9285714285714286).abs() < 1e-14, "{r}");
    }

    #[test]
    fn constant_and_mismatched_inputs_are_errors() {
        let e = spearman(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("spearman") && e.contains("x is constant"), "{e}");
        assert!(spearman(&[1.0, 2.0], &[1.0]).is_err());
        assert!(spearman(&[1.0, f64::NAN], &[1.0, 2.0]).is_err());
    }
}
