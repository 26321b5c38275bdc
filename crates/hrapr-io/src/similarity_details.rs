//! `similarity_details.csv`: per query, S, how many database entries lay within d_th of the
//! predicted position, and the best-matching entry (`name,score,neighbours,best_match`; the
//! match is empty when nothing was retrieved).

use crate::atomic::write_atomically;
use crate::FormatError;
use std::io::Write;
use std::path::Path;

const HEADER: &str = "name,score,neighbours,best_match";

/// One query's line.
#[derive(Debug, Clone, PartialEq)]
pub struct SimilarityDetail {
    /// Query image name.
    pub name: String,
    /// S.
    pub score: f64,
    /// Database entries within d_th of the predicted position.
    pub neighbours: usize,
    /// The entry with the highest similarity, when any was retrieved.
    pub best_match: Option<String>,
}

/// Writes the details, atomically; S at f32 precision (the embeddings').
pub fn write_similarity_details(path: &Path, rows: &[SimilarityDetail]) -> Result<(), FormatError> {
    write_atomically(path, |w: &mut dyn Write| {
        writeln!(w, "{HEADER}")?;
        for r in rows {
            writeln!(
                w,
                "{},{},{},{}",
                r.name,
                r.score as f32,
                r.neighbours,
                r.best_match.as_deref().unwrap_or("")
            )?;
        }
        Ok(())
    })
}

/// Reads details written by [`write_similarity_details`]; errors name the line and field.
///
/// ```
/// use hrapr_io::similarity_details::{read_similarity_details, write_similarity_details, SimilarityDetail};
/// let dir = tempfile::tempdir().unwrap();
/// let p = dir.path().join("d.csv");
/// let rows = vec![
///     SimilarityDetail { name: "seq-05/a.png".into(), score: 0.93, neighbours: 8, best_match: Some("seq-01/b.png".into()) },
///     SimilarityDetail { name: "seq-05/c.png".into(), score: 0.0, neighbours: 0, best_match: None },
/// ];
/// write_similarity_details(&p, &rows).unwrap();
/// assert_eq!(read_similarity_details(&p).unwrap(), rows);
/// ```
pub fn read_similarity_details(path: &Path) -> Result<Vec<SimilarityDetail>, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim() == HEADER => {}
        _ => {
            return Err(FormatError::line(
                path,
                1,
                format!("header: expected `{HEADER}`"),
            ))
        }
    }
    let mut out = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 4 {
            return Err(FormatError::line(
                path,
                i + 1,
                format!("expected 4 comma-separated fields, found {}", f.len()),
            ));
        }
        let score: f64 = f[1]
            .parse()
            .ok()
            .filter(|s: &f64| s.is_finite())
            .ok_or_else(|| {
                FormatError::line(
                    path,
                    i + 1,
                    format!("score: `{}` is not a finite number", f[1]),
                )
            })?;
        let neighbours: usize = f[2].parse().map_err(|_| {
            FormatError::line(
                path,
                i + 1,
                format!("neighbours: `{}` is not a count", f[2]),
            )
        })?;
        out.push(SimilarityDetail {
            name: f[0].to_string(),
            score,
            neighbours,
            best_match: (!f[3].is_empty()).then(|| f[3].to_string()),
        });
    }
    Ok(out)
}
