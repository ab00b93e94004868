//! The worker script, embedded in the binary and written out where Python can run it.
//!
//! The file goes to `<cache>/flowgate/flowgate_worker-<hash>.py`, where `<cache>` is
//! `$FLOWGATE_CACHE_DIR`, else `$XDG_CACHE_HOME`, else `$HOME/.cache`, else the temp dir; the
//! hash is of the content, so binaries of different versions never share a file and an
//! existing file is reused. It is written to a temporary name and renamed into place, so a
//! worker never runs a half-written script.

use std::io::Write;
use std::path::PathBuf;

/// The worker's source (`crates/envs/python/flowgate_worker.py`).
pub const SOURCE: &str = include_str!("../../python/flowgate_worker.py");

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

/// Writes the script if it is not there yet (or differs) and returns its path.
pub fn installed_path() -> std::io::Result<PathBuf> {
    let dir = cache_dir();
    let path = dir.join(format!("flowgate_worker-{:016x}.py", content_hash(SOURCE)));
    if std::fs::read(&path).is_ok_and(|b| b == SOURCE.as_bytes()) {
        return Ok(path);
    }
    std::fs::create_dir_all(&dir)
        .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", dir.display())))?;
    let tmp = dir.join(format!(
        ".flowgate_worker-{}-{:?}.tmp",
        std::process::id(),
        std::thread::current().id()
    ));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(SOURCE.as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, &path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        std::io::Error::new(e.kind(), format!("{}: {e}", path.display()))
    })?;
    Ok(path)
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
        let line = format!("VERSION = {}", super::super::protocol::VERSION);
        assert!(SOURCE.lines().any(|l| l == line), "worker lacks `{line}`");
        for tags in [
            "HELLO, RESET, STEP, EXPERT, CLOSE = 1, 2, 3, 4, 5",
            "SPEC, OBS, STEPPED, ACTIONS, BYE, ERROR = 101, 102, 103, 104, 105, 255",
        ] {
            assert!(SOURCE.contains(tags), "worker lacks `{tags}`");
        }
    }
}
