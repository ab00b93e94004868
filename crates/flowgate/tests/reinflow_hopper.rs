//! The ReinFlow re-run's pipeline on Hopper at a tiny size, end to end through the binary:
//! `teacher train` → `teacher rollout` → `pretrain --dataset` (ReFlow and ShortCut) →
//! `train` (arms F, R, K) → `collapse --by return` and `screen` on the run directories.

mod common;

use std::path::Path;

use common::{flowgate, ok, text};

const SUITE: &[&str] = &[
    "--set",
    "suite.name=mujoco:Hopper-v5",
    "--set",
    "suite.mujoco.horizon=40",
];

/// A teacher that trains for two iterations of 2 × 64 steps.
const TEACHER: &[&str] = &[
    "--set",
    "teacher.envs=2",
    "--set",
    "teacher.steps=64",
    "--set",
    "teacher.minibatches=4",
    "--set",
    "teacher.epochs=2",
    "--set",
    "teacher.max_steps=256",
    "--set",
    "teacher.eval_episodes=2",
    "--set",
    "teacher.target_return=1e6",
];

/// ReinFlow's locomotion geometry (chunk 4, all 4 executed, 4 denoising steps), tiny widths.
const POLICY: &[&str] = &[
    "--set",
    "policy.chunk=4",
    "--set",
    "policy.exec_steps=4",
    "--set",
    "policy.denoise_steps=4",
    "--set",
    "policy.hidden=32",
    "--set",
    "policy.depth=2",
    "--set",
    "policy.prefix_dim=16",
    "--set",
    "policy.value_hidden=[16]",
    "--set",
    "policy.pad_dim=3",
    "--set",
    "bc.epochs=2",
    "--set",
    "bc.batch_size=64",
    "--set",
    "scan.episodes_per_task=3",
    "--set",
    "scan.envs=3",
    "--set",
    "scan.threads=1",
];

