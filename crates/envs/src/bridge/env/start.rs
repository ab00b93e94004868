//! Starting a [`BridgeEnv`]: its slots spread round-robin over the workers, every worker
//! launched before any is waited for, and each one's SPEC checked against the suite.

use std::sync::Arc;
use std::time::{Duration, Instant};

use super::{cameras_text, BridgeEnv, Slot, Worker};
use crate::bridge::link::{Launcher, Link};
use crate::bridge::protocol::{self, Hello, Reply, Request, WorkerSpec};
use crate::bridge::{BridgeConfig, SuiteDef};
use crate::{EnvError, StepCheck, SuiteSpec};

impl BridgeEnv {
    /// Slot `i` runs task `slot_tasks[i]`; the workers are started, and the first that fails
    /// to start is the error.
    pub(in crate::bridge) fn start(
        def: SuiteDef,
        cfg: BridgeConfig,
        launcher: Arc<dyn Launcher>,
        slot_tasks: &[usize],
    ) -> Result<Self, EnvError> {
        check_tasks(&def.spec, slot_tasks)?;
        let n = slot_tasks.len();
        let auto = std::thread::available_parallelism().map_or(1, |p| p.get());
        let w = if cfg.workers == 0 { auto } else { cfg.workers }.clamp(1, n.max(1));
        let (workers, slots) = spread(&def.spec, slot_tasks, w);
        let mut env = BridgeEnv {
            check: StepCheck::new(n, def.spec.act_dim),
            def,
            cfg,
            launcher,
            workers,
            slots,
            incidents: Vec::new(),
            failures: Vec::new(),
        };
        if n > 0 {
            env.start_workers()?;
        }
        Ok(env)
    }

    /// Starts every worker before waiting for any (imports run in parallel), then takes each
    /// one's SPEC in turn; the first failure is the error.
    fn start_workers(&mut self) -> Result<(), EnvError> {
        let pending: Vec<_> = (0..self.workers.len()).map(|i| self.launch(i)).collect();
        let mut first_err = None;
        for (i, p) in pending.into_iter().enumerate() {
            match p.and_then(|link| self.handshake(link)) {
                Ok(link) => self.workers[i].link = Some(link),
                Err((cause, tail)) => {
                    first_err.get_or_insert(EnvError::WorkerStart {
                        env: self.def.spec.name.clone(),
                        worker: i,
                        command: self.launcher.describe(),
                        reason: cause,
                        stderr_tail: tail,
                    });
                }
            }
        }
        match first_err {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    pub(super) fn launch(&self, i: usize) -> Result<(Link, Instant), (String, String)> {
        let l = self.launcher.launch(i).map_err(|e| (e, String::new()))?;
        let mut link = Link::new(l);
        let hello = Request::Hello(Hello {
            kind: self.def.kind.clone(),
            tasks: self.def.worker_tasks.clone(),
            slots: self.workers[i]
                .slots
                .iter()
                .map(|&s| self.slots[s].task)
                .collect(),
            horizon: self.def.spec.horizon,
            variation_seed: self.cfg.variation_seed,
            env_kwargs: self.cfg.env_kwargs.clone(),
            python_path: self.cfg.python_path.clone(),
            worker: i,
            cameras: self.def.spec.cameras.clone(),
            options: self.def.options.clone(),
        });
        if let Err(e) = link.send(&hello) {
            let (status, tail) = link.kill();
            return Err((format!("{e}; {status}"), tail));
        }
        Ok((link, Instant::now()))
    }

    /// Waits for the SPEC of a launched worker and checks it against the suite.
    pub(super) fn handshake(&self, started: (Link, Instant)) -> Result<Link, (String, String)> {
        let (mut link, t0) = started;
        let wait = Duration::from_secs_f64(self.cfg.start_timeout_s).saturating_sub(t0.elapsed());
        let fail = |mut link: Link, why: String| {
            let (status, tail) = link.kill();
            Err((format!("{why} ({status})"), tail))
        };
        match link.recv(wait) {
            Ok(Reply::Spec { version, spec }) => {
                if version != protocol::VERSION {
                    return fail(
                        link,
                        format!(
                            "worker speaks protocol {version}, the bridge {}",
                            protocol::VERSION
                        ),
                    );
                }
                if let Err(why) = self.check_spec(&spec) {
                    return fail(link, why);
                }
                Ok(link)
            }
            Ok(Reply::Error(msg)) => fail(link, msg),
            Ok(other) => fail(link, format!("answered HELLO with {}", other.name())),
            Err(e) => fail(link, e.to_string()),
        }
    }

    pub(super) fn check_spec(&self, spec: &WorkerSpec) -> Result<(), String> {
        let s = &self.def.spec;
        for t in &spec.tasks {
            if t.obs_dim != s.obs_dim || t.act_dim != s.act_dim {
                return Err(format!(
                    "{} has obs {} / act {}, the suite {} expects {} / {}",
                    t.name, t.obs_dim, t.act_dim, s.name, s.obs_dim, s.act_dim
                ));
            }
            if t.cameras != s.cameras {
                return Err(format!(
                    "{} offers cameras {}, the suite {} expects {}",
                    t.name,
                    cameras_text(&t.cameras),
                    s.name,
                    cameras_text(&s.cameras)
                ));
            }
        }
        Ok(())
    }
}

/// Every slot's task must be one of the suite's.
fn check_tasks(spec: &SuiteSpec, slot_tasks: &[usize]) -> Result<(), EnvError> {
    let tasks = spec.tasks.len();
    match slot_tasks.iter().find(|&&t| t >= tasks) {
        Some(&task) => Err(EnvError::NoSuchTask {
            env: spec.name.clone(),
            task,
            tasks,
        }),
        None => Ok(()),
    }
}

/// Slot `i` goes to worker `i % w`; a worker's own slot ids count its slots in that order.
fn spread(spec: &SuiteSpec, slot_tasks: &[usize], w: usize) -> (Vec<Worker>, Vec<Slot>) {
    let mut workers: Vec<Worker> = (0..w)
        .map(|_| Worker {
            link: None,
            slots: Vec::new(),
            restarts: 0,
            healthy: 0,
        })
        .collect();
    let slots = slot_tasks
        .iter()
        .enumerate()
        .map(|(i, &task)| {
            let wk = i % w;
            let local = workers[wk].slots.len() as u32;
            workers[wk].slots.push(i);
            Slot::new(task, wk, local, spec.obs_dim)
        })
        .collect();
    (workers, slots)
}
