//! Shared by the bridge tests: where the Meta-World venv's Python is.

use std::path::PathBuf;

/// `$FLOWGATE_METAWORLD_PYTHON`, else `<workspace>/.venv-metaworld/bin/python`; panics with
/// the fix when it is missing (these tests never skip).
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
