//! From a campaign file to what is left to do: the pretrained policy, one run per arm × seed with
//! its resolved configuration, and the repeat scans — each judged done or not from the files on
//! disk, so that running a campaign again redoes nothing that finished.

use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::error::{CampaignError, Result};
use crate::file::CampaignFile;
use train::rundir;
use train::Config;

/// Written into each run directory by the campaign: which arm and seed it is, so that
/// `flowgate report` labels an ablation as its own arm.
pub const RUN_LABEL_FILE: &str = "campaign.json";
pub const RUN_LABEL_FORMAT: &str = "flowgate.campaign-run/1";

/// One arm × seed.
#[derive(Debug, Clone)]
pub struct RunPlan {
    /// `<arm>_s<seed>`, also the directory name under `runs/`.
    pub name: String,
    pub arm: String,
    pub seed: u64,
    pub dir: PathBuf,
    /// Base, arm and campaign overrides, in the order `flowgate train --set` applies them.
    pub sets: Vec<String>,
    /// The configuration those resolve to (checked before any process starts).
    pub config: Config,
}

/// What a run directory holds now.
#[derive(Debug, Clone, PartialEq)]
pub enum RunState {
    /// No `config.json`: start it.
    New,
    /// Started; its latest complete checkpoint is at this iteration (< the target): resume it.
    Partial(u64),
    /// Its latest complete checkpoint is at the target iteration.
    Finished,
    /// A `config.json` but no complete checkpoint: the start itself died.
    NoCheckpoint,
}

/// The whole campaign, resolved.
#[derive(Debug, Clone)]
pub struct Plan {
    pub file: CampaignFile,
    /// Output root.
    pub out: PathBuf,
    /// The pretrained policy's directory.
    pub pretrained: PathBuf,
    /// Whether the campaign makes it (else it must exist and be complete).
    pub make_pretrained: bool,
    /// The base config file (absolute), if any, of pretraining and of every run.
    pub config_file: Option<PathBuf>,
    pub pretrain_sets: Vec<String>,
    pub runs: Vec<RunPlan>,
}

fn absolute(p: &Path) -> Result<PathBuf> {
    if p.is_absolute() {
        return Ok(p.to_path_buf());
    }
    let cwd = std::env::current_dir().map_err(CampaignError::io("."))?;
    Ok(cwd.join(p))
}

impl Plan {
    /// Resolves `file` (read from `file_dir`, against which its `base.config` is taken) with the
    /// output root `out` (default: the file's `output`).
    pub fn new(file: CampaignFile, file_dir: Option<&Path>, out: Option<&Path>) -> Result<Plan> {
        let out = absolute(out.unwrap_or(&file.output))?;
        let config_file = match &file.base.config {
            Some(p) => {
                let p = match file_dir {
                    Some(d) if p.is_relative() => d.join(p),
                    _ => p.clone(),
                };
                let p = absolute(&p)?;
                if !p.is_file() {
                    return Err(CampaignError::config(
                        "base.config",
                        format!("{} is not a file", p.display()),
                    ));
                }
                Some(p)
            }
            None => None,
        };
        let config_text = match &config_file {
            Some(p) => Some((
                p.display().to_string(),
                std::fs::read_to_string(p).map_err(CampaignError::io(p))?,
            )),
            None => None,
        };
        let resolve = |sets: &[String], what: &str| -> Result<Config> {
            Config::resolve(
                config_text.as_ref().map(|(n, t)| (n.as_str(), t.as_str())),
                sets,
            )
            .map_err(|e| CampaignError::config(what, e.to_string()))
        };
        let (pretrained, make) = match &file.pretrained.path {
            Some(p) => (absolute(p)?, false),
            None => match &file.family {
                Some(f) => (out.join(format!("pretrained-{f}")), true),
                None => (out.join("pretrained"), true),
            },
        };
        let mut pretrain_sets = file.base_sets();
        pretrain_sets.extend(file.pretrained.set.iter().cloned());
        resolve(&pretrain_sets, "pretrained")?;
        let mut runs = Vec::new();
        for (arm, seed) in file.arm_seeds() {
            let name = match &file.family {
                Some(f) => format!("{f}-{}_s{seed}", arm.name),
                None => format!("{}_s{seed}", arm.name),
            };
            let mut sets = file.base_sets();
            sets.extend(arm.set.iter().cloned());
            sets.extend([
                format!("seed={seed}"),
                format!("run.iterations={}", file.iterations),
                format!("run.scan_every={}", file.scan_every),
            ]);
            let config = resolve(&sets, &format!("run {name}"))?;
            runs.push(RunPlan {
                dir: out.join("runs").join(&name),
                name,
                arm: arm.name.clone(),
                seed,
                sets,
                config,
            });
        }
        Ok(Plan {
            out,
            pretrained,
            make_pretrained: make,
            config_file,
            pretrain_sets,
            runs,
            file,
        })
    }

