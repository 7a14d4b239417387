//! Write-to-temporary, fsync, rename: a crash or Ctrl-C never leaves a half-written file under
//! a final name. The temporary lives in the same directory (same filesystem, atomic rename).

use std::ffi::CString;
use std::fs::{self, File};
use std::io;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Temporaries being written. The interrupt handler removes them, so an interrupted command
/// leaves neither a partial file under a final name (that holds anyway) nor stray temporaries.
static PENDING: Mutex<Vec<CString>> = Mutex::new(Vec::new());

fn c_path(p: &Path) -> Option<CString> {
    use std::os::unix::ffi::OsStrExt;
    CString::new(p.as_os_str().as_bytes()).ok()
}

/// Records a temporary file for removal on SIGINT/SIGTERM.
pub fn register_temporary(p: &Path) {
    if let (Some(c), Ok(mut v)) = (c_path(p), PENDING.lock()) {
        v.push(c);
    }
}

/// Forgets a temporary (renamed or removed).
pub fn unregister_temporary(p: &Path) {
    if let (Some(c), Ok(mut v)) = (c_path(p), PENDING.lock()) {
        v.retain(|x| *x != c);
    }
}

extern "C" fn on_interrupt(sig: libc::c_int) {
    // Only async-signal-safe calls: a non-blocking lock (if another thread holds it at this
    // instant the temporaries stay; their names say `.tmp-PID`), unlink, _exit.
    if let Ok(v) = PENDING.try_lock() {
        for c in v.iter() {
            // SAFETY: c is a valid NUL-terminated path owned by the static list.
            unsafe {
                libc::unlink(c.as_ptr());
            }
        }
    }
    // SAFETY: _exit ends the process without running anything else.
    unsafe { libc::_exit(128 + sig) }
}

/// Installs the SIGINT/SIGTERM handler that removes the registered temporaries and exits with
/// 128 + the signal number (130 for Ctrl-C), the shell convention.
pub fn remove_temporaries_on_interrupt() {
    let h = on_interrupt as extern "C" fn(libc::c_int);
    // SAFETY: the handler only uses async-signal-safe operations (see on_interrupt).
    unsafe {
        libc::signal(libc::SIGINT, h as libc::sighandler_t);
        libc::signal(libc::SIGTERM, h as libc::sighandler_t);
    }
}

pub struct AtomicFile {
    file: Option<File>,
    tmp: PathBuf,
    dest: PathBuf,
}

impl AtomicFile {
    pub fn create(dest: &Path) -> io::Result<Self> {
        let dir = dest.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let name = dest
            .file_name()
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "output path has no file name"))?;
        let tmp = dir.join(format!(".{}.tmp-{}", name.to_string_lossy(), std::process::id()));
        let file = File::create(&tmp)?;
        register_temporary(&tmp);
        Ok(Self { file: Some(file), tmp, dest: dest.to_path_buf() })
    }

    pub fn file_mut(&mut self) -> &mut File {
        self.file.as_mut().expect("AtomicFile used after commit")
    }

    /// fsync, rename to the final name, fsync the directory.
    pub fn commit(&mut self) -> io::Result<()> {
        if let Some(f) = self.file.take() {
            f.sync_all()?;
            drop(f);
            fs::rename(&self.tmp, &self.dest)?;
            unregister_temporary(&self.tmp);
            if let Some(dir) = self.dest.parent().filter(|p| !p.as_os_str().is_empty()) {
                if let Ok(d) = File::open(dir) {
                    let _ = d.sync_all();
                }
            }
        }
        Ok(())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            let _ = fs::remove_file(&self.tmp);
            unregister_temporary(&self.tmp);
        }
    }
}

/// Writes `bytes` atomically to `dest`.
pub fn write_atomic(dest: &Path, bytes: &[u8]) -> io::Result<()> {
    use std::io::Write;
    let mut f = AtomicFile::create(dest)?;
    f.file_mut().write_all(bytes)?;
    f.commit()
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn uncommitted_file_leaves_nothing() {
        let d = tempfile::tempdir().unwrap();
        let dest = d.path().join("x.parquet");
        {
            let mut f = AtomicFile::create(&dest).unwrap();
            use std::io::Write;
            f.file_mut().write_all(b"partial").unwrap();
        }
        assert!(!dest.exists());
        assert_eq!(fs::read_dir(d.path()).unwrap().count(), 0);
        write_atomic(&dest, b"whole").unwrap();
        assert_eq!(fs::read(&dest).unwrap(), b"whole");
        assert_eq!(fs::read_dir(d.path()).unwrap().count(), 1);
    }
}
