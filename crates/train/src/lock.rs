//! One writer per directory: an exclusive OS advisory lock (`flock`, through std's
//! [`File::try_lock`]) on a lock file inside every run directory a process writes, and on a
//! campaign's output root.
//!
//! The lock is taken before the first byte is written and held until the process ends; the kernel
//! drops it when the process dies, however it dies, so there is never a stale lock to clean up. A
//! second writer is refused with the holder's pid and command line, which the holder writes into
//! the lock file. Because nothing else can write the directory while the lock is held, every
//! temporary file of an atomic write found there belongs to a writer that died mid-write: taking
//! the lock removes them (docs/checkpoints.md, "Temporary files").

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::error::{Result, TrainError};

/// The lock file of a run directory.
pub const RUN_LOCK_FILE: &str = ".run.lock";
/// The lock file of a campaign's output root.
pub const CAMPAIGN_LOCK_FILE: &str = ".campaign.lock";

/// An exclusive lock on a directory, held until dropped (or the process ends).
#[derive(Debug)]
pub struct DirLock {
    file: File,
    path: PathBuf,
    /// Stale temporary files removed when the lock was taken.
    pub removed: Vec<PathBuf>,
}

/// Who holds a lock, as its lock file says.
fn holder(file: &mut File) -> String {
    // The holder writes its line right after taking the lock: give it a moment.
    for _ in 0..20 {
        let mut s = String::new();
        if file.seek(SeekFrom::Start(0)).is_ok() && file.read_to_string(&mut s).is_ok() {
            let s = s.trim();
            if !s.is_empty() {
                return s.to_string();
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    "a process that has not said who it is".into()
}

fn this_process() -> String {
    let args: Vec<String> = std::env::args().collect();
    format!("pid {} ({})", std::process::id(), args.join(" "))
}

impl DirLock {
    /// Takes the lock `lock_name` of `dir` (creating the directory), or refuses with the holder.
    /// `what` names the directory in messages (`run directory`, `campaign output`).
    pub fn take(dir: &Path, lock_name: &str, what: &str) -> Result<DirLock> {
        std::fs::create_dir_all(dir).map_err(TrainError::io(dir))?;
        let path = dir.join(lock_name);
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(TrainError::io(&path))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                return Err(TrainError::Locked {
                    path: dir.to_path_buf(),
                    what: what.into(),
                    holder: holder(&mut file),
                })
            }
            Err(TryLockError::Error(e)) => return Err(TrainError::io(&path)(e)),
        }
        let line = format!("{}\n", this_process());
        file.set_len(0)
            .and_then(|()| file.seek(SeekFrom::Start(0)))
            .and_then(|_| file.write_all(line.as_bytes()))
            .map_err(TrainError::io(&path))?;
        let removed = remove_stale_temps(dir)?;
        for p in &removed {
            eprintln!(
                "removed {}: the temporary file of a write that was interrupted",
                p.display()
            );
        }
        Ok(DirLock {
            file,
            path,
            removed,
        })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        // The file stays (removing it would let a second writer lock a new file while a third
        // still waits on the old one); only who-holds-it is cleared before the lock goes.
        let _ = self.file.set_len(0);
        let _ = self.file.unlock();
    }
}

/// Removes the temporary files of interrupted atomic writes (`.NAME.tmp-PID-N`) in `dir`, its
/// `scans/` and each `ckpt/iter_*/`: under the lock no live writer can own one.
fn remove_stale_temps(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut dirs = vec![dir.to_path_buf(), dir.join("scans")];
    if let Ok(rd) = std::fs::read_dir(dir.join("ckpt")) {
        dirs.extend(
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_dir()),
        );
    }
    let mut removed = Vec::new();
    for d in dirs {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        let mut temps: Vec<PathBuf> = rd
            .filter_map(|e| e.ok())
            .filter(|e| {
                e.file_name()
                    .to_str()
                    .is_some_and(ckpt::atomic::is_temp_name)
            })
            .map(|e| e.path())
            .filter(|p| p.is_file())
            .collect();
        temps.sort();
        for p in temps {
            std::fs::remove_file(&p).map_err(TrainError::io(&p))?;
            removed.push(p);
        }
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_taker_is_refused_with_the_holders_pid_until_the_first_lets_go() {
        let d = tempfile::tempdir().unwrap();
        let a = DirLock::take(d.path(), RUN_LOCK_FILE, "run directory").unwrap();
        let e = DirLock::take(d.path(), RUN_LOCK_FILE, "run directory")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!("pid {}", std::process::id())) && e.contains("run directory"),
            "{e}"
        );
        drop(a);
        let b = DirLock::take(d.path(), RUN_LOCK_FILE, "run directory").unwrap();
        assert!(b.path().is_file());
    }

    #[test]
    fn taking_the_lock_removes_the_temporary_files_of_dead_writers_only() {
        let d = tempfile::tempdir().unwrap();
        let ck = d.path().join("ckpt/iter_000004");
        std::fs::create_dir_all(&ck).unwrap();
        std::fs::create_dir_all(d.path().join("scans")).unwrap();
        let stale = [
            ck.join(".model.safetensors.tmp-4242-0"),
            d.path().join(".config.json.tmp-4242-1"),
            d.path().join("scans/.iter_000004.json.tmp-4242-2"),
        ];
        let kept = [ck.join("model.safetensors"), d.path().join(".hidden")];
        for p in stale.iter().chain(&kept) {
            std::fs::write(p, b"x").unwrap();
        }
        let l = DirLock::take(d.path(), RUN_LOCK_FILE, "run directory").unwrap();
        assert_eq!(l.removed.len(), 3);
        for p in &stale {
            assert!(!p.exists(), "{}", p.display());
        }
        for p in &kept {
            assert!(p.exists(), "{}", p.display());
        }
    }
}
