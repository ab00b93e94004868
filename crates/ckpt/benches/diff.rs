//! `cargo bench -p ckpt --bench diff`: the checkpoint diff on a synthetic pair of 451,300,320-
//! parameter bf16 checkpoints (the SmolVLA policy size of the paper, ≈0.9 GB each), against a plain
//! sequential `read()` of the same bytes in the same process, and against a Python loop over the
//! tensors with numpy (torch is not importable in the project venv, so numpy is the baseline).
//!
//! Both ways read warm: the files are written first and each measurement is preceded by an untimed
//! pass, so every timed pass reads from the page cache. Prints GB/s and ratios.
//!
//! Environment: FLOWGATE_BENCH_DIR (where the two files go; default the system temp dir),
//! FLOWGATE_BENCH_REPS (timed repetitions, default 3), FLOWGATE_PYTHON (the interpreter).

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use ckpt::st::{encode_header, TensorInfo};
use ckpt::{diff_files, DiffOptions, Dtype, Groups};

/// (group prefix, parameters, tensors, hidden width), from the paper's Table "round".
const LAYOUT: [(&str, u64, u64, u64); 5] = [
    ("vlm.", 350_165_184, 345, 960),
    ("expert.", 98_245_840, 145, 720),
    ("head.", 1_635_152, 10, 720),
    ("lora.", 819_200, 128, 16),
    ("value.", 434_944, 5, 960),
];

/// Fraction of elements changed in B, per group (frozen side 0, as in the null control).
const CHANGED: [f64; 5] = [0.0, 0.04, 1.0, 0.4, 1.0];

fn shapes(prefix: &str, total: u64, count: u64, hidden: u64) -> Vec<(String, Vec<u64>)> {
    let mut out = Vec::new();
    let mut left = total;
    if prefix == "vlm." {
        out.push((format!("{prefix}embed_tokens.weight"), vec![49_280, 960]));
        left -= 49_280 * 960;
    }
    let n = count - out.len() as u64;
    let vectors = n / 3;
    let matrices = n - vectors - 1; // the last tensor takes the remainder
    let rows = (left - vectors * hidden) / (matrices + 1) / hidden;
    for i in 0..n - 1 {
        let shape = if i % 3 == 2 {
            vec![hidden]
        } else {
            vec![rows, hidden]
        };
        left -= shape.iter().product::<u64>();
        out.push((format!("{prefix}layers.{}.t{}", i / 3, i % 3), shape));
    }
    out.push((format!("{prefix}final.weight"), vec![left]));
    assert_eq!(out.len() as u64, count);
    out
}

fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// A weight-like bf16 value (roughly uniform in ±0.035) from a hash.
fn weight(h: u64) -> u16 {
    let u = (h >> 40) as f32 / (1u64 << 24) as f32 - 0.5;
    ((u * 0.07).to_bits() >> 16) as u16
}

fn write_pair(dir: &Path) -> (PathBuf, PathBuf, u64) {
    let mut tensors = Vec::new();
    let mut rates = Vec::new();
    let mut off = 0usize;
    for (g, &(prefix, total, count, hidden)) in LAYOUT.iter().enumerate() {
        for (name, shape) in shapes(prefix, total, count, hidden) {
            let bytes = shape.iter().product::<u64>() as usize * 2;
            tensors.push(TensorInfo {
                name,
                dtype: Dtype::BF16,
                shape,
                begin: off,
                end: off + bytes,
            });
            rates.push(CHANGED[g]);
            off += bytes;
        }
    }
    let params: u64 = tensors.iter().map(|t| t.numel()).sum();
    assert_eq!(params, 451_300_320);
    // safetensors headers list tensors by name; offsets follow the order written here.
    let header = encode_header(&tensors, &Default::default());
    let pa = dir.join("flowgate_bench_a.safetensors");
    let pb = dir.join("flowgate_bench_b.safetensors");
    let mut wa = BufWriter::with_capacity(8 << 20, File::create(&pa).unwrap());
    let mut wb = BufWriter::with_capacity(8 << 20, File::create(&pb).unwrap());
    wa.write_all(&header).unwrap();
    wb.write_all(&header).unwrap();
    let mut buf_a = Vec::new();
    let mut buf_b = Vec::new();
    let mut idx = 0u64;
    for (t, &rate) in tensors.iter().zip(&rates) {
        buf_a.clear();
        buf_b.clear();
        let threshold = (rate * u32::MAX as f64) as u64;
        for _ in 0..t.numel() {
            let h = splitmix(idx);
            idx += 1;
            let a = weight(h);
            // One ulp up or down for a changed element (a realistic in-place bf16 update).
            let b = if (h & 0xffff_ffff) < threshold {
                if h & (1 << 32) != 0 {
                    a.wrapping_add(1)
                } else {
                    a.wrapping_sub(1)
                }
            } else {
                a
            };
            buf_a.extend_from_slice(&a.to_le_bytes());
            buf_b.extend_from_slice(&b.to_le_bytes());
        }
        wa.write_all(&buf_a).unwrap();
        wb.write_all(&buf_b).unwrap();
    }
    wa.flush().unwrap();
    wb.flush().unwrap();
    let bytes = std::fs::metadata(&pa).unwrap().len() + std::fs::metadata(&pb).unwrap().len();
    (pa, pb, bytes)
}

