//! `flowgate policy info | sample` end to end.

mod common;

use std::path::PathBuf;

use common::{flowgate, ok, text};

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../smolvla/tests/fixtures/tiny")
}

#[test]
fn info_counts_smolvla_like_lerobot() {
    let dir = tempfile::tempdir().unwrap();
    let out = ok(&flowgate(
        dir.path(),
        &["policy", "info", "--set", "policy.kind=smolvla", "--json"],
    ));
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let group = |g: &str| {
        v["groups"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["group"] == g)
            .unwrap_or_else(|| panic!("no group {g}"))
            .clone()
    };
    assert_eq!(group("vision")["params"], 86_433_024);
    assert_eq!(group("expert")["trainable"], 98_245_840);
    assert_eq!(group("lm_head")["frozen"], 47_308_800);
    // The paper's LoRA adapters: 16 layers × rank 8 × (1920 + 1280 + 1280 + 1920).
    assert_eq!(group("lora")["trainable"], 819_200);
    // Arm R's noise head at the paper's geometry (K = 10, prefix 960, chunk 50 × 32): its 170,848.
    assert_eq!(group("heads.noise")["params"], 170_848);
    // The model's own 450,046,176 plus the adapters and the heads flowgate attaches.
    let heads = group("heads.value")["params"].as_i64().unwrap()
        + group("heads.noise")["params"].as_i64().unwrap();
    assert_eq!(
        v["total"]["params"].as_i64().unwrap(),
        450_046_176 + 819_200 + heads
    );
    assert_eq!(v["total"]["frozen"].as_i64().unwrap(), 350_165_184);

    let t = ok(&flowgate(
        dir.path(),
        &[
            "policy",
            "info",
            "--set",
            "policy.smolvla.train_expert_only=false",
            "--set",
            "policy.smolvla.freeze_vision_encoder=false",
        ],
    ));
    assert!(t.contains("policy: smolvla") && t.contains("vision"), "{t}");
}

#[test]
fn info_counts_the_mlp_policy_by_building_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = ok(&flowgate(dir.path(), &["policy", "info", "--json"]));
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["kind"], "mlp");
    let frozen: Vec<&str> = v["groups"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["trainable"] == 0)
        .map(|r| r["group"].as_str().unwrap())
        .collect();
    assert!(
        frozen.contains(&"instr") && frozen.contains(&"norm"),
        "{frozen:?}"
    );
    assert!(v["total"]["params"].as_i64().unwrap() > 100_000);
}

#[test]
fn info_refuses_an_unknown_field_or_kind() {
    let dir = tempfile::tempdir().unwrap();
    let o = flowgate(
        dir.path(),
        &["policy", "info", "--set", "policy.smolvla.no_such=1"],
    );
    assert!(!o.status.success());
    assert!(text(&o).contains("policy.smolvla.no_such"), "{}", text(&o));
    let o = flowgate(
        dir.path(),
        &["policy", "info", "--set", "policy.kind=transformer"],
    );
    assert!(
        !o.status.success() && text(&o).contains("policy.kind"),
        "{}",
        text(&o)
    );
}

#[test]
fn sample_reproduces_the_lerobot_fixture() {
    let dir = tempfile::tempdir().unwrap();
    let f = fixture();
    let out = dir.path().join("out.safetensors");
    let t = ok(&flowgate(
        dir.path(),
        &[
            "policy",
            "sample",
            "--checkpoint",
            f.join("lerobot").to_str().unwrap(),
            "--inputs",
            f.join("fixture.safetensors").to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--compare",
            f.join("fixture.safetensors").to_str().unwrap(),
        ],
    ));
    assert!(
        t.contains("traj.x") && t.contains("actions.unnormalized"),
        "{t}"
    );
    assert!(t.contains("tensors compared"), "{t}");
    assert!(out.exists());
}
