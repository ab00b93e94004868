//! The bridge client against a worker written in Rust (in-process, over channels): the
//! protocol round trip, one frame per worker per call, the suite's reward/hold/horizon rule,
//! what a garbled stream or a wrong reply does, when a worker that keeps dying is given up on,
//! and a step the worker reports failed. No Python needed.

use std::io::{Read, Write};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use envs::bridge::protocol::{
    frame, Observed, Reply, Request, Stepped, WorkerSpec, WorkerTask, FLAG_FAILED, FLAG_SUCCESS,
    VERSION,
};
use envs::bridge::{BridgeConfig, BridgeSuite, Control, Launched, Launcher, RewardMode, SuiteDef};
use envs::{CameraSpec, EnvError, EpisodeId, StepOut, SuiteSpec, TaskSpec, VecEnv};

struct ChanWriter(Sender<Vec<u8>>);
impl Write for ChanWriter {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0
            .send(b.to_vec())
            .map_err(|_| std::io::Error::from(std::io::ErrorKind::BrokenPipe))?;
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

struct ChanReader {
    rx: Receiver<Vec<u8>>,
    buf: Vec<u8>,
    at: usize,
}
impl Read for ChanReader {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        if self.at == self.buf.len() {
            match self.rx.recv() {
                Ok(b) => {
                    self.buf = b;
                    self.at = 0;
                }
                Err(_) => return Ok(0),
            }
        }
        let n = out.len().min(self.buf.len() - self.at);
        out[..n].copy_from_slice(&self.buf[self.at..self.at + n]);
        self.at += n;
        Ok(n)
    }
}

fn pipe() -> (ChanWriter, ChanReader) {
    let (tx, rx) = mpsc::channel();
    (
        ChanWriter(tx),
        ChanReader {
            rx,
            buf: Vec::new(),
            at: 0,
        },
    )
}

struct FakeControl;
impl Control for FakeControl {
    fn pid(&self) -> Option<u32> {
        None
    }
    fn kill(&mut self) {}
    fn exit_status(&mut self, _: Duration) -> Option<String> {
        Some("fake worker ended".into())
    }
}

/// What the fake does wrong, by launch number.
#[derive(Clone, Copy, PartialEq)]
enum Mode {
    Good,
    /// Prints text to stdout on its first STEP.
    Garble,
    /// Answers STEP with the slots reversed.
    WrongSlots,
    /// Answers this many STEPs, then dies (ends its stdout) on the next one.
    DieAfter(u32),
    /// Sends one byte too few of camera frames on its first STEP.
    ShortFrames,
    /// On STEP number `n` (from 0) reports its slot 0 failed (FLAG_FAILED with the success bit),
    /// writing the reason to its stderr first.
    FailOnStep(u32),
}

/// The fake's camera frames for a point at `x`: byte `i` is `(i + 100 x) mod 256`.
fn fake_frames(cameras: &[CameraSpec], x: f32) -> Vec<u8> {
    let n: usize = cameras.iter().map(CameraSpec::frame_bytes).sum();
    let base = (x * 100.0).round() as i64;
    (0..n)
        .map(|i| (i as i64 + base).rem_euclid(256) as u8)
        .collect()
}

#[derive(Default)]
struct Fake {
    /// (worker, request tag, entries) of every request received.
    log: Mutex<Vec<(usize, u8, usize)>>,
    launches: AtomicUsize,
    modes: Mutex<Vec<Mode>>,
}

struct FakeLauncher(Arc<Fake>);

