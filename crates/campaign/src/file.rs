//! The campaign file (TOML): one suite and base configuration, one pretrained policy, arms ×
//! seeds, the run length and scan cadence, a repeat-scan plan, an executor and an output root.
//! Unknown keys and wrong types are errors naming the dotted key; see docs/campaigns.md.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{CampaignError, Result};

/// Presets shipped with flowgate, resolvable by name (`flowgate campaign --preset quick`).
pub const PRESETS: &[(&str, &str)] = &[
    (
        "quick",
        include_str!("../../../configs/campaigns/quick.toml"),
    ),
    (
        "paper",
        include_str!("../../../configs/campaigns/paper.toml"),
    ),
    (
        "paper-fp32",
        include_str!("../../../configs/campaigns/paper-fp32.toml"),
    ),
    (
        "reinflow-gym",
        include_str!("../../../configs/campaigns/reinflow-gym.toml"),
    ),
    (
        "reinflow-gym-quick",
        include_str!("../../../configs/campaigns/reinflow-gym-quick.toml"),
    ),
    (
        "reinflow-robotics-quick",
        include_str!("../../../configs/campaigns/reinflow-robotics-quick.toml"),
    ),
    (
        "libero10-paper",
        include_str!("../../../configs/campaigns/libero10-paper.toml"),
    ),
];

/// Configuration applied to every run (and to pretraining).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BaseSection {
    /// A run configuration file (TOML), relative to the campaign file's directory.
    pub config: Option<PathBuf>,
    /// `key=value` overrides applied after `config`, e.g. `"scan.episodes_per_task=10"`.
    pub set: Vec<String>,
}

/// The pretrained policy every run starts from: an existing `flowgate pretrain` output, or made
/// by the campaign (once) under `<output>/pretrained`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PretrainedSection {
    /// An existing pretrain output directory (relative to the current directory).
    pub path: Option<PathBuf>,
    /// Make it with `flowgate pretrain` when `path` is not given.
    pub make: bool,
    /// Overrides for pretraining only, applied after the base's.
    pub set: Vec<String>,
}

/// One arm: a name (the arm label of its runs in the report) and its overrides.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmSection {
    /// Letters, digits, `.`, `_` and `-`; runs are named `<name>_s<seed>`.
    pub name: String,
    #[serde(default)]
    pub set: Vec<String>,
    /// Seeds of this arm; default: the campaign's `seeds`.
    #[serde(default)]
    pub seeds: Option<Vec<u64>>,
}

/// Repeat scans: the same weights rescored with other noise seeds (rescoring SD).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RepeatsSection {
    /// Noise seeds of the repeat scans; empty = none.
    pub noise_seeds: Vec<u64>,
    /// Rescore every run's final checkpoint.
    pub final_checkpoints: bool,
    /// Rescore the pretrained (BC) weights.
    pub pretrained: bool,
}

impl Default for RepeatsSection {
    fn default() -> Self {
        RepeatsSection {
            noise_seeds: Vec::new(),
            final_checkpoints: true,
            pretrained: true,
        }
    }
}

/// Slurm settings: what `sbatch` is given for every array task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlurmSection {
    pub partition: Option<String>,
    pub account: Option<String>,
    /// Wall-time limit of one array task (`--time`), e.g. `"04:00:00"`.
    pub time: Option<String>,
    pub cpus_per_task: Option<u32>,
    /// Memory per array task (`--mem`), e.g. `"8G"`.
    pub mem: Option<String>,
    /// Array tasks running at once (`--array=0-N%K`); none = no limit.
    pub max_parallel: Option<u32>,
    /// Further `sbatch` arguments, e.g. `["--qos=normal", "--gres=gpu:1"]`.
    pub extra_args: Vec<String>,
    /// The flowgate binary as the compute nodes see it; default: this executable.
    pub binary: Option<PathBuf>,
    /// Seconds between `squeue` polls.
    pub poll_seconds: u64,
}

impl Default for SlurmSection {
    fn default() -> Self {
        SlurmSection {
            partition: None,
            account: None,
            time: None,
            cpus_per_task: None,
            mem: None,
            max_parallel: None,
            extra_args: Vec::new(),
            binary: None,
            poll_seconds: 10,
        }
    }
}

/// Which executor runs the processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExecutorSection {
    /// `local` (a process pool on this machine) or `slurm` (one `sbatch --array` per phase).
    pub kind: String,
    /// Processes at once for the local executor.
    pub jobs: usize,
    pub slurm: SlurmSection,
}

