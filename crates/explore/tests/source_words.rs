//! The paper's code-level claim (appendix "Controller": on the word), made a test: no file of
//! this crate's source (modules, benches, examples, build script, manifest) names the benchmark
//! unit a slot happens to be bound to.

use std::path::{Path, PathBuf};

fn files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let p = e.expect("directory entry").path();
        if p.is_dir() {
            files(&p, out);
        } else {
            out.push(p);
        }
    }
}

#[test]
fn crate_source_contains_no_task_identifier() {
    let word = ["ta", "sk"].concat();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut all = Vec::new();
    files(&root.join("src"), &mut all);
    // Everything that is built into or alongside the crate, not only its modules.
    for extra in ["benches", "examples"] {
        if root.join(extra).is_dir() {
            files(&root.join(extra), &mut all);
        }
    }
    for extra in ["build.rs", "Cargo.toml"] {
        if root.join(extra).is_file() {
            all.push(root.join(extra));
        }
    }
    assert!(
        all.len() >= 8,
        "expected the crate's modules, found {all:?}"
    );
    let mut hits = Vec::new();
    for f in &all {
        let text = std::fs::read_to_string(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        for (i, line) in text.lines().enumerate() {
            if line.to_lowercase().contains(&word) {
                hits.push(format!("{}:{}: {line}", f.display(), i + 1));
            }
        }
    }
    assert!(hits.is_empty(), "found {word:?}:\n{}", hits.join("\n"));
}
