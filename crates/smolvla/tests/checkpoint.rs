//! LeRobot directories in and out: the full-size parameter count by building the model, errors
//! that name a missing / unexpected / mis-shaped tensor, and a saved directory that Python's
//! `safetensors` (and, where `.venv-lerobot` exists, LeRobot itself) reads by LeRobot's names.

mod common;

use std::path::Path;
use std::process::Command;

use common::{build, close, fixture_dir, lerobot_python, oracle_python, Fixture};
use smolvla::checkpoint::{load_weights, read_config, save_config, save_weights};
use smolvla::{Init, SmolVla, SmolVlaConfig};
use tch::{nn::VarStore, Device, Kind, Tensor};

/// lerobot 0.6.1's default SmolVLA, built here with free (zero) initial values in bf16:
/// 450,046,176 parameters, 99,880,992 of them trainable under its defaults.
#[test]
fn default_model_has_lerobots_450m_parameters() {
    let mut vs = VarStore::new(Device::Cpu);
    vs.set_kind(Kind::BFloat16);
    let _m = SmolVla::new(&vs.root(), &SmolVlaConfig::default(), Init::Zeros).unwrap();
    let vars = vs.variables();
    let total: i64 = vars.values().map(|t| t.numel() as i64).sum();
    let trainable: i64 = vars
        .values()
        .filter(|t| t.requires_grad())
        .map(|t| t.numel() as i64)
        .sum();
    assert_eq!(total, 450_046_176);
    assert_eq!(trainable, 99_880_992);
    assert!(vars.values().all(|t| t.kind() == Kind::BFloat16));
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

fn rewrite_weights(dir: &Path, edit: impl FnOnce(&mut Vec<(String, Tensor)>)) {
    let file = dir.join("model.safetensors");
    let (mut named, meta) =
        policy::weights::deserialize(&std::fs::read(&file).unwrap(), "m").unwrap();
    edit(&mut named);
    std::fs::write(&file, policy::weights::serialize(&named, &meta).unwrap()).unwrap();
}

fn load_error(dir: &Path) -> String {
    let (cfg, _) = read_config(dir).unwrap();
    let vs = VarStore::new(Device::Cpu);
    let _m = SmolVla::new(&vs.root(), &cfg, Init::Zeros).unwrap();
    load_weights(&vs, &cfg, &dir.join("model.safetensors"))
        .unwrap_err()
        .to_string()
}

#[test]
fn load_names_missing_unexpected_and_misshaped_tensors() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("lr");
    copy_dir(&fixture_dir().join("lerobot"), &dir);
    let gone = "model.vlm_with_expert.lm_expert.layers.1.self_attn.k_proj.weight";
    let bent = "model.state_proj.weight";
    rewrite_weights(&dir, |n| {
        n.retain(|(k, _)| k != gone);
        n.push((
            "model.extra.weight".into(),
            Tensor::zeros([2], (Kind::Float, Device::Cpu)),
        ));
        for (k, t) in n.iter_mut() {
            if k == bent {
                *t = Tensor::zeros([3, 3], (Kind::Float, Device::Cpu));
            }
        }
    });
    let e = load_error(&dir);
    assert!(e.contains(&format!("missing tensor {gone}")), "{e}");
    assert!(e.contains("unexpected tensor model.extra.weight"), "{e}");
    assert!(
        e.contains(&format!("tensor {bent} has shape [3, 3]")),
        "{e}"
    );
    assert!(
        e.contains("model.safetensors"),
        "the error names the file: {e}"
    );
}

#[test]
fn config_errors_name_the_file_and_field() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("lr");
    copy_dir(&fixture_dir().join("lerobot"), &dir);
    let text = std::fs::read_to_string(dir.join("config.json")).unwrap();
    // An unsupported attention mode is refused, naming the file and the field.
    std::fs::write(
        dir.join("config.json"),
        text.replace("\"cross_attn\"", "\"self_attn\""),
    )
    .unwrap();
    let e = read_config(&dir).unwrap_err().to_string();
    assert!(
        e.contains("config.json") && e.contains("attention_mode"),
        "{e}"
    );
    // A backbone other than SmolVLM2-500M needs its sizes written out.
    let other = text.replace(
        "HuggingFaceTB/SmolVLM2-500M-Video-Instruct",
        "someone/other-vlm",
    );
    std::fs::write(dir.join("config.json"), other).unwrap();
    std::fs::remove_file(dir.join("vlm_config.json")).unwrap();
    let e = read_config(&dir).unwrap_err().to_string();
    assert!(
        e.contains("vlm_config.json") && e.contains("someone/other-vlm"),
        "{e}"
    );
}

/// Saves the fixture's model the way flowgate writes SmolVLA checkpoints and checks the result
/// loads back bit for bit, and that Python reads it under LeRobot's names.
#[test]
fn saved_directory_keeps_lerobots_names() {
    let src = fixture_dir().join("lerobot");
    let b = build(&src);
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("saved");
    copy_dir(&src, &out);
    save_weights(&b.vs, &b.cfg, &out.join("model.safetensors")).unwrap();
    save_config(&out, &b.cfg, &b.io).unwrap();

    let again = build(&out);
    let f = Fixture::load(&fixture_dir());
    // Bit for bit against the model it was saved from (the committed fixture itself may be a
    // few ulps off on another machine's kernels: parity.rs bounds that).
    let chunk = |m: &SmolVla| {
        m.sample_actions(&f.inputs(), &f.get("noise"))
            .unwrap()
            .actions()
    };
    close(
        "reloaded chunk",
        &chunk(&again.model),
        &chunk(&b.model),
        0.0,
    );

    let py = oracle_python().expect(
        "a Python with safetensors and numpy (FLOWGATE_PYTHON or .venv, made by scripts/test.sh)",
    );
    let check = r#"
import sys
from safetensors.numpy import load_file
a, b = load_file(sys.argv[1]), load_file(sys.argv[2])
assert sorted(a) == sorted(b), sorted(set(a) ^ set(b))
for k in a:
    assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and (a[k] == b[k]).all(), k
print(len(a), "tensors equal by LeRobot name")
"#;
    let status = Command::new(py)
        .args(["-c", check])
        .arg(src.join("model.safetensors"))
        .arg(out.join("model.safetensors"))
        .status()
        .unwrap();
    assert!(status.success(), "Python safetensors check failed");

    match lerobot_python() {
        Some(py) => {
            let script = common::repo_root().join("scripts/lerobot/make_fixture.py");
            let status = Command::new(py)
                .arg(script)
                .arg("--load")
                .arg(&out)
                .status()
                .unwrap();
            assert!(
                status.success(),
                "LeRobot could not load the saved directory"
            );
        }
        None => eprintln!(
            "\n*** SKIPPED the LeRobot from_pretrained check: .venv-lerobot is absent \
             (scripts/setup-lerobot.sh); the safetensors-name check ran. ***\n"
        ),
    }
}