impl Default for ExecutorSection {
    fn default() -> Self {
        ExecutorSection {
            kind: "local".into(),
            jobs: 2,
            slurm: SlurmSection::default(),
        }
    }
}

/// The whole campaign file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignFile {
    /// Name of the campaign (the report's title).
    pub name: String,
    /// Output root (relative to the current directory): `pretrained/`, `runs/`, `report/`.
    pub output: PathBuf,
    /// Outer iterations of every run.
    pub iterations: u64,
    /// A canonical scan and a checkpoint every N iterations (and at the end).
    pub scan_every: u64,
    /// Seeds of the arms that give none of their own.
    #[serde(default)]
    pub seeds: Vec<u64>,
    /// The suite every run and the pretraining use (`builtin`, `metaworld-mt10`, `gym:<EnvId>`);
    /// absent: the run configuration's own `suite.name` (default `builtin`).
    #[serde(default)]
    pub suite: Option<String>,
    #[serde(default)]
    pub base: BaseSection,
    #[serde(default)]
    pub pretrained: PretrainedSection,
    pub arms: Vec<ArmSection>,
    #[serde(default)]
    pub repeats: RepeatsSection,
    #[serde(default)]
    pub executor: ExecutorSection,
    /// Several tasks, each run with every arm and seed ([`crate::families`]); empty = the one
    /// suite above.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub families: Vec<crate::families::FamilySection>,
    /// Set by [`crate::families::expand`] on the one-family campaign it derives: prefixes the
    /// run names and names the pretrained directory. Never read from a file.
    #[serde(skip)]
    pub family: Option<String>,
}

/// Keys the campaign sets itself; an override of them would contradict `seeds`, `iterations`
/// or `scan_every`.
const OWNED_KEYS: &[&str] = &["seed", "run.iterations", "run.scan_every"];

fn key_of(assignment: &str) -> &str {
    assignment
        .split_once('=')
        .map_or(assignment, |(k, _)| k)
        .trim()
}

/// Letters, digits, `.`, `_` and `-`, not starting with `.`.
pub fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && !s.starts_with('.')
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "._-".contains(c))
}

impl CampaignFile {
    /// The overrides every process of the campaign starts from: `suite.name` when the file
    /// names a suite, then `base.set`.
    pub fn base_sets(&self) -> Vec<String> {
        let suite = self
            .suite
            .iter()
            .map(|s| format!("suite.name={}", toml::Value::String(s.clone())));
        suite.chain(self.base.set.iter().cloned()).collect()
    }

