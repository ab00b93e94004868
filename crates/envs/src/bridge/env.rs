//! [`BridgeEnv`]: the slots of one env spread over its workers, the suite's episode rule on
//! top of their raw results, and what happens when a worker dies or hangs.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::link::{Launcher, Link, LinkError};
use super::protocol::{self, Hello, Reply, Request, WorkerSpec, NO_VARIATION};
use super::{variation_of, BridgeConfig, RewardMode, SuiteDef};
use crate::{episode_seed, EnvError, EpisodeId, StepCheck, StepOut, SuiteSpec, VecEnv};

/// One worker death or hang, and what it cost.
#[derive(Debug, Clone, PartialEq)]
pub struct Incident {
    pub worker: usize,
    /// The request that failed: `step`, `reset` or `expert`.
    pub op: &'static str,
    /// Why: died, hung, garbled stream.
    pub cause: String,
    /// How the process ended.
    pub status: String,
    pub stderr_tail: String,
    /// Episodes that ended as failed: (slot, identity).
    pub failed_episodes: Vec<(usize, EpisodeId)>,
    /// The worker's restart count after this incident: restarts since it last completed
    /// `healthy_steps` step requests after a restart.
    pub restart: usize,
}

impl std::fmt::Display for Incident {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "worker {} failed during {}: {} ({}); restarting it (restart {} since it last ran healthily); failed episodes: ",
            self.worker, self.op, self.cause, self.status, self.restart
        )?;
        if self.failed_episodes.is_empty() {
            write!(f, "none")?;
        }
        for (i, (slot, e)) in self.failed_episodes.iter().enumerate() {
            if i > 0 {
                write!(f, ", ")?;
            }
            write!(
                f,
                "slot {slot} (task {} episode {} seed {})",
                e.task, e.index, e.seed
            )?;
        }
        write!(f, "{}", crate::tail(&self.stderr_tail))
    }
}

struct Worker {
    link: Option<Link>,
    /// Env slots hosted, in the worker's own slot order.
    slots: Vec<usize>,
    /// Restarts since the worker last completed `healthy_steps` steps after a restart.
    restarts: usize,
    /// Step requests completed since the last restart (counted while `restarts > 0`).
    healthy: usize,
}

#[derive(Debug, Clone)]
struct Slot {
    task: usize,
    worker: usize,
    local: u32,
    obs: Vec<f32>,
    /// The camera frames that came with `obs` (a share of the reply's payload, not a copy).
    frames: protocol::FrameBytes,
    episode: Option<EpisodeId>,
    steps: u32,
    streak: u32,
    done: bool,
    /// Its worker died mid-episode: the next step ends the episode as failed.
    lost: bool,
}

/// A vectorized env whose slots live in bridge workers.
pub struct BridgeEnv {
    def: SuiteDef,
    cfg: BridgeConfig,
    launcher: Arc<dyn Launcher>,
    workers: Vec<Worker>,
    slots: Vec<Slot>,
    incidents: Vec<Incident>,
    check: StepCheck,
}

impl std::fmt::Debug for BridgeEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BridgeEnv")
            .field("suite", &self.def.spec.name)
            .field("slots", &self.slots.len())
            .field("workers", &self.workers.len())
            .finish()
    }
}

/// What went wrong in one exchange with a worker.
enum Fault {
    Link(LinkError),
    /// The worker answered with an error of its own (a Python exception).
    Worker(String),
    /// The worker answered, but not what was asked (wrong reply, wrong slots).
    Protocol(String),
}

