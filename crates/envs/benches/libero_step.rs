//! LIBERO-10 through the bridge, one worker: env creation, a reset (soft, then the settle
//! steps), and env steps per second under uniform-random actions, state only and with both
//! cameras at 128×128 (headless EGL), with the load average printed beside them. Needs
//! `.venv-libero` (`scripts/setup-libero.sh` or `$FLOWGATE_LIBERO_PYTHON`).
//! `cargo bench -p envs --bench libero_step [-- STEPS]`.

use std::time::Instant;

use envs::bridge::libero::LiberoConfig;
use envs::bridge::{BridgeConfig, BridgeSuite};
use envs::{EpisodeId, StepOut, Suite};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|l| l.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn main() {
    let steps: usize = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with('-'))
        .map(|a| a.parse().expect("STEPS must be a whole number"))
        .unwrap_or(100);
    let python = std::env::var("FLOWGATE_LIBERO_PYTHON").unwrap_or_else(|_| {
        format!(
            "{}/../../.venv-libero/bin/python",
            env!("CARGO_MANIFEST_DIR")
        )
    });
    println!(
        "LIBERO-10 task 7 (soup-cheese-basket) through the bridge, 1 worker, {steps} random steps"
    );
    for cameras in [vec![], vec!["agentview".to_string(), "wrist".to_string()]] {
        let suite = BridgeSuite::libero(
            "libero-10",
            BridgeConfig {
                python: python.clone(),
                workers: 1,
                ..BridgeConfig::default()
            },
            &LiberoConfig {
                tasks: vec![7],
                cameras: cameras.clone(),
                ..LiberoConfig::default()
            },
        )
        .expect("suite");
        let t = Instant::now();
        let mut env = suite.make(&[0]).expect("worker");
        let made = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let id = EpisodeId {
            task: 0,
            index: 0,
            seed: 0,
        };
        env.reset(0, id).expect("reset");
        let reset = t.elapsed().as_secs_f64();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut frames = vec![0u8; suite.spec().image_bytes()];
        let mut out = [StepOut::default()];
        let t = Instant::now();
        for _ in 0..steps {
            let a: Vec<f32> = (0..7).map(|_| rng.random_range(-1.0..=1.0)).collect();
            env.step(&[0], &a, &mut out).expect("step");
            env.observe_images(0, &mut frames).expect("frames");
            if out[0].done() {
                env.reset(0, id).expect("reset");
            }
        }
        let rate = steps as f64 / t.elapsed().as_secs_f64();
        println!(
            "  cameras {:<18} env creation {made:5.1} s, reset {reset:5.2} s, {rate:6.1} steps/s  (load {})",
            if cameras.is_empty() {
                "none".to_string()
            } else {
                cameras.join("+") + " 128x128"
            },
            load()
        );
    }
}