impl Launcher for FakeLauncher {
    fn launch(&self, index: usize) -> Result<Launched, String> {
        let n = self.0.launches.fetch_add(1, Ordering::SeqCst);
        let mode = self
            .0
            .modes
            .lock()
            .unwrap()
            .get(n)
            .copied()
            .unwrap_or(Mode::Good);
        let (to_worker, mut worker_in) = pipe();
        let (mut worker_out, from_worker) = pipe();
        let (mut worker_err, from_worker_err) = pipe();
        let fake = Arc::clone(&self.0);
        std::thread::spawn(move || {
            // One point per slot: obs (x, task), x0 from the seed, x += a, success at x ≥ 1.
            let mut slots: Vec<(usize, f32)> = Vec::new();
            let mut cameras: Vec<CameraSpec> = Vec::new();
            let mut steps = 0;
            loop {
                let mut head = [0u8; 4];
                if worker_in.read_exact(&mut head).is_err() {
                    return;
                }
                let mut p = vec![0u8; u32::from_le_bytes(head) as usize];
                worker_in.read_exact(&mut p).unwrap();
                let req = Request::decode(&p).unwrap();
                let (tag, entries) = match &req {
                    Request::Hello(h) => (1, h.slots.len()),
                    Request::Reset(e) => (2, e.len()),
                    Request::Step { slots, .. } => (3, slots.len()),
                    Request::Expert(s) => (4, s.len()),
                    Request::Close => (5, 0),
                };
                fake.log.lock().unwrap().push((index, tag, entries));
                let reply = match req {
                    Request::Hello(h) => {
                        slots = h.slots.iter().map(|&t| (t, 0.0)).collect();
                        cameras = h.cameras.clone();
                        Reply::Spec {
                            version: VERSION,
                            spec: WorkerSpec {
                                tasks: vec![WorkerTask {
                                    name: "point".into(),
                                    obs_dim: 2,
                                    act_dim: 1,
                                    has_expert: true,
                                    max_episode_steps: None,
                                    cameras: cameras.clone(),
                                    instruction: None,
                                }],
                                versions: Default::default(),
                            },
                        }
                    }
                    Request::Reset(e) => Reply::Obs(
                        e.iter()
                            .map(|&(s, seed, _)| {
                                let x = (seed % 1000) as f32 / 1000.0;
                                slots[s as usize].1 = x;
                                Observed {
                                    slot: s,
                                    obs: vec![x, slots[s as usize].0 as f32],
                                    frames: fake_frames(&cameras, x).into(),
                                }
                            })
                            .collect(),
                    ),
                    Request::Step {
                        slots: ss, actions, ..
                    } => {
                        if mode == Mode::Garble {
                            worker_out.write_all(b"Hello from a print()\n").unwrap();
                            continue;
                        }
                        if mode == Mode::DieAfter(steps) {
                            return;
                        }
                        let fail = mode == Mode::FailOnStep(steps);
                        if fail {
                            worker_err.write_all(b"some library's chatter\n").unwrap();
                            worker_err
                                .write_all(
                                    b"flowgate worker: slot 0 failed: the fake's sim diverged\n",
                                )
                                .unwrap();
                        }
                        steps += 1;
                        let mut rows: Vec<Stepped> = ss
                            .iter()
                            .zip(&actions)
                            .map(|(&s, &a)| {
                                let p = &mut slots[s as usize];
                                p.1 += a;
                                let mut frames = fake_frames(&cameras, p.1);
                                if mode == Mode::ShortFrames {
                                    frames.pop();
                                }
                                let failed = if fail && s == 0 { FLAG_FAILED } else { 0 };
                                Stepped {
                                    slot: s,
                                    reward: p.1,
                                    flags: failed | if p.1 >= 1.0 { FLAG_SUCCESS } else { 0 },
                                    obs: vec![p.1, p.0 as f32],
                                    frames: frames.into(),
                                }
                            })
                            .collect();
                        if mode == Mode::WrongSlots {
                            rows.reverse();
                        }
                        Reply::Stepped(rows)
                    }
                    Request::Expert(ss) => Reply::Actions(
                        ss.iter()
                            .map(|&s| (s, vec![(1.0 - slots[s as usize].1).clamp(-1.0, 1.0)]))
                            .collect(),
                    ),
                    Request::Close => {
                        let _ = worker_out.write_all(&frame(&Reply::Bye.encode()));
                        return;
                    }
                };
                if worker_out.write_all(&frame(&reply.encode())).is_err() {
                    return;
                }
            }
        });
        Ok(Launched {
            stdin: Box::new(to_worker),
            stdout: Box::new(from_worker),
            // Only the failing fake writes to stderr (an open stderr makes a kill wait for it).
            stderr: matches!(mode, Mode::FailOnStep(_))
                .then(|| Box::new(from_worker_err) as Box<dyn Read + Send>),
            control: Box::new(FakeControl),
        })
    }

    fn describe(&self) -> String {
        "fake point worker".into()
    }
}

fn suite(
    fake: &Arc<Fake>,
    reward: RewardMode,
    hold: usize,
    horizon: usize,
    workers: usize,
) -> BridgeSuite {
    let cfg = BridgeConfig {
        workers,
        step_timeout_s: 5.0,
        ..BridgeConfig::default()
    };
    BridgeSuite::new(
        def(reward, hold, horizon),
        cfg,
        Arc::new(FakeLauncher(Arc::clone(fake))),
    )
    .unwrap()
}