impl BridgeEnv {
    pub(super) fn start(
        def: SuiteDef,
        cfg: BridgeConfig,
        launcher: Arc<dyn Launcher>,
        slot_tasks: &[usize],
    ) -> Result<Self, EnvError> {
        let name = def.spec.name.clone();
        let tasks = def.spec.tasks.len();
        for &t in slot_tasks {
            if t >= tasks {
                return Err(EnvError::NoSuchTask {
                    env: name,
                    task: t,
                    tasks,
                });
            }
        }
        let n = slot_tasks.len();
        let auto = std::thread::available_parallelism().map_or(1, |p| p.get());
        let w = if cfg.workers == 0 { auto } else { cfg.workers }.clamp(1, n.max(1));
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
                Slot {
                    task,
                    worker: wk,
                    local,
                    obs: vec![0.0; def.spec.obs_dim],
                    frames: Default::default(),
                    episode: None,
                    steps: 0,
                    streak: 0,
                    done: false,
                    lost: false,
                }
            })
            .collect();
        let mut env = BridgeEnv {
            check: StepCheck::new(n, def.spec.act_dim),
            def,
            cfg,
            launcher,
            workers,
            slots,
            incidents: Vec::new(),
        };
        if n == 0 {
            return Ok(env);
        }
        // Start every worker before waiting for any: imports run in parallel.
        let mut pending = Vec::with_capacity(w);
        for i in 0..w {
            pending.push(env.launch(i));
        }
        let mut first_err = None;
        for (i, p) in pending.into_iter().enumerate() {
            let r = p.and_then(|link| env.handshake(link));
            match r {
                Ok(link) => env.workers[i].link = Some(link),
                Err((cause, tail)) => {
                    first_err.get_or_insert(EnvError::WorkerStart {
                        env: env.def.spec.name.clone(),
                        worker: i,
                        command: env.launcher.describe(),
                        reason: cause,
                        stderr_tail: tail,
                    });
                }
            }
        }
        match first_err {
            Some(e) => Err(e),
            None => Ok(env),
        }
    }

    fn launch(&self, i: usize) -> Result<(Link, Instant), (String, String)> {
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
    fn handshake(&self, started: (Link, Instant)) -> Result<Link, (String, String)> {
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

    fn check_spec(&self, spec: &WorkerSpec) -> Result<(), String> {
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

    /// Every worker death or hang so far, oldest first.
    pub fn incidents(&self) -> &[Incident] {
        &self.incidents
    }

    /// OS process id of each worker (`None` for a worker that is not a process or not running).
    pub fn worker_pids(&self) -> Vec<Option<u32>> {
        self.workers
            .iter()
            .map(|w| w.link.as_ref().and_then(Link::pid))
            .collect()
    }

    /// The worker hosting `slot`.
    pub fn worker_of(&self, slot: usize) -> Option<usize> {
        self.slots.get(slot).map(|s| s.worker)
    }

    fn env_name(&self, slot: usize) -> String {
        let s = &self.slots[slot];
        format!(
            "{} (task {}, worker {})",
            self.def.spec.name, self.def.spec.tasks[s.task].name, s.worker
        )
    }

    fn slot_ref(&self, slot: usize) -> Result<&Slot, EnvError> {
        self.slots.get(slot).ok_or(EnvError::SlotOutOfRange {
            env: self.def.spec.name.clone(),
            slot,
            slots: self.slots.len(),
        })
    }

    fn timeout(&self) -> Duration {
        Duration::from_secs_f64(self.cfg.step_timeout_s)
    }

    /// One request to each listed worker, all sent before any reply is awaited.
    fn exchange(&mut self, reqs: Vec<(usize, Request)>) -> Vec<(usize, Result<Reply, Fault>)> {
        let timeout = self.timeout();
        let mut sent = Vec::with_capacity(reqs.len());
        for (w, req) in reqs {
            let r = match self.workers[w].link.as_mut() {
                Some(l) => l.send(&req).map_err(Fault::Link),
                None => Err(Fault::Link(LinkError::Dead("not running".into()))),
            };
            sent.push((w, r));
        }
        let mut out = Vec::with_capacity(sent.len());
        for (w, r) in sent {
            let reply = r.and_then(|_| {
                let link = self.workers[w].link.as_mut().expect("sent");
                match link.recv(timeout) {
                    Ok(Reply::Error(m)) => Err(Fault::Worker(m)),
                    Ok(r) => Ok(r),
                    Err(e) => Err(Fault::Link(e)),
                }
            });
            out.push((w, reply));
        }
        out
    }

    /// Kills and restarts worker `w` after `cause`; its episodes in flight fail. Errs once the
    /// worker has been restarted `max_restarts` times without completing `healthy_steps`
    /// steps after any of those restarts.
    fn restart(
        &mut self,
        w: usize,
        op: &'static str,
        cause: LinkError,
        failed_now: &[usize],
    ) -> Result<(), EnvError> {
        let (mut status, mut tail) = match self.workers[w].link.take() {
            Some(mut l) => l.kill(),
            None => ("not running".into(), String::new()),
        };
        let mut cause = cause.to_string();
        let mut last = format!("{cause} during {op}");
        let mut failed = Vec::new();
        for &s in &self.workers[w].slots.clone() {
            let slot = &mut self.slots[s];
            if let Some(e) = slot.episode {
                if !slot.done && !slot.lost {
                    failed.push((s, e));
                    // Ended now if it was in the failing call, else at its next step.
                    if failed_now.contains(&s) {
                        slot.done = true;
                    } else {
                        slot.lost = true;
                    }
                }
            }
        }
        self.workers[w].healthy = 0;
        loop {
            if self.workers[w].restarts >= self.cfg.max_restarts {
                let restarts = self.workers[w].restarts;
                let e = EnvError::WorkerGaveUp {
                    env: self.def.spec.name.clone(),
                    worker: w,
                    restarts,
                    cause: format!(
                        "{last} ({status}); worker {w} hosts {}; it was given up \
                         on after {restarts} restart(s) without completing {} steps after any \
                         of them (suite.bridge.max_restarts, suite.bridge.healthy_steps)",
                        self.hosted(w),
                        self.cfg.healthy_steps
                    ),
                    stderr_tail: tail,
                };
                eprintln!("flowgate bridge: {e}");
                return Err(e);
            }
            self.workers[w].restarts += 1;
            let started = self.launch(w).and_then(|l| self.handshake(l));
            let incident = Incident {
                worker: w,
                op,
                cause: cause.clone(),
                status: status.clone(),
                stderr_tail: tail.clone(),
                failed_episodes: std::mem::take(&mut failed),
                restart: self.workers[w].restarts,
            };
            eprintln!("flowgate bridge: {}: {incident}", self.def.spec.name);
            self.incidents.push(incident);
            match started {
                Ok(link) => {
                    self.workers[w].link = Some(link);
                    return Ok(());
                }
                Err((c, t)) => {
                    cause = format!("restart failed: {c}");
                    last = cause.clone();
                    status = "did not start".into();
                    tail = t;
                }
            }
        }
    }

    /// The slots worker `w` hosts and their tasks, for messages.
    fn hosted(&self, w: usize) -> String {
        let slots = &self.workers[w].slots;
        let mut tasks: Vec<&str> = Vec::new();
        for &s in slots {
            let t = self.def.spec.tasks[self.slots[s].task].name.as_str();
            if !tasks.contains(&t) {
                tasks.push(t);
            }
        }
        let slot_list: Vec<String> = slots.iter().map(|s| s.to_string()).collect();
        format!(
            "slot{} {} (task{} {})",
            if slots.len() == 1 { "" } else { "s" },
            slot_list.join(", "),
            if tasks.len() == 1 { "" } else { "s" },
            tasks.join(", "),
        )
    }

    /// Worker `w` completed a step request: after `healthy_steps` of them since its last
    /// restart, its restart count goes back to 0.
    fn stepped_ok(&mut self, w: usize) {
        let wk = &mut self.workers[w];
        if wk.restarts > 0 {
            wk.healthy += 1;
            if wk.healthy >= self.cfg.healthy_steps {
                wk.restarts = 0;
                wk.healthy = 0;
            }
        }
    }

    fn fault_error(&self, w: usize, op: &'static str, f: Fault) -> EnvError {
        let tail = self.workers[w]
            .link
            .as_ref()
            .map(|l| l.stderr_tail(Duration::from_millis(50)))
            .unwrap_or_default();
        let reason = match f {
            Fault::Worker(m) => m,
            Fault::Protocol(m) => m,
            Fault::Link(e) => e.to_string(),
        };
        EnvError::Worker {
            env: self.def.spec.name.clone(),
            worker: w,
            op,
            reason,
            stderr_tail: tail,
        }
    }

    fn check_obs(&self, slot: usize, obs: &[f32], frames: &[u8]) -> Result<(), EnvError> {
        let want_bytes = self.def.spec.image_bytes();
        if frames.len() != want_bytes {
            return Err(EnvError::BadObservation {
                env: self.env_name(slot),
                slot,
                reason: format!(
                    "camera frames of {} bytes, expected {want_bytes} ({})",
                    frames.len(),
                    cameras_text(&self.def.spec.cameras)
                ),
            });
        }
        let want = self.def.spec.obs_dim;
        if obs.len() != want {
            return Err(EnvError::BadObservation {
                env: self.env_name(slot),
                slot,
                reason: format!("length {}, expected {want}", obs.len()),
            });
        }
        if let Some(k) = obs.iter().position(|v| !v.is_finite()) {
            return Err(EnvError::BadObservation {
                env: self.env_name(slot),
                slot,
                reason: format!("component {k} is {}, not a finite number", obs[k]),
            });
        }
        Ok(())
    }

    /// Sorts worker `w`'s answer to `op`: `Ok(Ok(_))` is the reply `pick` takes, `Ok(Err(_))`
    /// a dead or hung link (the caller restarts the worker), `Err` any other fault.
    fn answer<T>(
        &self,
        w: usize,
        op: &'static str,
        r: Result<Reply, Fault>,
        pick: impl FnOnce(Reply) -> Result<T, Reply>,
    ) -> Result<Result<T, LinkError>, EnvError> {
        match r {
            Ok(reply) => pick(reply).map(Ok).map_err(|other| {
                self.fault_error(
                    w,
                    op,
                    Fault::Protocol(format!(
                        "answered {} with {}",
                        op.to_uppercase(),
                        other.name()
                    )),
                )
            }),
            Err(Fault::Link(e)) => Ok(Err(e)),
            Err(f) => Err(self.fault_error(w, op, f)),
        }
    }

    /// Checks that a reply lists exactly `want` (local slots, in order).
    fn check_rows(
        &self,
        w: usize,
        what: &str,
        got: impl Iterator<Item = u32> + Clone,
        want: &[u32],
    ) -> Result<(), EnvError> {
        if got.clone().eq(want.iter().copied()) {
            return Ok(());
        }
        let got: Vec<u32> = got.collect();
        Err(self.fault_error(
            w,
            "reply",
            Fault::Protocol(format!(
                "{what} reply for worker slots {got:?}, asked for {want:?}"
            )),
        ))
    }

    fn reset_args(&self, episode: EpisodeId) -> (u64, u32) {
        (
            episode_seed(&self.def.spec.name, episode, 0),
            variation_of(&self.def, &self.cfg, episode).unwrap_or(NO_VARIATION),
        )
    }

    /// The rule of the suite over one step's raw result.
    fn finish(&mut self, slot: usize, env_reward: f32, flags: u8) -> StepOut {
        let hold = self.def.spec.success_hold as u32;
        let horizon = self.def.spec.horizon as u32;
        let mode = self.def.reward;
        let s = &mut self.slots[slot];
        s.steps += 1;
        s.streak = if flags & protocol::FLAG_SUCCESS != 0 {
            s.streak + 1
        } else {
            0
        };
        let terminated = s.streak >= hold;
        let env_terminal = !terminated && flags & protocol::FLAG_TERMINATED != 0;
        let truncated = !terminated
            && (env_terminal || flags & protocol::FLAG_TRUNCATED != 0 || s.steps >= horizon);
        s.done = terminated || truncated;
        StepOut {
            reward: match mode {
                RewardMode::Sparse => f64::from(u8::from(terminated)),
                // The protocol carries rewards as f32.
                RewardMode::Env => f64::from(env_reward),
            },
            terminated,
            truncated,
            failed: false,
            env_terminal,
        }
    }
}

/// `agentview 128x128, wrist 128x128` (or `none`), for messages.
pub(crate) fn cameras_text(c: &[crate::CameraSpec]) -> String {
    if c.is_empty() {
        return "none".into();
    }
    c.iter()
        .map(|c| format!("{} {}x{}", c.name, c.height, c.width))
        .collect::<Vec<_>>()
        .join(", ")
}

/// One worker's share of a step call: positions in the call, its own slot ids, the actions
/// (moved into its STEP request when it is sent).
type StepBatch = (Vec<usize>, Vec<u32>, Vec<f32>);

const FAILED: StepOut = StepOut {
    reward: 0.0,
    terminated: false,
    truncated: true,
    failed: true,
    env_terminal: false,
};

impl VecEnv for BridgeEnv {
    fn spec(&self) -> &SuiteSpec {
        &self.def.spec
    }

    fn num_slots(&self) -> usize {
        self.slots.len()
    }

    fn slot_task(&self, slot: usize) -> usize {
        self.slots[slot].task
    }

    fn reset(&mut self, slot: usize, episode: EpisodeId) -> Result<(), EnvError> {
        let s = self.slot_ref(slot)?;
        let name = &self.def.spec.name;
        let tasks = self.def.spec.tasks.len();
        if episode.task >= tasks {
            return Err(EnvError::NoSuchTask {
                env: name.clone(),
                task: episode.task,
                tasks,
            });
        }
        if episode.task != s.task {
            return Err(EnvError::WrongTask {
                env: name.clone(),
                slot,
                bound: s.task,
                asked: episode.task,
            });
        }
        let (w, local) = (s.worker, s.local);
        let (seed, variation) = self.reset_args(episode);
        loop {
            let req = Request::Reset(vec![(local, seed, variation)]);
            let (_, r) = self.exchange(vec![(w, req)]).pop().expect("one reply");
            let pick = |r: Reply| match r {
                Reply::Obs(rows) => Ok(rows),
                other => Err(other),
            };
            match self.answer(w, "reset", r, pick)? {
                Ok(rows) => {
                    self.check_rows(w, "OBS", rows.iter().map(|r| r.slot), &[local])?;
                    let row = rows.into_iter().next().expect("one row");
                    self.check_obs(slot, &row.obs, &row.frames)?;
                    let s = &mut self.slots[slot];
                    s.obs = row.obs;
                    s.frames = row.frames;
                    s.episode = Some(episode);
                    s.steps = 0;
                    s.streak = 0;
                    s.done = false;
                    s.lost = false;
                    return Ok(());
                }
                // A reset holds no episode state: restart the worker and try again.
                Err(e) => self.restart(w, "reset", e, &[])?,
            }
        }
    }

    fn observe(&self, slot: usize, out: &mut [f32]) -> Result<(), EnvError> {
        let s = self.slot_ref(slot)?;
        if out.len() != self.def.spec.obs_dim {
            return Err(EnvError::Shape {
                env: self.def.spec.name.clone(),
                what: "observation",
                got: out.len(),
                expected: self.def.spec.obs_dim,
            });
        }
        if s.episode.is_none() {
            return Err(EnvError::NotReset {
                env: self.def.spec.name.clone(),
                slot,
            });
        }
        out.copy_from_slice(&s.obs);
        Ok(())
    }

    fn observe_images(&self, slot: usize, out: &mut [u8]) -> Result<(), EnvError> {
        crate::check_image_buffer(&self.def.spec, slot, self.slots.len(), out.len())?;
        let s = &self.slots[slot];
        if s.episode.is_none() {
            return Err(EnvError::NotReset {
                env: self.def.spec.name.clone(),
                slot,
            });
        }
        out.copy_from_slice(&s.frames);
        Ok(())
    }

    fn step(
        &mut self,
        slots: &[usize],
        actions: &[f32],
        out: &mut [StepOut],
    ) -> Result<(), EnvError> {
        let ad = self.def.spec.act_dim;
        // Everything is checked before anything is sent: an error leaves the env unchanged.
        let mut check = std::mem::replace(&mut self.check, StepCheck::new(0, 0));
        let checked = check.check(
            &self.def.spec.name,
            slots,
            actions,
            out.len(),
            |s| (self.slots[s].episode.is_some(), self.slots[s].done),
            |s| self.env_name(s),
        );
        self.check = check;
        checked?;

        // One STEP per worker, listing its slots in call order.
        let mut per_worker: BTreeMap<usize, StepBatch> = BTreeMap::new();
        for (j, &slot) in slots.iter().enumerate() {
            let s = &self.slots[slot];
            if s.lost {
                out[j] = FAILED;
                let s = &mut self.slots[slot];
                s.lost = false;
                s.done = true;
                continue;
            }
            let e = per_worker.entry(s.worker).or_default();
            e.0.push(j);
            e.1.push(s.local);
            e.2.extend_from_slice(&actions[j * ad..(j + 1) * ad]);
        }
        let reqs = per_worker
            .iter_mut()
            .map(|(&w, (_, locals, acts))| {
                (
                    w,
                    Request::Step {
                        slots: locals.clone(),
                        act_dim: ad as u32,
                        actions: std::mem::take(acts),
                    },
                )
            })
            .collect();
        let replies = self.exchange(reqs);
        let mut dead = Vec::new();
        let mut results = Vec::new();
        for (w, r) in replies {
            let (js, locals, _) = &per_worker[&w];
            let pick = |r: Reply| match r {
                Reply::Stepped(rows) => Ok(rows),
                other => Err(other),
            };
            match self.answer(w, "step", r, pick)? {
                Ok(rows) => {
                    self.check_rows(w, "STEPPED", rows.iter().map(|r| r.slot), locals)?;
                    for (&j, row) in js.iter().zip(rows) {
                        self.check_obs(slots[j], &row.obs, &row.frames)?;
                        results.push((j, row));
                    }
                    self.stepped_ok(w);
                }
                Err(e) => dead.push((w, e)),
            }
        }
        for (j, row) in results {
            let slot = slots[j];
            out[j] = self.finish(slot, row.reward, row.flags);
            self.slots[slot].obs = row.obs;
            self.slots[slot].frames = row.frames;
        }
        for (w, e) in dead {
            let js = per_worker[&w].0.clone();
            let now: Vec<usize> = js.iter().map(|&j| slots[j]).collect();
            for &j in &js {
                out[j] = FAILED;
            }
            self.restart(w, "step", e, &now)?;
        }
        Ok(())
    }

    fn expert(&mut self, slots: &[usize], out: &mut [f32]) -> Result<(), EnvError> {
        let ad = self.def.spec.act_dim;
        if !self.def.has_expert {
            return Err(EnvError::NoExpert {
                env: self.def.spec.name.clone(),
            });
        }
        if out.len() != slots.len() * ad {
            return Err(EnvError::Shape {
                env: self.def.spec.name.clone(),
                what: "expert actions",
                got: out.len(),
                expected: slots.len() * ad,
            });
        }
        for &slot in slots {
            if self.slot_ref(slot)?.episode.is_none() {
                return Err(EnvError::NotReset {
                    env: self.def.spec.name.clone(),
                    slot,
                });
            }
        }
        let mut per_worker: BTreeMap<usize, (Vec<usize>, Vec<u32>)> = BTreeMap::new();
        for (j, &slot) in slots.iter().enumerate() {
            let s = &self.slots[slot];
            // A lost episode ends at its next step whatever it does; any action will do.
            out[j * ad..(j + 1) * ad].fill(0.0);
            if !s.lost {
                let e = per_worker.entry(s.worker).or_default();
                e.0.push(j);
                e.1.push(s.local);
            }
        }
        let reqs = per_worker
            .iter()
            .map(|(&w, (_, locals))| (w, Request::Expert(locals.clone())))
            .collect();
        let replies = self.exchange(reqs);
        let mut dead = Vec::new();
        for (w, r) in replies {
            let (js, locals) = &per_worker[&w];
            let pick = |r: Reply| match r {
                Reply::Actions(rows) => Ok(rows),
                other => Err(other),
            };
            match self.answer(w, "expert", r, pick)? {
                Ok(rows) => {
                    self.check_rows(w, "ACTIONS", rows.iter().map(|r| r.0), locals)?;
                    for (&j, (_, a)) in js.iter().zip(rows) {
                        if a.len() != ad || a.iter().any(|v| !v.is_finite()) {
                            return Err(EnvError::Other {
                                env: self.env_name(slots[j]),
                                message: format!(
                                    "expert action for slot {} is {a:?}, expected {ad} finite numbers",
                                    slots[j]
                                ),
                            });
                        }
                        for (o, v) in out[j * ad..(j + 1) * ad].iter_mut().zip(a) {
                            *o = v.clamp(-1.0, 1.0);
                        }
                    }
                }
                Err(e) => dead.push((w, e)),
            }
        }
        for (w, e) in dead {
            self.restart(w, "expert", e, &[])?;
        }
        Ok(())
    }
}

impl Drop for BridgeEnv {
    fn drop(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(3);
        let links: Vec<Link> = self
            .workers
            .iter_mut()
            .filter_map(|w| w.link.take())
            .collect();
        // CLOSE to all first so they wind down in parallel.
        let mut closing = Vec::with_capacity(links.len());
        for mut l in links {
            let _ = l.send(&Request::Close);
            closing.push(l);
        }
        for l in closing {
            l.finish(deadline);
        }
    }
}
