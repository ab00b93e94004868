//! `flowgate campaign` on the local executor, end to end on a tiny campaign: the BC checkpoint,
//! every arm × seed as its own `flowgate train` process, repeat scans, the report; a second
//! invocation redoes nothing; an unfinished run is resumed (bit-exactly) and nothing else is
//! touched; a failing run is reported with its log tail and does not stop the others.

mod common;

use std::path::{Path, PathBuf};

use common::{flowgate, ok, text};

const TINY_SETS: &str = r#"["bc.demos_per_task=2", "bc.epochs=2", "bc.batch_size=128",
  "scan.episodes_per_task=2", "scan.envs=8", "rollout.slots_per_task=1", "rollout.steps=6",
  "rollout.accumulation=2", "ppo.micro_batch=20", "policy.hidden=64", "policy.depth=2",
  "policy.prefix_dim=32", "policy.value_hidden=[64, 32]"]"#;

fn campaign_text(pretrained: &str, arms: &str) -> String {
    format!(
        "name = \"tiny\"\noutput = \"out\"\niterations = 4\nscan_every = 2\nseeds = [1, 2]\n\
         [base]\nset = {TINY_SETS}\n[pretrained]\n{pretrained}\n{arms}\n\
         [repeats]\nnoise_seeds = [11, 12]\n[executor]\njobs = 2\n"
    )
}

const ARMS: &str = "[[arms]]\nname = \"F\"\nset = [\"arm.kind=F\"]\n\
                    [[arms]]\nname = \"F0.15\"\nset = [\"arm.kind=F\", \"arm.fixed_sigma=0.15\"]\nseeds = [1]\n";

fn sha(p: &Path) -> String {
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(p.join("manifest.json")).unwrap()).unwrap();
    m["files"]["model.safetensors"]["sha256"]
        .as_str()
        .unwrap()
        .to_string()
}

fn run_dir(root: &Path, name: &str) -> PathBuf {
    root.join("out/runs").join(name)
}

