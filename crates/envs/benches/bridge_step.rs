//! Bridge throughput against the same envs stepped in-process in Python: 10 slots (MT10: one
//! per task; Pendulum-v1: ten copies), the same uniform-random actions (written to a file the
//! in-process baseline reads), resets at the horizon outside the timing. The baseline is the
//! worker script's `bench` mode run under the same interpreter in the same process tree, so
//! the ratio is the bridge's cost over the simulator's own. Needs the Meta-World venv
//! (`scripts/setup-metaworld.sh` or `FLOWGATE_METAWORLD_PYTHON`).
//! `cargo bench -p envs --bench bridge_step`.

use std::path::PathBuf;
use std::time::Instant;

use envs::bridge::{script, BridgeConfig, BridgeSuite};
use envs::{EpisodeId, StepOut, Suite};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SLOTS: usize = 10;

fn python() -> PathBuf {
    let p = std::env::var_os("FLOWGATE_METAWORLD_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv-metaworld/bin/python")
        });
    assert!(
        p.exists(),
        "bridge bench needs {} (run scripts/setup-metaworld.sh)",
        p.display()
    );
    p
}

fn bridge(suite: &BridgeSuite, tasks: &[usize], acts: &[f32], steps: usize) -> f64 {
    let ad = suite.spec().act_dim;
    let horizon = suite.spec().horizon;
    let mut env = suite.make(tasks).expect("make");
    let slots: Vec<usize> = (0..SLOTS).collect();
    let mut out = vec![StepOut::default(); SLOTS];
    let mut count = 0usize;
    let mut index = 0u64;
    let mut spent = 0.0;
    for t in 0..steps {
        if t % horizon == 0 {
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
            index += 1;
        }
        let row = &acts[t * SLOTS * ad..(t + 1) * SLOTS * ad];
        let t0 = Instant::now();
        env.step(&slots, row, &mut out).expect("step");
        spent += t0.elapsed().as_secs_f64();
        count += SLOTS;
    }
    count as f64 / spent
}

fn in_process(
    kind: &str,
    names: &[&str],
    tasks: &[usize],
    horizon: usize,
    acts: &[f32],
    steps: usize,
) -> f64 {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("actions.f32");
    let bytes: Vec<u8> = acts.iter().flat_map(|a| a.to_le_bytes()).collect();
    std::fs::write(&path, bytes).expect("write actions");
    let out = std::process::Command::new(python())
        .arg(script::installed_path().expect("script"))
        .args([
            "bench",
            kind,
            &names.join(","),
            &tasks
                .iter()
                .map(|t| t.to_string())
                .collect::<Vec<_>>()
                .join(","),
            &horizon.to_string(),
            &path.display().to_string(),
            &steps.to_string(),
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

fn run(
    label: &str,
    suite_for: &dyn Fn(usize) -> BridgeSuite,
    kind: &str,
    names: &[&str],
    tasks: &[usize],
    steps: usize,
) {
    let probe = suite_for(1);
    let ad = probe.spec().act_dim;
    let horizon = probe.spec().horizon;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let acts: Vec<f32> = (0..steps * SLOTS * ad)
        .map(|_| rng.random_range(-1.0..=1.0))
        .collect();
    let base = in_process(kind, names, tasks, horizon, &acts, steps);
    println!("{label}: in-process Python, 1 process: {base:.0} env steps/s");
    for workers in [1, 2] {
        let r = bridge(&suite_for(workers), tasks, &acts, steps);
        println!(
            "{label}: bridge, {workers} worker(s): {r:.0} env steps/s = {:.2}x in-process",
            r / base
        );
    }
}

fn main() {
    let py = python().display().to_string();
    let cfg = |workers| BridgeConfig {
        python: py.clone(),
        workers,
        ..BridgeConfig::default()
    };
    let mt10: Vec<&str> = envs::bridge::metaworld::TASKS.iter().map(|t| t.1).collect();
    let tasks: Vec<usize> = (0..SLOTS).collect();
    run(
        "metaworld-mt10, 10 slots",
        &|w| BridgeSuite::metaworld_mt10(cfg(w)).expect("mt10"),
        "metaworld",
        &mt10,
        &tasks,
        600,
    );
    run(
        "gym:Pendulum-v1, 10 slots",
        &|w| BridgeSuite::gym(&["Pendulum-v1".into()], cfg(w)).expect("pendulum"),
        "gym",
        &["Pendulum-v1"],
        &[0; SLOTS],
        2000,
    );
}
