//! A report is built in a staging directory and moved into place only once every file of it is
//! written: a report that fails leaves the previous one as it was (no figure of the new one
//! mixed in) and, where there was none, no directory at all.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// A staging directory inside the report directory, removed when dropped unpublished.
pub struct Staged {
    out: PathBuf,
    dir: PathBuf,
    /// Directories this created for `out` (deepest first), removed again if still empty.
    created: Vec<PathBuf>,
    published: bool,
}

impl Staged {
    /// Stages a report for `out`, creating `out` (and its missing parents) if needed.
    pub fn new(out: &Path) -> Result<Staged> {
        if out.exists() && !out.is_dir() {
            return Err(Error::io(
                "write the report into",
                out,
                std::io::Error::new(std::io::ErrorKind::AlreadyExists, "not a directory"),
            ));
        }
        let mut created = Vec::new();
        let mut p = out;
        while !p.as_os_str().is_empty() && !p.exists() {
            created.push(p.to_path_buf());
            match p.parent() {
                Some(q) => p = q,
                None => break,
            }
        }
        let dir = out.join(format!(".report-stage-{}", std::process::id()));
        let mut staged = Staged {
            out: out.to_path_buf(),
            dir,
            created,
            published: false,
        };
        // A stage left by a killed run of the same pid is stale.
        let _ = std::fs::remove_dir_all(&staged.dir);
        if let Err(e) = std::fs::create_dir_all(&staged.dir) {
            staged.created.retain(|d| d.exists());
            return Err(Error::io("create directory", &staged.dir, e));
        }
        Ok(staged)
    }

    /// Where the report's files are written until [`Staged::publish`].
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Moves every staged file into the report directory, `report.html` and `report.md` last, so
    /// the new report's text never names a figure of the old one.
    pub fn publish(mut self) -> Result<()> {
        let mut names: Vec<std::ffi::OsString> = std::fs::read_dir(&self.dir)
            .map_err(|e| Error::io("list", &self.dir, e))?
            .filter_map(|e| e.ok().map(|e| e.file_name()))
            .filter(|n| !n.to_string_lossy().starts_with('.'))
            .collect();
        let last = |n: &std::ffi::OsString| match n.to_str() {
            Some("report.md") => 2,
            Some("report.html") => 1,
            _ => 0,
        };
        names.sort_by_key(|n| (last(n), n.clone()));
        for n in &names {
            let to = self.out.join(n);
            std::fs::rename(self.dir.join(n), &to)
                .map_err(|e| Error::io("move into place", to, e))?;
        }
        self.published = true;
        std::fs::remove_dir_all(&self.dir).map_err(|e| Error::io("remove", &self.dir, e))
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if self.published {
            return;
        }
        let _ = std::fs::remove_dir_all(&self.dir);
        // Only what is still empty: nothing anyone else put there is touched.
        for d in &self.created {
            let _ = std::fs::remove_dir(d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unpublished_stage_leaves_no_directory_and_a_published_one_replaces_files() {
        let t = tempfile::tempdir().unwrap();
        let out = t.path().join("a").join("report");
        {
            let s = Staged::new(&out).unwrap();
            std::fs::write(s.dir().join("x.png"), b"x").unwrap();
        }
        assert!(!t.path().join("a").exists());
        std::fs::create_dir_all(&out).unwrap();
        std::fs::write(out.join("report.md"), b"old").unwrap();
        std::fs::write(out.join("keep.txt"), b"mine").unwrap();
        {
            let s = Staged::new(&out).unwrap();
            std::fs::write(s.dir().join("report.md"), b"half").unwrap();
        }
        assert_eq!(std::fs::read(out.join("report.md")).unwrap(), b"old");
        let s = Staged::new(&out).unwrap();
        std::fs::write(s.dir().join("report.md"), b"new").unwrap();
        std::fs::write(s.dir().join("f.png"), b"png").unwrap();
        s.publish().unwrap();
        assert_eq!(std::fs::read(out.join("report.md")).unwrap(), b"new");
        assert_eq!(std::fs::read(out.join("keep.txt")).unwrap(), b"mine");
        let mut names: Vec<_> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names, ["f.png", "keep.txt", "report.md"]);
    }
}
