//! HR-APR's evaluation: pose-error metrics, the filter (drop predictions with S < γ), the
//! hierarchical refinement schedule, consistency checks of result files, the γ sweep and the
//! error-versus-iterations curves, and the paper's tables from the authors' result files.
//!
//! ```no_run
//! use hrapr_eval::reproduce::{reproduce, ReproduceConfig};
//! let report = reproduce("../shared/data/hr-apr-results".as_ref(), "DFNet", &ReproduceConfig::paper()).unwrap();
//! println!("{}", report.markdown());
//! ```
#![deny(missing_docs)]

pub mod auroc;
pub mod consistency;
pub mod gamma;
pub mod iterations;
pub mod metrics;
pub mod page;
pub mod plot;
pub mod report;
pub mod reproduce;
pub mod scene;
pub mod sweep;
pub mod uncertainty;

use std::path::PathBuf;

/// Errors of the evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A file could not be read or parsed.
    #[error(transparent)]
    Format(#[from] hrapr_io::FormatError),
    /// A query of the ground truth is missing from another file.
    #[error("{}: image `{name}` of {} is missing", path.display(), reference.display())]
    Missing {
        /// The file that lacks it.
        path: PathBuf,
        /// The image.
        name: String,
        /// The ground truth file.
        reference: PathBuf,
    },
    /// Inputs that do not fit together.
    #[error("{0}")]
    Input(String),
}