    pub fn runs_dir(&self) -> PathBuf {
        self.out.join("runs")
    }

    pub fn report_dir(&self) -> PathBuf {
        self.out.join("report")
    }

    /// Whether the pretrained directory holds a complete iteration-0 checkpoint and its tare.
    pub fn pretrained_complete(&self) -> bool {
        ckpt::verify(&ckpt::checkpoint_dir(&self.pretrained, 0)).is_ok()
            && rundir::read_scan(&rundir::scan_path(&self.pretrained, 0)).is_ok()
    }
}

/// The keys where a stored run configuration differs from the planned one (`policy` is filled
/// in from the checkpoint by the trainer, so only the sampler choices there are compared). A key
/// the stored configuration lacks (the run was made before the key existed) reads as its
/// default.
pub fn config_differences(planned: &Config, stored: &Config) -> Vec<String> {
    let mut want = planned.to_json();
    let mut have = stored.to_json();
    for v in [&mut want, &mut have] {
        if let Some(p) = v.get_mut("policy").and_then(Value::as_object_mut) {
            p.retain(|k, _| k == "logprob" || k == "block_rows");
        }
    }
    let mut out = Vec::new();
    diff_json("", &want, &have, &mut out);
    out
}

/// Differences of `a` (planned) from `b` (stored), by dotted key.
fn diff_json(prefix: &str, a: &Value, b: &Value, out: &mut Vec<String>) {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match (x.get(k), y.get(k)) {
                    (Some(va), Some(vb)) => diff_json(&p, va, vb, out),
                    (Some(va), None) => out.push(format!("{p}: campaign {va}, run has none")),
                    (None, Some(vb)) => out.push(format!("{p}: campaign has none, run {vb}")),
                    (None, None) => {}
                }
            }
        }
        _ if a == b => {}
        (Value::Number(x), Value::Number(y)) if x.as_f64() == y.as_f64() => {}
        _ => out.push(format!("{prefix}: campaign {a}, run {b}")),
    }
}

/// Judges a run directory against its plan. A directory whose stored configuration differs from
/// the campaign's is an error naming the keys: resuming it would silently run another experiment.
pub fn run_state(r: &RunPlan) -> Result<RunState> {
    let cfg_path = r.dir.join(rundir::CONFIG_FILE);
    if !cfg_path.exists() {
        return Ok(RunState::New);
    }
    let stored = rundir::read_info(&r.dir)?;
    let diffs = config_differences(&r.config, &stored.config);
    if !diffs.is_empty() {
        return Err(CampaignError::File {
            path: cfg_path,
            reason: format!(
                "run {} was made with another configuration than the campaign now asks for ({}); \
                 choose another output root or restore the campaign file",
                r.name,
                diffs.join("; ")
            ),
        });
    }
    // A start killed between writing its configuration and its first checkpoint has no `ckpt/`
    // yet: that is a run without a checkpoint, to be moved aside and restarted like an empty one.
    if !r.dir.join("ckpt").is_dir() {
        return Ok(RunState::NoCheckpoint);
    }
    let latest = ckpt::latest_complete(&r.dir)?;
    Ok(match latest.found {
        None => RunState::NoCheckpoint,
        Some((it, _, _)) if it >= r.config.run.iterations => RunState::Finished,
        Some((it, _, _)) => RunState::Partial(it),
    })
}

/// Iterations a run has logged so far (for progress): the last `iteration` in `log.jsonl` + 1.
pub fn logged_iterations(run: &Path) -> u64 {
    measure::log::read_wellformed(run)
        .last()
        .map_or(0, |r| r.iteration.saturating_add(1))
}

/// One repeat scan: the weights of `ckpt` scored with `noise_seed` into `out`.
#[derive(Debug, Clone, PartialEq)]
pub struct RepeatPlan {
    /// Run (or the pretrained directory) the scan belongs to.
    pub owner: String,
    pub ckpt: PathBuf,
    pub noise_seed: u64,
    pub out: PathBuf,
}

/// The repeat scans of finished runs and of the pretrained weights that are not on disk yet.
pub fn pending_repeats(plan: &Plan) -> Result<Vec<RepeatPlan>> {
    let mut finished = Vec::new();
    if plan.file.repeats.final_checkpoints {
        for r in &plan.runs {
            if run_state(r)? == RunState::Finished {
                finished.push(r);
            }
        }
    }
    Ok(missing_repeats(plan, &finished))
}

