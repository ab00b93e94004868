//! The statistics against independent implementations on random inputs: scipy's
//! `fisher_exact` and `spearmanr`, and lifelines' `KaplanMeierFitter`.
//!
//! The interpreter is `$FLOWGATE_PYTHON`, default `<workspace>/.venv/bin/python`
//! (`scripts/test.sh` installs scipy, lifelines and numpy there). A missing interpreter or
//! package fails the test with a message saying so; it is never skipped.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

use measure::stats::{fisher_two_sided, spearman, KaplanMeier, Observation};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

fn python() -> PathBuf {
    match std::env::var_os("FLOWGATE_PYTHON") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python"),
    }
}

fn oracle(req: &Value) -> Value {
    let py = python();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/oracle/oracle.py");
    let mut child = Command::new(&py)
        .arg(&script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run the Python oracle {} ({e}); set FLOWGATE_PYTHON or run scripts/test.sh, \
                 which installs scipy, lifelines and numpy into .venv",
                py.display()
            )
        });
    child
        .stdin
        .take()
        .unwrap()
        .write_all(req.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "the Python oracle {} failed (are scipy, lifelines and numpy installed? \
         `{} -m pip install scipy lifelines numpy`):\n{}",
        py.display(),
        py.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("oracle output is JSON")
}

/// 300 random 2×2 tables (mostly seed-sized), a few hand-picked ones, and counts of 10^9.
fn fisher_tables(rng: &mut ChaCha8Rng) -> Vec<[u64; 4]> {
    let mut fisher = Vec::new();
    for i in 0..300 {
        // Mostly seed-sized tables, some larger ones.
        let m = if i % 5 == 0 { 60 } else { 8 };
        fisher.push([
            rng.random_range(0..=m),
            rng.random_range(0..=m),
            rng.random_range(0..=m),
            rng.random_range(0..=m),
        ]);
    }
    fisher.push([2, 1, 0, 3]);
    fisher.push([3, 0, 0, 3]);
    fisher.push([2, 1, 3, 0]);
    // Counts of 10^9 (issue 12 item 5: these hung): the walk from the mode against scipy. Tables
    // whose two tails nearly tie are left to the unit tests: there scipy's log-beta weights
    // (good to ~1e-7 at 10^9) misorder them.
    let g = 1_000_000_000;
    fisher.extend([
        [g, g, g, g],
        [g, 999_900_000, 999_900_000, g],
        [123_456, 120_000, 119_000, 125_000],
        [1000, 1 << 30, 1500, 1 << 30],
        [50_000, 50_000, 49_000, 51_000],
    ]);
    fisher
}

/// 100 pairs of samples with many ties, neither side constant.
fn spearman_pairs(rng: &mut ChaCha8Rng) -> Vec<(Vec<f64>, Vec<f64>)> {
    let mut sp = Vec::new();
    while sp.len() < 100 {
        let n = rng.random_range(3..15);
        // Small integer ranges give many ties.
        let x: Vec<f64> = (0..n).map(|_| rng.random_range(0..5) as f64).collect();
        let y: Vec<f64> = (0..n)
            .map(|_| rng.random_range(0..10) as f64 * 0.1)
            .collect();
        let constant = |v: &[f64]| v.iter().all(|a| *a == v[0]);
        if !constant(&x) && !constant(&y) {
            sp.push((x, y));
        }
    }
    sp
}

/// 60 samples of durations on a grid of 20 with event flags.
fn km_samples(rng: &mut ChaCha8Rng) -> Vec<(Vec<f64>, Vec<bool>)> {
    let mut km = Vec::new();
    for _ in 0..60 {
        let n = rng.random_range(1..40);
        // Iterations on a grid of 20, so ties between events and censorings are common.
        let d: Vec<f64> = (0..n)
            .map(|_| 20.0 * rng.random_range(1..11) as f64)
            .collect();
        let e: Vec<bool> = (0..n).map(|_| rng.random_bool(0.6)).collect();
        km.push((d, e));
    }
    km
}

#[test]
fn statistics_agree_with_scipy_and_lifelines() {
    let mut rng = ChaCha8Rng::seed_from_u64(20260613);
    let fisher = fisher_tables(&mut rng);
    let sp = spearman_pairs(&mut rng);
    let km = km_samples(&mut rng);
    let req = json!({
        "fisher": fisher,
        "spearman": sp.iter().map(|(x, y)| json!([x, y])).collect::<Vec<_>>(),
        "km": km.iter().map(|(d, e)| json!({"durations": d, "events": e.iter().map(|&b| b as u8).collect::<Vec<_>>()})).collect::<Vec<_>>(),
    });
    let got = oracle(&req);

    for (t, want) in fisher.iter().zip(got["fisher"].as_array().unwrap()) {
        let want = want.as_f64().unwrap();
        let p = fisher_two_sided(t[0], t[1], t[2], t[3]).unwrap();
        // scipy's hypergeometric weights come from log-beta functions, good to ~1e-8 at 10^9.
        let tol = if t.iter().sum::<u64>() > 1_000_000 {
            1e-6
        } else {
            1e-9
        };
        assert!(
            (p - want).abs() <= tol * want.max(1e-12),
            "fisher {t:?}: ours {p}, scipy {want}"
        );
    }
    for ((x, y), want) in sp.iter().zip(got["spearman"].as_array().unwrap()) {
        let want = want.as_f64().unwrap();
        let r = spearman(x, y).unwrap();
        assert!(
            (r - want).abs() < 1e-12,
            "spearman {x:?} {y:?}: ours {r}, scipy {want}"
        );
    }
    let mut km_points = 0;
    for ((d, e), want) in km.iter().zip(got["km"].as_array().unwrap()) {
        let obs: Vec<Observation> = d
            .iter()
            .zip(e)
            .map(|(&time, &event)| Observation { time, event })
            .collect();
        let fit = KaplanMeier::fit(&obs).unwrap();
        for pt in want.as_array().unwrap() {
            let (t, s) = (pt[0].as_f64().unwrap(), pt[1].as_f64().unwrap());
            let ours = fit.survival_at(t);
            assert!(
                (ours - s).abs() < 1e-12,
                "KM at {t}: ours {ours}, lifelines {s} ({d:?} {e:?})"
            );
            km_points += 1;
        }
    }
    assert_eq!(got["fisher"].as_array().unwrap().len(), fisher.len());
    assert_eq!(got["spearman"].as_array().unwrap().len(), sp.len());
    assert!(
        km_points > 300,
        "lifelines returned only {km_points} points"
    );
}
