//! Success of the scripted experts of `robomimic-can` and the kitchen suites through the
//! bridge, state only: episodes 0..N (identity (0, e, seed 0)), one slot, the suite's rule; the
//! executed action optionally noised with Gaussian noise of std NOISE, clamped to [-1, 1] (what
//! `flowgate pretrain` does with `bc.expert_noise`). For the kitchen it also counts each
//! subtask's completions, read from the observation as the env judges them (the subtask's
//! object joints within 0.3 of the goal block's, D4RL's `BONUS_THRESH`). Needs
//! `.venv-robotics` (`scripts/setup-robotics.sh`) or `FLOWGATE_ROBOTICS_PYTHON`.
//! `cargo run -p envs --release --example robotics_experts -- SUITE [EPISODES] [NOISE]`

use envs::bridge::robotics::{CAN_SUITE, KITCHEN};
use envs::bridge::{BridgeConfig, BridgeSuite};
use envs::{EpisodeId, StepOut, Suite, VecEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Indices of each kitchen subtask's object joints in D4RL's 60-float observation (the goal
/// block holds the same joints 30 floats later).
const SUBTASK_JOINTS: [(&str, std::ops::Range<usize>); 5] = [
    ("bottom burner", 11..13),
    ("light switch", 17..19),
    ("slide cabinet", 19..20),
    ("microwave", 22..23),
    ("kettle", 23..30),
];
const BONUS_THRESH: f32 = 0.3;

fn done_subtask(obs: &[f32], joints: &std::ops::Range<usize>) -> bool {
    let d: f32 = joints.clone().map(|i| (obs[i] - obs[30 + i]).powi(2)).sum();
    d.sqrt() < BONUS_THRESH
}

type Subtask = (&'static str, std::ops::Range<usize>);

fn main() {
    let mut args = std::env::args().skip(1);
    let name = args.next().unwrap_or_else(|| CAN_SUITE.into());
    let episodes: u64 = args
        .next()
        .map(|a| a.parse().expect("EPISODES must be a whole number"))
        .unwrap_or(10);
    let noise: f32 = args
        .next()
        .map(|a| a.parse().expect("NOISE must be a number"))
        .unwrap_or(0.0);
    let suite = open_suite(&name);
    let subtasks = subtasks_of(&name);
    let mut env = suite.make(&[0]).expect("workers");
    let start = std::time::Instant::now();
    let (mut wins, mut lengths) = (0u64, Vec::new());
    let mut counts = vec![0u64; subtasks.len()];
    for e in 0..episodes {
        let (ok, steps, fired) = run_episode(env.as_mut(), e, noise, &subtasks);
        if ok {
            wins += 1;
            lengths.push(steps);
        }
        for (c, f) in counts.iter_mut().zip(&fired) {
            *c += *f as u64;
        }
        let names: Vec<&str> = subtasks
            .iter()
            .zip(&fired)
            .filter(|(_, f)| **f)
            .map(|(s, _)| s.0)
            .collect();
        eprintln!(
            "episode {e}: {} after {steps} steps {names:?} ({:.0} s)",
            if ok { "success" } else { "FAIL" },
            start.elapsed().as_secs_f64()
        );
    }
    let mean = lengths.iter().sum::<usize>() as f64 / lengths.len().max(1) as f64;
    println!(
        "{name} scripted expert, episodes 0..{episodes} (seed 0), action noise {noise}, state only"
    );
    println!("  success {wins}/{episodes} (mean length of successes {mean:.0} steps)");
    for ((s, _), c) in subtasks.iter().zip(&counts) {
        println!("  {s:<14} {c}/{episodes}");
    }
}

/// `robomimic-can` or a kitchen suite, one worker on `.venv-robotics`'s interpreter.
fn open_suite(name: &str) -> BridgeSuite {
    let python = std::env::var("FLOWGATE_ROBOTICS_PYTHON").unwrap_or_else(|_| {
        format!(
            "{}/../../.venv-robotics/bin/python",
            env!("CARGO_MANIFEST_DIR")
        )
    });
    let cfg = BridgeConfig {
        python,
        workers: 1,
        start_timeout_s: 600.0,
        ..BridgeConfig::default()
    };
    if name == CAN_SUITE {
        BridgeSuite::robomimic_can(cfg).expect("suite")
    } else {
        BridgeSuite::kitchen(name, cfg)
            .unwrap_or_else(|| panic!("{name}: not robomimic-can or a kitchen suite"))
            .expect("suite")
    }
}

/// The kitchen suite's subtasks and their joints (none for robomimic-can).
fn subtasks_of(name: &str) -> Vec<Subtask> {
    KITCHEN
        .iter()
        .find(|k| k.0 == name)
        .map(|k| {
            k.1.split(',')
                .map(|t| {
                    SUBTASK_JOINTS
                        .iter()
                        .find(|j| j.0 == t)
                        .expect("known")
                        .clone()
                })
                .collect()
        })
        .unwrap_or_default()
}

/// Episode `e` on slot 0 with the noised expert: (success, steps, which subtasks were done at
/// some step).
fn run_episode(
    env: &mut dyn VecEnv,
    e: u64,
    noise: f32,
    subtasks: &[Subtask],
) -> (bool, usize, Vec<bool>) {
    let spec = env.spec();
    let (od, ad) = (spec.obs_dim, spec.act_dim);
    let normal = Normal::new(0.0f32, 1.0).expect("unit normal");
    let (mut a, mut o, mut out) = (vec![0f32; ad], vec![0f32; od], [StepOut::default()]);
    env.reset(
        0,
        EpisodeId {
            task: 0,
            index: e,
            seed: 0,
        },
    )
    .expect("reset");
    let mut rng = ChaCha8Rng::seed_from_u64(0xE4 + e);
    let mut fired = vec![false; subtasks.len()];
    let mut steps = 0usize;
    while !out[0].done() || steps == 0 {
        env.expert(&[0], &mut a).expect("expert");
        for v in a.iter_mut() {
            *v = (*v + noise * normal.sample(&mut rng)).clamp(-1.0, 1.0);
        }
        env.step(&[0], &a, &mut out).expect("step");
        env.observe(0, &mut o).expect("observe");
        for (f, (_, joints)) in fired.iter_mut().zip(subtasks) {
            *f |= done_subtask(&o, joints);
        }
        steps += 1;
    }
    (out[0].terminated && !out[0].failed, steps, fired)
}
