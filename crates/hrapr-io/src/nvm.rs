//! VisualSFM's `NVM_V3` reconstructions (Cambridge Landmarks ships one per scene as
//! `reconstruction.nvm`): the per-image focal lengths in pixels. After the header, the first
//! model's camera count, then one line per camera: `name focal qw qx qy qz cx cy cz radial 0`.

use crate::parse::{lines, read_text};
use crate::FormatError;
use std::collections::HashMap;
use std::path::Path;

/// The focal length of each camera of the first model, keyed by the image's name without
/// its extension (the NVM lists `seq1/frame00001.jpg` where the dataset ships `.png`).
pub fn read_nvm_focals(path: &Path) -> Result<HashMap<String, f64>, FormatError> {
    let text = read_text(path)?;
    let mut rows = lines(&text, path, 0);
    let header = rows
        .next()
        .ok_or_else(|| FormatError::file(path, "empty file"))?;
    if header.fields[0] != "NVM_V3" {
        return Err(header.error(format!("expected `NVM_V3`, found `{}`", header.fields[0])));
    }
    // Calibration keywords (`FixedK fx cx fy cy`) may follow NVM_V3 on its line.
    let count = rows
        .next()
        .ok_or_else(|| FormatError::file(path, "no camera count"))?;
    count.expect(&["camera_count"], false)?;
    let n: usize = count.fields[0]
        .parse()
        .map_err(|_| count.error("field `camera_count` is not an integer"))?;
    // The count is the file's claim: room for what its lines can hold, no more.
    let mut focals = HashMap::with_capacity(n.min(text.len() / 20));
    for _ in 0..n {
        let f = rows
            .next()
            .ok_or_else(|| FormatError::file(path, format!("ends before its {n} cameras")))?;
        f.expect(
            &[
                "name", "focal", "qw", "qx", "qy", "qz", "cx", "cy", "cz", "radial",
            ],
            true,
        )?;
        let focal = f.number(1, "focal")?;
        if focal <= 0.0 {
            return Err(f.error(format!("field `focal` must be positive, found {focal}")));
        }
        let name = f.fields[0].replace('\\', "/");
        let stem = Path::new(&name).with_extension("");
        focals.insert(stem.to_string_lossy().into_owned(), focal);
    }
    Ok(focals)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn focals_by_stem_and_bad_lines() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("reconstruction.nvm");
        std::fs::write(
            &p,
            "NVM_V3\n\n2\nseq1/frame00001.jpg 1672.5 1 0 0 0 0 0 0 0.01 0\nseq1\\frame00002.jpg 1670 1 0 0 0 1 0 0 0 0\n\n5\n",
        )
        .unwrap();
        let f = read_nvm_focals(&p).unwrap();
        assert_eq!(f["seq1/frame00001"], 1672.5);
        assert_eq!(f["seq1/frame00002"], 1670.0);
        std::fs::write(&p, "NVM_V3\n1\na.jpg -3 1 0 0 0 0 0 0 0 0\n").unwrap();
        let e = read_nvm_focals(&p).unwrap_err().to_string();
        assert!(
            e.ends_with("reconstruction.nvm:3: field `focal` must be positive, found -3"),
            "{e}"
        );
    }
}
