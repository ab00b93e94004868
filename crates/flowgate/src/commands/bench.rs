//! `flowgate bench`: flowgate's PPO update, batch-16 sampler and iterations, timed beside a
//! PyTorch reference of the same computations (`crates/train/benches/torch_reference.py`, run
//! under `.venv-torch` from `scripts/setup-torch.sh`) in the same invocation: times, ratios,
//! FLOPs and % of the measured matmul peak, and a parity check that both sides computed the same
//! numbers (docs/benchmarks.md).

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context};
use clap::Args;
use policy::optim::Precision;
use serde_json::{json, Value};
use train::bench::{self, Setup};

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// `paper` (the run defaults: 2336 samples × K = 10, 4 epochs, 512-row micro-batches) or
    /// `tiny` (seconds; what CI runs)
    #[arg(long, default_value = "paper")]
    pub size: String,
    /// Intra-op thread counts, measured one after the other
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    pub threads: Vec<usize>,
    /// Precision regimes of the update
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "fp32,bf16-inplace,fp32-master"
    )]
    pub precision: Vec<String>,
    /// Timed repetitions of each phase, on each side (medians are reported)
    #[arg(long, default_value_t = 3)]
    pub reps: usize,
    /// Sampler calls per repetition
    #[arg(long, default_value_t = 200)]
    pub sample_calls: usize,
    /// Real training iterations (rollout on the built-in suite, arm, update) per thread count;
    /// 0 skips them
    #[arg(long, default_value_t = 3)]
    pub train_iterations: u64,
    /// Python of the reference (default: `.venv-torch/bin/python` here or in a parent
    /// directory); `none` runs flowgate's side only
    #[arg(long)]
    pub python: Option<String>,
    /// Phases the reference also times under torch.compile: `all` (update, sample, iteration),
    /// `sample` (compiling the update takes minutes on a loaded machine) or `none`
    #[arg(long, default_value = "all")]
    pub compile: String,
    /// Keep the files handed to the reference (and the training run) in this directory
    #[arg(long)]
    pub keep: Option<PathBuf>,
    /// Also write every measured number to this JSON file
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// The reference's interpreter, or why there is none.
fn reference_python(arg: &Option<String>) -> Result<PathBuf, String> {
    match arg.as_deref() {
        Some("none") => Err("--python none".into()),
        Some(p) => Ok(PathBuf::from(p)),
        None => std::env::current_dir()
            .ok()
            .and_then(|cwd| {
                cwd.ancestors()
                    .map(|d| d.join(".venv-torch/bin/python"))
                    .find(|p| p.exists())
            })
            .ok_or_else(|| {
                "no .venv-torch/bin/python in this directory or a parent (scripts/setup-torch.sh makes it)".into()
            }),
    }
}

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn median(v: &[f64]) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return f64::NAN;
    }
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if !n.is_multiple_of(2) {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default()
}

