//! File formats of camera relocalisation, read and written with errors that name the file,
//! the line and the field.
//!
//! | module | format | rotation convention |
//! |---|---|---|
//! | [`pose_file`] | HR-APR `name x y z qw qx qy qz` | camera-to-world |
//! | [`similarity`] | HR-APR `name score` | – |
//! | [`seven_scenes`] | 7Scenes `frame-XXXXXX.pose.txt` 4×4, `TrainSplit.txt` | camera-to-world |
//! | [`cambridge`] | Cambridge `dataset_{train,test}.txt` | world-to-camera quaternion, camera centre |
//! | [`sfm_pgt`] | 7Scenes SfM pseudo GT (Brachmann et al. 2021) | world-to-camera (COLMAP) |
//! | [`submission`] | visuallocalization.net `name qw qx qy qz tx ty tz` | world-to-camera |
//! | [`mapfree`] | map-free benchmark submission zip, with a confidence | world-to-camera |
//! | [`nefes`] | NeFeS/DFNet `name` + 3 × 4 `[R \| c]`, OpenGL camera axes | camera-to-world |
//! | [`dsac`] | DSAC*/ACE `poses/*.pose.txt` 4 × 4; ACE estimates with inliers | camera-to-world; world-to-camera |
//! | [`kapture`] | kapture `sensors/` trajectories and camera records | world-to-camera |
//! | [`npy`] | NumPy `.npy` feature matrices | – |
//! | [`scenes`] | a multi-scene APR's `name scene log_probability` | – |
//! | [`correspondences`] | 2D–3D correspondences of one camera, `u v X Y Z` | – |
//! | [`map`] | the geometric refiner's map: keypoints, descriptors, 3D points per training image | camera-to-world |
//! | [`record`] | stage records (inputs' fingerprints and settings) for safe reuse | – |
//!
//! Every writer goes through [`atomic::write_atomically`]: a temporary file that is renamed into
//! place, so a crash never leaves a half-written output.
//!
//! ```
//! use hrapr_io::pose_file::{parse_pose_file, PoseList};
//! let text = "seq-03/frame-000000.color.png 0.1 -0.5 0.4 0.2953 0.9532 0.0453 0.0455\n";
//! let poses: PoseList = parse_pose_file(text, "fire_test_gt.txt".as_ref()).unwrap();
//! assert_eq!(poses.len(), 1);
//! assert!((poses.get("seq-03/frame-000000.color.png").unwrap().centre.x - 0.1).abs() < 1e-12);
//! ```
#![deny(missing_docs)]

pub mod atomic;
pub mod cambridge;
mod camera_model;
pub mod colmap;
pub mod correspondences;
pub mod dataset;
pub mod dsac;
mod error;
pub mod features;
pub mod figure;
pub mod format;
pub mod kapture;
pub mod map;
pub mod mapfree;
pub mod nefes;
pub mod npy;
pub mod nvm;
mod parse;
pub mod pose_file;
pub mod progress;
pub mod record;
pub mod rows;
pub mod scenes;
pub mod seven_scenes;
pub mod sfm_pgt;
pub mod similarity;
pub mod similarity_details;
pub mod submission;
pub mod transforms;

pub use error::FormatError;
pub use pose_file::{NamedPose, PoseList};
pub use similarity::SimilarityList;
