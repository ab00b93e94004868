//! Env steps per second on one core: the in-process locomotion suites against gymnasium's own
//! Python envs stepped in process, in one run, with the ratio.
//!
//! Both sides step one env with the same controls (uniform-random actions in [-1, 1] mapped
//! onto the actuators; our env writes them to a file the Python baseline reads) and reset on
//! termination or truncation outside the timing, each with its own reset draws. The rounds
//! alternate ours and gymnasium's so a loaded machine slows both alike; the medians are
//! printed, with the load average. The baseline also times the bare simulator calls from
//! Python on the same controls (`mj_step` x frame_skip, `mj_rnePostConstraint`): their share
//! of a gymnasium step is the part no implementation can remove, so the ratio of any
//! implementation on the same library is at most about 1 / share.
//! Needs `.venv-mujoco` (scripts/setup-mujoco.sh) or `FLOWGATE_MUJOCO_PYTHON`.
//! `cargo bench -p envs --bench mujoco_step` (`-- Hopper-v5` for one env).

#[path = "../tests/common/mod.rs"]
mod common;

use std::path::PathBuf;
use std::time::Instant;

use envs::mujoco::{Locomotion, MujocoConfig, MujocoSuite};
use envs::{EpisodeId, StepOut, Suite, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const ROUNDS: usize = 3;

/// Our env over the actions `acts` ([steps][act_dim]); returns steps/s and the controls it
/// applied (f64, row-major).
fn ours(suite: &MujocoSuite, acts: &[f32], steps: usize) -> (f64, Vec<f64>) {
    let d = suite.spec().act_dim;
    let mut env = suite.make_env(&[0]).expect("make");
    let mut out = [StepOut::default()];
    let mut ctrls = Vec::with_capacity(steps * d);
    let mut index = 0;
    env.reset(
        0,
        EpisodeId {
            task: 0,
            index,
            seed: 1,
        },
    )
    .expect("reset");
    let mut spent = 0.0;
    for t in 0..steps {
        let t0 = Instant::now();
        env.step(&[0], &acts[t * d..(t + 1) * d], &mut out)
            .expect("step");
        spent += t0.elapsed().as_secs_f64();
        ctrls.extend_from_slice(env.ctrl(0).expect("ctrl"));
        if out[0].done() {
            index += 1;
            env.reset(
                0,
                EpisodeId {
                    task: 0,
                    index,
                    seed: 1,
                },
            )
            .expect("reset");
        }
    }
    (steps as f64 / spent, ctrls)
}

fn gymnasium(id: &str, ctrls: &[f64], steps: usize) -> (f64, f64) {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("ctrls.f64");
    let bytes: Vec<u8> = ctrls.iter().flat_map(|a| a.to_le_bytes()).collect();
    std::fs::write(&path, bytes).expect("write controls");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("benches/gym_mujoco_bench.py");
    let out = std::process::Command::new(common::mujoco_python())
        .arg(script)
        .args([id, &path.display().to_string(), &steps.to_string()])
        // MuJoCo's Python bindings append warnings to MUJOCO_LOG.TXT in the working directory.
        .current_dir(dir.path())
        .env("OMP_NUM_THREADS", "1")
        .output()
        .expect("run the gymnasium baseline");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("baseline JSON");
    (
        v["steps_per_s"].as_f64().expect("steps_per_s"),
        v["physics_steps_per_s"]
            .as_f64()
            .expect("physics_steps_per_s"),
    )
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn main() {
    let only: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    println!("load average before: {}", load());
    println!(
        "{:<15} {:>7} {:>10} {:>12} {:>7} {:>17} {:>16}",
        "env", "steps", "ours/s", "gymnasium/s", "ratio", "sim calls only/s", "sim share of gym"
    );
    for task in Locomotion::ALL {
        if !only.is_empty() && !only.iter().any(|o| o == task.id()) {
            continue;
        }
        let suite = MujocoSuite::new(task, &MujocoConfig::default()).expect("suite");
        let steps = match task {
            Locomotion::Humanoid | Locomotion::Ant => 3000,
            _ => 10000,
        };
        let d = suite.spec().act_dim;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let acts: Vec<f32> = (0..steps * d)
            .map(|_| rng.random_range(-1.0..=1.0))
            .collect();
        let (mut a, mut g, mut p) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..ROUNDS {
            let (rate, ctrls) = ours(&suite, &acts, steps);
            a.push(rate);
            let (rate, physics) = gymnasium(task.id(), &ctrls, steps);
            g.push(rate);
            p.push(physics);
        }
        let (a, g, p) = (median(a), median(g), median(p));
        println!(
            "{:<15} {steps:>7} {a:>10.0} {g:>12.0} {:>6.2}x {p:>17.0} {:>15.0}%",
            task.id(),
            a / g,
            100.0 * g / p
        );
    }
    println!("load average after: {}", load());
}
