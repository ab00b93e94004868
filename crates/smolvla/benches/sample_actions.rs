//! Full-size SmolVLA, flowgate vs LeRobot's eager PyTorch, in one invocation at one thread
//! count: `sample_actions` (one 512² camera, 48 tokens, 10 steps) in fp32 and bf16, and one
//! PPO update of 14 samples through the whole chain: stored Flow-SDE chains replayed under the
//! current weights (the prefix once with gradients where parameters train, the 10 steps'
//! velocities, the per-step Gaussian log-densities), the clipped surrogate, one backward.
//! Prints seconds per call (median of the repetitions), the ratio, the achieved fraction of the
//! matmul peak measured in the same process, and the chunks' max abs difference.
//!
//! Needs `.venv-lerobot` (scripts/setup-lerobot.sh). The full-size random-weight LeRobot
//! directory (1.8 GB) is made once under target/smolvla-bench/ by make_fixture.py.
//! Environment: SMOLVLA_BENCH_THREADS (1), SMOLVLA_BENCH_REPS (3), SMOLVLA_BENCH_SAMPLE and
//! SMOLVLA_BENCH_UPDATE (1 = run those cases, the default), SMOLVLA_BENCH_DIR (the sample
//! cases' directory), SMOLVLA_BENCH_UPDATE_VARIANT (`small`, the default: full widths, 4 text and
//! 4 expert layers, 2 SigLIP layers, 256² images — or `default`, the full 450M model).
//!
//! Run: `cargo bench -p smolvla --bench sample_actions`

// MKL's AVX-512 kernels on AMD processors, as in the `flowgate` binary (policy::cpu).
policy::mkl_dispatch!();

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use policy::sde::{Grid, StepTable};
use policy::{Observation, Sigma};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal, Uniform};
use smolvla::flops::sample_flops;
use smolvla::flow::sample_ode;
use smolvla::model::PrefixInputs;
use smolvla::pipeline::Loaded;
use smolvla::{VlaPolicy, VlaPolicyConfig};
use tch::{nn::VarStore, Device, Kind, Tensor};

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

