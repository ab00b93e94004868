//! The published vectors of issue 3 through the built `flowgate` binary (`--json` parsed back),
//! and malformed input reported with its row and column on stderr.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn flowgate(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_flowgate"))
        .args(args)
        .output()
        .expect("run flowgate");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn json(args: &[&str]) -> Value {
    let mut a = args.to_vec();
    a.push("--json");
    let (rc, out, err) = flowgate(&a);
    assert_eq!(rc, 0, "flowgate {args:?} failed: {err}");
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("not JSON ({e}): {out}"))
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const HEADER: &str = "run,arm,seed,iteration,task,successes,episodes,kind,instrument\n";

#[test]
fn wilson_vectors() {
    for (k, n, lo, hi) in [
        ("614", "1050", 0.5547, 0.6142),
        ("297", "1050", 0.2564, 0.3109),
        ("90", "1050", 0.0703, 0.1042),
        ("71", "100", 0.6146, 0.7899),
    ] {
        let v = json(&["stats", "wilson", k, n]);
        assert!((f(&v["lo"]) - lo).abs() < 5e-5, "{k}/{n}: {v}");
        assert!((f(&v["hi"]) - hi).abs() < 5e-5, "{k}/{n}: {v}");
    }
    let (rc, out, _) = flowgate(&["stats", "wilson", "614", "1050"]);
    assert_eq!(rc, 0);
    assert!(out.contains("0.5547") && out.contains("0.6142"), "{out}");
}

#[test]
fn sd_and_fisher_and_spearman_vectors() {
    let rate = |k: u32| format!("{}", k as f64 / 210.0);
    for (counts, sd) in [
        (vec![127, 132, 118, 115], 0.0375),
        (vec![132, 118, 115], 0.0432),
        (vec![116, 115, 122, 118], 0.0147),
    ] {
        let vals: Vec<String> = counts.iter().map(|&k| rate(k)).collect();
        let mut args = vec!["stats", "sd"];
        args.extend(vals.iter().map(String::as_str));
        let v = json(&args);
        assert!((f(&v["sample_sd"]) - sd).abs() < 5e-5, "{counts:?}: {v}");
    }
    for (t, p) in [
        (["2", "1", "0", "3"], 0.4),
        (["3", "0", "0", "3"], 0.1),
        (["2", "1", "3", "0"], 1.0),
    ] {
        let v = json(&["stats", "fisher", t[0], t[1], t[2], t[3]]);
        assert!((f(&v["p"]) - p).abs() < 1e-12, "{t:?}: {v}");
    }
    let v = json(&[
        "stats",
        "spearman",
        "--x",
        "1,2,3,4,5,6,7",
        "--y",
        "5,6,7,4,3,2,1",
    ]);
    assert!((f(&v["rho"]) + 0.857142857142857).abs() < 1e-12, "{v}");
    let (rc, _, err) = flowgate(&["stats", "spearman", "--x", "1,1,1", "--y", "1,2,3"]);
    assert_eq!(rc, 1);
    assert!(err.contains("x is constant"), "{err}");
}

