//! The iteration record: one line of `<run>/log.jsonl` per outer iteration (docs/training.md).
//!
//! flowgate's trainer writes an [`IterationLog`] after every outer iteration; noise allocation,
//! the campaign planner (progress and resume points) and the report read it back through
//! [`parse_line`] and [`read_log`], so the field names live in this one type. Logs of other
//! trainers need only `iteration`, `sigma_mean` and `sigma_per_task`; every other field is
//! flowgate's own and takes its default when absent. JSON has no NaN: a non-finite number is
//! written as `null` and read back as NaN.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::input::bounds;
use crate::input::json::read_nonempty;

/// The log's file name inside a run directory.
pub const LOG_FILE: &str = "log.jsonl";

/// One outer iteration, as the trainer logs it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationLog {
    /// The outer iteration (0-based): the weights it produced are those of iteration
    /// `iteration + 1`.
    pub iteration: u64,

    // --- σ actually applied during collection (the allocation instrument reads these).
    /// Mean σ over every stochastic denoising step of every sample.
    pub sigma_mean: f64,
    /// Mean σ per task, from the slot binding after the fact (the arm never sees tasks).
    pub sigma_per_task: Vec<f64>,
    /// Mean σ per env slot.
    #[serde(default)]
    pub sigma_per_slot: Vec<f64>,
    /// σ rounded to 0.01 → samples (a sample's S stochastic steps count 1/S each).
    #[serde(default)]
    pub sigma_hist: BTreeMap<String, f64>,

    // --- The PPO update.
    /// Samples in the update batch.
    #[serde(default)]
    pub samples: usize,
    #[serde(default)]
    pub optimizer_steps: usize,
    #[serde(default)]
    pub expected_optimizer_steps: usize,
    /// Samples that entered the first optimizer step (every step must see all of them).
    #[serde(default)]
    pub samples_per_step: usize,
    #[serde(default = "nan", with = "nan_null")]
    pub policy_loss: f64,
    #[serde(default = "nan", with = "nan_null")]
    pub value_loss: f64,
    /// k3 estimate of KL(old ‖ new) in the last epoch, and per epoch.
    #[serde(default = "nan", with = "nan_null")]
    pub approx_kl: f64,
    #[serde(default, with = "nan_null_vec")]
    pub approx_kl_per_epoch: Vec<f64>,
    /// Fraction of ratios outside the clip range in the last epoch, and per epoch.
    #[serde(default = "nan", with = "nan_null")]
    pub clip_frac: f64,
    #[serde(default, with = "nan_null_vec")]
    pub clip_frac_per_epoch: Vec<f64>,
    /// Mean and largest |r − 1| of the ratio on the first micro-batch of the first epoch (1 and
    /// 0 by construction: π_old is epoch 0's own forward, docs/training.md).
    #[serde(default = "nan", with = "nan_null")]
    pub ratio_first: f64,
    #[serde(default = "nan", with = "nan_null")]
    pub ratio_first_max_dev: f64,
    /// Largest |log π_old − the rollout's log π| over the buffer: the same weights in the
    /// update's geometry and the sampler's (rounding only).
    #[serde(default = "nan", with = "nan_null")]
    pub rollout_logprob_max_dev: f64,
    /// 1 − Var(R − V_old) / Var(R); NaN when the returns do not vary.
    #[serde(default = "nan", with = "nan_null")]
    pub explained_variance: f64,
    #[serde(default, with = "nan_null_vec")]
    pub actor_grad_norm: Vec<f64>,
    #[serde(default, with = "nan_null_vec")]
    pub critic_grad_norm: Vec<f64>,
    /// Why the update stopped early on a non-finite loss or gradient, if it did.
    #[serde(default)]
    pub nonfinite: Option<String>,

    // --- Training episodes that ended during collection.
    #[serde(default)]
    pub episodes_finished: usize,
    #[serde(default)]
    pub episodes_truncated: usize,
    #[serde(default)]
    pub episodes_failed: usize,
    #[serde(default)]
    pub episodes_env_terminal: usize,
    /// Successes over finished episodes; NaN when none finished.
    #[serde(default = "nan", with = "nan_null")]
    pub train_success_rate: f64,
    #[serde(default)]
    pub episodes_per_task: Vec<usize>,
    #[serde(default)]
    pub successes_per_task: Vec<usize>,
    /// Mean chunk reward per sample.
    #[serde(default = "nan", with = "nan_null")]
    pub mean_reward: f64,

    /// The arm's own diagnostics (each arm its keys; docs/controller.md lists arm K's).
    #[serde(default)]
    pub arm: serde_json::Map<String, serde_json::Value>,
    /// Wall-clock seconds of the iteration's phases.
    #[serde(default)]
    pub seconds: PhaseSeconds,
}

