//! `flowgate bench --size tiny`: every phase runs and prints its row (what CI keeps working); with
//! the PyTorch reference's venv present (scripts/setup-torch.sh, not installed by CI) the same
//! invocation also runs the reference, and its numbers must agree with flowgate's (parity).

mod common;

use std::path::PathBuf;

use common::{flowgate, ok, text};

const TINY: &[&str] = &[
    "bench",
    "--size",
    "tiny",
    "--threads",
    "1",
    "--reps",
    "1",
    "--sample-calls",
    "2",
];

/// The shortest fp32-only bench at `threads` threads, flowgate's side alone.
fn quick_fp32(threads: &str) -> [&str; 15] {
    [
        "bench",
        "--size",
        "tiny",
        "--threads",
        threads,
        "--reps",
        "1",
        "--sample-calls",
        "1",
        "--train-iterations",
        "0",
        "--precision",
        "fp32",
        "--python",
        "none",
    ]
}

fn torch_python() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv-torch/bin/python");
    p.exists().then_some(p)
}

#[test]
fn tiny_bench_times_every_phase_and_says_when_the_reference_is_absent() {
    let d = tempfile::tempdir().unwrap();
    let mut args = TINY.to_vec();
    args.extend([
        "--python",
        "none",
        "--train-iterations",
        "1",
        "--json",
        "bench.json",
    ]);
    let out = ok(&flowgate(d.path(), &args));
    for row in [
        "update fp32",
        "update bf16-inplace",
        "update fp32-master",
        "sample, batch 8",
        "iteration compute",
        "training iteration",
        "NO PYTORCH REFERENCE",
        "PyTorch reference: NOT RUN",
    ] {
        assert!(out.contains(row), "missing {row:?} in\n{out}");
    }
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.path().join("bench.json")).unwrap()).unwrap();
    let run = &v["runs"][0];
    assert_eq!(run["threads"], 1);
    for p in ["fp32", "bf16-inplace", "fp32-master"] {
        let t = run["update_seconds"][p][0].as_f64().unwrap();
        assert!(t > 0.0 && t.is_finite(), "{p}: {t}");
    }
    assert!(run["training"]["iteration"][0].as_f64().unwrap() > 0.0);
    assert!(run["update_gflop"].as_f64().unwrap() > 0.0);
    // A bad flag value is refused by name before any work.
    let bad = flowgate(
        d.path(),
        &["bench", "--precision", "fp16", "--python", "none"],
    );
    assert!(!bad.status.success());
    assert!(text(&bad).contains("--precision"), "{}", text(&bad));
}

#[test]
fn threads_2_update_anomaly_flowgate_runs_with_passive_openmp_waiting() {
    // Issue 14: with libgomp spinning at barriers, a threads=2 update under CPU contention took
    // 16–52 s instead of 5. The binary re-executes itself with OMP_WAIT_POLICY=PASSIVE unless
    // the caller chose a policy, which it keeps.
    let d = tempfile::tempdir().unwrap();
    let args = quick_fp32("2");
    let run = |policy: Option<&str>| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_flowgate"));
        c.args(args)
            .current_dir(d.path())
            .env_remove("OMP_WAIT_POLICY")
            .env_remove("GOMP_SPINCOUNT");
        if let Some(p) = policy {
            c.env("OMP_WAIT_POLICY", p);
        }
        ok(&c.output().unwrap())
    };
    let out = run(None);
    assert!(out.contains("OMP_WAIT_POLICY=PASSIVE"), "{out}");
    assert!(run(Some("ACTIVE")).contains("OMP_WAIT_POLICY=ACTIVE"));
}

#[test]
fn the_binary_answers_mkls_vendor_check() {
    // MKL gives non-Intel processors its AVX2 path; the binary answers its vendor check itself
    // (policy::cpu), which only works if the symbol is exported from the executable.
    let d = tempfile::tempdir().unwrap();
    let args = quick_fp32("1");
    let run = |stock: bool| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_flowgate"));
        c.args(args).current_dir(d.path());
        if stock {
            c.env(policy::cpu::ENV, "stock");
        } else {
            c.env_remove(policy::cpu::ENV);
        }
        ok(&c.output().unwrap())
    };
    let ours = run(false);
    let stock = run(true);
    let (intel, avx512) = (policy::cpu::is_intel(), policy::cpu::has_avx512());
    for (out, want) in [
        (&ours, policy::cpu::rule(intel, avx512, false)),
        (&stock, intel),
    ] {
        let line = out
            .lines()
            .find(|l| l.starts_with("MKL dispatch:"))
            .unwrap_or_default();
        assert!(!line.contains("does not answer"), "{line}");
        let kernels =
            line.contains("own kernels for this Intel") || line.contains("AVX-512 kernels");
        assert_eq!(kernels, want, "{line}");
    }
}

#[test]
fn tiny_bench_against_the_pytorch_reference_agrees_on_the_numbers() {
    let Some(py) = torch_python() else {
        eprintln!(
            "SKIPPED tiny_bench_against_the_pytorch_reference: no .venv-torch (scripts/setup-torch.sh; \
             not installed in CI); the flowgate half is tested above"
        );
        return;
    };
    let d = tempfile::tempdir().unwrap();
    let mut args = TINY.to_vec();
    let py = py.display().to_string();
    args.extend([
        "--python",
        &py,
        "--compile",
        "none",
        "--train-iterations",
        "0",
    ]);
    let out = ok(&flowgate(d.path(), &args));
    for line in [
        "parity: update replay log-density",
        "parity: update replay value",
        "parity: sampler chain",
        "parity: sampler log-density",
        "FLOPs per update",
    ] {
        assert!(out.contains(line), "missing {line:?} in\n{out}");
    }
}
