//! What every fuzz target shares: the fuzzed bytes as files in a per-process folder on tmpfs,
//! for the readers take paths, as users give them.

use std::path::{Path, PathBuf};

/// Splits one input into several files.
pub const FILE_SEPARATOR: &[u8] = b"\n--8<--\n";

fn scratch() -> &'static Path {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let base = if Path::new("/dev/shm").is_dir() {
            PathBuf::from("/dev/shm")
        } else {
            std::env::temp_dir()
        };
        let dir = base.join(format!("hrapr-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a scratch folder");
        dir
    })
}

/// Writes `data` to a file named `name` and calls `f` with its path.
pub fn with_file(name: &str, data: &[u8], f: impl FnOnce(&Path)) {
    let path = scratch().join(name);
    std::fs::write(&path, data).expect("scratch file written");
    f(&path);
}

/// Writes the parts of `data` between [`FILE_SEPARATOR`]s to `names` (relative to a fresh
/// folder; parts past the names are dropped, names past the parts are absent files) and calls
/// `f` with the folder.
pub fn with_files(names: &[&str], data: &[u8], f: impl FnOnce(&Path)) {
    let dir = scratch().join("folder");
    let _ = std::fs::remove_dir_all(&dir);
    let parts = split(data);
    for (name, part) in names.iter().zip(parts) {
        let path = dir.join(name);
        std::fs::create_dir_all(path.parent().expect("a parent")).expect("scratch folder");
        std::fs::write(&path, part).expect("scratch file written");
    }
    std::fs::create_dir_all(&dir).expect("scratch folder");
    f(&dir);
}

fn split(mut data: &[u8]) -> Vec<&[u8]> {
    let mut out = Vec::new();
    while let Some(i) = data
        .windows(FILE_SEPARATOR.len())
        .position(|w| w == FILE_SEPARATOR)
    {
        out.push(&data[..i]);
        data = &data[i + FILE_SEPARATOR.len()..];
    }
    out.push(data);
    out
}
