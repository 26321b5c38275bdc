//! HR-APR's uncertainty module (paper §III-A/B).
//!
//! A [`FeatureDb`] holds every training image's ground-truth pose and embedding. For a query,
//! [`SimilarityScorer`] retrieves every entry within d_th of the APR's predicted position
//! ([`index::GridIndex`]) and returns S = the maximum cosine similarity between the query's
//! embedding and the retrieved ones, or 0 when nothing is retrieved. `S ≥ γ` marks a
//! prediction as reliable.
//!
//! ```
//! use hrapr_uncertainty::{FeatureDb, DbMetadata, EmbeddingDtype, ScoreConfig, SimilarityScorer};
//! use hrapr_io::{npy::Matrix, pose_file::parse_pose_file};
//! let train = parse_pose_file("a.png 0 0 0 1 0 0 0\n", "train.txt".as_ref()).unwrap();
//! let db = FeatureDb::from_poses(&train, &Matrix { rows: 1, cols: 3, data: vec![1.0, 0.0, 0.0] },
//!     DbMetadata::default(), EmbeddingDtype::F32).unwrap();
//! let scorer = SimilarityScorer::new(db, ScoreConfig::with_dth(0.2));
//! let mut frames = scorer.stream(); // one buffer, reused for every frame
//! let far = parse_pose_file("q.png 5 0 0 1 0 0 0\n", "pred.txt".as_ref()).unwrap();
//! assert_eq!(frames.score(&[1.0, 0.0, 0.0], far.get("q.png").unwrap()).unwrap().value, 0.0);
//! ```
#![deny(missing_docs)]

pub mod db;
pub mod fallback;
pub mod index;
pub mod schedule;
pub mod score;
pub mod synthetic;

pub use db::{DbMetadata, EmbeddingDtype, FeatureDb};
pub use score::{FrameScorer, Score, ScoreConfig, SimilarityScorer};

use std::path::PathBuf;

/// Errors of the uncertainty module.
#[derive(Debug, thiserror::Error)]
pub enum DbError {
    /// A database file could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A database file is not a valid, intact database.
    #[error("{}: {message}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Input to build a database is inconsistent.
    #[error("invalid database input: {0}")]
    Invalid(String),
    /// A query cannot be scored.
    #[error("invalid query: {0}")]
    Query(String),
    /// A file format error.
    #[error(transparent)]
    Format(#[from] hrapr_io::FormatError),
}