fn def(reward: RewardMode, hold: usize, horizon: usize) -> SuiteDef {
    SuiteDef {
        spec: SuiteSpec {
            name: "fake".into(),
            obs_dim: 2,
            act_dim: 1,
            horizon,
            success_hold: hold,
            tasks: vec![
                TaskSpec {
                    name: "a".into(),
                    instruction: "reach one".into(),
                },
                TaskSpec {
                    name: "b".into(),
                    instruction: "reach one again".into(),
                },
            ],
            cameras: Vec::new(),
        },
        kind: "fake".into(),
        worker_tasks: vec!["a".into(), "b".into()],
        reward,
        has_expert: true,
        uses_variations: false,
        fixed_states: 0,
        options: Default::default(),
    }
}

fn ep(task: usize, index: u64) -> EpisodeId {
    EpisodeId {
        task,
        index,
        seed: 1,
    }
}

#[test]
fn every_call_sends_one_frame_per_worker_with_all_its_slots() {
    let fake = Arc::new(Fake::default());
    let s = suite(&fake, RewardMode::Sparse, 1, 100, 3);
    let mut env = s.make_env(&[0, 1, 0, 1, 0, 1]).unwrap();
    for slot in 0..6 {
        env.reset(slot, ep(slot % 2, slot as u64)).unwrap();
    }
    fake.log.lock().unwrap().clear();
    let mut out = [StepOut::default(); 6];
    env.step(&[0, 1, 2, 3, 4, 5], &[0.01; 6], &mut out).unwrap();
    let mut log = std::mem::take(&mut *fake.log.lock().unwrap());
    log.sort();
    // Slot i lives on worker i % 3: two slots each, one STEP frame each.
    assert_eq!(log, vec![(0, 3, 2), (1, 3, 2), (2, 3, 2)]);
    env.step(&[3, 0], &[0.01; 2], &mut out[..2]).unwrap();
    env.expert(&[0, 3, 1], &mut [0.0; 3]).unwrap();
    let log = std::mem::take(&mut *fake.log.lock().unwrap());
    assert_eq!(log[0], (0, 3, 2));
    let mut experts = log[1..].to_vec();
    experts.sort();
    assert_eq!(experts, vec![(0, 4, 2), (1, 4, 1)]);
    drop(env);
    let closes = fake.log.lock().unwrap().iter().filter(|e| e.1 == 5).count();
    assert_eq!(closes, 3, "every worker is closed once");
}

#[test]
fn sparse_reward_on_the_step_the_hold_completes_else_truncation_at_the_horizon() {
    let fake = Arc::new(Fake::default());
    let s = suite(&fake, RewardMode::Sparse, 3, 10, 1);
    let mut env = s.make_env(&[0, 1]).unwrap();
    env.reset(0, ep(0, 0)).unwrap();
    env.reset(1, ep(1, 0)).unwrap();
    let mut o = vec![0.0; 2];
    env.observe(0, &mut o).unwrap();
    let x0 = o[0];
    assert!((0.0..1.0).contains(&x0));
    let mut out = [StepOut::default(); 2];
    // Slot 0: x0 + 0.5 t ≥ 1 from t = k on; a hold of 3 completes at t = k + 2.
    let k = (1..).find(|&t| x0 + 0.5 * t as f32 >= 1.0).unwrap();
    let end = k + 2;
    for t in 1..=end {
        env.step(&[0, 1], &[0.5, -0.5], &mut out).unwrap();
        assert_eq!(out[0].terminated, t == end, "t {t}");
        assert_eq!(out[0].reward, if t == end { 1.0 } else { 0.0 });
    }
    for t in end + 1..=10 {
        env.step(&[1], &[-0.5], &mut out[..1]).unwrap();
        assert_eq!(out[0].truncated, t == 10);
        assert!(!out[0].terminated && out[0].reward == 0.0);
    }
    env.observe(1, &mut o).unwrap();
    assert_eq!(o[1], 1.0, "slot 1 is bound to task 1");
    let e = env.reset(1, ep(0, 3)).unwrap_err();
    assert!(matches!(
        e,
        EnvError::WrongTask {
            slot: 1,
            bound: 1,
            asked: 0,
            ..
        }
    ));
    // The env's own reward passes through in RewardMode::Env.
    let s = suite(&fake, RewardMode::Env, 1, 10, 1);
    let mut env = s.make_env(&[0]).unwrap();
    env.reset(0, ep(0, 0)).unwrap();
    env.step(&[0], &[0.25], &mut out[..1]).unwrap();
    assert!((out[0].reward - f64::from(x0 + 0.25)).abs() < 1e-6);
}

