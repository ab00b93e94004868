//! Shared by the envs integration tests: where the venvs' Pythons are (Meta-World, LIBERO,
//! gymnasium's MuJoCo envs), and the observe and step calls the tests make.

use std::path::PathBuf;

use envs::{EnvError, StepOut, VecEnv};

/// `$var`, else `<workspace>/<venv>/bin/python`; panics with the set-up script to run when it
/// is missing (these tests never skip: `scripts/test.sh` installs every venv).
fn venv_python(var: &str, venv: &str, what: &str, setup: &str) -> PathBuf {
    let p = std::env::var_os(var)
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../..")
                .join(venv)
                .join("bin/python")
        });
    assert!(
        p.exists(),
        "{what} {} (run {setup} or set {var})",
        p.display()
    );
    p
}

/// The Meta-World venv's Python (`$FLOWGATE_METAWORLD_PYTHON`, else `.venv-metaworld`).
#[allow(dead_code)]
pub fn python() -> PathBuf {
    venv_python(
        "FLOWGATE_METAWORLD_PYTHON",
        ".venv-metaworld",
        "the bridge tests need the Meta-World venv's Python at",
        "scripts/setup-metaworld.sh",
    )
}

/// The LIBERO venv's Python (`$FLOWGATE_LIBERO_PYTHON`, else `.venv-libero`).
#[allow(dead_code)]
pub fn libero_python() -> PathBuf {
    venv_python(
        "FLOWGATE_LIBERO_PYTHON",
        ".venv-libero",
        "the LIBERO tests need the LIBERO venv's Python at",
        "scripts/setup-libero.sh",
    )
}

/// gymnasium's MuJoCo envs, the locomotion oracle (`$FLOWGATE_MUJOCO_PYTHON`, else
/// `.venv-mujoco`).
#[allow(dead_code)]
pub fn mujoco_python() -> PathBuf {
    venv_python(
        "FLOWGATE_MUJOCO_PYTHON",
        ".venv-mujoco",
        "gymnasium's MuJoCo envs are needed at",
        "scripts/setup-mujoco.sh",
    )
}

/// The folder of the tests' own gymnasium envs (`flowgate_test_envs.py`).
#[allow(dead_code)]
pub fn test_envs_dir() -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .display()
        .to_string()
}

/// `kill -SIG pid`.
#[allow(dead_code)]
pub fn signal(pid: u32, sig: &str) {
    let st = std::process::Command::new("kill")
        .arg(format!("-{sig}"))
        .arg(pid.to_string())
        .status()
        .expect("run kill");
    assert!(st.success(), "kill -{sig} {pid} failed");
}

/// The current observation of `slot`.
#[allow(dead_code)]
pub fn obs(env: &dyn VecEnv, slot: usize) -> Vec<f32> {
    let mut o = vec![0.0; env.spec().obs_dim];
    env.observe(slot, &mut o).unwrap();
    o
}

/// One step of `slots` with actions `a`; panics on an error.
#[allow(dead_code)]
pub fn step(env: &mut dyn VecEnv, slots: &[usize], a: &[f32]) -> Vec<StepOut> {
    let mut out = vec![StepOut::default(); slots.len()];
    env.step(slots, a, &mut out).unwrap();
    out
}

/// The error of a step of `slots` with actions `a` (one output per slot); panics if it
/// succeeds.
#[allow(dead_code)]
pub fn step_err(env: &mut dyn VecEnv, slots: &[usize], a: &[f32]) -> EnvError {
    let mut out = vec![StepOut::default(); slots.len()];
    env.step(slots, a, &mut out).unwrap_err()
}
