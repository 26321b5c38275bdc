//! A multi-scene APR's scene classification: one line per query, `name scene log_probability`
//! (the log-probability of the scene it picked), after a `#` header line.

use crate::atomic::write_atomically;
use crate::parse::{lines, read_text};
use crate::FormatError;
use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

/// One query's predicted scene.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictedScene {
    /// The image.
    pub name: String,
    /// The scene the APR picked.
    pub scene: String,
    /// Its log-probability.
    pub log_probability: f64,
}

/// Parses a predicted-scenes file; `path` is used in error messages.
///
/// ```
/// use hrapr_io::scenes::parse_predicted_scenes;
/// let text = "# image predicted_scene log_probability\nseq-03/frame-000000.color.png fire -0.020000\n";
/// let s = parse_predicted_scenes(text, "fire.scenes.txt".as_ref()).unwrap();
/// assert_eq!((s[0].scene.as_str(), s[0].log_probability), ("fire", -0.02));
/// ```
pub fn parse_predicted_scenes(text: &str, path: &Path) -> Result<Vec<PredictedScene>, FormatError> {
    let mut out = Vec::new();
    let mut first_line: HashMap<String, usize> = HashMap::new();
    for f in lines(text, path, 0).filter(|f| !f.fields[0].starts_with('#')) {
        f.expect(&["name", "scene", "log_probability"], false)?;
        let lp = f.number(2, "log_probability")?;
        if lp > 0.0 {
            return Err(f.error(format!(
                "field `log_probability` is positive: `{}`",
                f.fields[2]
            )));
        }
        if let Some(first) = first_line.insert(f.fields[0].to_string(), f.line) {
            return Err(f.error(format!(
                "duplicate image name `{}` (first on line {first})",
                f.fields[0]
            )));
        }
        out.push(PredictedScene {
            name: f.fields[0].to_string(),
            scene: f.fields[1].to_string(),
            log_probability: lp,
        });
    }
    Ok(out)
}

/// Reads a predicted-scenes file.
pub fn read_predicted_scenes(path: &Path) -> Result<Vec<PredictedScene>, FormatError> {
    parse_predicted_scenes(&read_text(path)?, path)
}

/// Writes a predicted-scenes file atomically, in the order given.
pub fn write_predicted_scenes(path: &Path, scenes: &[PredictedScene]) -> Result<(), FormatError> {
    write_atomically(path, |w: &mut dyn Write| {
        writeln!(w, "# image predicted_scene log_probability")?;
        for s in scenes {
            writeln!(w, "{} {} {:.6}", s.name, s.scene, s.log_probability)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.scenes.txt");
        let s = vec![
            PredictedScene {
                name: "a.png".into(),
                scene: "chess".into(),
                log_probability: -0.5,
            },
            PredictedScene {
                name: "b.png".into(),
                scene: "fire".into(),
                log_probability: 0.0,
            },
        ];
        write_predicted_scenes(&p, &s).unwrap();
        assert_eq!(read_predicted_scenes(&p).unwrap(), s);
        let e = |t: &str| {
            parse_predicted_scenes(t, Path::new("s"))
                .unwrap_err()
                .to_string()
        };
        assert_eq!(
            e("a chess\n"),
            "s:1: expected 3 fields `name scene log_probability`, found 2"
        );
        assert_eq!(
            e("a chess x\n"),
            "s:1: field `log_probability` is not a number: `x`"
        );
        assert_eq!(
            e("a chess 0.5\n"),
            "s:1: field `log_probability` is positive: `0.5`"
        );
        assert_eq!(
            e("a chess -1\na fire -2\n"),
            "s:2: duplicate image name `a` (first on line 1)"
        );
    }
}
