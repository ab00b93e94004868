//! Camera frames through the bridge: 14 slots × 2 cameras × 128×128 RGB of a gymnasium env
//! (`FlowgateImages-v0` of the tests' envs: a point whose frames are written afresh every
//! step), stepped through the bridge with every slot's frames read into one batch buffer after
//! each step (what a pixel policy does), against the same env stepped in-process in Python
//! with the same actions (the worker script's `bench` mode, same interpreter, same process
//! tree), and against the same env without cameras through the bridge. Prints slot-steps/s,
//! the frame bytes delivered per second, and the ratios. Needs a Python with gymnasium and
//! numpy: `$FLOWGATE_BENCH_PYTHON`, else `.venv-metaworld`, else `.venv-libero`.
//! `cargo bench -p envs --bench bridge_images [-- SIZE]`.

use std::path::PathBuf;
use std::time::Instant;

use envs::bridge::{script, BridgeConfig, BridgeSuite};
use envs::{EpisodeId, StepOut, Suite};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SLOTS: usize = 14;
const ENV: &str = "flowgate_test_envs:FlowgateImages-v0";

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("FLOWGATE_BENCH_PYTHON").filter(|p| !p.is_empty()) {
        return PathBuf::from(p);
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    for venv in [".venv-metaworld", ".venv-libero"] {
        let p = root.join(venv).join("bin/python");
        if p.exists() {
            return p;
        }
    }
    panic!("bridge_images needs a Python with gymnasium: set FLOWGATE_BENCH_PYTHON or run scripts/setup-metaworld.sh");
}

fn envs_dir() -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .display()
        .to_string()
}

fn kwargs(size: usize, cameras: usize) -> serde_json::Map<String, serde_json::Value> {
    let mut m = serde_json::Map::new();
    m.insert("size".into(), size.into());
    m.insert("cameras".into(), cameras.into());
    m
}

fn suite(size: usize, cameras: usize, workers: usize) -> BridgeSuite {
    BridgeSuite::gym(
        &[ENV.to_string()],
        BridgeConfig {
            python: python().display().to_string(),
            workers,
            env_kwargs: kwargs(size, cameras),
            python_path: vec![envs_dir()],
            ..BridgeConfig::default()
        },
    )
    .expect("image env suite")
}

/// Slot-steps per second through the bridge, frames read into a batch after every step.
fn bridge(suite: &BridgeSuite, acts: &[f32], steps: usize) -> f64 {
    let spec = suite.spec().clone();
    let mut env = suite.make(&[0; SLOTS]).expect("make");
    let per = spec.image_bytes();
    let mut batch = vec![0u8; SLOTS * per];
    let slots: Vec<usize> = (0..SLOTS).collect();
    let mut out = vec![StepOut::default(); SLOTS];
    let mut index = 0u64;
    let mut spent = 0.0;
    for t in 0..steps {
        if t % spec.horizon == 0 {
            for s in 0..SLOTS {
                let e = EpisodeId {
                    task: 0,
                    index,
                    seed: 1,
                };
                env.reset(s, e).expect("reset");
                index += 1;
            }
        }
        let t0 = Instant::now();
        env.step(&slots, &acts[t * SLOTS..(t + 1) * SLOTS], &mut out)
            .expect("step");
        if per > 0 {
            for (s, chunk) in batch.chunks_exact_mut(per).enumerate() {
                env.observe_images(s, chunk).expect("frames");
            }
        }
        spent += t0.elapsed().as_secs_f64();
        std::hint::black_box(&batch);
    }
    (steps * SLOTS) as f64 / spent
}

fn in_process(size: usize, horizon: usize, acts: &[f32], steps: usize) -> f64 {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("actions.f32");
    let bytes: Vec<u8> = acts.iter().flat_map(|a| a.to_le_bytes()).collect();
    std::fs::write(&path, bytes).expect("write actions");
    let out = std::process::Command::new(python())
        .arg(script::installed_path().expect("script"))
        .args([
            "bench",
            "gym",
            ENV,
            &vec!["0"; SLOTS].join(","),
            &horizon.to_string(),
            &path.display().to_string(),
            &steps.to_string(),
            &serde_json::Value::Object(kwargs(size, 2)).to_string(),
            &envs_dir(),
        ])
        .env("OMP_NUM_THREADS", "1")
        .output()
        .expect("run the in-process baseline");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("bench JSON");
    v["steps_per_s"].as_f64().expect("steps_per_s")
}

fn main() {
    let size: usize = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with('-'))
        .map(|a| a.parse().expect("SIZE must be a whole number"))
        .unwrap_or(128);
    let steps = 600;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let acts: Vec<f32> = (0..steps * SLOTS)
        .map(|_| rng.random_range(-1.0..=1.0))
        .collect();
    let frame_bytes = 2 * size * size * 3;
    let mb = |r: f64| r * frame_bytes as f64 / 1e6;
    let horizon = suite(size, 2, 1).spec().horizon;
    let base = in_process(size, horizon, &acts, steps);
    println!("{SLOTS} slots x 2 cameras x {size}x{size} RGB ({frame_bytes} bytes per slot-step)");
    println!(
        "  in-process Python, 1 process:        {base:>8.0} slot-steps/s  {:>7.1} MB/s of frames",
        mb(base)
    );
    for workers in [1, 2] {
        let r = bridge(&suite(size, 2, workers), &acts, steps);
        let plain = bridge(&suite(size, 0, workers), &acts, steps);
        println!(
            "  bridge, {workers} worker(s), frames read:    {r:>8.0} slot-steps/s  {:>7.1} MB/s = {:.2}x in-process; state only: {plain:.0} slot-steps/s",
            mb(r),
            r / base
        );
    }
}
