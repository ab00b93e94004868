//! Shared by the SmolVLA tests: the committed LeRobot fixture and how to build the model from it.
#![allow(dead_code)]

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use smolvla::checkpoint::{load_weights, read_config, Io};
use smolvla::model::PrefixInputs;
use smolvla::{Init, SmolVla, SmolVlaConfig};
use tch::{nn::VarStore, Device, Kind, Tensor};

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The committed fixture (scripts/lerobot/make_fixture.py --variant tiny).
pub fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny")
}

pub struct Fixture {
    pub t: HashMap<String, Tensor>,
    pub meta: BTreeMap<String, String>,
}

impl Fixture {
    pub fn load(dir: &Path) -> Fixture {
        let file = dir.join("fixture.safetensors");
        let bytes = std::fs::read(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        let (named, meta) = policy::weights::deserialize(&bytes, "fixture").unwrap();
        Fixture {
            t: named.into_iter().collect(),
            meta,
        }
    }

    pub fn get(&self, k: &str) -> Tensor {
        self.t
            .get(k)
            .unwrap_or_else(|| panic!("fixture has no tensor {k}"))
            .shallow_clone()
    }

    pub fn tasks(&self) -> Vec<String> {
        serde_json::from_str(&self.meta["tasks"]).unwrap()
    }

    /// The preprocessed inputs exactly as LeRobot fed its model.
    pub fn inputs(&self) -> PrefixInputs {
        PrefixInputs {
            images: vec![self.get("in.image.0"), self.get("in.image.1")],
            image_masks: vec![
                self.get("in.image_mask.0").to_kind(Kind::Bool),
                self.get("in.image_mask.1").to_kind(Kind::Bool),
            ],
            lang_tokens: self.get("in.lang_tokens"),
            lang_masks: self.get("in.lang_masks").to_kind(Kind::Bool),
            state: self.get("in.state"),
        }
    }
}

pub struct Built {
    pub vs: VarStore,
    pub model: SmolVla,
    pub cfg: SmolVlaConfig,
    pub io: Io,
}

/// Reads a LeRobot directory's config and weights into a fresh fp32 model on the CPU.
pub fn build(lerobot_dir: &Path) -> Built {
    let (cfg, io) = read_config(lerobot_dir).unwrap();
    let vs = VarStore::new(Device::Cpu);
    let model = SmolVla::new(&vs.root(), &cfg, Init::Zeros).unwrap();
    load_weights(&vs, &cfg, &lerobot_dir.join("model.safetensors")).unwrap();
    Built { vs, model, cfg, io }
}

pub fn max_abs(a: &Tensor, b: &Tensor) -> f64 {
    assert_eq!(a.size(), b.size(), "shapes differ");
    (a.to_kind(Kind::Double) - b.to_kind(Kind::Double))
        .abs()
        .max()
        .double_value(&[])
}

/// Asserts `got` is within `tol` (max abs) of `want`, naming the quantity.
pub fn close(what: &str, got: &Tensor, want: &Tensor, tol: f64) {
    let d = max_abs(got, want);
    let scale = want.to_kind(Kind::Double).abs().max().double_value(&[]);
    eprintln!("{what}: max abs diff {d:.3e} (max |want| {scale:.3})");
    assert!(d <= tol, "{what}: max abs diff {d:e} > {tol:e}");
}

/// The LeRobot venv's Python, when scripts/setup-lerobot.sh has made it.
pub fn lerobot_python() -> Option<PathBuf> {
    let p = repo_root().join(".venv-lerobot/bin/python");
    p.exists().then_some(p)
}

/// A Python with `safetensors` and numpy (the CI oracle venv), if there is one.
pub fn oracle_python() -> Option<PathBuf> {
    let candidates = [
        std::env::var_os("FLOWGATE_PYTHON").map(PathBuf::from),
        Some(repo_root().join(".venv/bin/python")),
    ];
    candidates.into_iter().flatten().find(|p| {
        std::process::Command::new(p)
            .args(["-c", "import safetensors.numpy, numpy"])
            .status()
            .is_ok_and(|s| s.success())
    })
}
