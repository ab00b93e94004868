//! Episode returns of one task in one scan, from either source: a scan record's per-episode
//! `return` fields, or the interchange CSV's optional `return` and `return_sd` columns.
//!
//! The within-evaluation SD is the population SD (denominator n) of the scan's episode returns,
//! as ReinFlow's evaluation logs it (`np.std`), so a CSV converted from those logs and a scan
//! record of the same episodes agree.

use std::path::Path;

use serde::Serialize;

use super::csv::Cell;
use crate::error::{Error, Result};
use crate::scan::TaskOutcome;

/// The returns of one task's episodes in one scan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Returns {
    /// Mean over the scan's episodes of that task.
    pub mean: f64,
    /// Population SD over those episodes; `None` when the source gave only the mean (a CSV
    /// without `return_sd`).
    pub sd: Option<f64>,
}

impl Returns {
    /// Mean and population SD of some episode returns (two-pass, in episode order, so the
    /// same bits on every machine).
    pub fn of(xs: &[f64]) -> Option<Returns> {
        if xs.is_empty() {
            return None;
        }
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
        Some(Returns {
            mean,
            sd: Some(var.sqrt()),
        })
    }
}

/// The returns of task `i` of a scan record: every outcome carries a finite `return`, or none
/// does (a record written before returns were recorded, or one without outcomes).
pub(crate) fn of_outcomes(path: &Path, i: usize, t: &TaskOutcome) -> Result<Option<Returns>> {
    let with = t
        .outcomes
        .iter()
        .filter(|o| o.episode_return.is_some())
        .count();
    if with == 0 {
        return Ok(None);
    }
    let field = |j: usize| format!("tasks[{i}].outcomes[{j}].return");
    if let Some(j) = t.outcomes.iter().position(|o| o.episode_return.is_none()) {
        return Err(Error::Field {
            path: path.to_path_buf(),
            field: field(j),
            reason: format!(
                "missing (or not a finite number) while {with} of the task's {} outcomes carry one",
                t.outcomes.len()
            ),
        });
    }
    let xs: Vec<f64> = t.outcomes.iter().filter_map(|o| o.episode_return).collect();
    if let Some(j) = xs.iter().position(|x| !x.is_finite()) {
        return Err(Error::Field {
            path: path.to_path_buf(),
            field: field(j),
            reason: format!("{} is not a finite number", xs[j]),
        });
    }
    Ok(Returns::of(&xs))
}

/// The `return` and `return_sd` cells of one CSV row (either may be absent or empty: no return
/// recorded). A `return_sd` without a `return`, a non-finite value or a negative SD is an error
/// naming the cell.
pub(crate) fn of_cells(ret: Option<Cell>, sd: Option<Cell>) -> Result<Option<Returns>> {
    let ret = ret.filter(|c| !c.text.is_empty());
    let sd = sd.filter(|c| !c.text.is_empty());
    let Some(r) = ret else {
        return match sd {
            Some(c) => Err(c.fail("a return_sd needs a return in the same row")),
            None => Ok(None),
        };
    };
    let mean = r.real()?;
    let sd = match sd {
        None => None,
        Some(c) => {
            let v = c.real()?;
            if v < 0.0 {
                return Err(c.fail(format!("negative standard deviation {v}")));
            }
            Some(v)
        }
    };
    Ok(Some(Returns { mean, sd }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn population_sd_as_numpy_std() {
        // numpy: np.mean([1, 2, 4]) = 2.3333333333333335, np.std([1, 2, 4]) = 1.247219128924647
        let r = Returns::of(&[1.0, 2.0, 4.0]).unwrap();
        assert_eq!(r.mean, 2.3333333333333335);
        assert!((r.sd.unwrap() - 1.247219128924647).abs() < 1e-15);
        assert_eq!(Returns::of(&[3.5]).unwrap().sd, Some(0.0));
        assert_eq!(Returns::of(&[]), None);
    }
}
