//! HR-APR's refinement module: a NeFeS-style neural feature field trained from a dataset's
//! training images, test-time pose optimisation against it (NeFeS's pose mode), and the
//! schedules that decide how many steps each query gets from its similarity score.
//!
//! Data flows one way: `hrapr-learn` gives the pretrained backbone whose early blocks are G
//! ([`dense`]); [`fit`] trains a [`field::FeatureField`]; [`refine::FieldRefiner`] implements
//! [`refine::Refiner`], which [`schedule::RefineSchedule`] drives without knowing how it works.
//!
//! ```no_run
//! use hrapr_refine::{field_dir::LoadedField, refine::{Query, Refiner}};
//! let field = LoadedField::load(std::path::Path::new("field"), &burn::tensor::Device::flex()).unwrap();
//! let refiner = field.refiner(hrapr_refine::refine::PoseModeConfig::indoor());
//! # let (image, apr_pose): (image::RgbImage, hrapr_geometry::Pose) = todo!();
//! let out = refiner.refine(&Query { image: &image, initial: apr_pose }, 50).unwrap();
//! println!("loss {:.4} → {:.4}", out.losses[0], out.losses[50]);
//! ```
#![deny(missing_docs)]

pub mod dense;
pub mod field;
pub mod field_dir;
pub mod fit;
pub mod frozen;
pub mod matching;
pub mod mlp;
pub mod refine;
pub mod render;
/// The refinement schedules, defined beside S in `hrapr-uncertainty`.
pub use hrapr_uncertainty::schedule;
pub mod twist;

/// Errors of the refinement module.
#[derive(Debug, thiserror::Error)]
pub enum RefineError {
    /// A file is missing, unreadable or does not fit.
    #[error("{}: {message}", path.display())]
    File {
        /// The file or folder.
        path: std::path::PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Inputs that cannot be used together.
    #[error("{0}")]
    Input(String),
    /// The initial pose's camera centre lies outside the field's bounding box: there is nothing
    /// to render from there.
    #[error(
        "the pose to refine is at ({:.2}, {:.2}, {:.2}), outside the field's bounds \
         ({:.2}, {:.2}, {:.2}) – ({:.2}, {:.2}, {:.2})",
        centre[0], centre[1], centre[2], lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
    )]
    OutsideBounds {
        /// The camera centre.
        centre: [f64; 3],
        /// The box's lower corner.
        lo: [f32; 3],
        /// Its upper corner.
        hi: [f32; 3],
    },
    /// The loss or its gradient became NaN or infinite.
    #[error("the refinement loss became non-finite at step {step}")]
    NonFinite {
        /// The step.
        step: usize,
    },
    /// Reading a dataset failed.
    #[error(transparent)]
    Format(#[from] hrapr_io::FormatError),
    /// The learning crate failed (loading G's backbone).
    #[error(transparent)]
    Learn(#[from] hrapr_learn::LearnError),
}

impl RefineError {
    /// An error about one file.
    pub fn file(path: &std::path::Path, message: impl Into<String>) -> Self {
        RefineError::File {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}
