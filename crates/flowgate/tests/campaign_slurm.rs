//! `flowgate campaign --executor slurm` against a REAL Slurm (start one on this machine with
//! `bash scripts/ci-slurm.sh`): a tiny campaign is submitted as job arrays (pretrain, runs, repeat
//! scans), every run finishes, and a second invocation submits nothing.
//!
//! Where `sinfo` does not answer the test FAILS, unless `FLOWGATE_SKIP_SLURM=1` is set.

mod common;

use std::process::Command;

use common::{flowgate, ok};

fn slurm_answers() -> bool {
    Command::new("sinfo")
        .args(["-h", "-o", "%T"])
        .output()
        .map(|o| o.status.success() && !o.stdout.is_empty())
        .unwrap_or(false)
}

// Long: one Slurm campaign run, its job-array scripts inspected, then run again to show nothing is
// resubmitted; the second invocation asserts on the state the first left.
#[test]
fn slurm_executor_runs_a_campaign_as_job_arrays_and_resubmits_nothing() {
    if !slurm_answers() {
        if std::env::var("FLOWGATE_SKIP_SLURM").as_deref() == Ok("1") {
            eprintln!("skipped: sinfo does not answer and FLOWGATE_SKIP_SLURM=1");
            return;
        }
        panic!(
            "sinfo does not answer: start a single-node Slurm with `bash scripts/ci-slurm.sh` \
             (or set FLOWGATE_SKIP_SLURM=1 to skip this test)"
        );
    }
    // One machine: slurmd runs the jobs here, so a temporary directory is shared with them.
    let d = tempfile::tempdir().unwrap();
    let root = d.path();
    std::fs::write(
        root.join("tiny.toml"),
        r#"name = "slurmtiny"
output = "out"
iterations = 2
scan_every = 1
seeds = [1, 2]

[base]
set = ["bc.demos_per_task=2", "bc.epochs=1", "bc.batch_size=128", "scan.episodes_per_task=1",
  "scan.envs=8", "scan.threads=1", "rollout.slots_per_task=1", "rollout.steps=4",
  "rollout.accumulation=1", "ppo.micro_batch=20", "policy.hidden=64", "policy.depth=2",
  "policy.prefix_dim=32", "policy.value_hidden=[64, 32]"]

[pretrained]
make = true

[[arms]]
name = "F"
set = ["arm.kind=F"]

[repeats]
noise_seeds = [11]

[executor]
kind = "local"

[executor.slurm]
time = "00:20:00"
cpus_per_task = 1
mem = "1G"
poll_seconds = 1
"#,
    )
    .unwrap();
    let t = ok(&flowgate(
        root,
        &["campaign", "tiny.toml", "--executor", "slurm"],
    ));
    assert!(
        t.contains("slurm: submitted 2 jobs of phase runs as array job"),
        "{t}"
    );
    assert!(t.contains("campaign: 2/2 runs finished (0 already, 2 started, 0 resumed); 3 repeat scans taken; pretrained made"), "{t}");
    for run in ["F_s1", "F_s2"] {
        let r = root.join("out/runs").join(run);
        assert!(
            r.join("ckpt/iter_000002/manifest.json").is_file(),
            "{run}: {t}"
        );
        assert!(
            r.join("scans/iter_000002_repeat_11.json").is_file(),
            "{run}"
        );
    }
    // One array for the runs, its script mapping indices to runs.
    let script = std::fs::read_to_string(root.join("out/slurm/runs.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=0-1"), "{script}");
    assert!(script.contains("#SBATCH --cpus-per-task=1") && script.contains("#SBATCH --mem=1G"));
    assert!(
        script.contains("0) # F_s1") && script.contains("1) # F_s2"),
        "{script}"
    );
    let sub = std::fs::read_to_string(root.join("out/slurm/runs.submitted.json")).unwrap();
    assert!(root.join("out/report/report.md").is_file());

    let t = ok(&flowgate(
        root,
        &["campaign", "tiny.toml", "--executor", "slurm"],
    ));
    assert!(
        !t.contains("slurm: submitted"),
        "a second invocation submitted: {t}"
    );
    assert!(t.contains("2/2 runs finished (2 already, 0 started, 0 resumed); 0 repeat scans taken; pretrained reused"), "{t}");
    assert_eq!(
        std::fs::read_to_string(root.join("out/slurm/runs.submitted.json")).unwrap(),
        sub
    );
}
