//! Atomic file replacement: write to a temporary name in the same directory, fsync, rename over
//! the target, fsync the directory. A reader sees either the old file or the whole new one, and a
//! crash leaves at most a stray `.NAME.tmp-*` file that no reader looks at.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{CkptError, Result};

/// Replaces `path` with `bytes` atomically (the trainer uses this for config.json, scans and log
/// rewrites as well as checkpoint files).
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<()> {
    atomic_write_with(path, |w| w.write_all(bytes))
}

/// Like [`atomic_write`], with the content streamed by `fill` (for files too large to build in
/// memory first). If `fill` fails, the temporary file is removed and the target is untouched.
pub fn atomic_write_with(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<()> {
    let tmp = temp_name(path)?;
    let result = (|| {
        let file = File::create(&tmp).map_err(CkptError::io("create", &tmp))?;
        let mut w = BufWriter::with_capacity(1 << 20, file);
        fill(&mut w).map_err(CkptError::io("write", &tmp))?;
        let file = w
            .into_inner()
            .map_err(|e| CkptError::io("write", &tmp)(e.into_error()))?;
        file.sync_all().map_err(CkptError::io("fsync", &tmp))?;
        drop(file);
        fs::rename(&tmp, path).map_err(CkptError::io("rename into place", path))?;
        sync_dir(parent_of(path))
    })();
    if result.is_err() {
        // Best effort: the temporary name is never read, so failing to remove it loses nothing.
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Fsyncs a directory so that a rename inside it survives a crash.
pub fn sync_dir(dir: &Path) -> Result<()> {
    let d = File::open(dir).map_err(CkptError::io("open directory", dir))?;
    d.sync_all().map_err(CkptError::io("fsync directory", dir))
}

/// True for the temporary names [`atomic_write`] uses, so directory scans can ignore them.
pub fn is_temp_name(file_name: &str) -> bool {
    file_name.starts_with('.') && file_name.contains(".tmp-")
}

fn parent_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

fn temp_name(path: &Path) -> Result<PathBuf> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| CkptError::BadFileName {
            name: path.display().to_string(),
            reason: "an atomic write needs a UTF-8 file name",
        })?;
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    Ok(parent_of(path).join(format!(".{name}.tmp-{}-{n}", std::process::id())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_content_and_leaves_no_temp_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("config.json");
        atomic_write(&p, b"old").unwrap();
        atomic_write(&p, b"new content").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"new content");
        let names: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert_eq!(names, vec!["config.json".to_string()]);
    }

    #[test]
    fn failed_fill_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("log.jsonl");
        atomic_write(&p, b"line 1\n").unwrap();
        let err = atomic_write_with(&p, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(format!("{err}").contains("write"), "{err}");
        assert_eq!(fs::read(&p).unwrap(), b"line 1\n");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn missing_directory_is_an_error_naming_the_temp_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("nope").join("x.json");
        let err = atomic_write(&p, b"x").unwrap_err();
        assert!(format!("{err}").contains("nope"), "{err}");
    }

    #[test]
    fn temp_names_are_recognised() {
        assert!(is_temp_name(".model.safetensors.tmp-12-0"));
        assert!(!is_temp_name("model.safetensors"));
    }
}