/// The paper's two cases: K seed 3337 task t4 (last scan and ever) and F seed 3337 task t0
/// (sustained and ever), with a shared pretrained tare, plus a third F run collapsed pooled.
fn collapse_csv(dir: &Path) -> PathBuf {
    let mut s = String::from(HEADER);
    s.push_str(
        "pretrained,bc,0,0,t0,18,30,tare,campaign\npretrained,bc,0,0,t4,12,30,tare,campaign\n",
    );
    let k_t4 = [9, 8, 7, 9, 8, 9, 9, 5, 10, 5];
    let f_t0 = [10, 10, 10, 8, 7, 7, 10, 10, 10, 10];
    for i in 0..10 {
        let it = 20 * (i + 1);
        s.push_str(&format!(
            "k_s3337,K,3337,{it},t0,18,30,canonical,campaign\n"
        ));
        s.push_str(&format!(
            "k_s3337,K,3337,{it},t4,{},30,canonical,campaign\n",
            k_t4[i]
        ));
        s.push_str(&format!(
            "f_s3337,F,3337,{it},t0,{},30,canonical,campaign\n",
            f_t0[i]
        ));
        s.push_str(&format!(
            "f_s3337,F,3337,{it},t4,12,30,canonical,campaign\n"
        ));
        s.push_str(&format!("f_s1337,F,1337,{it},t0,3,30,canonical,campaign\n"));
        s.push_str(&format!(
            "f_s1337,F,1337,{it},t4,12,30,canonical,campaign\n"
        ));
    }
    // A 14-episode fragment: excluded and listed.
    s.push_str("f_s1337,F,1337,210,t0,3,14,canonical,campaign\nf_s1337,F,1337,210,t4,5,14,canonical,campaign\n");
    write(dir, "scans.csv", &s)
}

#[test]
fn collapse_definition_cases() {
    let dir = tempfile::tempdir().unwrap();
    let csv = collapse_csv(dir.path());
    let v = json(&["collapse", csv.to_str().unwrap()]);
    let run = |name: &str| {
        v["runs"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["run"] == name)
            .unwrap_or_else(|| panic!("no run {name}: {v}"))
            .clone()
    };
    let counts = |r: &Value| {
        let d = &r["definitions"];
        ["pooled", "last", "sustained", "ever"].map(|k| d[k]["count"].as_u64().unwrap())
    };
    let k = run("k_s3337");
    assert_eq!(counts(&k), [0, 1, 0, 1]);
    assert_eq!(k["definitions"]["last"]["tasks"][0], "t4");
    assert_eq!(k["first_crossing"], 160);
    assert!(k["first_sustained"].is_null());
    let t4 = &k["tasks"][1];
    assert_eq!(t4["name"], "t4");
    assert!((f(&t4["threshold"]) - 0.2).abs() < 1e-12);
    assert!((f(&t4["pooled"]["rate"]) - 38.0 / 150.0).abs() < 1e-12);
    let fr = run("f_s3337");
    assert_eq!(counts(&fr), [0, 0, 1, 1]);
    assert_eq!(fr["definitions"]["sustained"]["tasks"][0], "t0");
    assert_eq!(fr["first_sustained"], 80);
    // Seed level: F 1/2 collapsed (f_s1337 pooled), K 0/1.
    let pair = &v["pairs"][0];
    assert_eq!(
        (pair["a"].as_str(), pair["b"].as_str()),
        (Some("F"), Some("K"))
    );
    assert_eq!(pair["a_collapsed"], 1);
    assert!((f(&pair["p"]) - 1.0).abs() < 1e-12);
    // 2 seeds against 1: the best split, 2/2 against 0/1, gives 1/3.
    assert!((f(&pair["min_attainable"]) - 1.0 / 3.0).abs() < 1e-12);
    let ex = v["excluded"].as_array().unwrap();
    assert_eq!(ex.len(), 1);
    assert_eq!(ex[0]["iteration"], 210);
    let (rc, out, _) = flowgate(&["collapse", csv.to_str().unwrap()]);
    assert_eq!(rc, 0);
    assert!(
        out.contains("Excluded scans (incomplete): 1") && out.contains("t0: 14 of 30 episodes"),
        "{out}"
    );
    assert!(out.contains("F vs K"), "{out}");
}