/// Runs the reference on the files in `dir`; its JSON, or why it failed.
fn run_reference(python: &Path, dir: &Path) -> anyhow::Result<Value> {
    let script = dir.join("torch_reference.py");
    std::fs::write(&script, bench::TORCH_REFERENCE)
        .with_context(|| format!("writing {}", script.display()))?;
    let out = Command::new(python)
        .arg(&script)
        .arg(dir)
        .env("TORCHINDUCTOR_CACHE_DIR", dir.join("inductor-cache"))
        .output()
        .with_context(|| format!("starting the PyTorch reference with {}", python.display()))?;
    if !out.status.success() {
        bail!(
            "the PyTorch reference ({} {}) failed ({}):\n{}",
            python.display(),
            script.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().last().unwrap_or_default();
    serde_json::from_str(line).with_context(|| format!("reading the reference's output {line:?}"))
}

/// Largest |a − b| and the tolerance `1e-3·(1 + max |a|)` it must stay under.
fn max_dev(a: &[f64], b: &[f64]) -> (f64, f64) {
    let dev = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(
        if a.len() == b.len() {
            0.0
        } else {
            f64::INFINITY
        },
        f64::max,
    );
    let scale = a.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    (dev, 1e-3 * (1.0 + scale))
}

/// Flowgate's numbers on the starting weights against the reference's: the replay of the first
/// micro-batch, one sampler call and the update's per-epoch KL. Errors when they differ by more
/// than rounding: then the two sides did not compute the same thing.
fn parity(s: &Setup, r: &Value, first_kl: &[f64]) -> anyhow::Result<Vec<String>> {
    let ours = bench::parity_values(s)?;
    let p = &r["parity"];
    let checks = [
        (
            "update replay log-density",
            ours.logprob,
            floats(&p["first_micro_batch_logprob"]),
        ),
        (
            "update replay value",
            ours.value,
            floats(&p["first_micro_batch_value"]),
        ),
        ("sampler chain", ours.chain, floats(&p["sample_chain"])),
        (
            "sampler log-density",
            ours.sample_logprob,
            floats(&p["sample_logprob"]),
        ),
    ];
    let mut lines = Vec::new();
    for (what, ours, theirs) in checks {
        let (dev, tol) = max_dev(&ours, &theirs);
        if dev.is_nan() || dev > tol {
            bail!("parity: {what} differs from the PyTorch reference by {dev:.3e} (tolerance {tol:.1e}): the reference does not compute what flowgate computes");
        }
        lines.push(format!(
            "{what}: max |Δ| {dev:.2e} over {} values",
            ours.len()
        ));
    }
    lines.push(format!(
        "approx KL per epoch of the fp32 update: flowgate {:?}, torch {:?}",
        first_kl
            .iter()
            .map(|x| format!("{x:.5}"))
            .collect::<Vec<_>>(),
        floats(&p["update"]["approx_kl_per_epoch"])
            .iter()
            .map(|x| format!("{x:.5}"))
            .collect::<Vec<_>>()
    ));
    Ok(lines)
}

struct Row {
    phase: String,
    ours: f64,
    eager: f64,
    compiled: f64,
    gflop: f64,
    peak: f64,
    unit: (&'static str, f64),
}

fn print_rows(rows: &[Row]) {
    println!(
        "{:<30} {:>11} {:>11} {:>11} {:>10} {:>10} {:>8} {:>8}",
        "phase",
        "flowgate",
        "torch eager",
        "torch comp.",
        "eager/fg",
        "comp./fg",
        "GFLOP",
        "fg %peak"
    );
    for r in rows {
        let t = |x: f64| {
            if x.is_finite() {
                format!("{:.3} {}", x * r.unit.1, r.unit.0)
            } else {
                "—".into()
            }
        };
        let ratio = |x: f64| {
            if x.is_finite() {
                format!("{:.2}×", x / r.ours)
            } else {
                "—".into()
            }
        };
        let pct = if r.gflop.is_finite() && r.peak > 0.0 {
            format!("{:.0} %", 100.0 * r.gflop / r.ours / r.peak)
        } else {
            "—".into()
        };
        let gf = if r.gflop.is_finite() {
            format!("{:.2}", r.gflop)
        } else {
            "—".into()
        };
        println!(
            "{:<30} {:>11} {:>11} {:>11} {:>10} {:>10} {:>8} {:>8}",
            r.phase,
            t(r.ours),
            t(r.eager),
            t(r.compiled),
            ratio(r.eager),
            ratio(r.compiled),
            gf,
            pct
        );
    }
}

/// The arguments' checks, before anything is built; returns the precision regimes.
fn check_args(a: &BenchArgs) -> anyhow::Result<Vec<Precision>> {
    let precisions: Vec<Precision> = a
        .precision
        .iter()
        .map(|p| {
            Precision::parse(p).with_context(|| {
                format!("--precision: unknown regime {p:?} (fp32, bf16-inplace, fp32-master)")
            })
        })
        .collect::<anyhow::Result<_>>()?;
    if a.threads.is_empty() {
        bail!("--threads: needs at least one thread count");
    }
    // The same bounds as the configuration's sizes (docs/training.md, "Limits").
    for &t in &a.threads {
        train::limits::check_flag("--threads", "threads", t as u64)?;
    }
    // 0 is documented as "skip the whole-iteration timing", so only the upper bound applies.
    if a.train_iterations > 0 {
        train::limits::check_flag("--train-iterations", "run.iterations", a.train_iterations)?;
    }
    if !["all", "sample", "none"].contains(&a.compile.as_str()) {
        bail!(
            "--compile: unknown value {:?} (all, sample or none)",
            a.compile
        );
    }
    if a.reps == 0 || a.sample_calls == 0 {
        bail!("--reps and --sample-calls must be at least 1");
    }
    Ok(precisions)
}

pub fn run(a: BenchArgs) -> anyhow::Result<()> {
    let precisions = check_args(&a)?;
    let python = reference_python(&a.python);
    if let Err(why) = &python {
        eprintln!("flowgate bench: NO PYTORCH REFERENCE ({why}); timing flowgate's side only");
    }
    let cfg = bench::config(&a.size)?;
    bench::set_threads(a.threads[0]);
    let setup = bench::setup(&cfg)?;
    let scratch = match &a.keep {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
            None
        }
        None => Some(tempfile_dir()?),
    };
    let root = a
        .keep
        .clone()
        .unwrap_or_else(|| scratch.clone().expect("scratch dir"));
    let b = setup.batch.len() as usize;
    let pc = &setup.policy;
    println!(
        "flowgate bench --size {}: {} samples × K = {}, {} epochs, {}-row micro-batches; sampler batch {}",
        a.size, b, pc.denoise_steps, cfg.ppo.epochs, cfg.ppo.micro_batch, setup.sample[0].size()[0]
    );
    // Both sides run under this process's OpenMP wait policy (the reference inherits it).
    println!(
        "OpenMP wait policy: OMP_WAIT_POLICY={}",
        std::env::var("OMP_WAIT_POLICY").unwrap_or_else(|_| "(unset: libgomp spins)".into())
    );
    // The setup's fp32 sampling has run MKL, so it has asked its vendor question by now.
    let mkl = policy::cpu::describe();
    println!("{mkl} (the reference runs MKL's own dispatch)");
    let mut report = json!({ "size": a.size, "samples": b, "mkl_dispatch": mkl, "runs": [] });
    for &threads in &a.threads {
        let r = bench_threads(
            &a,
            &setup,
            &precisions,
            threads,
            &python,
            &root.join(format!("t{threads}")),
        )?;
        report["runs"].as_array_mut().expect("array").push(r);
    }
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(d) = scratch {
        let _ = std::fs::remove_dir_all(d);
    }
    Ok(())
}

fn tempfile_dir() -> anyhow::Result<PathBuf> {
    let d = std::env::temp_dir().join(format!("flowgate-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
    Ok(d)
}

/// Flowgate's timings at one thread count, over its rounds.
struct Ours {
    update: Vec<Vec<f64>>,
    sample: Vec<f64>,
    iteration: Vec<f64>,
    /// Approximate KL per epoch of the first fp32 update (on the starting weights).
    first_kl: Vec<f64>,
}

impl Ours {
    fn round(&mut self, a: &BenchArgs, s: &Setup, precisions: &[Precision]) -> anyhow::Result<()> {
        for (i, &p) in precisions.iter().enumerate() {
            let (t, st) = bench::time_update(s, p, a.reps)?;
            if p == Precision::Fp32 && self.first_kl.is_empty() {
                self.first_kl = st.approx_kl_per_epoch.clone();
            }
            self.update[i].extend(t);
        }
        let calls = a.sample_calls;
        self.sample
            .extend(bench::time_sample(s, Precision::Fp32, calls, a.reps)?);
        self.iteration.extend(bench::time_iteration_compute(s, 1)?);
        Ok(())
    }
}

/// The table: flowgate's medians beside the reference's, FLOPs and % of the matmul peak.
fn table(
    s: &Setup,
    precisions: &[Precision],
    o: &Ours,
    r: Option<&Value>,
    peaks: [f64; 2],
) -> Vec<Row> {
    let tref = |path: &[&str]| -> f64 {
        let mut v = r.cloned().unwrap_or(Value::Null);
        for p in path {
            v = v[*p].clone();
        }
        median(&floats(&v))
    };
    let pc = &s.policy;
    let up_flop = bench::update_flops(pc, &s.cfg.ppo, s.batch.len() as usize, false) / 1e9;
    let rows_n = s.sample[0].size()[0] as usize;
    let smp_flop = bench::sample_flops(pc, rows_n, false) / 1e9;
    let mut rows = Vec::new();
    for (i, p) in precisions.iter().enumerate() {
        rows.push(Row {
            phase: format!("update {}", p.as_str()),
            ours: median(&o.update[i]),
            eager: tref(&["update", p.as_str(), "eager", "seconds"]),
            compiled: tref(&["update", p.as_str(), "compiled", "seconds"]),
            gflop: up_flop,
            peak: if *p == Precision::Fp32 {
                peaks[0]
            } else {
                peaks[1]
            },
            unit: ("s", 1.0),
        });
    }
    rows.push(Row {
        phase: format!("sample, batch {rows_n}"),
        ours: median(&o.sample),
        eager: tref(&["sample", "eager", "seconds_per_call"]),
        compiled: tref(&["sample", "compiled", "seconds_per_call"]),
        gflop: smp_flop,
        peak: peaks[0],
        unit: ("ms", 1e3),
    });
    rows.push(Row {
        phase: format!(
            "iteration compute ({} samples + update)",
            s.iteration_sample_calls
        ),
        ours: median(&o.iteration),
        eager: tref(&["iteration", "eager", "seconds"]),
        compiled: tref(&["iteration", "compiled", "seconds"]),
        gflop: up_flop + s.iteration_sample_calls as f64 * smp_flop,
        peak: peaks[0],
        unit: ("s", 1.0),
    });
    rows
}

/// One thread count: flowgate, the reference, flowgate again (interleaved), then real training
/// iterations; prints the table and returns every number.
///
/// Long: the benchmark's phases in the interleaved order the ratios rely on (ours, the
/// reference, ours again), each a few lines.
fn bench_threads(
    a: &BenchArgs,
    s: &Setup,
    precisions: &[Precision],
    threads: usize,
    python: &Result<PathBuf, String>,
    dir: &Path,
) -> anyhow::Result<Value> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    bench::set_threads(threads);
    let load_start = load();
    let peaks = [
        bench::matmul_gflops(Precision::Fp32, 1024, 10),
        bench::matmul_gflops(Precision::Bf16Inplace, 1024, 10),
    ];
    let mut o = Ours {
        update: vec![Vec::new(); precisions.len()],
        sample: Vec::new(),
        iteration: Vec::new(),
        first_kl: Vec::new(),
    };
    o.round(a, s, precisions)?;
    let compiled: &[&str] = match a.compile.as_str() {
        "all" => &["update", "sample", "iteration"],
        "sample" => &["sample"],
        _ => &[],
    };
    let reference = match python {
        Ok(py) => {
            bench::export(
                s,
                dir,
                threads,
                a.reps,
                precisions,
                compiled,
                a.sample_calls,
            )?;
            eprintln!(
                "flowgate bench: PyTorch reference at {threads} thread(s) ({})",
                py.display()
            );
            Some(run_reference(py, dir)?)
        }
        Err(_) => None,
    };
    o.round(a, s, precisions)?;
    let training = match a.train_iterations {
        0 => None,
        n => Some(bench::time_training(s, threads, &dir.join("train"), n)?),
    };
    let load_end = load();
    let r = reference.as_ref();
    let rows = table(s, precisions, &o, r, peaks);
    let torch_peak = |k: &str| {
        r.and_then(|r| r["matmul_gflops"][k].as_f64())
            .unwrap_or(f64::NAN)
    };
    println!();
    println!(
        "threads {threads}, load {load_start} at start, {load_end} at end (1/5/15-min averages)"
    );
    println!(
        "matmul 1024³: fp32 {:.0} GFLOP/s, bf16 {:.0} GFLOP/s (flowgate); torch {:.0} / {:.0}",
        peaks[0],
        peaks[1],
        torch_peak("fp32"),
        torch_peak("bf16")
    );
    print_rows(&rows);
    if let Some(t) = &training {
        println!(
            "training iteration (built-in suite, {} slots, arm F): {:.3} s (rollout {:.3} s, update {:.3} s); canonical scan {:.2} s",
            s.sample[0].size()[0],
            median(&t.iteration),
            median(&t.rollout),
            median(&t.update),
            t.scan
        );
    }
    let parity_lines = match r {
        Some(r) => {
            println!(
                "FLOPs per update: {:.2} GFLOP counted here, {:.2} by torch's FlopCounterMode; per sampler call {:.4} / {:.4}",
                rows[0].gflop,
                r["flops"]["update"].as_f64().unwrap_or(f64::NAN) / 1e9,
                rows[precisions.len()].gflop,
                r["flops"]["sample"].as_f64().unwrap_or(f64::NAN) / 1e9
            );
            let lines = parity(s, r, &o.first_kl)?;
            lines.iter().for_each(|l| println!("parity: {l}"));
            lines
        }
        None => {
            let why = python.as_ref().err().map(String::as_str).unwrap_or("");
            println!("PyTorch reference: NOT RUN ({why})");
            Vec::new()
        }
    };
    Ok(json!({
        "threads": threads,
        "load_start": load_start,
        "load_end": load_end,
        "matmul_gflops": { "fp32": peaks[0], "bf16": peaks[1] },
        "update_seconds": precisions.iter().zip(&o.update).map(|(p, t)| (p.as_str().to_string(), json!(t))).collect::<serde_json::Map<_, _>>(),
        "sample_seconds_per_call": o.sample,
        "iteration_compute_seconds": o.iteration,
        "update_gflop": rows[0].gflop,
        "sample_gflop": rows[precisions.len()].gflop,
        "training": training,
        "reference": reference,
        "parity": parity_lines,
    }))
}
