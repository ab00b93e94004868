//! Camera frames of the built-in suite: frames per second per core for each camera at 128×128
//! (target ≥ 20 000), and the env step rate of 14 slots with and without both cameras read
//! after every step, in the same process. Scenes come from random-action episodes drawn
//! before the timing. `cargo bench -p envs --bench render` (`-- SIZE` for another size).

use std::hint::black_box;
use std::time::Instant;

use envs::builtin::camera::{draw, View};
use envs::builtin::{BuiltinConfig, BuiltinSuite, Scene, TASKS};
use envs::{EpisodeId, StepOut, Suite, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TARGET: f64 = 20_000.0;
const SLOTS: usize = 14;

/// 512 scenes from random-action episodes over every task.
fn scenes() -> Vec<Scene> {
    let suite = BuiltinSuite::default();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut out = Vec::new();
    for i in 0..512u64 {
        let task = i as usize % TASKS.len();
        let mut env = suite.make_env(&[task]).expect("task");
        env.reset(
            0,
            EpisodeId {
                task,
                index: i,
                seed: 9,
            },
        )
        .expect("reset");
        let mut o = [StepOut::default()];
        for _ in 0..rng.random_range(0..200) {
            let a = [
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ];
            env.step(&[0], &a, &mut o).expect("step");
            if o[0].done() {
                break;
            }
        }
        out.push(*env.scene(0).expect("reset"));
    }
    out
}

fn frames_per_s(scenes: &[Scene], view: View, size: usize, frames: usize) -> f64 {
    let mut buf = vec![0u8; size * size * 3];
    let t = Instant::now();
    for i in 0..frames {
        draw(&scenes[i % scenes.len()], view, size, size, &mut buf);
        black_box(&buf);
    }
    frames as f64 / t.elapsed().as_secs_f64()
}

/// Slot-steps per second of 14 slots under random actions; with `images`, every slot's two
/// frames are read into one batch buffer after every step (what a pixel policy does).
fn step_rate(size: usize, images: bool, calls: usize) -> f64 {
    let suite = BuiltinSuite::new(BuiltinConfig {
        image_size: [size, size],
        ..BuiltinConfig::default()
    })
    .expect("config");
    let tasks: Vec<usize> = (0..SLOTS).map(|i| i % TASKS.len()).collect();
    let mut env = suite.make(&tasks).expect("tasks");
    let per = env.spec().image_bytes();
    let mut batch = vec![0u8; SLOTS * per];
    let slots: Vec<usize> = (0..SLOTS).collect();
    let mut index = 0u64;
    for (s, &task) in tasks.iter().enumerate() {
        env.reset(
            s,
            EpisodeId {
                task,
                index,
                seed: 1,
            },
        )
        .expect("reset");
    }
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let bank: Vec<f32> = (0..256 * SLOTS * 3)
        .map(|_| rng.random_range(-1.0..=1.0))
        .collect();
    let mut out = vec![StepOut::default(); SLOTS];
    let mut spent = 0.0;
    for c in 0..calls {
        let row = (c % 256) * SLOTS * 3;
        let t = Instant::now();
        env.step(&slots, &bank[row..row + SLOTS * 3], &mut out)
            .expect("step");
        if images {
            for (s, chunk) in batch.chunks_exact_mut(per).enumerate() {
                env.observe_images(s, chunk).expect("frames");
            }
            black_box(&batch);
        }
        spent += t.elapsed().as_secs_f64();
        for s in 0..SLOTS {
            if out[s].done() {
                index += 1;
                let e = EpisodeId {
                    task: tasks[s],
                    index,
                    seed: 1,
                };
                env.reset(s, e).expect("reset");
            }
        }
    }
    (calls * SLOTS) as f64 / spent
}

fn main() {
    let size: usize = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with('-'))
        .map(|a| a.parse().expect("SIZE must be a whole number"))
        .unwrap_or(128);
    let scenes = scenes();
    let n = 40_000;
    // Warm up, then time.
    frames_per_s(&scenes, View::Agent, size, n / 10);
    let agent = frames_per_s(&scenes, View::Agent, size, n);
    let wrist = frames_per_s(&scenes, View::Wrist, size, n);
    println!("builtin camera frames, {size}x{size} RGB, one core");
    for (name, r) in [("agentview", agent), ("wrist", wrist)] {
        println!(
            "  {name:<9}: {r:>9.0} frames/s  ({:.1} µs each, {:.0} MB/s)  ratio to the {TARGET} target: {:.2}",
            1e6 / r,
            r * (size * size * 3) as f64 / 1e6,
            r / TARGET
        );
    }
    let calls = 20_000;
    step_rate(size, true, calls / 10);
    let plain = step_rate(size, false, calls);
    let with = step_rate(size, true, calls / 4);
    println!("env step, {SLOTS} slots, random actions, one core");
    println!("  state only:            {plain:>10.0} slot-steps/s");
    println!(
        "  + both cameras read:   {with:>10.0} slot-steps/s  (rendering costs {:.1}x the step)",
        plain / with - 1.0
    );
}