#[test]
fn rescoring_sets_from_csv() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = String::from(HEADER);
    s.push_str("k_s3337,K,3337,0,all,136,210,canonical,campaign\n");
    s.push_str("k_s3337,K,3337,200,all,127,210,canonical,campaign\n");
    // Without a `scan` column the k-th repeat row of a task is the k-th repeat scan.
    for k in [132, 118, 115] {
        s.push_str(&format!("k_s3337,K,3337,200,all,{k},210,repeat,campaign\n"));
    }
    let a = write(dir.path(), "a.csv", &s);
    let mut s =
        String::from("run,arm,seed,iteration,task,successes,episodes,kind,instrument,scan\n");
    s.push_str("k_s1337,K,1337,0,all,136,210,canonical,campaign,c\n");
    for (i, k) in [116, 115, 122, 118].iter().enumerate() {
        s.push_str(&format!(
            "k_s1337,K,1337,200,all,{k},210,repeat,campaign,r{i}\n"
        ));
    }
    let b = write(dir.path(), "b.csv", &s);
    let v = json(&["rescoring", a.to_str().unwrap(), b.to_str().unwrap()]);
    let sets = v["sets"].as_array().unwrap();
    assert_eq!(sets.len(), 2);
    // Both scans of b sit at iteration 200, and b has no canonical scan at 200.
    let s1337 = sets.iter().find(|s| s["run"] == "k_s1337").unwrap();
    assert!((f(&s1337["sd"]) - 0.0147).abs() < 5e-5, "{s1337}");
    assert_eq!(s1337["canonical_included"], false);
    let s3337 = sets.iter().find(|s| s["run"] == "k_s3337").unwrap();
    assert_eq!(s3337["canonical_included"], true);
    assert!((f(&s3337["sd"]) - 0.0375).abs() < 5e-5, "{s3337}");
    assert!((f(&s3337["sd_repeats_only"]) - 0.0432).abs() < 5e-5);
    let frac = f(&s3337["sd_over_half_width"]);
    assert!((frac - f(&s3337["sd"]) / f(&s3337["half_width"])).abs() < 1e-12);
}

#[test]
fn kitchen_complete_screening() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "RETURNS.csv",
        "family,arm,seed,final_return,eval_sd\n\
         kitchen-complete,F,42,1.00,0.30\nkitchen-complete,F,43,1.98,0.80\nkitchen-complete,F,44,3.38,0.50\n\
         kitchen-complete,R,42,2.00,0.40\nkitchen-complete,R,43,2.50,0.60\nkitchen-complete,R,44,3.00,0.20\n\
         kitchen-complete,K,42,3.40,0.70\nkitchen-complete,K,43,3.50,0.10\nkitchen-complete,K,44,3.78,0.50\n",
    );
    check_kitchen(&json(&["screen", p.to_str().unwrap()]));
    let (rc, out, _) = flowgate(&["screen", p.to_str().unwrap()]);
    assert_eq!(rc, 0);
    assert!(out.contains("+1.44") && out.contains("yes up"), "{out}");
    // Another fixed arm name.
    let (rc, _, err) = flowgate(&["screen", p.to_str().unwrap(), "--fixed-arm", "X"]);
    assert_eq!(rc, 1);
    assert!(err.contains("no fixed arm \"X\""), "{err}");
}

#[test]
fn survival_writes_a_png() {
    let dir = tempfile::tempdir().unwrap();
    let csv = collapse_csv(dir.path());
    let png = dir.path().join("km.png");
    let v = json(&[
        "survival",
        csv.to_str().unwrap(),
        "--png",
        png.to_str().unwrap(),
    ]);
    let arms = v["per_arm"].as_array().unwrap();
    assert_eq!(arms.len(), 2);
    let k = arms.iter().find(|c| c["arm"] == "K").unwrap();
    // K: 2 pairs, one event at 160 → S = 1/2.
    let steps = k["km"]["steps"].as_array().unwrap();
    assert_eq!(steps[0]["time"], 160.0);
    assert!((f(&steps[0]["survival"]) - 0.5).abs() < 1e-15);
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..4], b"\x89PNG");
}

