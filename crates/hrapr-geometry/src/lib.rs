//! Camera poses and the pose errors of camera relocalisation.
//!
//! A [`Pose`] is a camera-to-world rigid transform stored as the camera centre in world
//! coordinates and a unit quaternion (the camera-to-world rotation), which is how HR-APR's
//! pose files and 7Scenes' `.pose.txt` matrices describe a camera. Conversions to the
//! world-to-camera convention (COLMAP, Cambridge Landmarks' rotations, visuallocalization.net)
//! live here so that every file format converts through one audited place.
//!
//! ```
//! use hrapr_geometry::{Pose, rotation_error_deg, translation_error_m};
//! use nalgebra::{Point3, UnitQuaternion, Vector3};
//!
//! let gt = Pose::new(Point3::new(1.0, 2.0, 0.5), UnitQuaternion::identity());
//! let est = Pose::new(
//!     Point3::new(1.0, 2.0, 0.8),
//!     UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2f64.to_radians()),
//! );
//! assert!((translation_error_m(&est, &gt) - 0.3).abs() < 1e-12);
//! assert!((rotation_error_deg(&est, &gt) - 2.0).abs() < 1e-9);
//! ```
#![deny(missing_docs)]

mod camera;
mod distortion;
mod error;
mod pose;

pub use camera::{look_at, Intrinsics};
pub use distortion::{Camera, Distortion};
pub use error::{
    quantile_sorted, rotation_error_deg, rotation_error_deg_upstream, translation_error_m,
    PoseError,
};
pub use nalgebra;
pub use pose::{GeometryError, Pose};