/// Inputs of batch `b`: one preprocessed `side`² image, 48 valid tokens, a state, the noise.
fn inputs(b: i64, vocab: i64, seed: u64, side: i64) -> Vec<(String, Tensor)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let u = Uniform::new(-1.0f32, 1.0).expect("range");
    let img: Vec<f32> = (0..b * 3 * side * side)
        .map(|_| u.sample(&mut rng))
        .collect();
    let tok = Uniform::new(0i64, vocab).expect("range");
    let ids: Vec<i64> = (0..b * 48).map(|_| tok.sample(&mut rng)).collect();
    vec![
        (
            "image".into(),
            Tensor::from_slice(&img).view([b, 3, side, side]),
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

fn get(x: &[(String, Tensor)], k: &str) -> Tensor {
    x.iter()
        .find(|(n, _)| n == k)
        .unwrap_or_else(|| panic!("no input {k}"))
        .1
        .shallow_clone()
}

/// The PPO case's policy (LeRobot's trainable surface, no adapters, so that both sides train
/// the same tensors) and its inputs: the observation, 14 chains sampled at σ = 0.2, their step
/// coefficients and advantages, written for bench.py beside the sample case's inputs.
fn ppo_setup(
    dir: &Path,
    b: i64,
    kind: Kind,
) -> (VlaPolicy, VarStore, Observation, Vec<(String, Tensor)>) {
    let mut vs = VarStore::new(Device::Cpu);
    vs.set_kind(kind); // bf16: the bf16-inplace / fp32-master regimes' forward
    let m_cfg = smolvla::checkpoint::read_config(dir).expect("config").0;
    let cfg = VlaPolicyConfig {
        lora_rank: 0,
        exec_steps: m_cfg.chunk_size,
        block_rows: b as usize,
        ..Default::default()
    };
    let mut p = VlaPolicy::from_dir(&vs, dir, &cfg, 1).expect("policy");
    p.normalizer = None; // the state below is already normalised, as bench.py takes it
    let side = m_cfg.image_hw().0 as i64;
    let mut x = inputs(b, m_cfg.vlm.text_config.vocab_size as i64, 7, side);
    let img01 = (get(&x, "image") + 1.0) / 2.0;
    let obs = Observation {
        state: get(&x, "state"),
        instr: None,
        images: vec![img01.shallow_clone()],
        image_masks: vec![get(&x, "image_mask").to_kind(Kind::Bool)],
        tokens: Some((
            get(&x, "lang_tokens"),
            get(&x, "lang_masks").to_kind(Kind::Bool),
        )),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let noise = randn(&mut rng, &p.chain_shape(b));
    let sigma = Tensor::full([b], 0.2, (Kind::Float, Device::Cpu));
    let s = p
        .sample(&obs, &Sigma::PerRow(sigma.shallow_clone()), &noise, None)
        .expect("sample");
    let co = StepTable::of_grid(Grid::new(m_cfg.num_steps)).coefficients(&s.sigma);
    // LeRobot's model gets the image as VlaPolicy::prepare makes it (x·2 − 1).
    x.retain(|(n, _)| n != "image");
    x.push(("image".into(), img01 * 2.0 - 1.0));
    x.push(("chain".into(), s.chain));
    x.push(("alpha".into(), co.alpha));
    x.push(("beta".into(), co.beta));
    x.push(("std".into(), co.std));
    x.push(("sigma".into(), sigma));
    x.push(("adv".into(), randn(&mut rng, &[b])));
    let slice = [p.cfg.exec_steps as i64, p.cfg.act_dim as i64];
    x.push(("exec_steps".into(), Tensor::from_slice(&slice[..1])));
    x.push(("act_dim".into(), Tensor::from_slice(&slice[1..])));
    (p, vs, obs, x)
}

/// One PPO update of the stored chains: replay (`VlaPolicy::evaluate`), r = exp(log π − log
/// π_old) with π_old this forward (the first epoch), the clipped surrogate, one backward.
fn rust_ppo(p: &VlaPolicy, vs: &VarStore, obs: &Observation, x: &[(String, Tensor)]) -> Tensor {
    for (_, v) in vs.variables() {
        let mut g = v.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
    let (chain, sigma, adv) = (get(x, "chain"), get(x, "sigma"), get(x, "adv"));
    let e = p
        .evaluate(obs, &chain, &Sigma::PerRow(sigma.shallow_clone()), None)
        .expect("evaluate");
    let ratio = (&e.logprob - e.logprob.detach()).exp();
    let loss = -(&ratio * &adv)
        .minimum(&(ratio.clamp(0.8, 1.2) * &adv))
        .mean(Kind::Float);
    loss.backward();
    e.logprob.detach()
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
    policy::cpu::keep_freed_memory();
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
    let sample_cases = env("SMOLVLA_BENCH_SAMPLE", 1) == 1;
    if sample_cases {
        make_dir(&py, &root, "default", &dir);
    }
    let lr = dir.join("lerobot");
    tch::set_num_threads(threads as i32);
    let load = uptime();
    println!("SmolVLA (sample: full size; update: SMOLVLA_BENCH_UPDATE_VARIANT), {threads} thread(s), load before: {load}");
    println!(
        "{:<22} {:>10} {:>10} {:>8} {:>10} {:>10} {:>10}",
        "case", "flowgate s", "lerobot s", "speedup", "ours %pk", "theirs %pk", "max|Δ|"
    );
    let tmp = std::env::temp_dir().join(format!("smolvla-bench-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).expect("tmp");
    let mut cases: Vec<(&str, Kind, i64, &str)> = Vec::new();
    if sample_cases {
        cases.push(("sample_actions fp32", Kind::Float, 1, "sample"));
        cases.push(("sample_actions bf16", Kind::BFloat16, 1, "sample"));
    }
    for (name, kind, b, mode) in cases {
        let l = Loaded::from_dir(&lr, Device::Cpu, kind).expect("load");
        let x = inputs(
            b,
            l.processors.cfg.vlm.text_config.vocab_size as i64,
            7,
            512,
        );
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
            let out = tch::no_grad(|| {
                let cache = l.model.encode_prefix(&inp).expect("prefix");
                sample_ode(&l.model, &cache, &noise, l.model.cfg.num_steps)
                    .expect("sample")
                    .actions()
            });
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
        let flops = sample_flops(&cfg, 1, 48) * b as f64;
        row(
            name,
            o,
            t,
            flops / matmul_peak(kind),
            &chunk.expect("ran"),
            &their_chunk,
        );
    }
    if env("SMOLVLA_BENCH_UPDATE", 1) == 1 {
        let variant = std::env::var("SMOLVLA_BENCH_UPDATE_VARIANT").unwrap_or("small".into());
        let udir = root.join("target/smolvla-bench").join(&variant);
        make_dir(&py, &root, &variant, &udir);
        let lr = udir.join("lerobot");
        for (kind, dtype) in [(Kind::Float, "fp32"), (Kind::BFloat16, "bf16")] {
            update_case(&lr, &tmp, &variant, kind, dtype, threads, reps);
        }
    }
    println!(
        "matmul peak (2048³, this process): fp32 {:.0} GFLOP/s, bf16 {:.0} GFLOP/s; load after: {}",
        matmul_peak(Kind::Float) / 1e9,
        matmul_peak(Kind::BFloat16) / 1e9,
        uptime()
    );
    println!("update FLOPs counted as 3× the forward (forward + backward); %pk = matmul FLOPs / time / peak");
    println!(
        "{} (LeRobot runs MKL's own dispatch)",
        policy::cpu::describe()
    );
    let _ = std::fs::remove_dir_all(&tmp);
}

/// One PPO update of 14 samples, ours then LeRobot's, in `kind` (`dtype` for bench.py).
fn update_case(
    lr: &Path,
    tmp: &Path,
    variant: &str,
    kind: Kind,
    dtype: &str,
    threads: usize,
    reps: usize,
) {
    let (p, vs, obs, x) = ppo_setup(lr, 14, kind);
    let inp_file = tmp.join("in_ppo.safetensors");
    let bytes = policy::weights::serialize(&x, &Default::default()).expect("ser");
    std::fs::write(&inp_file, bytes).expect("write");
    let mut ours = Vec::new();
    let mut lp = None;
    for _ in 0..=reps {
        let t = Instant::now();
        lp = Some(rust_ppo(&p, &vs, &obs, &x));
        ours.push(t.elapsed().as_secs_f64());
    }
    drop((p, vs));
    let out = tmp.join("out_ppo.safetensors");
    let (theirs, their_lp) = python(lr, &inp_file, &out, threads, reps, dtype, "update");
    let (o, t) = (median(ours[1..].to_vec()), median(theirs));
    let cfg = read_cfg(lr);
    let side = cfg.image_hw().0;
    let flops = 3.0 * sample_flops(&cfg, 1, 48) * 14.0;
    let name = format!("update×14 {dtype} {variant}");
    let peak = flops / matmul_peak(kind);
    row(&name, o, t, peak, &lp.expect("ran"), &their_lp);
    println!(
        "  ({variant}: {} text / {} expert layers, {side}² image; Δ is of the 14 chains' log π)",
        cfg.vlm_layers(),
        cfg.expert_layers()
    );
}

/// Makes a random-weight LeRobot directory of `variant` under `dir` once.
fn make_dir(py: &Path, root: &Path, variant: &str, dir: &Path) {
    if dir.join("lerobot/model.safetensors").exists() {
        return;
    }
    eprintln!(
        "making the {variant} random-weight LeRobot directory in {}",
        dir.display()
    );
    let s = Command::new(py)
        .arg(root.join("scripts/lerobot/make_fixture.py"))
        .args(["--variant", variant, "--weights-only", "--out"])
        .arg(dir)
        .status()
        .expect("make_fixture.py");
    assert!(s.success());
}

/// One line of the table; `per_peak_s` = the case's FLOPs / the matmul peak (seconds).
fn row(name: &str, ours: f64, theirs: f64, per_peak_s: f64, a: &Tensor, b: &Tensor) {
    let diff = (a.to_kind(Kind::Double) - b.to_kind(Kind::Double))
        .abs()
        .max()
        .double_value(&[]);
    println!(
        "{name:<22} {ours:>10.3} {theirs:>10.3} {:>7.2}× {:>9.1}% {:>9.1}% {diff:>10.2e}",
        theirs / ours,
        100.0 * per_peak_s / ours,
        100.0 * per_peak_s / theirs
    );
}

fn read_cfg(dir: &Path) -> smolvla::SmolVlaConfig {
    smolvla::checkpoint::read_config(dir).expect("config").0
}

fn uptime() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}
