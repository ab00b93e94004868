//! Fuzz targets (issue 12, "Keep it that way"): byte-level mutations of a committed corpus
//! (`tests/fuzz/`), driven by proptest, for every parser a user's file reaches — the interchange
//! and RETURNS CSV, scan records, `log.jsonl`, run configurations and campaign files, safetensors
//! headers and model files. A target passes when every mutated input is either refused with an
//! error or accepted, and what is accepted goes through the instruments, without a panic and
//! within a deadline per input.
//!
//! The budget is fixed: `FLOWGATE_FUZZ_CASES` inputs per target (default 1000) from a fixed seed
//! (`FLOWGATE_FUZZ_SEED`, default 12), so CI runs the same inputs every time; raise both for a
//! longer hunt. A failure prints its input; an abort leaves it in
//! `target/tmp/fuzz-<target>-last-input`. Each finding is pinned by a regression test named after it (in `hostile.rs`
//! and the crates' own tests) and its input added to the corpus.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed, TestRunner};

/// Tokens a mutation may insert: boundary numbers, the formats' own syntax, a byte-order mark.
const TOKENS: &[&str] = &[
    "0",
    "-1",
    "1e309",
    "NaN",
    "18446744073709551615",
    "18446744073709551616",
    "4611686018427387904",
    "1099511627777",
    "2.5",
    "\u{feff}",
    "\"",
    ",",
    "\n",
    ",,",
    "{}",
    "[]",
    "null",
    "true",
    "[[",
    "]]",
    "=",
    "\"iteration\": ",
    "\"episodes\": ",
    "tare",
    "repeat",
    "canonical",
    "F32",
    "I64",
    "BF16",
    "\"shape\":[",
    "\"data_offsets\":[0,",
];

/// Numbers a mutation may put in place of a number of the input: the edges of every bound the
/// readers and the configuration have, and of the integer types.
const NUMBERS: &[&str] = &[
    "0",
    "1",
    "-1",
    "1024",
    "1025",
    "4096",
    "4097",
    "100001",
    "1000000",
    "4000000000",
    "1099511627776",
    "1099511627777",
    "9007199254740993",
    "2305843009213693952",
    "4611686018427387904",
    "9223372036854775807",
    "18446744073709551615",
    "18446744073709551616",
    "1e12",
    "2.5",
];

/// One mutation: (kind, position, length or byte, token index).
type Edit = (u8, u32, u32, usize);

