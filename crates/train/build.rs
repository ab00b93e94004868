include!("../../build-support/torch_rpath.rs");
include!("../../build-support/mujoco_rpath.rs");
fn main() {
    emit_torch_rpath();
    emit_mujoco_rpath();
    // The code version recorded in configs, checkpoints and instruments.
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let version = git(&["describe", "--always", "--dirty", "--abbrev=12"]);
    println!(
        "cargo:rustc-env=FLOWGATE_GIT={}",
        version.as_deref().unwrap_or("unknown")
    );
    // HEAD and the index as git names them (in a worktree they are not under `.git/`): a path
    // that does not exist would rerun this script, and rebuild the crate, on every build.
    for name in ["HEAD", "index"] {
        if let Some(p) = git(&["rev-parse", "--path-format=absolute", "--git-path", name]) {
            println!("cargo:rerun-if-changed={p}");
        }
    }
}
