//! The shared real data for tests (`$HRAPR_SHARED`, else `../shared` beside the repository).

use std::path::PathBuf;

/// `$HRAPR_SHARED/<sub>` when `<sub>/<probe>` exists; `None` (the test skipped, and says so)
/// with `HRAPR_SKIP_SHARED=1`; else a panic naming where it looked.
pub fn shared(sub: &str, probe: &str) -> Option<PathBuf> {
    let root = std::env::var_os("HRAPR_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared"));
    let dir = root.join(sub);
    if dir.join(probe).exists() {
        return Some(dir);
    }
    if std::env::var_os("HRAPR_SKIP_SHARED").is_some_and(|v| v == "1") {
        eprintln!("SKIPPED: no shared {sub} at {}", dir.display());
        return None;
    }
    panic!(
        "the shared real frames are not at {}: set HRAPR_SHARED (or HRAPR_SKIP_SHARED=1)",
        dir.display()
    );
}