#[test]
fn a_garbled_stream_restarts_the_worker_and_a_wrong_reply_is_an_error() {
    let fake = Arc::new(Fake::default());
    *fake.modes.lock().unwrap() = vec![Mode::Garble, Mode::Good];
    let s = suite(&fake, RewardMode::Sparse, 1, 10, 1);
    let mut env = s.make_env(&[0]).unwrap();
    env.reset(0, ep(0, 0)).unwrap();
    let mut out = [StepOut::default()];
    env.step(&[0], &[0.1], &mut out).unwrap();
    assert!(out[0].failed && out[0].truncated);
    let inc = &env.incidents()[0];
    assert!(inc.cause.contains("did something print"), "{}", inc.cause);
    env.reset(0, ep(0, 1)).unwrap();
    env.step(&[0], &[0.1], &mut out).unwrap();
    assert!(!out[0].done());

    let fake = Arc::new(Fake::default());
    *fake.modes.lock().unwrap() = vec![Mode::WrongSlots];
    let s = suite(&fake, RewardMode::Sparse, 1, 10, 1);
    let mut env = s.make_env(&[0, 0]).unwrap();
    env.reset(0, ep(0, 0)).unwrap();
    env.reset(1, ep(0, 1)).unwrap();
    let e = env
        .step(&[0, 1], &[0.1, 0.1], &mut [StepOut::default(); 2])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("asked for [0, 1]") && e.contains("[1, 0]"),
        "{e}"
    );
}

/// One worker hosting slots 0 (task a) and 1 (task b), whose launches behave as `modes`.
fn dying(modes: Vec<Mode>, max_restarts: usize, healthy_steps: usize) -> (Arc<Fake>, BridgeSuite) {
    let fake = Arc::new(Fake::default());
    *fake.modes.lock().unwrap() = modes;
    let cfg = BridgeConfig {
        workers: 1,
        step_timeout_s: 5.0,
        max_restarts,
        healthy_steps,
        ..BridgeConfig::default()
    };
    let launcher = Arc::new(FakeLauncher(Arc::clone(&fake)));
    let s = BridgeSuite::new(def(RewardMode::Sparse, 1, 100), cfg, launcher).unwrap();
    (fake, s)
}

/// Steps slots 0 and 1 `calls` times with zero actions (no success, far from the horizon),
/// resetting each episode that ended. Returns the outputs and the error that stopped it.
fn run(env: &mut dyn VecEnv, calls: usize) -> (Vec<StepOut>, Option<EnvError>) {
    let mut outs = Vec::new();
    let mut next = 0;
    let mut over = [true; 2];
    for _ in 0..calls {
        for (slot, &ended) in over.iter().enumerate() {
            if ended {
                env.reset(slot, ep(slot, next)).unwrap();
                next += 1;
            }
        }
        let mut out = [StepOut::default(); 2];
        let r = env.step(&[0, 1], &[0.0; 2], &mut out);
        outs.extend(out);
        if let Err(e) = r {
            return (outs, Some(e));
        }
        over = [out[0].done(), out[1].done()];
    }
    (outs, None)
}

fn only_failures_end_episodes(outs: &[StepOut]) {
    for o in outs {
        assert!(!o.terminated && o.reward == 0.0, "{o:?}");
        assert_eq!(o.done(), o.failed, "{o:?}");
        assert!(!o.failed || o.truncated, "{o:?}");
    }
}

#[test]
fn a_worker_dying_on_every_step_is_given_up_on_after_max_restarts() {
    let (fake, s) = dying(vec![Mode::DieAfter(0); 10], 2, 100);
    let mut env = s.make_env(&[0, 1]).unwrap();
    // Each call kills the worker (a successful reset in between does not count as healthy).
    let (outs, e) = run(&mut env, 10);
    assert_eq!(outs.len(), 6, "gave up on the third death");
    assert!(outs.iter().all(|o| o.failed), "{outs:?}");
    only_failures_end_episodes(&outs);
    let e = e.expect("the env gives up");
    assert!(
        matches!(
            e,
            EnvError::WorkerGaveUp {
                worker: 0,
                restarts: 2,
                ..
            }
        ),
        "{e}"
    );
    let text = e.to_string();
    for part in [
        "worker 0 keeps dying",
        "worker died (its stdout closed) during step",
        "hosts slots 0, 1 (tasks a, b)",
        "without completing 100 steps",
    ] {
        assert!(text.contains(part), "{part:?} not in {text}");
    }
    assert_eq!(fake.launches.load(Ordering::SeqCst), 3);
    let restarts: Vec<usize> = env.incidents().iter().map(|i| i.restart).collect();
    assert_eq!(restarts, vec![1, 2]);
}

