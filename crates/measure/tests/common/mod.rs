//! Builders for scan records and run directories used by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use measure::scan::{
    EpisodeOutcome, Instrument, Protocol, ScanKind, ScanRecord, TaskOutcome, SCAN_FORMAT,
};

pub fn instrument(id: &str) -> Instrument {
    Instrument {
        id: id.into(),
        host: "test".into(),
        device: "cpu".into(),
        cpu: "test".into(),
        threads: 1,
        block_rows: 14,
        intra_op_threads: 1,
        build: "test".into(),
        precision: "fp32".into(),
    }
}

/// A scan record with per-task (name, successes, episodes), per-episode outcomes filled in.
#[allow(clippy::too_many_arguments)]
pub fn record(
    run: &str,
    arm: &str,
    seed: u64,
    iteration: u64,
    kind: ScanKind,
    inst: &str,
    episodes_per_task: usize,
    tasks: &[(&str, usize, usize)],
) -> ScanRecord {
    ScanRecord {
        format: SCAN_FORMAT.into(),
        kind,
        run: run.into(),
        arm: arm.into(),
        seed,
        iteration,
        suite: "test".into(),
        protocol: Protocol {
            episodes_per_task,
            horizon: 100,
            sigma_eval: 0.25,
            scan_seed: 7,
            noise_seed: 11 + iteration,
        },
        instrument: instrument(inst),
        weights_sha256: String::new(),
        seconds: 0.0,
        tasks: tasks
            .iter()
            .enumerate()
            .map(|(i, &(name, k, n))| TaskOutcome {
                task: i,
                name: name.into(),
                instruction: format!("do {name}"),
                successes: k,
                episodes: n,
                outcomes: (0..n)
                    .map(|e| EpisodeOutcome {
                        episode: e as u64,
                        success: e < k,
                        steps: 10,
                        episode_return: Some(if e < k { 1.0 } else { 0.0 }),
                        failed: false,
                        final_obs_digest: String::new(),
                    })
                    .collect(),
            })
            .collect(),
    }
}

pub fn write_record(dir: &Path, rec: &ScanRecord) -> PathBuf {
    let scans = dir.join("scans");
    std::fs::create_dir_all(&scans).unwrap();
    let name = match rec.kind {
        ScanKind::Repeat => format!(
            "iter_{:06}_repeat_{}.json",
            rec.iteration, rec.protocol.noise_seed
        ),
        _ => format!("iter_{:06}.json", rec.iteration),
    };
    let p = scans.join(name);
    std::fs::write(&p, serde_json::to_string_pretty(rec).unwrap()).unwrap();
    p
}

/// A run directory with canonical scans at 20, 40, ... given per-task successes per scan
/// (30 episodes each), and optionally its own iteration-0 tare.
pub fn run_dir(
    root: &Path,
    run: &str,
    arm: &str,
    seed: u64,
    names: &[&str],
    tare: Option<&[usize]>,
    scans: &[Vec<usize>],
) -> PathBuf {
    let dir = root.join(run);
    if let Some(t) = tare {
        let tasks: Vec<(&str, usize, usize)> =
            names.iter().zip(t).map(|(n, &k)| (*n, k, 30)).collect();
        write_record(
            &dir,
            &record(
                run,
                arm,
                seed,
                0,
                ScanKind::Canonical,
                "campaign",
                30,
                &tasks,
            ),
        );
    }
    for (i, ks) in scans.iter().enumerate() {
        let tasks: Vec<(&str, usize, usize)> =
            names.iter().zip(ks).map(|(n, &k)| (*n, k, 30)).collect();
        let it = 20 * (i as u64 + 1);
        write_record(
            &dir,
            &record(
                run,
                arm,
                seed,
                it,
                ScanKind::Canonical,
                "campaign",
                30,
                &tasks,
            ),
        );
    }
    dir
}

/// The pretrained weights' directory: one tare-kind scan at iteration 0.
pub fn pretrained_dir(root: &Path, names: &[&str], tare: &[usize], inst: &str) -> PathBuf {
    let dir = root.join("pretrained");
    let tasks: Vec<(&str, usize, usize)> =
        names.iter().zip(tare).map(|(n, &k)| (*n, k, 30)).collect();
    write_record(
        &dir,
        &record("pretrained", "bc", 0, 0, ScanKind::Tare, inst, 30, &tasks),
    );
    dir
}
