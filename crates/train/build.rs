include!("../../build-support/torch_rpath.rs");
include!("../../build-support/mujoco_rpath.rs");
fn main() {
    emit_torch_rpath();
    emit_mujoco_rpath();
    // The code version recorded in configs, checkpoints and instruments.
    let git = std::process::Command::new("git")
        .args(["describe", "--always", "--dirty", "--abbrev=12"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=FLOWGATE_GIT={git}");
    println!("cargo:rerun-if-changed=../../.git/HEAD");
    println!("cargo:rerun-if-changed=../../.git/index");
}
