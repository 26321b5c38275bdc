//! HR-APR's learned parts on burn: the EfficientNet backbones, the PoseNet that is both the
//! feature extractor E of the uncertainty module and hrapr's built-in APR, its loss, training and
//! inference, and MS-Transformer, the paper's multi-scene APR.
//!
//! Runs on burn's pure-Rust `flex` CPU backend by default and on CUDA with the `cuda` feature
//! ([`device::select`]). Nothing here knows about scoring or evaluation: the CLI joins this crate's
//! embeddings and poses with `hrapr-uncertainty` and `hrapr-eval`.
//!
//! ```no_run
//! use hrapr_learn::{device, model::TrainedModel};
//! let dev = device::select(false).unwrap();
//! let model = TrainedModel::load(std::path::Path::new("model"), &dev).unwrap();
//! let ds = hrapr_io::dataset::Dataset::open(std::path::Path::new("room")).unwrap();
//! let out = model.infer(&ds.test, 16, None).unwrap();
//! println!("{} poses, {} embedding values", out.poses.len(), out.embeddings.len());
//! ```
#![deny(missing_docs)]

mod cache;
pub mod calibration;
pub mod checkpoint;
pub mod data;
pub mod device;
pub mod dfnet;
pub mod efficientnet;
mod fit;
pub mod history;
pub mod loss;
pub mod model;
pub mod mstransformer;
pub mod posenet;
pub mod progress;
mod step;
pub mod tract;
pub mod train;
pub mod weights;

use std::path::{Path, PathBuf};

pub use weights::WeightsError;

/// Errors of the learning crate.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    /// A file is missing, unreadable or does not fit.
    #[error("{}: {message}", path.display())]
    File {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Reading a dataset failed.
    #[error(transparent)]
    Format(#[from] hrapr_io::FormatError),
    /// Pretrained weights could not be fetched or loaded.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// A device is not available in this build.
    #[error("{0}")]
    Device(String),
    /// Running a network failed (an input of the wrong size, say).
    #[error("running the network: {0}")]
    Run(String),
    /// The temporary file that holds cached activations (in `TMPDIR`) failed.
    #[error("the temporary file of cached activations (in {dir}): {0}", dir = std::env::temp_dir().display())]
    Scratch(std::io::Error),
}

impl LearnError {
    /// An error about one file.
    pub fn file(path: &Path, message: impl Into<String>) -> Self {
        LearnError::File {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}