// Long: one campaign directory taken through a first run, a rerun, a resume and a failing run;
// each step asserts on the state the step before left, so the steps cannot be separate tests.
#[test]
fn campaign_runs_resumes_and_redoes_nothing_finished() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path();
    std::fs::write(root.join("tiny.toml"), campaign_text("make = true", ARMS)).unwrap();
    let t = ok(&flowgate(root, &["campaign", "tiny.toml", "--quiet"]));
    assert!(
        t.contains("campaign: 3/3 runs finished (0 already, 3 started, 0 resumed)"),
        "{t}"
    );
    // Three runs × two repeats, and two of the BC weights.
    assert!(t.contains("8 repeat scans taken; pretrained made"), "{t}");
    for run in ["F_s1", "F_s2", "F0.15_s1"] {
        let r = run_dir(root, run);
        assert!(r.join("ckpt/iter_000004/manifest.json").is_file(), "{run}");
        for s in [11, 12] {
            assert!(r
                .join(format!("scans/iter_000004_repeat_{s}.json"))
                .is_file());
        }
        let label: serde_json::Value =
            serde_json::from_slice(&std::fs::read(r.join("campaign.json")).unwrap()).unwrap();
        assert_eq!(label["arm"], run.split('_').next().unwrap());
    }
    assert!(root
        .join("out/pretrained/scans/iter_000000_repeat_12.json")
        .is_file());
    let md = std::fs::read_to_string(root.join("out/report/report.md")).unwrap();
    // The ablation is its own arm in the seed-level test, and the report names no absolute path.
    assert!(md.contains("| F vs F0.15 | "), "{md}");
    assert!(md.contains("| F0.15 | 1 | F0.15_s1 | 4 | 2,4 |"), "{md}");
    // Seed-level tests count runs that reached the campaign's iterations.
    assert!(
        md.contains("Target iteration 4 (the campaign's iterations)")
            && md.contains("Every run with a series reached it."),
        "{md}"
    );
    assert!(
        !md.contains(&root.display().to_string()),
        "absolute path in report"
    );
    for f in [
        "curves.png",
        "survival.png",
        "sigma.png",
        "movement_F_s1.png",
    ] {
        assert!(root.join("out/report").join(f).is_file(), "{f}");
    }

    // Again: nothing to do.
    let before = sha(&run_dir(root, "F_s2").join("ckpt/iter_000004"));
    let mtime = |p: PathBuf| std::fs::metadata(p).unwrap().modified().unwrap();
    let m_before = mtime(run_dir(root, "F_s2").join("ckpt/iter_000004/manifest.json"));
    let t = ok(&flowgate(root, &["campaign", "tiny.toml", "--quiet"]));
    assert!(t.contains("3/3 runs finished (3 already, 0 started, 0 resumed); 0 repeat scans taken; pretrained reused"), "{t}");

    // An unfinished run (its last checkpoint and scans gone) is resumed, bit-exactly.
    let f1 = run_dir(root, "F_s1");
    let final_sha = sha(&f1.join("ckpt/iter_000004"));
    std::fs::remove_dir_all(f1.join("ckpt/iter_000004")).unwrap();
    for e in std::fs::read_dir(f1.join("scans")).unwrap() {
        let p = e.unwrap().path();
        if p.file_name()
            .unwrap()
            .to_string_lossy()
            .starts_with("iter_000004")
        {
            std::fs::remove_file(p).unwrap();
        }
    }
    let plan = flowgate(root, &["campaign", "tiny.toml", "--plan"]);
    assert!(text(&plan).contains("to resume from 2"), "{}", text(&plan));
    let t = ok(&flowgate(root, &["campaign", "tiny.toml", "--quiet"]));
    assert!(
        t.contains("(2 already, 0 started, 1 resumed); 2 repeat scans taken"),
        "{t}"
    );
    assert_eq!(sha(&f1.join("ckpt/iter_000004")), final_sha);
    assert_eq!(sha(&run_dir(root, "F_s2").join("ckpt/iter_000004")), before);
    assert_eq!(
        mtime(run_dir(root, "F_s2").join("ckpt/iter_000004/manifest.json")),
        m_before
    );
    let stderr_log = std::fs::read_to_string(f1.join("stderr.log")).unwrap();
    assert!(stderr_log.contains("train --resume"), "{stderr_log}");

    // A run that fails (a trunk width the checkpoint does not have) is reported with its log
    // tail; the other run of the campaign finishes; the exit status is non-zero.
    let pre = root.join("out/pretrained");
    let bad = "[[arms]]\nname = \"F\"\nset = [\"arm.kind=F\"]\nseeds = [3]\n\
               [[arms]]\nname = \"Fwide\"\nset = [\"arm.kind=F\", \"policy.hidden=96\"]\nseeds = [1]\n";
    let dir2 = root.join("second");
    std::fs::create_dir_all(&dir2).unwrap();
    std::fs::write(
        dir2.join("bad.toml"),
        campaign_text(&format!("path = \"{}\"", pre.display()), bad),
    )
    .unwrap();
    let o = flowgate(&dir2, &["campaign", "bad.toml", "--quiet"]);
    let t = text(&o);
    assert!(!o.status.success(), "{t}");
    assert!(t.contains("FAILED Fwide_s1"), "{t}");
    assert!(
        t.contains("--- last lines of") && t.contains("policy"),
        "{t}"
    );
    assert!(t.contains("1/2 runs finished"), "{t}");
    assert!(dir2
        .join("out/runs/F_s3/ckpt/iter_000004/manifest.json")
        .is_file());
    assert!(dir2.join("out/report/report.md").is_file(), "{t}");
}

#[test]
fn campaign_file_errors_name_the_key_before_anything_runs() {
    let d = tempfile::tempdir().unwrap();
    let text_ = campaign_text("make = true", ARMS).replace(
        "\"arm.kind=F\"]\n[[",
        "\"arm.kind=F\", \"ppo.actr_lr=1\"]\n[[",
    );
    std::fs::write(d.path().join("c.toml"), text_).unwrap();
    let o = flowgate(d.path(), &["campaign", "c.toml"]);
    let t = text(&o);
    assert!(!o.status.success());
    assert!(t.contains("run F_s1") && t.contains("actr_lr"), "{t}");
    assert!(
        !d.path().join("out").exists(),
        "nothing may be written: {t}"
    );
    let o = flowgate(d.path(), &["campaign", "--preset", "nope"]);
    assert!(text(&o).contains("no preset \"nope\""), "{}", text(&o));
    let t = ok(&flowgate(
        d.path(),
        &["campaign", "--preset", "paper", "--plan", "--out", "p"],
    ));
    assert!(t.contains("F0.15_s2337") && t.contains("to start"), "{t}");
    // The paper's regime with its fp32-master pilot; today's fp32 campaign as `paper-fp32`.
    assert!(
        t.contains("F-fp32m_s1337") && t.contains("K-fp32m_s1337"),
        "{t}"
    );
    let t = ok(&flowgate(
        d.path(),
        &[
            "campaign",
            "--preset",
            "paper-fp32",
            "--plan",
            "--out",
            "p32",
        ],
    ));
    assert!(t.contains("F0.15_s2337") && !t.contains("fp32m"), "{t}");
}