#[test]
fn malformed_input_names_row_and_column() {
    let dir = tempfile::tempdir().unwrap();
    for (body, want) in [
        (
            format!("{HEADER}r,F,1,0,t0,3,30,canonical,a\nr,F,1,20,t0,-2,30,canonical,a\n"),
            "row 2 (line 3), column `successes`: negative count -2",
        ),
        (
            format!("{HEADER}r,F,1,0,t0,31,30,canonical,a\n"),
            "row 1 (line 2), column `successes`: 31 successes exceed 30 episodes",
        ),
        (
            format!("{HEADER}r,F,1,0,t0,3,NaN,canonical,a\n"),
            "row 1 (line 2), column `episodes`: NaN",
        ),
        (
            "run,arm,seed,iteration,task,successes,kind,instrument\nr,F,1,0,t0,3,canonical,a\n"
                .to_string(),
            "column `episodes`: missing column",
        ),
        (String::new(), "file is empty"),
    ] {
        let p = write(dir.path(), "bad.csv", &body);
        let (rc, out, err) = flowgate(&["collapse", p.to_str().unwrap()]);
        assert_eq!(rc, 1, "{body}");
        assert!(out.is_empty());
        assert!(
            err.contains("bad.csv") && err.contains(want),
            "want {want:?}, got {err}"
        );
    }
    // A run with no tare names the run and the instrument.
    let p = write(
        dir.path(),
        "notare.csv",
        &format!("{HEADER}r,F,1,20,t0,3,30,canonical,inst-a\n"),
    );
    let (rc, _, err) = flowgate(&["collapse", p.to_str().unwrap()]);
    assert_eq!(rc, 1);
    assert!(
        err.contains("run r: no tare for instrument \"inst-a\""),
        "{err}"
    );
}

#[test]
fn allocation_from_run_directory() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("k_s1");
    std::fs::create_dir_all(run.join("scans")).unwrap();
    let scan = |it: u64, kind: &str, ks: [u32; 2]| {
        serde_json::json!({
            "format": "flowgate.scan/1", "kind": kind, "run": "k_s1", "arm": "K", "seed": 1,
            "iteration": it, "suite": "s",
            "protocol": {"episodes_per_task": 30, "horizon": 100, "sigma_eval": 0.25, "scan_seed": 1, "noise_seed": 2},
            "instrument": {"id": "local", "host": "h", "device": "cpu", "cpu": "c", "threads": 1,
                           "block_rows": 14, "intra_op_threads": 1, "build": "b", "precision": "fp32"},
            "tasks": [
                {"task": 0, "name": "a", "instruction": "", "successes": ks[0], "episodes": 30, "outcomes": []},
                {"task": 1, "name": "b", "instruction": "", "successes": ks[1], "episodes": 30, "outcomes": []}
            ]
        })
        .to_string()
    };
    std::fs::write(
        run.join("scans/iter_000000.json"),
        scan(0, "canonical", [10, 25]),
    )
    .unwrap();
    std::fs::write(
        run.join("scans/iter_000004.json"),
        scan(4, "canonical", [10, 25]),
    )
    .unwrap();
    let log: String = (0..4)
        .map(|i| {
            format!("{{\"iteration\": {i}, \"sigma_mean\": 0.3, \"sigma_per_task\": [0.4, 0.2]}}\n")
        })
        .collect();
    std::fs::write(run.join("log.jsonl"), log).unwrap();
    let v = json(&["allocation", run.to_str().unwrap()]);
    let r = &v["runs"][0];
    assert_eq!(
        (r["present"].as_u64(), r["expected"].as_u64()),
        (Some(4), Some(4))
    );
    assert!((f(&r["mean_sigma"]) - 0.3).abs() < 1e-12);
    assert!((f(&r["spearman"]) + 1.0).abs() < 1e-12);
    assert!((f(&r["per_task"][0]["mean_sigma"]) - 0.4).abs() < 1e-12);
}

