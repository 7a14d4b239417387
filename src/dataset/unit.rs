//! A dataset directory written as one unit: a lock refuses a second writer of the same
//! directory, the tables are written into a staging directory beside it, and only a complete
//! dataset is moved into place. A failed or killed ingest leaves the previous dataset (or
//! nothing) under the final name, never a mixture of two logs' tables or tables without their
//! manifest.

use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};

use super::layout::DATASET_FILES;

/// Why a dataset directory cannot be written.
#[derive(Debug, thiserror::Error)]
pub enum UnitError {
    #[error("{dir}: another process is writing this dataset (lock {lock} held)")]
    Locked { dir: String, lock: String },
    #[error("{dir} holds {file}, which is not part of a dataset: refusing to replace the directory")]
    Foreign { dir: String, file: String },
    #[error("{path}: {source}")]
    Io { path: String, source: io::Error },
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> UnitError + '_ {
    move |source| UnitError::Io { path: path.display().to_string(), source }
}

/// `<parent>/.<name>.<suffix>`: beside the dataset, on its file system (a rename moves it).
fn sibling(dir: &Path, suffix: &str) -> PathBuf {
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "dataset".into());
    let parent = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    parent.join(format!(".{name}.{suffix}"))
}

/// The exclusive writer's lock of a dataset directory (an advisory `flock` on a file beside it:
/// the kernel releases it when the process ends, so a killed writer leaves no stale lock).
#[derive(Debug)]
pub struct WriteLock {
    _file: File,
}

impl WriteLock {
    pub fn acquire(dir: &Path) -> Result<Self, UnitError> {
        let path = sibling(dir, "lock");
        if let Some(p) = path.parent() {
            std::fs::create_dir_all(p).map_err(io_err(p))?;
        }
        let file = File::options().create(true).truncate(false).write(true).open(&path).map_err(io_err(&path))?;
        match file.try_lock() {
            Ok(()) => Ok(Self { _file: file }),
            Err(std::fs::TryLockError::WouldBlock) => {
                Err(UnitError::Locked { dir: dir.display().to_string(), lock: path.display().to_string() })
            }
            Err(std::fs::TryLockError::Error(e)) => Err(io_err(&path)(e)),
        }
    }
}

/// Checks that `dir` is absent, empty, or holds only dataset files (what a replacement may
/// remove).
pub fn check_replaceable(dir: &Path) -> Result<(), UnitError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io_err(dir)(e)),
    };
    for e in entries {
        let e = e.map_err(io_err(dir))?;
        let name = e.file_name().to_string_lossy().into_owned();
        let tmp = name.starts_with('.') && name.contains(".tmp");
        if !(DATASET_FILES.contains(&name.as_str()) || tmp) || e.file_type().map_err(io_err(dir))?.is_dir() {
            return Err(UnitError::Foreign { dir: dir.display().to_string(), file: name });
        }
    }
    Ok(())
}

/// The staging directory of a dataset being written; removed on drop unless committed.
#[derive(Debug)]
pub struct Staging {
    dir: PathBuf,
    target: PathBuf,
    done: bool,
}

impl Staging {
    /// A fresh staging directory for `target` (one left by a killed writer is removed: the
    /// lock says no one else writes it).
    pub fn create(target: &Path, _lock: &WriteLock) -> Result<Self, UnitError> {
        let dir = sibling(target, "ingest-staging");
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(io_err(&dir))?;
        }
        std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        Ok(Self { dir, target: target.to_path_buf(), done: false })
    }

    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// Moves the complete dataset into place. An existing dataset is first renamed aside and
    /// removed after: a reader in between finds no dataset (an error), never a mixed one.
    pub fn commit(mut self) -> Result<(), UnitError> {
        check_replaceable(&self.target)?;
        let old = sibling(&self.target, "ingest-replaced");
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(io_err(&old))?;
        }
        let had = self.target.exists();
        if had {
            std::fs::rename(&self.target, &old).map_err(io_err(&self.target))?;
        }
        std::fs::rename(&self.dir, &self.target).map_err(io_err(&self.target))?;
        self.done = true;
        if had {
            std::fs::remove_dir_all(&old).map_err(io_err(&old))?;
        }
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_writer_is_refused_until_the_first_ends() {
        let d = tempfile::tempdir().unwrap();
        let ds = d.path().join("ds");
        let first = WriteLock::acquire(&ds).unwrap();
        assert!(matches!(WriteLock::acquire(&ds), Err(UnitError::Locked { .. })));
        drop(first);
        WriteLock::acquire(&ds).unwrap();
    }

    #[test]
    fn a_commit_replaces_the_whole_dataset_and_a_dropped_staging_leaves_it() {
        let d = tempfile::tempdir().unwrap();
        let ds = d.path().join("ds");
        std::fs::create_dir(&ds).unwrap();
        for f in ["ingest.json", "imu_a.parquet", "imu_b.parquet"] {
            std::fs::write(ds.join(f), "old").unwrap();
        }
        let lock = WriteLock::acquire(&ds).unwrap();
        // A failed write: the old dataset stays as it was.
        let s = Staging::create(&ds, &lock).unwrap();
        std::fs::write(s.path().join("imu_a.parquet"), "half").unwrap();
        drop(s);
        assert_eq!(std::fs::read_to_string(ds.join("imu_a.parquet")).unwrap(), "old");
        // A complete one-system dataset replaces the two-system one: no stale imu_b.
        let s = Staging::create(&ds, &lock).unwrap();
        for f in ["ingest.json", "imu_a.parquet"] {
            std::fs::write(s.path().join(f), "new").unwrap();
        }
        let staged = s.path().to_path_buf();
        s.commit().unwrap();
        let mut names: Vec<_> = std::fs::read_dir(&ds).unwrap().map(|e| e.unwrap().file_name()).collect();
        names.sort();
        assert_eq!(names, ["imu_a.parquet", "ingest.json"]);
        assert_eq!(std::fs::read_to_string(ds.join("imu_a.parquet")).unwrap(), "new");
        assert!(!staged.exists());
        let left: Vec<_> = std::fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left.len(), 2, "ds and its lock file only: {left:?}");
    }

    #[test]
    fn a_directory_with_other_files_is_not_replaced() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("thesis.tex"), "").unwrap();
        assert!(matches!(check_replaceable(d.path()), Err(UnitError::Foreign { file, .. }) if file == "thesis.tex"));
        assert!(check_replaceable(&d.path().join("absent")).is_ok());
    }
}