fn args<'a>(head: &[&'a str], parts: &[&[&'a str]]) -> Vec<&'a str> {
    let mut v = head.to_vec();
    for p in parts {
        v.extend_from_slice(p);
    }
    v
}

fn teacher(dir: &Path, out: &str) -> String {
    ok(&flowgate(
        dir,
        &args(
            &["teacher", "train", "--quiet", "--out", out],
            &[SUITE, TEACHER],
        ),
    ))
}

// Long: one end-to-end story (teacher, dataset, pretrain, train, screen), each stage checked on
// the files the stage before wrote; as separate tests each would have to rerun its predecessors.
#[test]
fn teacher_dataset_pretrain_train_and_screen_on_hopper() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    // Teacher: two iterations, target out of reach, said loudly; the same seed gives the same
    // bits.
    let t = teacher(dir, "teacher");
    assert!(
        t.contains("did NOT reach its target") && t.contains("256 env steps"),
        "{t}"
    );
    teacher(dir, "teacher2");
    assert_eq!(
        std::fs::read(dir.join("teacher/teacher.safetensors")).unwrap(),
        std::fs::read(dir.join("teacher2/teacher.safetensors")).unwrap(),
        "same seed, same teacher"
    );
    let curve: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("teacher/teacher.json")).unwrap()).unwrap();
    assert_eq!(curve["outcome"]["iterations"], 2);
    assert_eq!(curve["outcome"]["reached"], false);

    // Dataset: 5 episodes of at most 40 steps.
    let r = ok(&flowgate(
        dir,
        &args(
            &[
                "teacher",
                "rollout",
                "--teacher",
                "teacher",
                "--out",
                "hopper.safetensors",
                "--episodes",
                "5",
            ],
            &[SUITE],
        ),
    ));
    assert!(r.contains("5 episodes"), "{r}");
    let data = train::dataset::Dataset::read(&dir.join("hopper.safetensors")).unwrap();
    assert_eq!(data.episodes().len(), 5);
    assert_eq!((data.obs_dim, data.act_dim), (11, 3));
    assert!(data.len() <= 200 && data.actions.iter().all(|a| a.abs() <= 1.0));

    // Pretraining from the dataset, both policy classes.
    for (out, flow) in [("pre", "reflow"), ("pre_sc", "shortcut")] {
        let set = format!("policy.flow={flow}");
        let p = ok(&flowgate(
            dir,
            &args(
                &[
                    "pretrain",
                    "--quiet",
                    "--dataset",
                    "hopper.safetensors",
                    "--out",
                    out,
                    "--set",
                    &set,
                ],
                &[SUITE, POLICY],
            ),
        ));
        assert!(p.contains("tare mean return"), "{p}");
        let cfg: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join(out).join("config.json")).unwrap())
                .unwrap();
        assert_eq!(cfg["demos"]["source"]["episodes"], 5, "{cfg}");
        assert_eq!(cfg["config"]["policy"]["flow"], flow);
    }

    // Fine-tuning: F at two seeds, R and K at one, two iterations each, a scan at each; F and K
    // behind a one-iteration learned-noise warm-up (the preset's is 8).
    for (name, arm, seed) in [
        ("F_s1", "F", "1"),
        ("F_s2", "F", "2"),
        ("R_s1", "R", "1"),
        ("K_s1", "K", "1"),
    ] {
        let arm_set = format!("arm.kind={arm}");
        let warm = format!("arm.learned_warmup={}", u8::from(arm != "R"));
        // As in the re-run's presets: after the warm-up F's and K's σ is the Euler step's std.
        let transition = if arm == "R" { "flow-sde" } else { "euler" };
        let transition = format!("arm.transition={transition}");
        let seed_set = format!("seed={seed}");
        let out = format!("runs/{name}");
        ok(&flowgate(
            dir,
            &args(
                &[
                    "train",
                    "--quiet",
                    "--pretrained",
                    "pre",
                    "--out",
                    &out,
                    "--set",
                    &arm_set,
                    "--set",
                    &seed_set,
                    "--set",
                    &warm,
                    "--set",
                    &transition,
                    "--set",
                    "run.iterations=2",
                    "--set",
                    "run.scan_every=1",
                    "--set",
                    "rollout.slots_per_task=2",
                    "--set",
                    "rollout.steps=4",
                    "--set",
                    "rollout.accumulation=1",
                    "--set",
                    "ppo.micro_batch=8",
                ],
                &[SUITE, POLICY],
            ),
        ));
    }

    // The warm-up: F's iteration 0 explores with the learned head; its mean σ becomes the
    // constant iteration 1 explores with.
    let log = std::fs::read_to_string(dir.join("runs/F_s1/log.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let c0 = lines[0]["arm"]["warmup_constant"].as_f64().unwrap();
    assert!(
        (c0 - lines[0]["sigma_mean"].as_f64().unwrap()).abs() < 1e-12,
        "{log}"
    );
    assert!(
        (lines[1]["sigma_mean"].as_f64().unwrap() - c0).abs() < 1e-6,
        "{log}"
    );
    assert!(
        (c0 - 0.25).abs() > 1e-3,
        "the constant is measured, not arm.fixed_sigma"
    );
    // The update replays the Euler chains under the same transition: the first ratio is 1.
    for l in &lines {
        assert_eq!(l["ratio_first"].as_f64(), Some(1.0), "{log}");
    }
    let cfg = std::fs::read_to_string(dir.join("runs/F_s1/config.json")).unwrap();
    assert!(cfg.contains(r#""transition": "euler""#), "{cfg}");

    // The return instruments on our own run directories.
    let c = ok(&flowgate(dir, &["collapse", "--by", "return", "runs"]));
    assert!(c.contains("Hopper-v5") && c.contains("common tare"), "{c}");
    let s = flowgate(dir, &["screen", "runs", "--json"]);
    let st = text(&s);
    assert!(s.status.success(), "{st}");
    let v: serde_json::Value = serde_json::from_slice(&s.stdout).unwrap();
    let arms: Vec<&str> = v["arms"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["arm"].as_str().unwrap())
        .collect();
    assert_eq!(arms, ["K", "R"], "{st}");
    // The report's return-families section: the owner table and both readings per pair.
    ok(&flowgate(
        dir,
        &["report", "runs", "--out", "rep", "--returns"],
    ));
    let md = std::fs::read_to_string(dir.join("rep/report.md")).unwrap();
    let sec = &md[md.find("## Return families").expect("section")..];
    assert!(
        sec.contains("half tare") || sec.contains("half-tare"),
        "{sec}"
    );
    for pair in ["| Hopper-v5 | R vs F |", "| Hopper-v5 | K vs F |"] {
        assert!(sec.contains(pair), "{sec}");
    }
    assert!(dir.join("rep/returns_Hopper-v5.png").is_file());
    for a in v["arms"].as_array().unwrap() {
        let f = a["fixed_mean"].as_f64().unwrap();
        let m = a["mean"].as_f64().unwrap();
        assert!((a["difference"].as_f64().unwrap() - (m - f)).abs() < 1e-9);
        assert_eq!(a["seeds"].as_array().unwrap().len(), 1);
    }
}