/// Wall-clock seconds of one iteration's phases.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct PhaseSeconds {
    pub rollout: f64,
    pub arm_update: f64,
    pub update: f64,
    pub checkpoint: f64,
    pub scan: f64,
}

fn nan() -> f64 {
    f64::NAN
}

/// `f64` that reads `null` as NaN (serde_json writes every non-finite number as `null`).
mod nan_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_f64(*v)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// `Vec<f64>` whose `null` elements read as NaN.
mod nan_null_vec {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        v.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Ok(Vec::<Option<f64>>::deserialize(d)?
            .into_iter()
            .map(|x| x.unwrap_or(f64::NAN))
            .collect())
    }
}

impl IterationLog {
    /// The record as one line of `log.jsonl`, newline included.
    pub fn to_line(&self) -> String {
        let mut s = serde_json::to_string(self).expect("an iteration record serializes");
        s.push('\n');
        s
    }
}

/// Why one line is not an iteration record: the field (a path such as `sigma_per_task[2]`, or
/// `(line)` for the line as a whole) and the reason.
#[derive(Debug, Clone, PartialEq)]
pub struct LineError {
    pub field: String,
    pub reason: String,
}

/// Parses one line of a log.
pub fn parse_line(raw: &str) -> std::result::Result<IterationLog, LineError> {
    let err = |field: &str, reason: String| LineError {
        field: field.to_string(),
        reason,
    };
    let value: serde_json::Value =
        serde_json::from_str(raw).map_err(|e| err("(line)", format!("not JSON: {e}")))?;
    if !value.is_object() {
        return Err(err("(line)", "not a JSON object".into()));
    }
    // Bounded before the typed read, so that a negative, fractional or huge iteration is named
    // as such (docs/measure.md, "Limits").
    if let Some(it) = value.get("iteration") {
        bounds::json_uint(it, bounds::MAX_ITERATION, "an iteration")
            .map_err(|r| err("iteration", r))?;
    }
    let rec: IterationLog = serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        let msg = e.into_inner().to_string();
        // serde names a missing field in its message, at the path of the object that lacks it.
        match msg
            .strip_prefix("missing field `")
            .and_then(|m| m.split('`').next())
        {
            Some(name) => err(name, "missing".into()),
            None if path.is_empty() || path == "." => err("(line)", msg),
            None => err(&path, msg),
        }
    })?;
    let real = |name: String, v: f64| {
        if v.is_finite() {
            Ok(())
        } else {
            Err(err(&name, format!("{v} is not a finite number")))
        }
    };
    real("sigma_mean".into(), rec.sigma_mean)?;
    for (k, &v) in rec.sigma_per_task.iter().enumerate() {
        real(format!("sigma_per_task[{k}]"), v)?;
    }
    Ok(rec)
}

/// The records of the well-formed lines of `<run>/log.jsonl`, in file order; a missing file
/// reads as none. For the trainer and the planner, which pass over a torn last line (a writer
/// killed mid-line) rather than refuse it.
pub fn read_wellformed(run: &Path) -> Vec<IterationLog> {
    std::fs::read_to_string(run.join(LOG_FILE))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| parse_line(l).ok())
        .collect()
}

/// One kept log line.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LogLine {
    /// Line number in the file (from 1).
    pub line: usize,
    pub record: IterationLog,
}

