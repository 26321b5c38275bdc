//! Stage records: what a finished stage was computed from, kept beside its outputs so that a
//! rerun reuses them only when nothing changed (hloc's way, made safe).
//!
//! A record holds the stage's name, hrapr's version, the stage's settings and a fingerprint of
//! every input (its size and a CRC-32 of its content; a folder's files are taken in name
//! order, records excluded). A rerun compares the record it would write with the one on disk
//! and says in one line why it recomputes.
//!
//! ```
//! use hrapr_io::record::{Reuse, StageRecord};
//! let dir = tempfile::tempdir().unwrap();
//! let input = dir.path().join("predictions.txt");
//! std::fs::write(&input, "a 0 0 0 1 0 0 0\n").unwrap();
//! let rec = StageRecord::new("score", &serde_json::json!({"dth": 0.2}), &[("predictions", input.as_path())]).unwrap();
//! let at = dir.path().join("s.txt.record.json");
//! assert!(matches!(rec.compare(&at), Reuse::No(_))); // nothing written yet
//! rec.write(&at).unwrap();
//! assert_eq!(rec.compare(&at), Reuse::Yes);
//! std::fs::write(&input, "a 1 0 0 1 0 0 0\n").unwrap();
//! let changed = StageRecord::new("score", &serde_json::json!({"dth": 0.2}), &[("predictions", input.as_path())]).unwrap();
//! assert_eq!(changed.compare(&at), Reuse::No("predictions changed since it was written".into()));
//! ```

use crate::FormatError;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

/// File names ending so are records, never inputs.
pub const RECORD_SUFFIX: &str = ".record.json";

/// File names ending so are the locks that keep two processes from writing one output at
/// once (see `Record` in the pipeline), never inputs.
pub const LOCK_SUFFIX: &str = ".record.lock";

/// The content of an input file or folder, as far as reuse is concerned.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fingerprint {
    /// Files read (1 for a file).
    pub files: usize,
    /// Bytes read.
    pub bytes: u64,
    /// CRC-32 of the names (for a folder) and contents, in hex.
    pub crc32: String,
}

/// What a stage's outputs were computed from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageRecord {
    /// The stage (`score`, `db build`, …).
    pub stage: String,
    /// hrapr's version that wrote it.
    pub hrapr_version: String,
    /// The stage's settings.
    pub settings: serde_json::Value,
    /// A fingerprint per named input.
    pub inputs: BTreeMap<String, Fingerprint>,
}

/// Whether finished outputs may be reused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reuse {
    /// The record matches: the outputs are what this run would compute.
    Yes,
    /// They are not; why, in a few words.
    No(String),
}

impl StageRecord {
    /// The record of a stage with these settings and inputs (fingerprinted now).
    pub fn new<S: Serialize>(
        stage: &str,
        settings: &S,
        inputs: &[(&str, &Path)],
    ) -> Result<Self, FormatError> {
        let mut map = BTreeMap::new();
        for (name, path) in inputs {
            map.insert(name.to_string(), fingerprint(path)?);
        }
        Ok(StageRecord {
            stage: stage.to_string(),
            hrapr_version: env!("CARGO_PKG_VERSION").to_string(),
            settings: serde_json::to_value(settings).map_err(|e| FormatError::File {
                path: PathBuf::from(stage),
                message: format!("settings cannot be recorded: {e}"),
            })?,
            inputs: map,
        })
    }

    /// Compares with the record at `path`.
    pub fn compare(&self, path: &Path) -> Reuse {
        let Ok(text) = std::fs::read_to_string(path) else {
            return Reuse::No(
                "no record of its inputs and settings (written by an older hrapr, or unfinished)"
                    .into(),
            );
        };
        let Ok(old) = serde_json::from_str::<StageRecord>(&text) else {
            return Reuse::No("its record is unreadable".into());
        };
        if old.stage != self.stage {
            return Reuse::No(format!("it was written by the `{}` stage", old.stage));
        }
        if old.hrapr_version != self.hrapr_version {
            return Reuse::No(format!("it was written by hrapr {}", old.hrapr_version));
        }
        for (name, fp) in &self.inputs {
            match old.inputs.get(name) {
                Some(o) if o == fp => {}
                Some(_) => return Reuse::No(format!("{name} changed since it was written")),
                None => return Reuse::No(format!("it was not computed from {name}")),
            }
        }
        if let Some(name) = old.inputs.keys().find(|k| !self.inputs.contains_key(*k)) {
            return Reuse::No(format!(
                "it was computed from {name}, which is not given now"
            ));
        }
        if old.settings != self.settings {
            return Reuse::No("its settings differ from these".into());
        }
        Reuse::Yes
    }

