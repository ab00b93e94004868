//! Shared by the envs integration tests: where the Meta-World venv's Python is, and the
//! observe and step calls the tests make.

use std::path::PathBuf;

use envs::{EnvError, StepOut, VecEnv};

/// `$FLOWGATE_METAWORLD_PYTHON`, else `<workspace>/.venv-metaworld/bin/python`; panics with
/// the fix when it is missing (these tests never skip).
#[allow(dead_code)]
pub fn python() -> PathBuf {
    let p = std::env::var_os("FLOWGATE_METAWORLD_PYTHON")
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv-metaworld/bin/python")
        });
    assert!(
        p.exists(),
        "the bridge tests need the Meta-World venv's Python at {} (run scripts/setup-metaworld.sh \
         or set FLOWGATE_METAWORLD_PYTHON)",
        p.display()
    );
    p
}

/// `$FLOWGATE_MUJOCO_PYTHON`, else `<workspace>/.venv-mujoco/bin/python` (gymnasium's MuJoCo
/// envs, the locomotion oracle); panics with the fix when it is missing (never skips).
#[allow(dead_code)]
pub fn mujoco_python() -> PathBuf {
    let p = std::env::var_os("FLOWGATE_MUJOCO_PYTHON")
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv-mujoco/bin/python")
        });
    assert!(
        p.exists(),
        "gymnasium's MuJoCo envs are needed at {} (run scripts/setup-mujoco.sh or set \
         FLOWGATE_MUJOCO_PYTHON)",
        p.display()
    );
    p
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
