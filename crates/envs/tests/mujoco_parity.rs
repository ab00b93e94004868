//! Parity of the in-process locomotion suites with gymnasium's own Python envs: 1000 random
//! steps per env (episodes back to back, each reset from its identity), the same initial states
//! and controls stepped in `gymnasium.make(id)` (`tests/python/gym_mujoco_oracle.py`), and every
//! observation, reward, reward term, termination and truncation compared. Both sides run the
//! same libmujoco 3.17.0 on the same model files and the reward terms follow numpy's summation
//! order, so the trajectories agree to the last bit (largest difference 0 when this was written;
//! the test prints it); the tolerance, 1e-9 (relative above 1), only leaves room for a numpy
//! that sums in another order. Floats cross as JSON, parsed exactly (`float_roundtrip`).
//!
//! Needs `.venv-mujoco` (scripts/setup-mujoco.sh, which the build needs anyway) or
//! `FLOWGATE_MUJOCO_PYTHON`; it fails, never skips, when the interpreter is missing.

mod common;

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

use envs::mujoco::{Locomotion, MujocoConfig, MujocoEnv, MujocoSuite, RewardTerms};
use envs::{EpisodeId, StepOut, Suite, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use serde_json::json;

const STEPS: usize = 1000;
const TOL: f64 = 1e-9;

/// What our env did in one episode.
struct Episode {
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    obs0: Vec<f64>,
    ctrls: Vec<Vec<f64>>,
    steps: Vec<(Vec<f64>, StepOut, RewardTerms)>,
}

fn rollout(task: Locomotion, seed: u64) -> Vec<Episode> {
    let suite = MujocoSuite::new(task, &MujocoConfig::default()).unwrap();
    let mut env: MujocoEnv = suite.make_env(&[0]).unwrap();
    let d = suite.spec().act_dim;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut eps = Vec::new();
    let mut total = 0;
    let mut index = 0;
    while total < STEPS {
        env.reset(
            0,
            EpisodeId {
                task: 0,
                index,
                seed,
            },
        )
        .unwrap();
        index += 1;
        let (q, v) = env.state(0).unwrap();
        let mut ep = Episode {
            qpos: q.to_vec(),
            qvel: v.to_vec(),
            obs0: env.observe_f64(0).unwrap().to_vec(),
            ctrls: Vec::new(),
            steps: Vec::new(),
        };
        loop {
            let a: Vec<f32> = (0..d).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let mut out = [StepOut::default()];
            env.step(&[0], &a, &mut out).unwrap();
            total += 1;
            ep.ctrls.push(env.ctrl(0).unwrap().to_vec());
            let obs = env.observe_f64(0).unwrap().to_vec();
            ep.steps.push((obs, out[0], env.terms(0).unwrap()));
            if out[0].done() || total == STEPS {
                break;
            }
        }
        eps.push(ep);
    }
    eps
}

#[derive(Deserialize)]
struct Reply {
    versions: serde_json::Map<String, serde_json::Value>,
    envs: Vec<EnvReply>,
}

#[derive(Deserialize)]
struct EnvReply {
    id: String,
    episodes: Vec<EpReply>,
}

#[derive(Deserialize)]
struct EpReply {
    obs0: Vec<f64>,
    steps: Vec<StepReply>,
}

#[derive(Deserialize)]
struct StepReply {
    obs: Vec<f64>,
    reward: f64,
    forward: f64,
    ctrl: f64,
    healthy: f64,
    contact: f64,
    terminated: bool,
    truncated: bool,
}

fn oracle(runs: &[(Locomotion, Vec<Episode>)]) -> Reply {
    let req = json!({
        "envs": runs.iter().map(|(t, eps)| json!({
            "id": t.id(),
            "episodes": eps.iter().map(|e| json!({
                "qpos": e.qpos, "qvel": e.qvel, "ctrls": e.ctrls,
            })).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
    });
    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/python/gym_mujoco_oracle.py");
    // MuJoCo's Python bindings append warnings to MUJOCO_LOG.TXT in the working directory.
    let scratch = tempfile::tempdir().expect("tempdir");
    let mut child = Command::new(common::mujoco_python())
        .arg(&script)
        .current_dir(scratch.path())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the gymnasium oracle");
    let text = serde_json::to_vec(&req).unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || stdin.write_all(&text));
    let out = child.wait_with_output().expect("run the gymnasium oracle");
    writer.join().unwrap().unwrap();
    assert!(
        out.status.success(),
        "the oracle failed ({}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the oracle's JSON")
}

/// Largest difference seen, and where.
#[derive(Default)]
struct Worst {
    diff: f64,
    at: String,
}

impl Worst {
    fn check(&mut self, ours: f64, theirs: f64, what: impl Fn() -> String) {
        let diff = (ours - theirs).abs();
        assert!(
            diff <= TOL * theirs.abs().max(1.0),
            "{}: ours {ours:e}, gymnasium {theirs:e} (difference {diff:e})",
            what()
        );
        if diff > self.diff {
            self.diff = diff;
            self.at = what();
        }
    }

    fn vec(&mut self, ours: &[f64], theirs: &[f64], what: impl Fn() -> String) {
        assert_eq!(ours.len(), theirs.len(), "{}: lengths", what());
        for (i, (&a, &b)) in ours.iter().zip(theirs).enumerate() {
            self.check(a, b, || format!("{} [{i}]", what()));
        }
    }
}

fn compare(task: Locomotion, ours: &[Episode], theirs: &EnvReply) -> (Worst, usize, usize) {
    let id = task.id();
    assert_eq!(theirs.id, id);
    assert_eq!(ours.len(), theirs.episodes.len(), "{id}: episodes");
    let mut w = Worst::default();
    let (mut falls, mut limits) = (0, 0);
    for (e, (a, b)) in ours.iter().zip(&theirs.episodes).enumerate() {
        w.vec(&a.obs0, &b.obs0, || format!("{id} episode {e} initial obs"));
        assert_eq!(a.steps.len(), b.steps.len(), "{id} episode {e}: steps");
        for (t, ((obs, out, terms), s)) in a.steps.iter().zip(&b.steps).enumerate() {
            let at = |what: &str| format!("{id} episode {e} step {t} {what}");
            w.vec(obs, &s.obs, || at("obs"));
            w.check(out.reward, s.reward, || at("reward"));
            w.check(terms.total(), s.reward, || at("reward from terms"));
            w.check(terms.forward, s.forward, || at("forward term"));
            w.check(terms.ctrl, s.ctrl, || at("ctrl cost"));
            w.check(terms.healthy, s.healthy, || at("healthy term"));
            w.check(terms.contact, s.contact, || at("contact cost"));
            assert_eq!(out.env_terminal, s.terminated, "{}", at("terminated"));
            let time_limit = out.truncated && !out.env_terminal;
            assert_eq!(
                time_limit,
                s.truncated && !s.terminated,
                "{}",
                at("truncated")
            );
            assert!(!out.terminated && !out.failed, "{}", at("no success"));
            falls += usize::from(s.terminated);
            limits += usize::from(s.truncated);
        }
    }
    (w, falls, limits)
}

#[test]
fn every_locomotion_env_matches_gymnasium_over_1000_random_steps() {
    let runs: Vec<(Locomotion, Vec<Episode>)> = Locomotion::ALL
        .into_iter()
        .map(|t| (t, rollout(t, 7)))
        .collect();
    let reply = oracle(&runs);
    eprintln!("oracle: {:?}", reply.versions);
    assert_eq!(reply.versions["mujoco"], "3.17.0");
    let mut falls_total = 0;
    for ((task, ours), theirs) in runs.iter().zip(&reply.envs) {
        let (w, falls, limits) = compare(*task, ours, theirs);
        eprintln!(
            "{}: {STEPS} steps, {} episodes ({falls} falls, {limits} time limits), largest \
             difference {:e}{}",
            task.id(),
            ours.len(),
            w.diff,
            if w.at.is_empty() {
                String::new()
            } else {
                format!(" at {}", w.at)
            }
        );
        falls_total += falls;
    }
    // The run exercises both ends: random actions topple Hopper and Walker2d.
    assert!(falls_total > 0);
}

#[test]
fn halfcheetah_runs_to_gymnasiums_time_limit() {
    // HalfCheetah never falls, so its 1000 steps are one episode that the time limit ends.
    let eps = rollout(Locomotion::HalfCheetah, 1);
    assert_eq!(eps.len(), 1);
    let last = eps[0].steps.last().unwrap().1;
    assert!(last.truncated && !last.env_terminal);
    assert!(eps[0].steps[..STEPS - 1].iter().all(|s| !s.1.done()));
}