/// The byte ranges of the runs of ASCII digits in `b`.
fn numbers(b: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if b[i].is_ascii_digit() {
            let j = i + b[i..].iter().take_while(|c| c.is_ascii_digit()).count();
            out.push((i, j));
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

fn mutate(seed: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for &(kind, pos, len, tok) in edits {
        let at = if b.is_empty() {
            0
        } else {
            pos as usize % (b.len() + 1)
        };
        let n = (len as usize % 64).min(b.len() - at.min(b.len()));
        match kind % 9 {
            0 if at < b.len() => b[at] ^= 1 << (len % 8),
            1 if at < b.len() => b[at] = len as u8,
            2 => {
                let t = TOKENS[tok % TOKENS.len()].as_bytes();
                b.splice(at..at, t.iter().copied());
            }
            3 => {
                b.drain(at..at + n);
            }
            4 => {
                let chunk: Vec<u8> = b[at..at + n].to_vec();
                let to = (len as usize).wrapping_mul(31) % (b.len() + 1);
                b.splice(to..to, chunk);
            }
            // Most of what a reader checks is a number: replace one (three times as likely).
            5..=7 => {
                let runs = numbers(&b);
                if !runs.is_empty() {
                    let (i, j) = runs[pos as usize % runs.len()];
                    b.splice(i..j, NUMBERS[tok % NUMBERS.len()].bytes());
                }
            }
            _ => b.truncate(at),
        }
    }
    b
}

/// A safetensors file with the mutations applied to its JSON header alone and the length prefix
/// rewritten, so that most inputs get past the framing to the entries and the metadata.
fn mutate_header(file: &[u8], edits: &[Edit]) -> Vec<u8> {
    let n = u64::from_le_bytes(file[..8].try_into().unwrap()) as usize;
    let header = mutate(&file[8..8 + n], edits);
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&header);
    out.extend_from_slice(&file[8 + n..]);
    out
}

fn corpus(dir: &str) -> Vec<(String, Vec<u8>)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz")
        .join(dir);
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(&root)
        .unwrap_or_else(|e| panic!("corpus {}: {e}", root.display()))
        .map(|e| {
            let p = e.unwrap().path();
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    assert!(!v.is_empty(), "corpus {} is empty", root.display());
    v
}

fn budget() -> (u32, u64) {
    let env = |k: &str, d: u64| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    (
        env("FLOWGATE_FUZZ_CASES", 1000) as u32,
        env("FLOWGATE_FUZZ_SEED", 12),
    )
}

/// The input as text for a failure message (lossy, at most 4000 characters).
fn show(input: &[u8]) -> String {
    String::from_utf8_lossy(input).chars().take(4000).collect()
}

/// Runs `target` on `cases` mutations of the corpus `seeds`, each within `deadline`; `target`
/// says whether it accepted the input (the count is printed, to show the mutations reach past
/// the first check). The target runs on a worker thread, so that a hang fails the test with its
/// input instead of stalling it, and a panic is caught and shrunk to a small input.
fn fuzz<F>(name: &str, seeds: Vec<(String, Vec<u8>)>, deadline: Duration, target: F)
where
    F: Fn(&[u8], &str) -> bool + Send + 'static,
{
    let (cases, seed) = budget();
    let (to_worker, inputs) = mpsc::channel::<(Vec<u8>, String)>();
    let (answer, answers) = mpsc::channel::<Result<bool, String>>();
    std::thread::spawn(move || {
        for (input, file) in inputs {
            let r = catch_unwind(AssertUnwindSafe(|| target(&input, &file))).map_err(|p| {
                p.downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default()
            });
            if answer.send(r).is_err() {
                break;
            }
        }
    });
    let mut runner = TestRunner::new(Config {
        cases,
        rng_seed: RngSeed::Fixed(seed),
        failure_persistence: None,
        max_shrink_iters: 200,
        ..Config::default()
    });
    let edits = prop::collection::vec(
        (any::<u8>(), any::<u32>(), any::<u32>(), any::<usize>()),
        1..5,
    );
    let strategy = (0..seeds.len(), edits);
    let last = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("fuzz-{name}-last-input"));
    let t0 = Instant::now();
    let accepted = std::cell::Cell::new(0u32);
    let result = runner.run(&strategy, |(i, edits)| {
        let (file, bytes) = &seeds[i];
        let input = if file.ends_with(".safetensors") && edits.len() % 2 == 0 {
            mutate_header(bytes, &edits)
        } else {
            mutate(bytes, &edits)
        };
        // Kept on disk until the next input: what an abort (e.g. a failed allocation) leaves to
        // reproduce it with.
        std::fs::write(&last, &input).unwrap();
        to_worker.send((input.clone(), file.clone())).unwrap();
        match answers.recv_timeout(deadline) {
            Ok(Ok(ok)) => accepted.set(accepted.get() + u32::from(ok)),
            Ok(Err(panic)) => prop_assert!(
                false,
                "{name}: a mutation of {file} panicked: {panic}\ninput:\n{}",
                show(&input)
            ),
            // The worker is stuck and cannot be stopped or given another input: no shrinking,
            // the input as it is, and the test process ends here.
            Err(_) => {
                eprintln!(
                    "{name}: a mutation of {file} got no answer in {deadline:?} (a hang); it is in \
                     {}\ninput:\n{}",
                    last.display(),
                    show(&input)
                );
                std::process::exit(101);
            }
        }
        Ok(())
    });
    if let Err(e) = result {
        panic!("{name}: {e}");
    }
    eprintln!(
        "fuzz {name}: {cases} inputs from seed {seed} in {:.1} s, {} accepted",
        t0.elapsed().as_secs_f64(),
        accepted.get()
    );
}

fn scratch() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

/// Everything the instruments compute from a dataset; errors are fine, panics are not.
fn instruments(ds: &measure::input::Dataset) {
    let _ = measure::collapse::collapse(ds, &measure::collapse::CollapseOptions::default());
    let _ = measure::survival::survival(ds);
    let _ = measure::rescoring::rescoring(ds);
    let _ = measure::allocation::allocation(ds, &Default::default());
    if let Ok(r) = measure::collapse::collapse(ds, &Default::default()) {
        let _ = r.to_text();
    }
}

fn load(path: &Path) -> bool {
    match measure::input::load(&[path.to_path_buf()], &Default::default()) {
        Ok(ds) => {
            instruments(&ds);
            true
        }
        Err(_) => false,
    }
}

#[test]
fn fuzz_interchange_and_returns_csv() {
    let dir = scratch();
    fuzz(
        "csv",
        corpus("csv"),
        Duration::from_secs(5),
        move |bytes, file| {
            let p = dir.path().join("in.csv");
            std::fs::write(&p, bytes).unwrap();
            if file.starts_with("returns") {
                let rows = measure::screen::read_returns(&p);
                if let Ok(rows) = &rows {
                    let _ = measure::screen::screen(rows, "F");
                }
                rows.is_ok()
            } else {
                load(&p)
            }
        },
    );
}

#[test]
fn fuzz_scan_records() {
    let dir = scratch();
    let seeds = corpus("scan");
    // A run directory: the mutated record beside the corpus's others, so the instruments see a
    // series, a tare and repeats around it.
    let scans = dir.path().join("run/scans");
    std::fs::create_dir_all(&scans).unwrap();
    // And its log, so that allocation reads the run too.
    let (_, log) = &corpus("log")[0];
    std::fs::write(dir.path().join("run/log.jsonl"), log).unwrap();
    fuzz(
        "scan",
        seeds.clone(),
        Duration::from_secs(5),
        move |bytes, file| {
            for (name, b) in &seeds {
                std::fs::write(scans.join(name), if name == file { bytes } else { b }).unwrap();
            }
            load(&scans.join(file)) & load(&dir.path().join("run"))
        },
    );
}

#[test]
fn fuzz_iteration_logs() {
    let dir = scratch();
    let run = dir.path().join("run");
    std::fs::create_dir_all(run.join("scans")).unwrap();
    for (name, b) in corpus("scan") {
        std::fs::write(run.join("scans").join(name), b).unwrap();
    }
    fuzz(
        "log",
        corpus("log"),
        Duration::from_secs(5),
        move |bytes, _| {
            let p = run.join("log.jsonl");
            std::fs::write(&p, bytes).unwrap();
            measure::allocation::read_log(&p).is_ok() && load(&run)
        },
    );
}

#[test]
fn fuzz_run_configurations_and_campaign_files() {
    let mut seeds = corpus("config");
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    for sub in ["", "campaigns", "presets"] {
        for e in std::fs::read_dir(configs.join(sub)).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") {
                seeds.push((p.display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    let out = scratch();
    fuzz("config", seeds, Duration::from_secs(10), move |bytes, _| {
        let Ok(text) = std::str::from_utf8(bytes) else {
            return false;
        };
        let resolved = train::Config::resolve(Some(("fuzz.toml", text)), &[]);
        if let Ok(c) = &resolved {
            c.validate().expect("a resolved configuration validates");
        }
        // The same text as `--set` overrides, one per line.
        let sets: Vec<String> = text.lines().map(str::to_string).collect();
        let overridden = train::Config::resolve(None, &sets);
        let planned = campaign::file::CampaignFile::parse(text, "fuzz.toml")
            .and_then(|f| campaign::plan::Plan::new(f, None, Some(out.path())));
        resolved.is_ok() || overridden.is_ok() || planned.is_ok()
    });
}

/// A deterministic small model file: the model-file target's seed beside the committed ones.
fn model_file() -> Vec<u8> {
    let cfg = policy::PolicyConfig {
        obs_dim: 3,
        act_dim: 2,
        chunk: 2,
        exec_steps: 1,
        denoise_steps: 2,
        hidden: 4,
        depth: 1,
        prefix_dim: 4,
        instr_vocab: 4,
        instr_dim: 2,
        time_freqs: 1,
        value_hidden: vec![2],
        noise: policy::NoiseHeadConfig {
            hidden: 2,
            step_embed: 2,
            ..Default::default()
        },
        ..Default::default()
    };
    let m = train::model::PolicyModel::new(&cfg, policy::optim::Precision::Fp32, 5).unwrap();
    m.to_bytes(&[]).unwrap()
}

#[test]
fn fuzz_safetensors_and_model_files() {
    let mut seeds = corpus("safetensors");
    seeds.push(("model.safetensors".into(), model_file()));
    fuzz("safetensors", seeds, Duration::from_secs(10), |bytes, _| {
        let label = PathBuf::from("fuzz.safetensors");
        let st = ckpt::SafeTensorsFile::from_bytes(&label, bytes.to_vec());
        if let Ok(st) = &st {
            for t in st.tensors() {
                let _ = st.data(t);
                let _ = st.shares_storage_with(&t.name);
            }
        }
        let _ = policy::weights::deserialize(bytes, "fuzz.safetensors");
        let model = train::model::PolicyModel::from_bytes(bytes, "fuzz.safetensors", None);
        st.is_ok() || model.is_ok()
    });
}