/// A parsed log: the last line of each iteration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Log {
    pub path: PathBuf,
    pub lines: BTreeMap<u64, LogLine>,
    /// Lines replaced by a later line of the same iteration.
    pub superseded: usize,
}

/// Reads a `log.jsonl` strictly. Blank lines are allowed; any other malformed line is an error
/// naming its line and field. Where a resumed run wrote several lines for one iteration the last
/// is kept.
pub fn read_log(path: &Path) -> Result<Log> {
    let text = read_nonempty(path)?;
    let mut lines = BTreeMap::new();
    let mut superseded = 0;
    for (i, raw) in text.lines().enumerate() {
        let n = i + 1;
        if raw.trim().is_empty() {
            continue;
        }
        let record = parse_line(raw).map_err(|e| Error::Field {
            path: path.to_path_buf(),
            field: format!("line {n}: {}", e.field),
            reason: e.reason,
        })?;
        if lines
            .insert(record.iteration, LogLine { line: n, record })
            .is_some()
        {
            superseded += 1;
        }
    }
    if lines.is_empty() {
        return Err(Error::EmptyFile {
            path: path.to_path_buf(),
        });
    }
    Ok(Log {
        path: path.to_path_buf(),
        lines,
        superseded,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn minimal(it: u64) -> String {
        format!("{{\"iteration\": {it}, \"sigma_mean\": 0.25, \"sigma_per_task\": [0.25, 0.25]}}")
    }

    #[test]
    fn a_minimal_line_of_another_trainer_reads_with_defaults() {
        let r = parse_line(&minimal(3)).unwrap();
        assert_eq!(r.iteration, 3);
        assert_eq!(r.sigma_per_task, [0.25, 0.25]);
        assert_eq!(r.samples, 0);
        assert!(r.explained_variance.is_nan());
        assert!(r.arm.is_empty());
    }

    #[test]
    fn non_finite_numbers_are_written_as_null_and_read_back_as_nan() {
        let mut r = parse_line(&minimal(0)).unwrap();
        r.explained_variance = f64::NAN;
        r.approx_kl_per_epoch = vec![0.5, f64::INFINITY];
        let line = r.to_line();
        assert!(line.contains("\"explained_variance\":null"), "{line}");
        assert!(
            line.contains("\"approx_kl_per_epoch\":[0.5,null]"),
            "{line}"
        );
        assert!(line.ends_with('\n'));
        let back = parse_line(line.trim_end()).unwrap();
        assert!(back.explained_variance.is_nan());
        assert_eq!(back.approx_kl_per_epoch[0], 0.5);
        assert!(back.approx_kl_per_epoch[1].is_nan());
        assert_eq!(back.sigma_mean, r.sigma_mean);
    }

    #[test]
    fn line_errors_name_the_field() {
        let e = parse_line("{\"iteration\": 1, \"sigma_mean\": 0.2}").unwrap_err();
        assert_eq!(
            (e.field.as_str(), e.reason.as_str()),
            ("sigma_per_task", "missing")
        );
        let e =
            parse_line("{\"iteration\": 1, \"sigma_mean\": 0.2, \"sigma_per_task\": [0.1, \"x\"]}")
                .unwrap_err();
        assert_eq!(e.field, "sigma_per_task[1]");
        let e = parse_line("{\"iteration\": -1, \"sigma_mean\": 0.2, \"sigma_per_task\": []}")
            .unwrap_err();
        assert_eq!(e.field, "iteration");
        assert_eq!(parse_line("[1]").unwrap_err().reason, "not a JSON object");
    }

    #[test]
    fn wellformed_lines_skip_a_torn_last_line() {
        let d = tempfile::tempdir().unwrap();
        assert!(read_wellformed(d.path()).is_empty());
        std::fs::write(
            d.path().join(LOG_FILE),
            format!("{}\n{}\n{{\"iterat", minimal(0), minimal(1)),
        )
        .unwrap();
        let its: Vec<u64> = read_wellformed(d.path())
            .iter()
            .map(|r| r.iteration)
            .collect();
        assert_eq!(its, [0, 1]);
    }
}