    /// Parses a campaign; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<CampaignFile> {
        let c: CampaignFile =
            toml::from_str(text).map_err(|e| train::config::toml_error(origin, text, e))?;
        c.validate(origin)?;
        Ok(c)
    }

    /// Reads and parses a campaign file.
    pub fn read(path: &Path) -> Result<CampaignFile> {
        let text = std::fs::read_to_string(path).map_err(CampaignError::io(path))?;
        if text.trim().is_empty() {
            return Err(CampaignError::File {
                path: path.into(),
                reason: "campaign file is empty".into(),
            });
        }
        CampaignFile::parse(&text, &path.display().to_string())
    }

    /// A shipped preset by name.
    pub fn preset(name: &str) -> Result<CampaignFile> {
        let (_, text) = PRESETS.iter().find(|(n, _)| *n == name).ok_or_else(|| {
            CampaignError::config(
                "--preset",
                format!(
                    "no preset {name:?}; the presets are {}",
                    PRESETS.iter().map(|p| p.0).collect::<Vec<_>>().join(", ")
                ),
            )
        })?;
        CampaignFile::parse(text, &format!("preset {name}"))
    }

    /// Checks that every value makes sense, naming the key.
    pub fn validate(&self, origin: &str) -> Result<()> {
        let err =
            |key: &str, reason: String| CampaignError::config(format!("{origin}: {key}"), reason);
        if !valid_name(&self.name) {
            return Err(err(
                "name",
                format!("{:?}: use letters, digits, '.', '_' and '-'", self.name),
            ));
        }
        if self.output.as_os_str().is_empty() {
            return Err(err("output", "must name a directory".into()));
        }
        if self.iterations == 0 {
            return Err(err("iterations", "must be at least 1".into()));
        }
        if self.scan_every == 0 {
            return Err(err("scan_every", "must be at least 1".into()));
        }
        if self.arms.is_empty() {
            return Err(err("arms", "a campaign needs at least one arm".into()));
        }
        crate::families::validate(self, origin)?;
        self.validate_arms(origin)?;
        for o in &self.base.set {
            check_override(o, &format!("{origin}: base.set"))?;
        }
        if self.suite.is_some() {
            let sets = self.base.set.iter().chain(&self.pretrained.set);
            let sets = sets.chain(self.arms.iter().flat_map(|a| &a.set));
            if let Some(o) = sets.into_iter().find(|o| key_of(o) == "suite.name") {
                return Err(err(
                    "suite",
                    format!("the campaign names its suite, so {o:?} would contradict it"),
                ));
            }
        }
        self.validate_sections(origin)
    }

    /// The `[[arms]]`: names, seeds, overrides.
    fn validate_arms(&self, origin: &str) -> Result<()> {
        let err =
            |key: &str, reason: String| CampaignError::config(format!("{origin}: {key}"), reason);
        let mut names: Vec<&str> = Vec::new();
        for (i, a) in self.arms.iter().enumerate() {
            let k = format!("arms[{i}]");
            if !valid_name(&a.name) {
                return Err(err(
                    &format!("{k}.name"),
                    format!("{:?}: use letters, digits, '.', '_' and '-'", a.name),
                ));
            }
            if names.contains(&a.name.as_str()) {
                return Err(err(
                    &format!("{k}.name"),
                    format!("{:?} is used by two arms", a.name),
                ));
            }
            names.push(&a.name);
            let seeds = a.seeds.as_ref().unwrap_or(&self.seeds);
            if seeds.is_empty() {
                return Err(err(
                    &format!("{k}.seeds"),
                    format!(
                        "arm {} has no seeds (give `seeds` at the top or in the arm)",
                        a.name
                    ),
                ));
            }
            let mut s = seeds.clone();
            s.sort();
            s.dedup();
            if s.len() != seeds.len() {
                return Err(err(
                    &format!("{k}.seeds"),
                    format!("arm {} lists a seed twice: {seeds:?}", a.name),
                ));
            }
            for o in &a.set {
                check_override(o, &format!("{origin}: {k}.set"))?;
            }
        }
        Ok(())
    }

    /// `[pretrained]`, `[repeats]` and `[executor]`.
    fn validate_sections(&self, origin: &str) -> Result<()> {
        let err =
            |key: &str, reason: String| CampaignError::config(format!("{origin}: {key}"), reason);
        for o in &self.pretrained.set {
            if !o.contains('=') {
                return Err(err("pretrained.set", format!("{o:?} is not key=value")));
            }
        }
        if self.pretrained.path.is_none() && !self.pretrained.make {
            return Err(err(
                "pretrained",
                "give `path` (an existing pretrain output) or `make = true`".into(),
            ));
        }
        if self.pretrained.path.is_some() && self.pretrained.make {
            return Err(err(
                "pretrained",
                "`path` and `make = true` exclude each other".into(),
            ));
        }
        let mut ns = self.repeats.noise_seeds.clone();
        ns.sort();
        ns.dedup();
        if ns.len() != self.repeats.noise_seeds.len() {
            return Err(err(
                "repeats.noise_seeds",
                format!("lists a seed twice: {:?}", self.repeats.noise_seeds),
            ));
        }
        match self.executor.kind.as_str() {
            "local" | "slurm" => {}
            other => {
                return Err(err(
                    "executor.kind",
                    format!("must be local or slurm, got {other:?}"),
                ))
            }
        }
        if self.executor.jobs == 0 {
            return Err(err("executor.jobs", "must be at least 1".into()));
        }
        if self.executor.slurm.poll_seconds == 0 {
            return Err(err(
                "executor.slurm.poll_seconds",
                "must be at least 1".into(),
            ));
        }
        Ok(())
    }

    /// Every (arm, seed) in file order.
    pub fn arm_seeds(&self) -> Vec<(&ArmSection, u64)> {
        self.arms
            .iter()
            .flat_map(|a| {
                a.seeds
                    .as_ref()
                    .unwrap_or(&self.seeds)
                    .iter()
                    .map(move |&s| (a, s))
            })
            .collect()
    }
}

fn check_override(o: &str, key: &str) -> Result<()> {
    if !o.contains('=') {
        return Err(CampaignError::config(
            key,
            format!("{o:?} is not key=value"),
        ));
    }
    let k = key_of(o);
    if OWNED_KEYS.contains(&k) {
        return Err(CampaignError::config(
            key,
            format!(
                "{o:?}: {k} is set by the campaign itself (its `seeds`, `iterations` and \
                 `scan_every`)"
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests;
