//! Offline datasets of transitions: what `flowgate teacher rollout` writes and what
//! `flowgate pretrain --dataset` behaviour-clones from (docs/datasets.md).
//!
//! The columns are D4RL's, one row per environment step, episodes back to back:
//! `observations` `[N, obs_dim]`, `actions` `[N, act_dim]` (in [-1, 1], the suites' action
//! space), `rewards` `[N]`, `terminals` `[N]` (the env ended the episode in a terminal state)
//! and `timeouts` `[N]` (the episode was cut at its time limit or at the end of collection).
//! An episode ends after a row with `terminals` or `timeouts` set; instead of both a file may
//! give `episode_starts` `[N]` (set on each episode's first row).
//!
//! Two containers hold them: flowgate's own **safetensors** file (`flowgate.format =
//! flowgate.dataset/1` in its metadata, with the suite and the teacher it came from), and a
//! NumPy **`.npz`** archive with the same column names — what a D4RL or Minari HDF5 file
//! converts to with `scripts/convert-dataset.py` (HDF5 itself needs a system library, so it is
//! not read directly). Float columns may be f32 or f64, flag columns bool or integers 0/1.

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use crate::demos::{Demo, DemoSet};
use crate::error::{Result, TrainError};

/// Format tag of flowgate's dataset files (safetensors metadata `flowgate.format`).
pub const DATASET_FORMAT: &str = "flowgate.dataset/1";

/// One dataset, in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `[N, obs_dim]` row-major.
    pub observations: Vec<f32>,
    /// `[N, act_dim]` row-major.
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub terminals: Vec<bool>,
    pub timeouts: Vec<bool>,
    /// Free-form provenance (suite, teacher, seed); written to the safetensors metadata.
    pub meta: BTreeMap<String, String>,
}

fn bad(path: &Path, reason: impl Into<String>) -> TrainError {
    TrainError::File {
        path: path.into(),
        reason: reason.into(),
    }
}

/// A column as read, before its shape is checked.
struct Column {
    shape: Vec<usize>,
    values: Vec<f64>,
}

impl Dataset {
    /// Rows (environment steps).
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The rows of each episode, in order.
    pub fn episodes(&self) -> Vec<Range<usize>> {
        let mut out = Vec::new();
        let mut start = 0;
        for i in 0..self.len() {
            if self.terminals[i] || self.timeouts[i] || i + 1 == self.len() {
                out.push(start..i + 1);
                start = i + 1;
            }
        }
        out
    }

    /// Each episode's return (sum of its rewards, in f64).
    pub fn returns(&self) -> Vec<f64> {
        self.episodes()
            .into_iter()
            .map(|r| self.rewards[r].iter().map(|&x| x as f64).sum())
            .collect()
    }

