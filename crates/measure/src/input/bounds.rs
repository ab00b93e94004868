//! Bounds on the numbers an input may hold (docs/measure.md, "Limits"), so that every sum of
//! counts the instruments form fits a 64-bit integer and is exact in `f64`, every product they
//! compare fits a `u128`, and no loop over iterations can be made to run for ever.
//!
//! The loaders refuse a value past a bound with the file, row or field and the value; sums of
//! counts go through [`add_count`], which refuses an overflow naming the scan it came from.

use serde_json::Value;

use crate::error::{Error, Result};

/// Largest count (successes or episodes of one task in one scan): 2^40 ≈ 1.1·10^12, far past any
/// evaluation (a paper scan is 30 episodes per task).
pub const MAX_COUNT: u64 = 1 << 40;
/// Largest sum of counts the instruments form (2^53, the last integer `f64` holds exactly).
pub const MAX_TOTAL: u64 = 1 << 53;
/// Largest iteration (2^40): room for a trainer that logs environment steps, and for `+ 1`.
pub const MAX_ITERATION: u64 = 1 << 40;

/// Why `v` is not an acceptable count, if it is not.
pub fn check_count(v: u64) -> std::result::Result<u64, String> {
    if v > MAX_COUNT {
        return Err(format!(
            "{v} is too large: a count is at most {MAX_COUNT} (2^40)"
        ));
    }
    Ok(v)
}

/// Why `v` is not an acceptable iteration, if it is not.
pub fn check_iteration(v: u64) -> std::result::Result<u64, String> {
    if v > MAX_ITERATION {
        return Err(format!(
            "{v} is too large: an iteration is at most {MAX_ITERATION} (2^40)"
        ));
    }
    Ok(v)
}

/// `total + value` for a sum of counts; `what` and `source` name the count being added (a task's
/// successes, and the file or CSV rows of its scan) when the sum would pass [`MAX_TOTAL`].
pub fn add_count(total: u64, value: u64, what: &str, source: &str) -> Result<u64> {
    match total.checked_add(value) {
        Some(t) if t <= MAX_TOTAL => Ok(t),
        _ => Err(Error::CountOverflow {
            origin: source.to_string(),
            what: what.to_string(),
            value,
            total,
        }),
    }
}

/// The successes and episodes of several scans' tasks added up with [`add_count`].
pub fn add_counts<'a>(
    parts: impl IntoIterator<Item = (u64, u64, &'a str, &'a str)>,
) -> Result<(u64, u64)> {
    let (mut k, mut n) = (0u64, 0u64);
    for (s, e, task, source) in parts {
        k = add_count(k, s, &format!("the successes of task {task}"), source)?;
        n = add_count(n, e, &format!("the episodes of task {task}"), source)?;
    }
    Ok((k, n))
}

/// A JSON integer in `0..=max`, or why it is not one: "too large" for a whole number past the
/// bound (or past `u64`, which JSON parsers read as a float), never "not a whole number".
pub fn json_uint(v: &Value, max: u64, what: &str) -> std::result::Result<u64, String> {
    if let Some(x) = v.as_u64() {
        return if x <= max {
            Ok(x)
        } else {
            Err(format!("{x} is too large: {what} is at most {max}"))
        };
    }
    match v.as_f64() {
        Some(x) if x < 0.0 => Err(format!("{v} is negative")),
        Some(x) if x.fract() == 0.0 => Err(format!("{x:.0} is too large: {what} is at most {max}")),
        Some(_) => Err(format!("{v} is not a whole number")),
        None => Err(format!("{v} is not a number")),
    }
}

/// The path of the first number in `v` that is a whole number too large for `u64` (JSON parsers
/// read those as floats, and a typed reader then says "invalid type: floating point"), with
/// the number.
pub fn oversized_integer(v: &Value) -> Option<(String, String)> {
    fn walk(v: &Value, path: &mut String) -> Option<(String, String)> {
        match v {
            Value::Number(n) => {
                let x = n.as_f64()?;
                // An integral float prints as its exact value: 18446744073709551616, not 1.8e19.
                (!n.is_u64() && !n.is_i64() && x.fract() == 0.0 && x.abs() >= 9.2e18)
                    .then(|| (path.trim_start_matches('.').to_string(), format!("{x:.0}")))
            }
            Value::Array(a) => a.iter().enumerate().find_map(|(i, x)| {
                let len = path.len();
                path.push_str(&format!("[{i}]"));
                let r = walk(x, path);
                path.truncate(len);
                r
            }),
            Value::Object(m) => m.iter().find_map(|(k, x)| {
                let len = path.len();
                path.push('.');
                path.push_str(k);
                let r = walk(x, path);
                path.truncate(len);
                r
            }),
            _ => None,
        }
    }
    walk(v, &mut String::new())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_and_messages() {
        assert_eq!(check_count(MAX_COUNT), Ok(MAX_COUNT));
        assert!(check_count(MAX_COUNT + 1)
            .unwrap_err()
            .contains("too large"));
        assert!(check_iteration(u64::MAX).unwrap_err().contains("too large"));
        let big: Value = serde_json::from_str("18446744073709551616").unwrap();
        assert!(json_uint(&big, u64::MAX, "x")
            .unwrap_err()
            .contains("too large"));
        let frac: Value = serde_json::from_str("2.5").unwrap();
        assert!(json_uint(&frac, 9, "x")
            .unwrap_err()
            .contains("not a whole number"));
        let doc: Value =
            serde_json::from_str(r#"{"a": [1, {"b": 18446744073709551616}], "c": 2.5}"#).unwrap();
        assert_eq!(
            oversized_integer(&doc),
            Some(("a[1].b".to_string(), "18446744073709551616".to_string()))
        );
    }

    #[test]
    fn sums_refuse_to_pass_the_total_bound() {
        assert_eq!(add_count(1, 2, "x", "f").unwrap(), 3);
        let e = add_count(MAX_TOTAL, 1, "the episodes of task t", "f.csv rows 1–2")
            .unwrap_err()
            .to_string();
        assert!(e.contains("f.csv rows 1–2") && e.contains("task t"), "{e}");
        assert!(add_count(u64::MAX, u64::MAX, "x", "f").is_err());
    }
}
