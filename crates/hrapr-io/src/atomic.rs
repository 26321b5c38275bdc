//! Atomic file output: write to a temporary file beside the target, then rename.

use crate::FormatError;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Writes `path` through `write`: the bytes go to `path.<pid>.tmp` first, which is renamed onto
/// `path` only when `write` succeeded and the data is flushed, so readers never see a partial
/// file. Parent directories are created.
pub fn write_atomically<F>(path: &Path, write: F) -> Result<(), FormatError>
where
    F: FnOnce(&mut dyn Write) -> std::io::Result<()>,
{
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| FormatError::io(parent, e))?;
    }
    let tmp = temporary_path(path);
    let result = (|| {
        let file = std::fs::File::create(&tmp)?;
        let mut w = BufWriter::new(file);
        write(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(FormatError::io(path, e));
    }
    Ok(())
}

/// [`write_atomically`] of bytes already in memory (a text, a JSON document).
///
/// ```
/// let dir = tempfile::tempdir().unwrap();
/// let p = dir.path().join("out/summary.json");
/// hrapr_io::atomic::write_bytes_atomically(&p, "{}").unwrap();
/// assert_eq!(std::fs::read_to_string(&p).unwrap(), "{}");
/// ```
pub fn write_bytes_atomically(path: &Path, bytes: impl AsRef<[u8]>) -> Result<(), FormatError> {
    write_atomically(path, |w| w.write_all(bytes.as_ref()))
}

/// Writes the folder `path` through `fill`, which gets an empty temporary folder beside it; the
/// folder replaces `path` (and whatever was there) only when `fill` succeeded, so readers never
/// see a half-filled folder.
///
/// ```
/// let dir = tempfile::tempdir().unwrap();
/// let out = dir.path().join("poses");
/// hrapr_io::atomic::write_dir_atomically(&out, |tmp| {
///     hrapr_io::atomic::write_bytes_atomically(&tmp.join("a.txt"), "1")
/// })
/// .unwrap();
/// assert_eq!(std::fs::read_to_string(out.join("a.txt")).unwrap(), "1");
/// ```
pub fn write_dir_atomically<F>(path: &Path, fill: F) -> Result<(), FormatError>
where
    F: FnOnce(&Path) -> Result<(), FormatError>,
{
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| FormatError::io(parent, e))?;
    }
    let tmp = temporary_path(path);
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir(&tmp).map_err(|e| FormatError::io(&tmp, e))?;
    if let Err(e) = fill(&tmp) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    // The old folder moves aside first so that the new one appears in one rename.
    let old = path.with_file_name({
        let mut n = tmp.file_name().unwrap_or_default().to_os_string();
        n.push(".old");
        n
    });
    let had_old = path.exists();
    let result = (|| {
        if had_old {
            std::fs::rename(path, &old)?;
        }
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_dir_all(&tmp);
        if had_old && !path.exists() {
            let _ = std::fs::rename(&old, path);
        }
        return Err(FormatError::io(path, e));
    }
    if had_old {
        let _ = std::fs::remove_dir_all(&old).or_else(|_| std::fs::remove_file(&old));
    }
    Ok(())
}

/// Whether a file name is one of the temporaries hrapr (and burn's stores) write before a
/// rename: `NAME.<pid>.tmp`, `NAME.<pid>.tmp.old`, `NAME.partial`, `NAME.partial.<n>.tmp`. A
/// process killed midway leaves them behind.
pub fn is_temporary(name: &str) -> bool {
    name.ends_with(".tmp") || name.ends_with(".tmp.old") || name.ends_with(".partial")
}

/// Removes what killed writers of `output` left: temporaries beside it named after it and,
/// when it is a folder, every temporary inside it. Call it while holding the output's lock
/// (no live writer then owns them). Returns how many it removed.
pub fn remove_stale_temporaries(output: &Path) -> usize {
    let mut removed = 0;
    let name = output
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let parent = output
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if let Ok(entries) = std::fs::read_dir(parent) {
        for e in entries.flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            if n.len() > name.len()
                && n.starts_with(&name)
                && n[name.len()..].starts_with('.')
                && is_temporary(&n)
            {
                removed += remove_path(&e.path());
            }
        }
    }
    if output.is_dir() {
        removed += remove_temporaries_in(output);
    }
    removed
}

fn remove_temporaries_in(dir: &Path) -> usize {
    let mut removed = 0;
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = e.path();
        if is_temporary(&e.file_name().to_string_lossy()) {
            removed += remove_path(&path);
        } else if e.file_type().is_ok_and(|t| t.is_dir()) {
            removed += remove_temporaries_in(&path);
        }
    }
    removed
}

fn remove_path(path: &Path) -> usize {
    let gone = std::fs::remove_dir_all(path)
        .or_else(|_| std::fs::remove_file(path))
        .is_ok();
    usize::from(gone)
}

fn temporary_path(path: &Path) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(format!(".{}.tmp", std::process::id()));
    path.with_file_name(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failed_write_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("out.txt");
        std::fs::write(&target, "old").unwrap();
        let err = write_atomically(&target, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("boom"))
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "old");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn failed_folder_leaves_the_old_one() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("poses");
        write_dir_atomically(&target, |t| write_bytes_atomically(&t.join("a"), "old")).unwrap();
        let err = write_dir_atomically(&target, |t| {
            write_bytes_atomically(&t.join("b"), "new")?;
            Err(FormatError::file(t, "boom"))
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read_to_string(target.join("a")).unwrap(), "old");
        assert!(!target.join("b").exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        write_dir_atomically(&target, |t| write_bytes_atomically(&t.join("b"), "new")).unwrap();
        assert!(!target.join("a").exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn stale_temporaries_of_an_output_go_and_nothing_else() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("model");
        let keep = [
            "model/config.json",
            "model/sub/a.txt",
            "other.txt.77.tmp",
            "modelx.1.tmp",
        ];
        let stale = [
            "model.123.tmp",
            "model.123.tmp.old",
            "model/head.safetensors.partial",
            "model/checkpoint.9.tmp",
            "model/sub/b.safetensors.partial.9-20.tmp",
        ];
        for f in keep.iter().chain(&stale) {
            let p = dir.path().join(f);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(&p, "x").unwrap();
        }
        assert_eq!(remove_stale_temporaries(&out), stale.len());
        for f in keep {
            assert!(dir.path().join(f).exists(), "{f} was removed");
        }
        for f in stale {
            assert!(!dir.path().join(f).exists(), "{f} was left");
        }
    }

    #[test]
    fn creates_parents() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("a/b/out.txt");
        write_atomically(&target, |w| w.write_all(b"x")).unwrap();
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "x");
    }
}
