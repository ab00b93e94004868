//! Helpers shared by the flowgate integration tests: run the built binary in a directory, and
//! read what it said.

use std::path::Path;
use std::process::{Command, Output};

/// Runs the built `flowgate` with `args` in `dir`.
pub fn flowgate(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flowgate"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("flowgate runs")
}

/// Its stdout, then its stderr.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Its text, asserting that it succeeded (the text is the assertion's message).
pub fn ok(o: &Output) -> String {
    let t = text(o);
    assert!(o.status.success(), "{t}");
    t
}
