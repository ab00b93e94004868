//! Any gymnasium env id as a suite (`gym:<id>[,<id>…]`, one task per id).
//!
//! The shapes come from the envs themselves: a probe worker builds each env once and reports
//! its flattened observation length, action length and time limit; all ids of one suite must
//! agree on both lengths. The action space must be a finite Box: actions in [-1, 1] are scaled
//! affinely onto it in the worker. The reward is the env's own (dense) reward; success is
//! `info["success"]` held `success_hold` steps when the env reports it, else never; an env's
//! own `terminated` without success ends the episode as `truncated + env_terminal`. Resets
//! seed the env with the episode's seed (`env.reset(seed=…)`). There is no scripted expert.
//!
//! Cameras: in a `Dict` observation space, every `uint8` Box entry of shape `(H, W, 3)` is a
//! camera named by its key (in the space's key order) and travels as raw frames; the other
//! entries are flattened into the state vector.

use std::time::Duration;

use super::link::{Launcher, Link};
use super::protocol::{Hello, Reply, Request, WorkerSpec, WorkerTask};
use super::{BridgeConfig, RewardMode, SuiteDef};
use crate::{EnvError, SuiteSpec, TaskSpec};

/// Horizon of an env without a time limit of its own, when the config gives none.
pub const FALLBACK_HORIZON: usize = 1000;

/// Probes the ids' envs and builds the suite from what they report.
pub(crate) fn probe_def(
    ids: &[String],
    cfg: &BridgeConfig,
    launcher: &dyn Launcher,
) -> Result<SuiteDef, EnvError> {
    let name = format!("gym:{}", ids.join(","));
    if ids.is_empty() || ids.iter().any(|i| i.trim().is_empty()) {
        return Err(EnvError::Other {
            env: name,
            message: "a gym suite needs env ids: gym:<EnvId>[,<EnvId>…], e.g. gym:Hopper-v5".into(),
        });
    }
    let spec = probe(&name, "gym", ids, cfg, serde_json::Map::new(), launcher)?;
    let first = one_shape(&name, &spec.tasks)?;
    let (horizon, hold) = horizon_and_hold(&name, cfg, &spec.tasks)?;
    let tasks = ids
        .iter()
        .map(|id| TaskSpec {
            name: id.clone(),
            instruction: cfg
                .instructions
                .get(id)
                .cloned()
                .unwrap_or_else(|| id.clone()),
        })
        .collect();
    Ok(SuiteDef {
        spec: SuiteSpec {
            name,
            obs_dim: first.obs_dim,
            act_dim: first.act_dim,
            horizon,
            success_hold: hold,
            tasks,
            cameras: first.cameras.clone(),
        },
        kind: "gym".into(),
        worker_tasks: ids.to_vec(),
        reward: RewardMode::Env,
        has_expert: false,
        uses_variations: false,
        fixed_states: 0,
        options: serde_json::Map::new(),
    })
}

/// The first task, once every task is checked to have its cameras and shapes.
fn one_shape<'a>(name: &str, tasks: &'a [WorkerTask]) -> Result<&'a WorkerTask, EnvError> {
    let first = tasks.first().ok_or_else(|| EnvError::Other {
        env: name.into(),
        message: "the probe worker reported no tasks".into(),
    })?;
    for t in &tasks[1..] {
        if t.cameras != first.cameras {
            return Err(EnvError::Other {
                env: name.into(),
                message: format!(
                    "{} has cameras {} but {} has {}: one suite needs one set of cameras",
                    t.name,
                    super::env::cameras_text(&t.cameras),
                    first.name,
                    super::env::cameras_text(&first.cameras)
                ),
            });
        }
        if (t.obs_dim, t.act_dim) != (first.obs_dim, first.act_dim) {
            return Err(EnvError::Other {
                env: name.into(),
                message: format!(
                    "{} has obs {} / act {} but {} has {} / {}: one suite needs one shape",
                    t.name, t.obs_dim, t.act_dim, first.name, first.obs_dim, first.act_dim
                ),
            });
        }
    }
    Ok(first)
}

/// The config's horizon, else the longest time limit of the envs (else
/// [`FALLBACK_HORIZON`]), and the success hold, which must fit in it.
fn horizon_and_hold(
    name: &str,
    cfg: &BridgeConfig,
    tasks: &[WorkerTask],
) -> Result<(usize, usize), EnvError> {
    let horizon = if cfg.horizon > 0 {
        cfg.horizon
    } else {
        tasks
            .iter()
            .filter_map(|t| t.max_episode_steps)
            .max()
            .unwrap_or(FALLBACK_HORIZON)
    };
    let hold = cfg.success_hold.max(1);
    if hold > horizon {
        return Err(EnvError::Other {
            env: name.into(),
            message: format!(
                "suite.bridge.success_hold {hold} is longer than the horizon {horizon}"
            ),
        });
    }
    Ok((horizon, hold))
}

/// Starts one worker of `kind` with no slots and returns what it reports about `tasks`
/// (their shapes, time limits, cameras, instructions), then closes it.
pub(crate) fn probe(
    name: &str,
    kind: &str,
    tasks: &[String],
    cfg: &BridgeConfig,
    options: serde_json::Map<String, serde_json::Value>,
    launcher: &dyn Launcher,
) -> Result<WorkerSpec, EnvError> {
    let start_err = |reason: String, tail: String| EnvError::WorkerStart {
        env: name.into(),
        worker: 0,
        command: launcher.describe(),
        reason,
        stderr_tail: tail,
    };
    let mut link = Link::new(
        launcher
            .launch(0)
            .map_err(|e| start_err(e, String::new()))?,
    );
    let hello = Request::Hello(Hello {
        kind: kind.into(),
        tasks: tasks.to_vec(),
        slots: Vec::new(),
        horizon: cfg.horizon,
        variation_seed: 0,
        env_kwargs: cfg.env_kwargs.clone(),
        python_path: cfg.python_path.clone(),
        worker: 0,
        cameras: Vec::new(),
        options,
    });
    let reply = link
        .send(&hello)
        .and_then(|_| link.recv(Duration::from_secs_f64(cfg.start_timeout_s)));
    let spec = match reply {
        Ok(Reply::Spec { spec, .. }) => spec,
        Ok(Reply::Error(m)) => {
            let (_, tail) = link.kill();
            return Err(start_err(m, tail));
        }
        Ok(other) => {
            let (_, tail) = link.kill();
            return Err(start_err(
                format!("answered HELLO with {}", other.name()),
                tail,
            ));
        }
        Err(e) => {
            let (status, tail) = link.kill();
            return Err(start_err(format!("{e} ({status})"), tail));
        }
    };
    let _ = link.send(&Request::Close);
    link.finish(std::time::Instant::now() + Duration::from_secs(2));
    Ok(spec)
}