#[test]
fn a_worker_dying_after_healthy_steps_is_restarted_for_as_long_as_the_run_lasts() {
    // healthy_steps 3, max_restarts 1: every launch answers 3 steps, then dies on the 4th.
    let (fake, s) = dying(vec![Mode::DieAfter(3); 20], 1, 3);
    let mut env = s.make_env(&[0, 1]).unwrap();
    let (outs, e) = run(&mut env, 32);
    assert!(e.is_none(), "{e:?}");
    only_failures_end_episodes(&outs);
    let failed: Vec<usize> = (0..32).filter(|&c| outs[2 * c].failed).collect();
    assert_eq!(failed, vec![3, 7, 11, 15, 19, 23, 27, 31]);
    assert!(failed.iter().all(|&c| outs[2 * c + 1].failed));
    assert_eq!(fake.launches.load(Ordering::SeqCst), 9);
    assert!(env.incidents().iter().all(|i| i.restart == 1));

    // One step short of healthy: the restart count stands, and the second death is the end.
    let (fake, s) = dying(vec![Mode::DieAfter(2); 20], 1, 3);
    let mut env = s.make_env(&[0, 1]).unwrap();
    let (outs, e) = run(&mut env, 32);
    assert!(
        matches!(e, Some(EnvError::WorkerGaveUp { restarts: 1, .. })),
        "{e:?}"
    );
    assert_eq!(outs.len(), 12);
    only_failures_end_episodes(&outs);
    assert_eq!(fake.launches.load(Ordering::SeqCst), 2);

    let e = BridgeSuite::new(
        def(RewardMode::Sparse, 1, 100),
        BridgeConfig {
            healthy_steps: 0,
            ..BridgeConfig::default()
        },
        Arc::new(FakeLauncher(Arc::new(Fake::default()))),
    )
    .unwrap_err();
    assert!(e.to_string().contains("suite.bridge.healthy_steps"), "{e}");
}

#[test]
fn a_step_the_worker_reports_failed_ends_that_episode_unsuccessfully_with_its_reason() {
    let fake = Arc::new(Fake::default());
    *fake.modes.lock().unwrap() = vec![Mode::FailOnStep(1)];
    let s = suite(&fake, RewardMode::Env, 1, 100, 1);
    let mut env = s.make_env(&[0, 1]).unwrap();
    env.reset(0, ep(0, 4)).unwrap();
    env.reset(1, ep(1, 2)).unwrap();
    let mut out = [StepOut::default(); 2];
    env.step(&[0, 1], &[0.1, 0.1], &mut out).unwrap();
    assert!(!out[0].done() && !out[1].done());
    // Slot 0's success bit comes with the failed one: a terminal non-success, never a success,
    // and not a fault of the run (`failed` is for dead workers).
    env.step(&[0, 1], &[2.0, 0.1], &mut out).unwrap();
    assert_eq!(
        out[0],
        StepOut {
            reward: 0.0,
            terminated: false,
            truncated: true,
            failed: false,
            env_terminal: true,
        }
    );
    assert!(!out[1].done() && !out[1].failed, "the other slot goes on");
    assert_eq!(
        env.failures(),
        [envs::bridge::Failure {
            slot: 0,
            worker: 0,
            episode: ep(0, 4),
            reason: Some("the fake's sim diverged".into()),
        }]
    );
    assert!(env.incidents().is_empty(), "the worker did not die");
    // The ended episode takes no step; a new one runs on the same worker.
    assert!(env.step(&[0], &[0.1], &mut out[..1]).is_err());
    env.reset(0, ep(0, 5)).unwrap();
    env.step(&[0, 1], &[0.1, 0.1], &mut out).unwrap();
    assert!(!out[0].failed && !out[1].failed);
    assert_eq!(fake.launches.load(Ordering::SeqCst), 1);
}

