//! Full-size SmolVLA, flowgate vs LeRobot's eager PyTorch, in one invocation at one thread
//! count: `sample_actions` (one 512² camera, 48 tokens, 10 steps) in fp32 and bf16, and one
//! update geometry of 14 samples (the prefix once with gradients, 10 expert steps, backward).
//! Prints seconds per call (median of the repetitions), the ratio, the achieved fraction of the
//! matmul peak measured in the same process, and the chunks' max abs difference.
//!
//! Needs `.venv-lerobot` (scripts/setup-lerobot.sh). The full-size random-weight LeRobot
//! directory (1.8 GB) is made once under target/smolvla-bench/ by make_fixture.py.
//! Environment: SMOLVLA_BENCH_THREADS (1), SMOLVLA_BENCH_REPS (3), SMOLVLA_BENCH_SAMPLE and
//! SMOLVLA_BENCH_UPDATE (1 = run those cases, the default), SMOLVLA_BENCH_DIR.
//!
//! Run: `cargo bench -p smolvla --bench sample_actions`

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal, Uniform};
use smolvla::flops::sample_flops;
use smolvla::flow::{sample_ode, step_time};
use smolvla::model::PrefixInputs;
use smolvla::pipeline::Loaded;
use tch::{Device, Kind, Tensor};

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn randn(rng: &mut ChaCha8Rng, shape: &[i64]) -> Tensor {
    let n: i64 = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_slice(&v).view(shape)
}

/// Inputs of batch `b`: one preprocessed 512² image, 48 valid tokens, a state, the noise.
fn inputs(b: i64, vocab: i64, seed: u64) -> Vec<(String, Tensor)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let u = Uniform::new(-1.0f32, 1.0).expect("range");
    let img: Vec<f32> = (0..b * 3 * 512 * 512).map(|_| u.sample(&mut rng)).collect();
    let tok = Uniform::new(0i64, vocab).expect("range");
    let ids: Vec<i64> = (0..b * 48).map(|_| tok.sample(&mut rng)).collect();
    vec![
        (
            "image".into(),
            Tensor::from_slice(&img).view([b, 3, 512, 512]),
        ),
        (
            "image_mask".into(),
            Tensor::ones([b], (Kind::Uint8, Device::Cpu)),
        ),
        ("lang_tokens".into(), Tensor::from_slice(&ids).view([b, 48])),
        (
            "lang_masks".into(),
            Tensor::ones([b, 48], (Kind::Uint8, Device::Cpu)),
        ),
        ("state".into(), randn(&mut rng, &[b, 32])),
        ("noise".into(), randn(&mut rng, &[b, 50, 32])),
    ]
}

