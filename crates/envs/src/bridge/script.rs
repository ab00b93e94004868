//! The worker script and its modules, embedded in the binary and written out where Python can
//! run them.
//!
//! The files go to `<cache>/flowgate/worker-<hash>/`, where `<cache>` is `$FLOWGATE_CACHE_DIR`,
//! else `$XDG_CACHE_HOME`, else `$HOME/.cache`, else the temp dir; the hash is of every file's
//! name and content, so binaries of different versions never share a folder and an existing
//! one is reused. Each file is written to a temporary name and renamed into place, so a worker
//! never runs a half-written script; the worker imports its modules (e.g. `flowgate_libero`)
//! from its own folder.

use std::io::Write;
use std::path::PathBuf;

/// The worker's source (`crates/envs/python/flowgate_worker.py`).
pub const SOURCE: &str = include_str!("../../python/flowgate_worker.py");

/// The worker's protocol module: constants, errors, frame writing
/// (`crates/envs/python/flowgate_wire.py`).
pub const WIRE: &str = include_str!("../../python/flowgate_wire.py");

/// Every file of the worker: the script, the modules it always imports, then those it imports
/// on demand.
pub const FILES: [(&str, &str); 7] = [
    ("flowgate_worker.py", SOURCE),
    ("flowgate_wire.py", WIRE),
    (
        "flowgate_slots.py",
        include_str!("../../python/flowgate_slots.py"),
    ),
    (
        "flowgate_robotics.py",
        include_str!("../../python/flowgate_robotics.py"),
    ),
    (
        "flowgate_libero.py",
        include_str!("../../python/flowgate_libero.py"),
    ),
    (
        "flowgate_libero_experts.py",
        include_str!("../../python/flowgate_libero_experts.py"),
    ),
    (
        "flowgate_robotics_experts.py",
        include_str!("../../python/flowgate_robotics_experts.py"),
    ),
];

/// FNV-1a, 64 bit: a content tag for the file name, not a security measure.
fn content_hash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Where the script is written.
pub fn cache_dir() -> PathBuf {
    let var = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    if let Some(d) = var("FLOWGATE_CACHE_DIR") {
        return d;
    }
    var("XDG_CACHE_HOME")
        .or_else(|| var("HOME").map(|h| h.join(".cache")))
        .unwrap_or_else(std::env::temp_dir)
        .join("flowgate")
}

/// Writes the worker's files if they are not there yet (or differ) and returns the script's
/// path.
pub fn installed_path() -> std::io::Result<PathBuf> {
    let tag = FILES.iter().fold(String::new(), |mut t, (name, text)| {
        t.push_str(name);
        t.push('\0');
        t.push_str(text);
        t.push('\0');
        t
    });
    let dir = cache_dir().join(format!("worker-{:016x}", content_hash(&tag)));
    std::fs::create_dir_all(&dir)
        .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", dir.display())))?;
    for (name, text) in FILES {
        write_file(&dir, name, text)?;
    }
    Ok(dir.join(FILES[0].0))
}

/// Writes `dir/name` atomically unless it already holds `text`.
fn write_file(dir: &std::path::Path, name: &str, text: &str) -> std::io::Result<()> {
    let path = dir.join(name);
    if std::fs::read(&path).is_ok_and(|b| b == text.as_bytes()) {
        return Ok(());
    }
    let tmp = dir.join(format!(
        ".{name}-{}-{:?}.tmp",
        std::process::id(),
        std::thread::current().id()
    ));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, &path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        std::io::Error::new(e.kind(), format!("{}: {e}", path.display()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_matches_the_published_test_vectors() {
        assert_eq!(content_hash(""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(content_hash("a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(content_hash("foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn the_embedded_script_speaks_this_protocol_version() {
        // The constants live in the worker's protocol module.
        let line = format!("VERSION = {}", super::super::protocol::VERSION);
        assert!(WIRE.lines().any(|l| l == line), "worker lacks `{line}`");
        for tags in [
            "HELLO, RESET, STEP, EXPERT, CLOSE = 1, 2, 3, 4, 5",
            "SPEC, OBS, STEPPED, ACTIONS, BYE, ERROR = 101, 102, 103, 104, 105, 255",
            "FLAG_SUCCESS, FLAG_TERMINATED, FLAG_TRUNCATED, FLAG_FAILED = 1, 2, 4, 8",
        ] {
            assert!(WIRE.contains(tags), "worker lacks `{tags}`");
        }
        // The failed-episode stderr line is the one the bridge parses.
        let line = format!(
            "FAILED_LINE = \"{}{{slot}} failed: {{reason}}\"",
            super::super::protocol::FAILED_LINE_PREFIX
        );
        assert!(WIRE.lines().any(|l| l == line), "worker lacks `{line}`");
    }
}