fn sequential_read(paths: &[&Path]) -> u64 {
    let mut buf = vec![0u8; 8 << 20];
    let mut total = 0u64;
    for p in paths {
        let mut f = File::open(p).unwrap();
        loop {
            let n = f.read(&mut buf).unwrap();
            if n == 0 {
                break;
            }
            total += n as u64;
        }
    }
    total
}

fn time<T>(f: impl FnOnce() -> T) -> (f64, T) {
    let t = Instant::now();
    let r = f();
    (t.elapsed().as_secs_f64(), r)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` passes nothing: only build then.
    if !std::env::args().any(|a| a == "--bench") {
        println!("diff bench: run with `cargo bench -p ckpt --bench diff`");
        return;
    }
    let dir = std::env::var_os("FLOWGATE_BENCH_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    let reps: usize = std::env::var("FLOWGATE_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let (gen_s, (pa, pb, bytes)) = time(|| write_pair(&dir));
    let gb = bytes as f64 / 1e9;
    println!(
        "synthetic pair: 451,300,320 bf16 parameters in 633 tensors, {:.3} GB per file, written in {gen_s:.1} s to {}",
        gb / 2.0,
        dir.display()
    );
    let opts = DiffOptions {
        groups: Groups::parse(
            &[
                "frozen=vlm.",
                "expert=expert.",
                "head=head.",
                "lora=lora.",
                "value=value.",
            ]
            .map(String::from),
        )
        .unwrap(),
        aliases: vec![],
    };
    // Warm both ways once (untimed), then alternate timed passes.
    assert_eq!(sequential_read(&[&pa, &pb]), bytes);
    let report = diff_files(&pa, &pb, &opts).unwrap();
    let (mut t_read, mut t_diff) = (Vec::new(), Vec::new());
    for _ in 0..reps {
        t_read.push(time(|| sequential_read(&[&pa, &pb])).0);
        t_diff.push(time(|| diff_files(&pa, &pb, &opts).unwrap()).0);
    }
    let (r, d) = (median(t_read.clone()), median(t_diff.clone()));
    let threads = rayon::current_num_threads();
    println!(
        "sequential read (warm, read() into an 8 MiB buffer): median {r:.3} s = {:.2} GB/s  (runs {t_read:.3?})",
        gb / r
    );
    println!(
        "ckpt diff ({threads} rayon threads, mmap, warm):        median {d:.3} s = {:.2} GB/s  (runs {t_diff:.3?})",
        gb / d
    );
    println!(
        "ratio diff / sequential read = {:.2}  (target >= 0.7)",
        r / d
    );
    for g in report.groups.iter().chain(std::iter::once(&report.total)) {
        if g.tensors > 0 {
            println!(
                "  {:<7} {:>10} elements  {:>7.3}% identical  {}/{} moved  rel {:.3e}",
                g.name,
                g.elements,
                g.identical_element_pct.unwrap_or(f64::NAN),
                g.tensors_moved,
                g.tensors,
                g.rel_frobenius.unwrap_or(f64::NAN)
            );
        }
    }

    python_baseline(&pa, &pb, gb, d, report.total.identical_elements);
    let _ = std::fs::remove_file(&pa);
    let _ = std::fs::remove_file(&pb);
}

/// The numpy loop over the same pair (benches/diff_numpy.py), timed by Python: its speed
/// against `diff_s` and whether its identical-element count is `identical`.
fn python_baseline(pa: &Path, pb: &Path, gb: f64, diff_s: f64, identical: u64) {
    let py = std::env::var_os("FLOWGATE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python"));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/diff_numpy.py");
    match std::process::Command::new(&py)
        .arg(&script)
        .arg(pa)
        .arg(pb)
        .output()
    {
        Ok(out) if out.status.success() => {
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            let s = v["seconds"].as_f64().unwrap();
            let ident = v["identical"].as_u64().unwrap();
            println!(
                "python numpy loop over tensors (warm): {s:.3} s = {:.2} GB/s; ckpt diff is {:.1}x faster; identical elements agree: {}",
                gb / s,
                s / diff_s,
                ident == identical
            );
        }
        Ok(out) => println!(
            "python baseline not run: {} failed: {}",
            py.display(),
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ),
        Err(e) => println!("python baseline not run: {}: {e}", py.display()),
    }
}
