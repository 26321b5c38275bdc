//! The exclusive lock a stage holds on its output while it writes it: `<output>.record.lock`
//! beside the output, removed again when the stage ends.
//!
//! A lock file that its holder removes needs one check to stay exclusive: a process that
//! opened the file before the holder removed it would otherwise lock the removed file while a
//! third process creates and locks a new one. After taking the lock, a process therefore checks
//! that the path still names the file it locked, and starts over when it does not.

use anyhow::{Context, Result};
use hrapr_io::record::LOCK_SUFFIX;
use std::fs::{File, OpenOptions, TryLockError};
use std::path::{Path, PathBuf};

/// Held while a stage writes its output; dropping it removes the lock file and releases the
/// lock. A killed process leaves the file, unlocked (the operating system releases the lock
/// when the process ends): the next run takes it and removes it in turn.
#[derive(Debug)]
pub struct OutputLock {
    path: PathBuf,
    file: File,
}

impl OutputLock {
    /// Takes the lock of `out` (a file or a folder), waiting (and saying so) while another
    /// process holds it.
    pub fn beside(out: &Path) -> Result<Self> {
        let mut name = out.file_name().unwrap_or_default().to_os_string();
        name.push(LOCK_SUFFIX);
        let path = out.with_file_name(name);
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        let mut said = false;
        loop {
            let file = OpenOptions::new()
                .create(true)
                .truncate(false)
                .write(true)
                .open(&path)
                .with_context(|| format!("opening {}", path.display()))?;
            match file.try_lock() {
                Ok(()) => {}
                Err(TryLockError::WouldBlock) => {
                    if !said {
                        tracing::info!(
                            "{}: another hrapr process is writing it; waiting for it to finish",
                            out.display()
                        );
                        said = true;
                    }
                    file.lock()
                        .with_context(|| format!("locking {}", path.display()))?;
                }
                Err(TryLockError::Error(e)) => {
                    return Err(e).with_context(|| format!("locking {}", path.display()))
                }
            }
            if names(&path, &file) {
                return Ok(OutputLock { path, file });
            }
            // The holder removed the file between our open and our lock: lock the new one.
        }
    }

    /// The lock file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        // Removed while still locked, so that no process can have locked the file at the path
        // in the meantime (see the module's docs); the lock goes with `file` just after.
        if cfg!(unix) && names(&self.path, &self.file) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Whether `path` names the open `file` (the same device and inode).
#[cfg(unix)]
fn names(path: &Path, file: &File) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(path), file.metadata()) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// Elsewhere an open file cannot be removed: the file at the path is the one locked.
#[cfg(not(unix))]
fn names(path: &Path, _file: &File) -> bool {
    path.exists()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Arc;

    #[test]
    fn the_lock_file_is_gone_once_the_stage_ends() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("sub").join("poses.txt");
        let lock = OutputLock::beside(&out).unwrap();
        assert!(lock.path().ends_with("poses.txt.record.lock"));
        assert!(lock.path().exists());
        drop(lock);
        assert_eq!(
            std::fs::read_dir(dir.path().join("sub")).unwrap().count(),
            0
        );
    }

    #[test]
    fn a_left_lock_file_is_taken_and_removed() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("field");
        let left = dir.path().join("field.record.lock");
        std::fs::write(&left, b"").unwrap();
        drop(OutputLock::beside(&out).unwrap());
        assert!(!left.exists());
    }

    /// Many holders one after another, each removing the file as it ends: never two at once.
    /// Without the check that the path still names the locked file, two threads end up inside
    /// together within a few hundred rounds.
    #[test]
    fn holders_that_remove_the_file_stay_exclusive() {
        let dir = tempfile::tempdir().unwrap();
        let out = Arc::new(dir.path().join("out"));
        let inside = Arc::new(AtomicUsize::new(0));
        let most = Arc::new(AtomicUsize::new(0));
        let threads: Vec<_> = (0..6)
            .map(|_| {
                let (out, inside, most) = (out.clone(), inside.clone(), most.clone());
                std::thread::spawn(move || {
                    for _ in 0..150 {
                        let lock = OutputLock::beside(&out).unwrap();
                        let now = inside.fetch_add(1, Ordering::SeqCst) + 1;
                        most.fetch_max(now, Ordering::SeqCst);
                        std::thread::yield_now();
                        inside.fetch_sub(1, Ordering::SeqCst);
                        drop(lock);
                    }
                })
            })
            .collect();
        for t in threads {
            t.join().unwrap();
        }
        assert_eq!(most.load(Ordering::SeqCst), 1);
        assert!(!dir.path().join("out.record.lock").exists());
    }
}