#[test]
fn target_iteration_leaves_a_run_that_stopped_early_out_of_the_seed_level_test() {
    let dir = tempfile::tempdir().unwrap();
    let csv = collapse_csv(dir.path());
    // A third K seed that stopped after its scan at 100, with t0 collapsed.
    let mut s = String::from(HEADER);
    for it in (20..=100).step_by(20) {
        s.push_str(&format!("k_s1337,K,1337,{it},t0,2,30,canonical,campaign\n"));
        s.push_str(&format!(
            "k_s1337,K,1337,{it},t4,12,30,canonical,campaign\n"
        ));
    }
    let short = write(dir.path(), "short.csv", &s);
    let args = [csv.to_str().unwrap(), short.to_str().unwrap()];
    let v = json(&["collapse", args[0], args[1]]);
    assert_eq!(v["target"]["iteration"], 200);
    let s = &v["short_runs"].as_array().unwrap();
    assert_eq!(s.len(), 1);
    assert_eq!(s[0]["run"], "k_s1337");
    // K counts its one seed that reached 200, not the collapsed one that did not.
    let pair = &v["pairs"][0];
    assert_eq!(
        (pair["b_collapsed"].as_u64(), pair["b_seeds"].as_u64()),
        (Some(0), Some(1))
    );
    let (rc, out, _) = flowgate(&["collapse", args[0], args[1]]);
    assert_eq!(rc, 0);
    assert!(
        out.contains("not counted: k_s1337 (arm K, seed 1337): last complete scan at iteration 100, before the target iteration 200"),
        "{out}"
    );
    // Asked for 100, it counts: K is 1/2.
    let v = json(&["collapse", args[0], args[1], "--target-iteration", "100"]);
    assert!(v["short_runs"].as_array().unwrap().is_empty());
    assert_eq!(v["target"]["source"], "--target-iteration");
    assert_eq!(
        (
            v["pairs"][0]["b_collapsed"].as_u64(),
            v["pairs"][0]["b_seeds"].as_u64()
        ),
        (Some(1), Some(2))
    );
}

/// The paper's Kitchen-complete family as an interchange CSV with returns: every run from one
/// base checkpoint (iteration-0 return 2.0), scanned at 20 and 40.
/// (run, arm, seed, [(iteration, mean return, within-evaluation SD)]).
type KitchenRun = (String, &'static str, u64, Vec<(u64, f64, f64)>);

fn kitchen_rows() -> Vec<KitchenRun> {
    let finals = [
        ("F", [1.00, 1.98, 3.38], [0.30, 0.80, 0.50]),
        ("R", [2.00, 2.50, 3.00], [0.40, 0.60, 0.20]),
        ("K", [3.40, 3.50, 3.78], [0.70, 0.10, 0.50]),
    ];
    let mut out = Vec::new();
    for (arm, rets, sds) in finals {
        for (i, seed) in [42u64, 43, 44].into_iter().enumerate() {
            let first = if arm == "F" && seed == 42 { 0.5 } else { 2.0 };
            out.push((
                format!("{arm}_s{seed}"),
                arm,
                seed,
                vec![(0, 2.0, 0.5), (20, first, 0.1), (40, rets[i], sds[i])],
            ));
        }
    }
    out
}

fn check_kitchen(v: &Value) {
    let k = v["arms"]
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["arm"] == "K")
        .unwrap()
        .clone();
    assert!((f(&k["mean"]) - 3.56).abs() < 1e-9, "{k}");
    assert!((f(&k["difference"]) - 1.44).abs() < 1e-9);
    assert!((f(&k["owner"]["ruler"]) - 1.20).abs() < 5e-3);
    assert_eq!(k["owner"]["separates"], true);
    assert_eq!(k["direction"], "up");
    assert!((f(&k["strict"]["margin"]) - 0.18).abs() < 1e-9);
    assert!((f(&k["strict"]["ruler"]) - 0.98).abs() < 5e-3);
    assert_eq!(k["strict"]["separates"], false);
}

