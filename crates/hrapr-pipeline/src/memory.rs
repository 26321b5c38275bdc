//! Peak resident memory of the process per stage, from Linux's high-water mark (`VmHWM` in
//! `/proc/self/status`), which writing `5` to `/proc/self/clear_refs` resets. Elsewhere the
//! figures are absent, never guessed.

use std::sync::Mutex;

/// The stage whose peak is being measured, and since when.
static CURRENT: Mutex<Option<String>> = Mutex::new(None);

/// The process's peak resident set size since the last reset, in bytes.
pub fn peak_rss() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Restarts the high-water mark from the current resident set.
fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// Logs the peak of the stage that ran until now (if one did) and starts measuring `next`'s
/// (`None`: stop measuring).
pub fn next_stage(next: Option<&str>) {
    let mut current = CURRENT.lock().unwrap_or_else(|e| e.into_inner());
    if let (Some(done), Some(peak)) = (current.as_deref(), peak_rss()) {
        tracing::info!(
            "peak RSS of {done}: {:.0} MiB",
            peak as f64 / (1024.0 * 1024.0)
        );
    }
    *current = match next {
        Some(name) if reset_peak_rss() => Some(name.to_string()),
        _ => None,
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_peak_grows_with_what_is_touched_and_resets() {
        let Some(before) = peak_rss() else {
            return; // not Linux: nothing to measure
        };
        let big = vec![1u8; 64 << 20];
        let after = peak_rss().unwrap();
        assert!(after >= before + (60 << 20), "{before} → {after}");
        drop(big);
        assert!(reset_peak_rss());
        let reset = peak_rss().unwrap();
        assert!(reset + (60 << 20) <= after, "{after} → {reset}");
    }
}