fn prefix_inputs(x: &[(String, Tensor)]) -> PrefixInputs {
    let g = |k: &str| {
        x.iter()
            .find(|(n, _)| n == k)
            .expect("input")
            .1
            .shallow_clone()
    };
    PrefixInputs {
        images: vec![g("image")],
        image_masks: vec![g("image_mask").to_kind(Kind::Bool)],
        lang_tokens: g("lang_tokens"),
        lang_masks: g("lang_masks").to_kind(Kind::Bool),
        state: g("state"),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Best-of-5 seconds of an n×n×n matmul → FLOP/s.
fn matmul_peak(kind: Kind) -> f64 {
    let n = 2048;
    let a = Tensor::ones([n, n], (kind, Device::Cpu)) * 0.5;
    let b = Tensor::ones([n, n], (kind, Device::Cpu)) * 0.25;
    let _ = a.matmul(&b);
    let best = (0..5)
        .map(|_| {
            let t = Instant::now();
            let _ = a.matmul(&b);
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min);
    2.0 * (n as f64).powi(3) / best
}

/// One update's geometry through the cache: prefix with gradients, K steps, one backward.
fn rust_update(l: &Loaded, inp: &PrefixInputs, noise: &Tensor) -> Tensor {
    let m = &l.model;
    for (_, v) in l.vs.variables() {
        let mut g = v.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
    let cache = m.encode_prefix(inp).expect("prefix");
    let k = m.cfg.num_steps;
    let b = noise.size()[0];
    let mut x = noise.shallow_clone();
    let mut losses = Vec::new();
    let mut last = None;
    for i in 0..k {
        let t = Tensor::full([b], step_time(i, k), (Kind::Float, Device::Cpu));
        let v = m.velocity(&x, &t, &cache).expect("velocity").v;
        losses.push(v.square().mean(Kind::Float));
        x = (&x - v.detach() / k as f64).detach();
        last = Some(v.detach());
    }
    Tensor::stack(&losses, 0).sum(Kind::Float).backward();
    last.expect("steps")
}

fn python(
    dir: &Path,
    inp: &Path,
    out: &Path,
    threads: usize,
    reps: usize,
    dtype: &str,
    mode: &str,
) -> (Vec<f64>, Tensor) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let status = Command::new(root.join(".venv-lerobot/bin/python"))
        .arg(root.join("scripts/lerobot/bench.py"))
        .args([
            "--dir",
            &dir.display().to_string(),
            "--inputs",
            &inp.display().to_string(),
        ])
        .args([
            "--out",
            &out.display().to_string(),
            "--threads",
            &threads.to_string(),
        ])
        .args([
            "--reps",
            &reps.to_string(),
            "--dtype",
            dtype,
            "--mode",
            mode,
        ])
        .stderr(std::process::Stdio::null())
        .status()
        .expect("run bench.py");
    assert!(status.success(), "bench.py failed");
    let (named, meta) =
        policy::weights::deserialize(&std::fs::read(out).expect("out"), "py").expect("read");
    let secs: Vec<f64> = serde_json::from_str(&meta["seconds"]).expect("seconds");
    (secs, named[0].1.shallow_clone())
}

fn main() {
    let threads = env("SMOLVLA_BENCH_THREADS", 1);
    let reps = env("SMOLVLA_BENCH_REPS", 3);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let py = root.join(".venv-lerobot/bin/python");
    if !py.exists() {
        eprintln!("sample_actions bench: needs .venv-lerobot (run scripts/setup-lerobot.sh)");
        std::process::exit(2);
    }
    let dir = std::env::var_os("SMOLVLA_BENCH_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("target/smolvla-bench/default"));
    if !dir.join("lerobot/model.safetensors").exists() {
        eprintln!(
            "making the full-size random-weight LeRobot directory in {}",
            dir.display()
        );
        let s = Command::new(&py)
            .arg(root.join("scripts/lerobot/make_fixture.py"))
            .args(["--variant", "default", "--weights-only", "--out"])
            .arg(&dir)
            .status()
            .expect("make_fixture.py");
        assert!(s.success());
    }
    let lr = dir.join("lerobot");
    tch::set_num_threads(threads as i32);
    let load = uptime();
    println!("SmolVLA full size, {threads} thread(s), load before: {load}");
    println!(
        "{:<22} {:>10} {:>10} {:>8} {:>10} {:>10} {:>10}",
        "case", "flowgate s", "lerobot s", "speedup", "ours %pk", "theirs %pk", "max|Δ|"
    );
    let tmp = std::env::temp_dir().join(format!("smolvla-bench-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).expect("tmp");
    let mut cases: Vec<(&str, Kind, i64, &str)> = Vec::new();
    if env("SMOLVLA_BENCH_SAMPLE", 1) == 1 {
        cases.push(("sample_actions fp32", Kind::Float, 1, "sample"));
        cases.push(("sample_actions bf16", Kind::BFloat16, 1, "sample"));
    }
    if env("SMOLVLA_BENCH_UPDATE", 1) == 1 {
        cases.push(("update×14 fp32", Kind::Float, 14, "update"));
    }
    for (name, kind, b, mode) in cases {
        let l = Loaded::from_dir(&lr, Device::Cpu, kind).expect("load");
        let x = inputs(b, l.processors.cfg.vlm.text_config.vocab_size as i64, 7);
        let inp_file = tmp.join(format!("in_{b}.safetensors"));
        std::fs::write(
            &inp_file,
            policy::weights::serialize(&x, &Default::default()).expect("ser"),
        )
        .expect("write");
        let inp = prefix_inputs(&x);
        let noise = x
            .iter()
            .find(|(n, _)| n == "noise")
            .expect("noise")
            .1
            .shallow_clone();
        let mut ours = Vec::new();
        let mut chunk = None;
        for _ in 0..=reps {
            let t = Instant::now();
            let out = if mode == "sample" {
                tch::no_grad(|| {
                    let cache = l.model.encode_prefix(&inp).expect("prefix");
                    sample_ode(&l.model, &cache, &noise, l.model.cfg.num_steps)
                        .expect("sample")
                        .actions()
                })
            } else {
                rust_update(&l, &inp, &noise)
            };
            ours.push(t.elapsed().as_secs_f64());
            chunk = Some(out);
        }
        drop(l);
        let dtype = if kind == Kind::Float { "fp32" } else { "bf16" };
        let (theirs, their_chunk) = python(
            &lr,
            &inp_file,
            &tmp.join("out.safetensors"),
            threads,
            reps,
            dtype,
            mode,
        );
        let (o, t) = (median(ours[1..].to_vec()), median(theirs));
        let cfg = smolvla::SmolVlaConfig { ..read_cfg(&lr) };
        let flops = sample_flops(&cfg, 1, 48) * b as f64 * if mode == "update" { 3.0 } else { 1.0 };
        let peak = matmul_peak(kind);
        let diff = (chunk.expect("ran").to_kind(Kind::Double) - their_chunk.to_kind(Kind::Double))
            .abs()
            .max()
            .double_value(&[]);
        println!(
            "{name:<22} {o:>10.3} {t:>10.3} {:>7.2}× {:>9.1}% {:>9.1}% {diff:>10.2e}",
            t / o,
            100.0 * flops / o / peak,
            100.0 * flops / t / peak
        );
    }
    println!(
        "matmul peak (2048³, this process): fp32 {:.0} GFLOP/s, bf16 {:.0} GFLOP/s; load after: {}",
        matmul_peak(Kind::Float) / 1e9,
        matmul_peak(Kind::BFloat16) / 1e9,
        uptime()
    );
    println!("update FLOPs counted as 3× the forward (forward + backward); %pk = matmul FLOPs / time / peak");
    let _ = std::fs::remove_dir_all(&tmp);
}

fn read_cfg(dir: &Path) -> smolvla::SmolVlaConfig {
    smolvla::checkpoint::read_config(dir).expect("config").0
}

fn uptime() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}
