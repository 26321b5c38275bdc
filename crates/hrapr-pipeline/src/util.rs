//! Small helpers shared by subcommands.

use crate::output_lock::OutputLock;
use anyhow::{Context, Result};
use hrapr_io::record::{Reuse, StageRecord, RECORD_SUFFIX};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A stage's record ([`StageRecord`]: its settings and its inputs' fingerprints) and where it
/// lives: finished outputs are reused only when the record on disk is this one.
///
/// While it lives it holds an exclusive lock on `<output>.record.lock` beside the output: a
/// second process writing the same output waits, then reuses what the first wrote or
/// recomputes, so that the output on disk is one whole result and its record the one of the
/// run that wrote it ([`OutputLock`]: the lock file is removed when the `Record` drops).
pub struct Record {
    at: PathBuf,
    record: StageRecord,
    _lock: OutputLock,
}

impl Record {
    /// The record of a stage whose first output is the file `out`, kept at
    /// `<out>.record.json`.
    pub fn beside<S: Serialize>(
        out: &Path,
        stage: &str,
        settings: &S,
        inputs: &[(&str, &Path)],
    ) -> Result<Self> {
        let lock = OutputLock::beside(out)?;
        clean(out);
        Self::at(
            out.with_file_name(suffixed(out, RECORD_SUFFIX)),
            stage,
            settings,
            inputs,
            lock,
        )
    }

    /// The record of a stage whose output is the folder `dir`, kept inside it.
    pub fn inside<S: Serialize>(
        dir: &Path,
        stage: &str,
        settings: &S,
        inputs: &[(&str, &Path)],
    ) -> Result<Self> {
        // Beside the folder, not in it: a folder written whole replaces what it held.
        let lock = OutputLock::beside(dir)?;
        clean(dir);
        Self::at(
            dir.join(format!("stage{RECORD_SUFFIX}")),
            stage,
            settings,
            inputs,
            lock,
        )
    }

    fn at<S: Serialize>(
        at: PathBuf,
        stage: &str,
        settings: &S,
        inputs: &[(&str, &Path)],
        lock: OutputLock,
    ) -> Result<Self> {
        let record = StageRecord::new(stage, settings, inputs)
            .with_context(|| format!("fingerprinting the inputs of `{stage}`"))?;
        Ok(Record {
            at,
            record,
            _lock: lock,
        })
    }

    /// Whether the stage can be skipped: every output exists, no `--overwrite`, and the record
    /// on disk matches. Logs the decision, and why it recomputes; a stale record is removed.
    pub fn reuse(&self, outputs: &[&Path], overwrite: bool) -> bool {
        let shown = outputs
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ");
        if !overwrite && !outputs.is_empty() && outputs.iter().all(|p| p.exists()) {
            match self.record.compare(&self.at) {
                Reuse::Yes => {
                    tracing::info!(
                        "{shown} {} with the same inputs and settings; skipping (use --overwrite to redo)",
                        if outputs.len() == 1 { "exists" } else { "exist" }
                    );
                    return true;
                }
                Reuse::No(why) => tracing::warn!("{shown}: {why}; recomputing"),
            }
        }
        let _ = std::fs::remove_file(&self.at);
        false
    }

    /// What the stage is computed from, as one string (its settings and its inputs'
    /// fingerprints): a checkpoint of a run with another key is not resumed.
    pub fn key(&self) -> String {
        serde_json::to_string(&self.record).unwrap_or_default()
    }

    /// Writes the record once the outputs are complete.
    pub fn done(&self) -> Result<()> {
        self.record
            .write(&self.at)
            .with_context(|| format!("writing {}", self.at.display()))
    }
}

/// Removes the temporaries a killed run of the stage left in or beside `out` (the caller holds
/// its lock: no live process writes them).
fn clean(out: &Path) {
    let n = hrapr_io::atomic::remove_stale_temporaries(out);
    if n > 0 {
        tracing::info!(
            "{}: removed {n} temporary file(s) an interrupted run left",
            out.display()
        );
    }
}

fn suffixed(path: &Path, suffix: &str) -> std::ffi::OsString {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(suffix);
    name
}

/// A Unix time as ISO 8601 UTC (`2025-12-15T12:00:00Z`), by the days-from-civil inverse of
/// the proleptic Gregorian calendar.
pub fn iso8601_utc(unix_s: u64) -> String {
    let (days, secs) = ((unix_s / 86_400) as i64, unix_s % 86_400);
    // Days since 0000-03-01, in 400-year eras of 146 097 days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1_460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

/// The named inputs that are given, for [`Record`].
pub fn given<'a>(inputs: &[(&'a str, Option<&'a Path>)]) -> Vec<(&'a str, &'a Path)> {
    inputs
        .iter()
        .filter_map(|(n, p)| p.map(|p| (*n, p)))
        .collect()
}

pub use hrapr_io::progress::bar as progress;

/// The two positive whole numbers of a size flag `AxB` (`x` or `X` between), in the order
/// written; `form` names the order in errors. The one parser of every size flag.
fn parse_axb(s: &str, form: &str) -> Result<(u32, u32), String> {
    let (a, b) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("`{s}` is not {form} (e.g. 224x160)"))?;
    let n = |v: &str| {
        v.trim()
            .parse::<u32>()
            .ok()
            .filter(|&v| v > 0)
            .ok_or_else(|| format!("`{s}`: `{v}` is not a positive whole number"))
    };
    Ok((n(a)?, n(b)?))
}

/// Parses an image size `WxH` (`224x160`) as `(W, H)`, both positive.
pub fn parse_wxh(s: &str) -> Result<(u32, u32), String> {
    parse_axb(s, "WxH")
}

/// Parses a render grid or view size `HxW` (`30x40`) as `(H, W)`, both at least `min`.
pub fn parse_hxw(s: &str, min: usize) -> Result<(usize, usize), String> {
    let (h, w) = parse_axb(s, "HxW")?;
    let (h, w) = (h as usize, w as usize);
    if h < min || w < min {
        return Err(format!("`{s}`: both sides must be at least {min}"));
    }
    Ok((h, w))
}

/// Writes an `(H, W)` as the `HxW` its flag takes (what records hold).
pub fn serialize_hxw<S: serde::Serializer>(
    v: &Option<(usize, usize)>,
    s: S,
) -> Result<S::Ok, S::Error> {
    match v {
        Some((h, w)) => s.serialize_some(&format!("{h}x{w}")),
        None => s.serialize_none(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes() {
        assert_eq!(parse_wxh("224x160"), Ok((224, 160)));
        assert!(parse_wxh("224").unwrap_err().contains("not WxH"));
        assert!(parse_wxh("0x5").unwrap_err().contains("positive"));
        assert_eq!(parse_hxw("30x40", 2), Ok((30, 40)));
        assert!(parse_hxw("1x40", 2).unwrap_err().contains("at least 2"));
        assert!(parse_hxw("30", 2).unwrap_err().contains("not HxW"));
    }

    #[test]
    fn iso8601_matches_pythons_datetime() {
        // datetime.fromtimestamp(t, timezone.utc) for each t.
        assert_eq!(iso8601_utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(iso8601_utc(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(iso8601_utc(1_765_800_000), "2025-12-15T12:00:00Z");
        assert_eq!(iso8601_utc(4_102_444_799), "2099-12-31T23:59:59Z");
    }
}
