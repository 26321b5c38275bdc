//! The HR-APR similarity file: one line per query, `name score`.
//!
//! The score is the uncertainty module's S (max cosine similarity to database entries within
//! d_th of the predicted position); 0 means nothing was retrieved.

use crate::atomic::write_atomically;
use crate::parse::{lines, read_text};
use crate::FormatError;
use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

/// An ordered list of `(name, score)` with unique names.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimilarityList {
    entries: Vec<(String, f64)>,
    index: HashMap<String, usize>,
}

impl SimilarityList {
    /// An empty list.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends a score; returns the index of the earlier entry when the name is taken.
    pub fn push(&mut self, name: String, score: f64) -> Result<(), usize> {
        if let Some(&i) = self.index.get(&name) {
            return Err(i);
        }
        self.index.insert(name.clone(), self.entries.len());
        self.entries.push((name, score));
        Ok(())
    }

    /// The score of `name`.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.index.get(name).map(|&i| self.entries[i].1)
    }

    /// Entries in file order.
    pub fn entries(&self) -> &[(String, f64)] {
        &self.entries
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether there are no entries.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

/// Parses a similarity file; `path` is used in error messages.
pub fn parse_similarity_file(text: &str, path: &Path) -> Result<SimilarityList, FormatError> {
    let mut list = SimilarityList::new();
    let mut line_of = Vec::new();
    for f in lines(text, path, 0) {
        f.expect(&["name", "score"], false)?;
        let s = f.number(1, "score")?;
        if let Err(first) = list.push(f.fields[0].to_string(), s) {
            return Err(f.error(format!(
                "duplicate image name `{}` (first on line {})",
                f.fields[0], line_of[first]
            )));
        }
        line_of.push(f.line);
    }
    Ok(list)
}

/// Reads a similarity file.
pub fn read_similarity_file(path: &Path) -> Result<SimilarityList, FormatError> {
    parse_similarity_file(&read_text(path)?, path)
}

/// Writes a similarity file atomically, in list order. Scores are written with 8 decimals
/// (f32 embeddings carry no more), zero as `0` as the authors' files do.
pub fn write_similarity_file(path: &Path, list: &SimilarityList) -> Result<(), FormatError> {
    write_atomically(path, |w: &mut dyn Write| {
        for (name, s) in list.entries() {
            if *s == 0.0 {
                writeln!(w, "{name} 0")?;
            } else {
                writeln!(w, "{name} {s:.8}")?;
            }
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
        let p = dir.path().join("s.txt");
        let mut l = SimilarityList::new();
        l.push("a.png".into(), 0.0).unwrap();
        l.push("b.png".into(), 0.97654321).unwrap();
        write_similarity_file(&p, &l).unwrap();
        assert_eq!(
            std::fs::read_to_string(&p).unwrap(),
            "a.png 0\nb.png 0.97654321\n"
        );
        assert_eq!(read_similarity_file(&p).unwrap(), l);

        let e = |t: &str| {
            parse_similarity_file(t, Path::new("s"))
                .unwrap_err()
                .to_string()
        };
        assert_eq!(
            e("a 0.5 1\n"),
            "s:1: expected 2 fields `name score`, found 3"
        );
        assert_eq!(e("a x\n"), "s:1: field `score` is not a number: `x`");
        assert_eq!(e("a nan\n"), "s:1: field `score` is not finite: `nan`");
        assert_eq!(
            e("a 1\na 2\n"),
            "s:2: duplicate image name `a` (first on line 1)"
        );
    }
}