#[test]
fn camera_frames_cross_the_bridge_as_raw_bytes_and_a_short_frame_is_refused() {
    let fake = Arc::new(Fake::default());
    let cams = vec![
        CameraSpec {
            name: "agentview".into(),
            height: 4,
            width: 5,
        },
        CameraSpec {
            name: "wrist".into(),
            height: 2,
            width: 3,
        },
    ];
    let mut d = def(RewardMode::Sparse, 1, 100);
    d.spec.cameras = cams.clone();
    let cfg = BridgeConfig {
        workers: 2,
        step_timeout_s: 5.0,
        ..BridgeConfig::default()
    };
    let s = BridgeSuite::new(
        d.clone(),
        cfg.clone(),
        Arc::new(FakeLauncher(Arc::clone(&fake))),
    )
    .unwrap();
    let mut env = s.make_env(&[0, 1, 0]).unwrap();
    assert_eq!(env.spec().image_bytes(), (4 * 5 + 2 * 3) * 3);
    let mut img = vec![0u8; env.spec().image_bytes()];
    for slot in 0..3 {
        env.reset(slot, ep(slot % 2, slot as u64)).unwrap();
        let mut o = [0.0f32; 2];
        env.observe(slot, &mut o).unwrap();
        env.observe_images(slot, &mut img).unwrap();
        assert_eq!(img, fake_frames(&cams, o[0]), "slot {slot} after reset");
    }
    let mut out = [StepOut::default(); 3];
    env.step(&[2, 0, 1], &[0.25, 0.5, 0.125], &mut out).unwrap();
    for slot in 0..3 {
        let mut o = [0.0f32; 2];
        env.observe(slot, &mut o).unwrap();
        env.observe_images(slot, &mut img).unwrap();
        assert_eq!(img, fake_frames(&cams, o[0]), "slot {slot} after a step");
    }
    // The buffer must be exactly the spec's size.
    let e = env
        .observe_images(0, &mut img[1..])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("camera frame buffer has length 77, expected 78"),
        "{e}"
    );

    // A worker that sends one byte too few is an error naming the slot and the cameras.
    let fake = Arc::new(Fake::default());
    *fake.modes.lock().unwrap() = vec![Mode::ShortFrames];
    let s = BridgeSuite::new(d, cfg, Arc::new(FakeLauncher(Arc::clone(&fake)))).unwrap();
    let mut env = s.make_env(&[0]).unwrap();
    env.reset(0, ep(0, 0)).unwrap();
    let e = env
        .step(&[0], &[0.1], &mut out[..1])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("camera frames of 77 bytes, expected 78 (agentview 4x5, wrist 2x3)"),
        "{e}"
    );
}

#[test]
fn a_worker_offering_other_cameras_than_the_suite_is_refused_at_start() {
    // The fake echoes the requested cameras; a suite whose spec lists none but asks the
    // worker for some cannot exist, so check the other direction: the spec wants cameras,
    // the worker (told nothing) offers none.
    let fake = Arc::new(Fake::default());
    let mut d = def(RewardMode::Sparse, 1, 100);
    d.spec.cameras = vec![CameraSpec {
        name: "agentview".into(),
        height: 8,
        width: 8,
    }];
    let launcher = Arc::new(NoCameras(FakeLauncher(Arc::clone(&fake))));
    let s = BridgeSuite::new(d, BridgeConfig::default(), launcher).unwrap();
    let e = s.make_env(&[0]).unwrap_err().to_string();
    assert!(
        e.contains("point offers cameras none, the suite fake expects agentview 8x8"),
        "{e}"
    );
}

/// A launcher whose workers never hear which cameras the suite wants.
struct NoCameras(FakeLauncher);

impl Launcher for NoCameras {
    fn launch(&self, index: usize) -> Result<Launched, String> {
        let mut l = self.0.launch(index)?;
        l.stdin = Box::new(StripCameras(l.stdin));
        Ok(l)
    }
    fn describe(&self) -> String {
        self.0.describe()
    }
}

/// Rewrites a HELLO frame without its cameras on the way to the worker.
struct StripCameras(Box<dyn Write + Send>);

impl Write for StripCameras {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        if b.len() > 4 {
            if let Ok(Request::Hello(mut h)) = Request::decode(&b[4..]) {
                h.cameras.clear();
                self.0.write_all(&frame(&Request::Hello(h).encode()))?;
                return Ok(b.len());
            }
        }
        self.0.write(b)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0.flush()
    }
}