/// [`pending_repeats`] where the finished runs are already known.
pub fn missing_repeats(plan: &Plan, finished: &[&RunPlan]) -> Vec<RepeatPlan> {
    let seeds = &plan.file.repeats.noise_seeds;
    let mut out = Vec::new();
    let mut add = |owner: &str, run: &Path, iteration: u64| {
        for &s in seeds {
            let path = rundir::repeat_scan_path(run, iteration, s);
            if rundir::read_scan(&path).is_err() {
                out.push(RepeatPlan {
                    owner: owner.to_string(),
                    ckpt: ckpt::checkpoint_dir(run, iteration),
                    noise_seed: s,
                    out: path,
                });
            }
        }
    };
    if plan.file.repeats.pretrained && plan.pretrained_complete() {
        add("pretrained", &plan.pretrained, 0);
    }
    if plan.file.repeats.final_checkpoints {
        for r in finished {
            add(&r.name, &r.dir, r.config.run.iterations);
        }
    }
    out
}

/// Writes the run's label file (arm and seed) if it is not there.
pub fn write_run_label(plan: &Plan, r: &RunPlan) -> Result<()> {
    let p = r.dir.join(RUN_LABEL_FILE);
    if p.exists() {
        return Ok(());
    }
    rundir::write_json(
        &p,
        &serde_json::json!({
            "format": RUN_LABEL_FORMAT,
            "campaign": plan.file.name,
            "arm": r.arm,
            "seed": r.seed,
        }),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn config_differences_name_the_keys_and_ignore_the_filled_in_policy() {
        let planned = Config::resolve(None, &["run.iterations=20".into()]).unwrap();
        let typed =
            |v: &serde_json::Value| -> Config { serde_json::from_value(v.clone()).unwrap() };
        let mut stored = planned.to_json();
        stored["policy"]["obs_dim"] = json!(32);
        assert!(config_differences(&planned, &typed(&stored)).is_empty());
        // A key added to the code after the run was made, at its default: no difference.
        stored["suite"].as_object_mut().unwrap().remove("name");
        assert!(config_differences(&planned, &typed(&stored)).is_empty());
        stored["run"]["iterations"] = json!(10);
        stored["arm"]["fixed_sigma"] = json!(0.15);
        let d = config_differences(&planned, &typed(&stored));
        assert_eq!(d.len(), 2, "{d:?}");
        assert!(
            d[0].starts_with("arm.fixed_sigma: campaign 0.25, run 0.15"),
            "{d:?}"
        );
        assert!(
            d[1].starts_with("run.iterations: campaign 20, run 10"),
            "{d:?}"
        );
    }

    #[test]
    fn a_start_killed_before_its_first_checkpoint_is_restarted_not_an_error() {
        // CI caught it: SIGKILL after `config.json` but before `ckpt/` existed made the rerun fail
        // with "no checkpoint directory".
        let d = tempfile::tempdir().unwrap();
        let config = Config::resolve(None, &["run.iterations=4".into()]).unwrap();
        let r = RunPlan {
            name: "F_s1".into(),
            arm: "F".into(),
            seed: 1,
            dir: d.path().join("F_s1"),
            sets: Vec::new(),
            config: config.clone(),
        };
        assert_eq!(run_state(&r).unwrap(), RunState::New);
        std::fs::create_dir_all(&r.dir).unwrap();
        let info = rundir::RunInfo {
            kind: rundir::RunKind::Train,
            code_version: String::new(),
            config,
            pretrained: None,
            about: Default::default(),
        };
        rundir::write_info(&r.dir, &info).unwrap();
        assert_eq!(run_state(&r).unwrap(), RunState::NoCheckpoint);
        std::fs::create_dir_all(r.dir.join("ckpt")).unwrap();
        assert_eq!(run_state(&r).unwrap(), RunState::NoCheckpoint);
    }

    #[test]
    fn logged_iterations_reads_the_last_line() {
        let d = tempfile::tempdir().unwrap();
        assert_eq!(logged_iterations(d.path()), 0);
        std::fs::write(
            d.path().join("log.jsonl"),
            "{\"iteration\": 0, \"sigma_mean\": 0.25, \"sigma_per_task\": [0.25]}\n\
             {\"iteration\": 1, \"sigma_mean\": 0.25, \"sigma_per_task\": [0.25]}\n",
        )
        .unwrap();
        assert_eq!(logged_iterations(d.path()), 2);
    }
}
