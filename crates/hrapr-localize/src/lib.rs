//! Geometric refinement: a query's SIFT keypoints matched to the 3D points of a map of the
//! training images, and the pose solved by PnP in RANSAC — centimetres in one shot where the
//! feature field needs a start inside its basin.
//!
//! | module | what |
//! |---|---|
//! | [`features`] | SIFT keypoints and RootSIFT descriptors (OpenCV) |
//! | [`matching`] | mutual nearest neighbours with Lowe's ratio test |
//! | [`pnp`] | PnP in USAC with a final Levenberg–Marquardt (OpenCV) |
//! | [`triangulate`] | a point from two views with known poses |
//! | [`mapping`] | the map of a dataset's training images (depth, else triangulation) |
//! | [`refine`] | the geometric step of one query: references, matches, pose, inliers |
//!
//! The map's file format is `hrapr_io::map`, read without OpenCV (and fuzzed).
#![deny(missing_docs)]

pub mod features;
pub mod mapping;
pub mod matching;
pub mod pnp;
pub mod refine;
pub mod triangulate;

pub use features::{Features, SiftSettings};
pub use mapping::{build_map, MapSettings};
pub use pnp::{PnpSettings, PnpSolution};
pub use refine::{Correspondences, GeometricOutcome, GeometricRefiner, GeometricSettings};

/// Errors of the geometric refiner.
#[derive(Debug, thiserror::Error)]
pub enum LocalizeError {
    /// OpenCV refused a call.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    /// A file could not be read.
    #[error(transparent)]
    Format(#[from] hrapr_io::FormatError),
    /// Settings or inputs that cannot work.
    #[error("{0}")]
    Settings(String),
    /// An image of another size than the map's camera.
    #[error("{name}: image is {}×{}, the map's camera {}×{}", got.0, got.1, want.0, want.1)]
    ImageSize {
        /// The image.
        name: String,
        /// Its size.
        got: (u32, u32),
        /// The map's.
        want: (u32, u32),
    },
}