    /// Writes the record to `path` atomically.
    pub fn write(&self, path: &Path) -> Result<(), FormatError> {
        let text = serde_json::to_string_pretty(self).map_err(|e| FormatError::File {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        crate::atomic::write_bytes_atomically(path, text)
    }
}

/// The fingerprint of a file, or of a folder's files (recursively, in name order, records
/// left out).
pub fn fingerprint(path: &Path) -> Result<Fingerprint, FormatError> {
    let mut files = Vec::new();
    if path.is_dir() {
        collect(path, &mut files)?;
        files.sort();
    } else {
        files.push(path.to_path_buf());
    }
    let mut h = crc32fast::Hasher::new();
    let mut bytes = 0u64;
    let mut buf = vec![0u8; 1 << 16];
    for f in &files {
        if path.is_dir() {
            let rel = f.strip_prefix(path).unwrap_or(f);
            h.update(rel.to_string_lossy().as_bytes());
        }
        let mut file = std::fs::File::open(f).map_err(|e| FormatError::io(f, e))?;
        loop {
            let n = file.read(&mut buf).map_err(|e| FormatError::io(f, e))?;
            if n == 0 {
                break;
            }
            h.update(&buf[..n]);
            bytes += n as u64;
        }
    }
    Ok(Fingerprint {
        files: files.len(),
        bytes,
        crc32: format!("{:08x}", h.finalize()),
    })
}

/// Whether `path` is a stage record (`….record.json`) or its lock (`….record.lock`): never an
/// input or an output.
pub fn is_record(path: &Path) -> bool {
    let p = path.to_string_lossy();
    p.ends_with(RECORD_SUFFIX) || p.ends_with(LOCK_SUFFIX)
}

fn collect(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), FormatError> {
    for entry in std::fs::read_dir(dir).map_err(|e| FormatError::io(dir, e))? {
        let p = entry.map_err(|e| FormatError::io(dir, e))?.path();
        if p.is_dir() {
            collect(&p, out)?;
        } else if !is_record(&p) {
            out.push(p);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folders_change_with_a_file_or_a_name_and_ignore_records() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().join("data");
        std::fs::create_dir_all(d.join("seq-01")).unwrap();
        std::fs::write(d.join("seq-01/a.txt"), "1").unwrap();
        std::fs::write(d.join("b.txt"), "2").unwrap();
        let f0 = fingerprint(&d).unwrap();
        assert_eq!((f0.files, f0.bytes), (2, 2));
        std::fs::write(d.join(format!("x{RECORD_SUFFIX}")), "{}").unwrap();
        assert_eq!(fingerprint(&d).unwrap(), f0);
        std::fs::rename(d.join("b.txt"), d.join("c.txt")).unwrap();
        assert_ne!(fingerprint(&d).unwrap(), f0);
        std::fs::rename(d.join("c.txt"), d.join("b.txt")).unwrap();
        assert_eq!(fingerprint(&d).unwrap(), f0);
        std::fs::write(d.join("seq-01/a.txt"), "3").unwrap();
        assert_ne!(fingerprint(&d).unwrap(), f0);
    }

    #[test]
    fn settings_and_missing_inputs_are_reasons() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a");
        std::fs::write(&a, "x").unwrap();
        let at = dir.path().join("r.json");
        let rec = StageRecord::new("db build", &1, &[("poses", a.as_path())]).unwrap();
        rec.write(&at).unwrap();
        let other = StageRecord::new("db build", &2, &[("poses", a.as_path())]).unwrap();
        assert_eq!(
            other.compare(&at),
            Reuse::No("its settings differ from these".into())
        );
        let fewer = StageRecord::new("db build", &1, &[]).unwrap();
        assert_eq!(
            fewer.compare(&at),
            Reuse::No("it was computed from poses, which is not given now".into())
        );
        assert!(matches!(
            StageRecord::new(
                "db build",
                &1,
                &[("missing", dir.path().join("nope").as_path())]
            ),
            Err(FormatError::Io { .. })
        ));
    }
}
