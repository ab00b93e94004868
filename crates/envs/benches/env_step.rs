//! Env-step throughput of the built-in suite: 14 slots (the paper's 7 tasks × 2, here spread
//! over all 8 tasks), uniform-random actions drawn before timing, finished episodes reset
//! outside the timed region. Prints steps/s, the ratio to the 1e6 steps/s target, and the
//! ratio to a baseline measured in the same process: `observe` of the same slots, the copy any
//! env must do per step anyway. `cargo bench -p envs --bench env_step`.

use std::hint::black_box;
use std::time::Instant;

use envs::builtin::{BuiltinSuite, ACT_DIM, OBS_DIM, TASKS};
use envs::{EpisodeId, StepOut, Suite, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SLOTS: usize = 14;
const TARGET: f64 = 1e6;
const CALLS: usize = 200_000;

fn main() {
    let suite = BuiltinSuite::default();
    let tasks: Vec<usize> = (0..SLOTS).map(|i| i % TASKS.len()).collect();
    let mut env = suite.make(&tasks).expect("valid tasks");
    let slots: Vec<usize> = (0..SLOTS).collect();
    let mut next_index = vec![0u64; SLOTS];
    for (s, &task) in tasks.iter().enumerate() {
        let first = EpisodeId {
            task,
            index: 0,
            seed: 1,
        };
        env.reset(s, first).expect("reset");
    }
    // 4096 action rows cycled: enough variety, and drawing them stays out of the timing.
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let bank: Vec<f32> = (0..4096 * SLOTS * ACT_DIM)
        .map(|_| rng.random_range(-1.0..=1.0))
        .collect();
    let mut out = vec![StepOut::default(); SLOTS];
    let mut obs = vec![0.0f32; OBS_DIM];

    let run = |env: &mut Box<dyn VecEnv>, next_index: &mut [u64], out: &mut [StepOut]| {
        let mut step_time = 0.0f64;
        for c in 0..CALLS {
            let row = (c % 4096) * SLOTS * ACT_DIM;
            let t = Instant::now();
            env.step(&slots, &bank[row..row + SLOTS * ACT_DIM], out)
                .expect("step");
            step_time += t.elapsed().as_secs_f64();
            for s in 0..SLOTS {
                if out[s].done() {
                    next_index[s] += 1;
                    env.reset(
                        s,
                        EpisodeId {
                            task: tasks[s],
                            index: next_index[s],
                            seed: 1,
                        },
                    )
                    .expect("reset");
                }
            }
        }
        step_time
    };
    // Warm up, then time.
    run(&mut env, &mut next_index, &mut out);
    let step_time = run(&mut env, &mut next_index, &mut out);
    let rate = (CALLS * SLOTS) as f64 / step_time;

    let t = Instant::now();
    for _ in 0..CALLS {
        for s in 0..SLOTS {
            env.observe(s, &mut obs).expect("observe");
            black_box(&obs);
        }
    }
    let observe_rate = (CALLS * SLOTS) as f64 / t.elapsed().as_secs_f64();

    println!("builtin env step, {SLOTS} slots, random actions, one core");
    println!(
        "  step:    {:>12.0} slot-steps/s  ({:.1} ns each)",
        rate,
        1e9 / rate
    );
    println!(
        "  observe: {:>12.0} slot-obs/s    ({:.1} ns each, baseline)",
        observe_rate,
        1e9 / observe_rate
    );
    println!("  ratio to the 1e6 steps/s target: {:.2}", rate / TARGET);
    println!("  step cost / observe cost: {:.2}", observe_rate / rate);
}