#[test]
fn return_collapse_and_screening_from_an_interchange_csv() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = String::from(
        "run,arm,seed,iteration,task,successes,episodes,kind,instrument,return,return_sd,weights\n",
    );
    for (run, arm, seed, evals) in kitchen_rows() {
        for (it, m, sd) in evals {
            let (kind, w) = if it == 0 {
                ("tare", "base")
            } else {
                ("canonical", "")
            };
            s.push_str(&format!(
                "{run},{arm},{seed},{it},kitchen-complete,0,10,{kind},lab,{m},{sd},{w}\n"
            ));
        }
    }
    let p = write(dir.path(), "kitchen.csv", &s);
    let v = json(&["collapse", p.to_str().unwrap(), "--by", "return"]);
    let fam = &v["families"][0];
    assert_eq!(fam["name"], "kitchen-complete");
    assert!((f(&fam["common_tare"]) - 2.0).abs() < 1e-12);
    assert!((f(&fam["level"]) - 1.0).abs() < 1e-12);
    let f42 = fam["runs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["run"] == "F_s42")
        .unwrap();
    assert_eq!(
        (f42["below"].as_u64(), f42["ever"].as_bool()),
        (Some(1), Some(true))
    );
    check_kitchen(&json(&["screen", p.to_str().unwrap()]));
    let (rc, out, _) = flowgate(&["screen", p.to_str().unwrap()]);
    assert_eq!(rc, 0);
    assert!(out.contains("+1.44") && out.contains("yes up"), "{out}");
    // Different base checkpoints are refused, naming the family and the weights.
    let bad = s.replacen("0,tare,lab,2,0.5,base", "0,tare,lab,2,0.5,other", 1);
    let q = write(dir.path(), "mixed.csv", &bad);
    let (rc, _, err) = flowgate(&["collapse", q.to_str().unwrap(), "--by", "return"]);
    assert_eq!(rc, 1);
    assert!(
        err.contains("family kitchen-complete") && err.contains("weights other: F_s42"),
        "{err}"
    );
}

#[test]
fn screening_reads_run_directories() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    for (run, arm, seed, evals) in kitchen_rows() {
        let scans = runs.join(&run).join("scans");
        std::fs::create_dir_all(&scans).unwrap();
        for (it, m, sd) in evals {
            // Two episodes at m ± sd: mean m, population SD sd.
            let v = serde_json::json!({
                "format": "flowgate.scan/1", "kind": if it == 0 { "tare" } else { "canonical" },
                "run": run, "arm": arm, "seed": seed, "iteration": it, "suite": "kitchen",
                "protocol": {"episodes_per_task": 2, "horizon": 280, "sigma_eval": 0.25, "scan_seed": 1, "noise_seed": 1},
                "instrument": {"id": "lab", "host": "h", "device": "cpu", "cpu": "c", "threads": 1,
                               "block_rows": 8, "intra_op_threads": 1, "build": "b", "precision": "fp32"},
                "weights_sha256": if it == 0 { "base".to_string() } else { format!("{run}-{it}") },
                "tasks": [{"task": 0, "name": "kitchen-complete", "instruction": "", "successes": 0,
                           "episodes": 2, "outcomes": [
                    {"episode": 0, "success": false, "steps": 280, "return": m - sd},
                    {"episode": 1, "success": false, "steps": 280, "return": m + sd}]}]
            });
            std::fs::write(scans.join(format!("iter_{it:06}.json")), v.to_string()).unwrap();
        }
    }
    check_kitchen(&json(&["screen", runs.to_str().unwrap()]));
    // A RETURNS.csv goes with nothing else.
    let t = write(
        dir.path(),
        "RETURNS.csv",
        "family,arm,seed,final_return,eval_sd\nk,F,1,1.0,0.1\n",
    );
    let (rc, _, err) = flowgate(&["screen", t.to_str().unwrap(), runs.to_str().unwrap()]);
    assert_eq!(rc, 1);
    assert!(err.contains("screen it alone"), "{err}");
}
