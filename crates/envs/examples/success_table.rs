//! Prints the built-in suite's success table: the scripted expert noise-free and with Gaussian
//! action noise (clamped to [-1, 1]), and a uniform-random policy, per task, with mean episode
//! lengths of successes. `cargo run -p envs --release --example success_table [EPISODES]`.

use envs::builtin::{BuiltinSuite, ACT_DIM, TASKS};
use envs::{EpisodeId, StepOut, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

#[derive(Clone, Copy)]
enum Policy {
    Expert(f32),
    Random,
}

/// Success rate and mean length of successful episodes of `policy` on task `task`.
fn rate(suite: &BuiltinSuite, task: usize, episodes: u64, policy: Policy) -> (f64, f64) {
    let mut env = suite.make_env(&[task]).expect("valid task");
    let mut rng = ChaCha8Rng::seed_from_u64(0xD15C0 + task as u64);
    let mut a = [0.0f32; ACT_DIM];
    let mut out = [StepOut::default()];
    let (mut wins, mut len) = (0u64, 0u64);
    for index in 0..episodes {
        env.reset(
            0,
            EpisodeId {
                task,
                index,
                seed: 7,
            },
        )
        .expect("reset");
        loop {
            match policy {
                Policy::Expert(std) => {
                    env.expert(&[0], &mut a).expect("expert");
                    if std > 0.0 {
                        let n = Normal::new(0.0, std).expect("std > 0");
                        for v in a.iter_mut() {
                            *v = (*v + n.sample(&mut rng)).clamp(-1.0, 1.0);
                        }
                    }
                }
                Policy::Random => a.iter_mut().for_each(|v| *v = rng.random_range(-1.0..=1.0)),
            }
            env.step(&[0], &a, &mut out).expect("step");
            if out[0].done() {
                if out[0].terminated {
                    wins += 1;
                    len += env.progress(0).expect("progress").steps as u64;
                }
                break;
            }
        }
    }
    (
        wins as f64 / episodes as f64,
        if wins > 0 {
            len as f64 / wins as f64
        } else {
            f64::NAN
        },
    )
}

fn main() {
    let episodes: u64 = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("EPISODES must be a number"))
        .unwrap_or(200);
    let suite = BuiltinSuite::default();
    let policies = [
        ("expert", Policy::Expert(0.0)),
        ("σ=0.1", Policy::Expert(0.1)),
        ("σ=0.3", Policy::Expert(0.3)),
        ("σ=0.5", Policy::Expert(0.5)),
        ("σ=0.7", Policy::Expert(0.7)),
        ("σ=1.0", Policy::Expert(1.0)),
        ("random", Policy::Random),
    ];
    println!("{episodes} episodes per cell; success rate (mean steps of successes)\n");
    print!("| task |");
    for (name, _) in &policies {
        print!(" {name} |");
    }
    println!("\n|---|{}", "---|".repeat(policies.len()));
    for (k, task) in TASKS.iter().enumerate() {
        print!("| {} |", task.name());
        for &(_, p) in &policies {
            let (r, l) = rate(&suite, k, episodes, p);
            if l.is_nan() {
                print!(" {r:.2} |");
            } else {
                print!(" {r:.2} ({l:.0}) |");
            }
        }
        println!();
    }
}