    /// Checks lengths, finiteness and the action range; errors name `path`, the column and row.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let n = self.len();
        if n == 0 {
            return Err(bad(path, "the dataset has no rows"));
        }
        if self.obs_dim == 0 || self.act_dim == 0 {
            return Err(bad(
                path,
                "observations and actions need at least one column",
            ));
        }
        for (name, len, want) in [
            ("observations", self.observations.len(), n * self.obs_dim),
            ("actions", self.actions.len(), n * self.act_dim),
            ("terminals", self.terminals.len(), n),
            ("timeouts", self.timeouts.len(), n),
        ] {
            if len != want {
                return Err(bad(
                    path,
                    format!("column `{name}` has {len} values, expected {want} ({n} rows)"),
                ));
            }
        }
        let finite = |name: &str, v: &[f32], w: usize| -> Result<()> {
            match v.iter().position(|x| !x.is_finite()) {
                Some(i) => Err(bad(
                    path,
                    format!(
                        "column `{name}` row {} column {}: {} is not finite",
                        i / w,
                        i % w,
                        v[i]
                    ),
                )),
                None => Ok(()),
            }
        };
        finite("observations", &self.observations, self.obs_dim)?;
        finite("actions", &self.actions, self.act_dim)?;
        finite("rewards", &self.rewards, 1)?;
        if let Some(i) = self.actions.iter().position(|a| a.abs() > 1.0) {
            return Err(bad(
                path,
                format!(
                    "column `actions` row {} column {}: {} is outside [-1, 1], the action space \
                     of flowgate's suites (rescale or clip the actions when converting)",
                    i / self.act_dim,
                    i % self.act_dim,
                    self.actions[i]
                ),
            ));
        }
        Ok(())
    }

    /// The episodes as behaviour-cloning demonstrations of task 0 (every episode is kept: an
    /// offline dataset has no success filter).
    pub fn to_demos(&self) -> DemoSet {
        let (od, ad) = (self.obs_dim, self.act_dim);
        let demos: Vec<Demo> = self
            .episodes()
            .into_iter()
            .enumerate()
            .map(|(i, r)| Demo {
                task: 0,
                episode: i as u64,
                steps: r.len(),
                obs: self.observations[r.start * od..r.end * od].to_vec(),
                actions: self.actions[r.start * ad..r.end * ad].to_vec(),
                images: Vec::new(),
            })
            .collect();
        let n = demos.len();
        DemoSet {
            obs_dim: od,
            act_dim: ad,
            demos,
            attempted: vec![n],
            kept: vec![n],
        }
    }

    /// Writes flowgate's safetensors file atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        self.validate(path)?;
        let n = self.len();
        let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let flags = |v: &[bool]| v.iter().map(|&b| b as u8).collect::<Vec<u8>>();
        let cols: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
            (
                "actions",
                Dtype::F32,
                vec![n, self.act_dim],
                f32s(&self.actions),
            ),
            (
                "observations",
                Dtype::F32,
                vec![n, self.obs_dim],
                f32s(&self.observations),
            ),
            ("rewards", Dtype::F32, vec![n], f32s(&self.rewards)),
            ("terminals", Dtype::BOOL, vec![n], flags(&self.terminals)),
            ("timeouts", Dtype::BOOL, vec![n], flags(&self.timeouts)),
        ];
        let views = cols
            .iter()
            .map(|(name, dt, shape, data)| {
                TensorView::new(*dt, shape.clone(), data)
                    .map(|v| (*name, v))
                    .map_err(|e| bad(path, format!("column `{name}`: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut meta: std::collections::HashMap<String, String> =
            self.meta.clone().into_iter().collect();
        meta.insert("flowgate.format".into(), DATASET_FORMAT.into());
        // Sorted header keys: the same dataset gives the same bytes (and hash) in every process.
        let bytes = safetensors::serialize(views, Some(meta))
            .map(policy::weights::canonical_header)
            .map_err(|e| bad(path, format!("serialize: {e}")))?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(TrainError::io(dir))?;
        }
        ckpt::atomic_write(path, &bytes)?;
        Ok(())
    }

    /// Reads a dataset file: flowgate's safetensors or a NumPy `.npz` (told apart by content:
    /// an `.npz` is a zip archive).
    pub fn read(path: &Path) -> Result<Dataset> {
        let bytes = std::fs::read(path).map_err(TrainError::io(path))?;
        if bytes.is_empty() {
            return Err(bad(path, "file is empty"));
        }
        let (cols, meta) = if bytes.starts_with(b"PK") {
            (read_npz(path, bytes)?, BTreeMap::new())
        } else {
            read_safetensors(path, &bytes)?
        };
        let ds = assemble(path, cols, meta)?;
        ds.validate(path)?;
        Ok(ds)
    }
}

/// The demonstrations of a dataset file for behaviour cloning on a suite of one task, and a
/// description of the file for `config.json` (its digest, size and returns).
pub fn demos_from_file(
    path: &Path,
    spec: &envs::SuiteSpec,
    progress: bool,
) -> Result<(DemoSet, serde_json::Value)> {
    let ds = Dataset::read(path)?;
    if spec.tasks.len() != 1 {
        return Err(TrainError::config(
            "bc.dataset",
            format!(
                "a dataset holds one task's episodes; suite {} has {} tasks",
                spec.name,
                spec.tasks.len()
            ),
        ));
    }
    if (ds.obs_dim, ds.act_dim) != (spec.obs_dim, spec.act_dim) {
        return Err(bad(
            path,
            format!(
                "observations × actions are {} × {}, but suite {} has {} × {}",
                ds.obs_dim, ds.act_dim, spec.name, spec.obs_dim, spec.act_dim
            ),
        ));
    }
    if let Some(s) = ds.meta.get("suite").filter(|s| **s != spec.name) {
        return Err(bad(
            path,
            format!("was recorded on suite {s}, not on {}", spec.name),
        ));
    }
    let episodes = ds.episodes().len();
    let returns = ds.returns();
    let mean = returns.iter().sum::<f64>() / returns.len().max(1) as f64;
    if progress {
        eprintln!(
            "pretrain: {} rows in {episodes} episodes from {} (mean return {mean:.1})",
            ds.len(),
            path.display()
        );
        if !ds.terminals.iter().chain(&ds.timeouts).any(|&b| b) {
            eprintln!(
                "pretrain: warning: {} marks no episode ends (no terminals, timeouts or \
                 episode_starts): it is read as one episode, and action chunks may span episodes",
                path.display()
            );
        }
    }
    let bytes = std::fs::read(path).map_err(TrainError::io(path))?;
    let about = serde_json::json!({
        "dataset": path.display().to_string(),
        "sha256": ckpt::checkpoint::sha256_hex(&bytes),
        "rows": ds.len(),
        "episodes": episodes,
        "mean_return": mean,
        "meta": ds.meta,
    });
    Ok((ds.to_demos(), about))
}

/// Builds the dataset from its columns, checking names and shapes.
fn assemble(
    path: &Path,
    mut cols: BTreeMap<String, Column>,
    meta: BTreeMap<String, String>,
) -> Result<Dataset> {
    let names = cols.keys().cloned().collect::<Vec<_>>().join(", ");
    let mut take = |name: &str| cols.remove(name);
    let (Some(obs), Some(act)) = (take("observations"), take("actions")) else {
        return Err(bad(
            path,
            format!("a dataset needs columns `observations` and `actions` (it has: {names})"),
        ));
    };
    let (n, od) = matrix(path, "observations", &obs)?;
    let (na, ad) = matrix(path, "actions", &act)?;
    if na != n {
        return Err(bad(
            path,
            format!("`observations` has {n} rows but `actions` has {na}"),
        ));
    }
    let rewards = vector(path, "rewards", take("rewards"), n)?.unwrap_or_else(|| vec![0.0; n]);
    let mut flags = |name: &str| flag(path, name, vector(path, name, take(name), n)?);
    let terminals = flags("terminals")?;
    let timeouts = flags("timeouts")?;
    let starts = flags("episode_starts")?;
    let (terminals, timeouts) = episode_ends(path, n, terminals, timeouts, starts)?;
    Ok(Dataset {
        obs_dim: od,
        act_dim: ad,
        observations: obs.values.iter().map(|&x| x as f32).collect(),
        actions: act.values.iter().map(|&x| x as f32).collect(),
        rewards: rewards.iter().map(|&x| x as f32).collect(),
        terminals,
        timeouts,
        meta,
    })
}

/// `(rows, width)` of a 2-D column (a 1-D column is one wide).
fn matrix(path: &Path, name: &str, c: &Column) -> Result<(usize, usize)> {
    match c.shape.as_slice() {
        [n, w] => Ok((*n, *w)),
        [n] => Ok((*n, 1)),
        s => Err(bad(
            path,
            format!("column `{name}` has shape {s:?}, expected [rows, width]"),
        )),
    }
}

/// The values of an optional per-row column of `n` rows (any shape with one axis of `n`).
fn vector(path: &Path, name: &str, c: Option<Column>, n: usize) -> Result<Option<Vec<f64>>> {
    let Some(c) = c else { return Ok(None) };
    if c.shape.iter().product::<usize>() != n || c.shape.iter().filter(|&&d| d != 1).count() > 1 {
        return Err(bad(
            path,
            format!("column `{name}` has shape {:?}, expected [{n}]", c.shape),
        ));
    }
    Ok(Some(c.values))
}

/// A per-row column of 0s and 1s as flags.
fn flag(path: &Path, name: &str, v: Option<Vec<f64>>) -> Result<Option<Vec<bool>>> {
    v.map(|v| {
        v.iter()
            .enumerate()
            .map(|(i, &x)| match x {
                0.0 => Ok(false),
                1.0 => Ok(true),
                _ => Err(bad(
                    path,
                    format!("column `{name}` row {i}: {x} is not 0 or 1"),
                )),
            })
            .collect()
    })
    .transpose()
}

/// `(terminals, timeouts)` of every row, from those columns or from `episode_starts`.
fn episode_ends(
    path: &Path,
    n: usize,
    terminals: Option<Vec<bool>>,
    timeouts: Option<Vec<bool>>,
    starts: Option<Vec<bool>>,
) -> Result<(Vec<bool>, Vec<bool>)> {
    match (terminals, timeouts, starts) {
        (t, o, None) => Ok((t.unwrap_or(vec![false; n]), o.unwrap_or(vec![false; n]))),
        (None, None, Some(s)) => {
            // A row before an episode start ends its episode (a cut: no terminal state known).
            let ends = (0..n).map(|i| i + 1 < n && s[i + 1]).collect();
            Ok((vec![false; n], ends))
        }
        _ => Err(bad(
            path,
            "give either `terminals`/`timeouts` or `episode_starts`, not both",
        )),
    }
}

fn read_safetensors(
    path: &Path,
    bytes: &[u8],
) -> Result<(BTreeMap<String, Column>, BTreeMap<String, String>)> {
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| {
        bad(
            path,
            format!("neither an .npz archive nor a safetensors file: {e}"),
        )
    })?;
    let meta: BTreeMap<String, String> = header
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect();
    match meta.get("flowgate.format") {
        Some(f) if f == DATASET_FORMAT => {}
        other => {
            return Err(bad(
                path,
                format!(
                    "safetensors metadata `flowgate.format` is {other:?}, expected \
                     {DATASET_FORMAT:?} (a flowgate dataset file)"
                ),
            ))
        }
    }
    let st = SafeTensors::deserialize(bytes).map_err(|e| bad(path, e.to_string()))?;
    let mut cols = BTreeMap::new();
    for (name, view) in st.tensors() {
        let d = view.data();
        let values: Vec<f64> = match view.dtype() {
            Dtype::F32 => d
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")) as f64)
                .collect(),
            Dtype::F64 => d
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect(),
            Dtype::BOOL | Dtype::U8 => d.iter().map(|&b| b as f64).collect(),
            other => {
                return Err(bad(
                    path,
                    format!("column `{name}` has dtype {other:?}; expected F32, F64, BOOL or U8"),
                ))
            }
        };
        cols.insert(
            name.clone(),
            Column {
                shape: view.shape().to_vec(),
                values,
            },
        );
    }
    Ok((cols, meta))
}

fn read_npz(path: &Path, bytes: Vec<u8>) -> Result<BTreeMap<String, Column>> {
    use npyz::{DType, TypeChar};
    let mut npz = npyz::npz::NpzArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| bad(path, format!("not a readable .npz archive: {e}")))?;
    let names: Vec<String> = npz.array_names().map(str::to_string).collect();
    let mut cols = BTreeMap::new();
    for name in names {
        let arr = npz
            .by_name(&name)
            .map_err(|e| bad(path, format!("array `{name}`: {e}")))?
            .expect("listed by the archive");
        if arr.order() != npyz::Order::C {
            return Err(bad(
                path,
                format!("array `{name}` is in Fortran order; save it C-ordered"),
            ));
        }
        let shape: Vec<usize> = arr.shape().iter().map(|&d| d as usize).collect();
        let DType::Plain(ts) = arr.dtype() else {
            return Err(bad(path, format!("array `{name}` has a structured dtype")));
        };
        let io = |e: std::io::Error| bad(path, format!("array `{name}`: {e}"));
        let values: Vec<f64> = match (ts.type_char(), ts.size_field()) {
            (TypeChar::Float, 4) => arr
                .into_vec::<f32>()
                .map_err(io)?
                .into_iter()
                .map(f64::from)
                .collect(),
            (TypeChar::Float, 8) => arr.into_vec::<f64>().map_err(io)?,
            (TypeChar::Bool, 1) => arr
                .into_vec::<bool>()
                .map_err(io)?
                .into_iter()
                .map(|b| b as u8 as f64)
                .collect(),
            (TypeChar::Uint, 1) => arr
                .into_vec::<u8>()
                .map_err(io)?
                .into_iter()
                .map(f64::from)
                .collect(),
            (TypeChar::Int, 4) => arr
                .into_vec::<i32>()
                .map_err(io)?
                .into_iter()
                .map(f64::from)
                .collect(),
            (TypeChar::Int, 8) => arr
                .into_vec::<i64>()
                .map_err(io)?
                .into_iter()
                .map(|x| x as f64)
                .collect(),
            _ => {
                return Err(bad(
                    path,
                    format!(
                    "array `{name}` has dtype {ts}; expected float32/64, bool, uint8 or int32/64"
                ),
                ))
            }
        };
        cols.insert(name, Column { shape, values });
    }
    Ok(cols)
}

#[cfg(test)]
mod tests;
