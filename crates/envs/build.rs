//! Links MuJoCo with an rpath and embeds gymnasium's locomotion models.
//!
//! The MJCF files come from the gymnasium 1.4.0 wheel that scripts/setup-mujoco.sh installs
//! (`FLOWGATE_GYM_MUJOCO_ASSETS`, set in .cargo/config.toml); they are copied into the build,
//! so the binary needs no Python at run time. Each file's SHA-256 is pinned: another
//! gymnasium's model would silently change the tasks, so it fails the build instead.

include!("../../build-support/mujoco_rpath.rs");

use sha2::{Digest, Sha256};

/// (file, SHA-256) of each model, as gymnasium 1.4.0 ships them.
const MODELS: [(&str, &str); 5] = [
    (
        "hopper.xml",
        "3ce93a055ffdcd83c0c701d2400768e40d2cbb9532f3c4ae33377c27f8b39f9e",
    ),
    (
        "walker2d_v5.xml",
        "6bed53a6cc3ca73c4fe8ac3486d3b4228927264a6454f4ef16d3eed3c58bc09d",
    ),
    (
        "half_cheetah.xml",
        "11797a5d69e8ac955e89ca6fdd3a0087f1c990094fda401ac51420de1b6c5494",
    ),
    (
        "ant.xml",
        "cd5f83ef0ea35b0969e65d360c5bacd5b74ccaef6b27e4433b5168c605e3e2be",
    ),
    (
        "humanoid.xml",
        "85816f372c826d2094b4a598918233bd9c5843b2439119eece2733bdc2e0d073",
    ),
];

const FIX: &str = "run scripts/setup.sh (or scripts/setup-mujoco.sh) from the repository root";

fn main() {
    emit_mujoco_rpath();
    match std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        Ok(dir) if std::path::Path::new(&dir).join("libmujoco.so").exists() => {}
        Ok(dir) => panic!("MuJoCo 3.17.0 is not set up: {dir}/libmujoco.so is missing; {FIX}"),
        Err(_) => panic!("MUJOCO_DYNAMIC_LINK_DIR is not set (.cargo/config.toml sets it); {FIX}"),
    }
    println!("cargo:rerun-if-env-changed=FLOWGATE_GYM_MUJOCO_ASSETS");
    let assets = std::env::var("FLOWGATE_GYM_MUJOCO_ASSETS").unwrap_or_else(|_| {
        panic!("FLOWGATE_GYM_MUJOCO_ASSETS is not set (.cargo/config.toml sets it); {FIX}")
    });
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    for (file, want) in MODELS {
        let src = std::path::Path::new(&assets).join(file);
        println!("cargo:rerun-if-changed={}", src.display());
        let bytes = std::fs::read(&src).unwrap_or_else(|e| panic!("{}: {e}; {FIX}", src.display()));
        let got: String = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        if got != want {
            panic!(
                "{}: SHA-256 {got}, expected {want} (gymnasium 1.4.0's file); {FIX}",
                src.display()
            );
        }
        std::fs::write(out.join(file), &bytes)
            .unwrap_or_else(|e| panic!("writing {file} into OUT_DIR: {e}"));
    }
}
