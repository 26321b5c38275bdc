//! Procedural camera-relocalisation datasets.
//!
//! A seeded [`scene::Scene`] (an indoor room of 7Scenes size or an outdoor street of Cambridge
//! size, from boxes, spheres and cylinders with procedural textures), a CPU ray caster
//! ([`render`]) giving colour and metric depth, handheld-like [`trajectory`] sequences of which
//! some test sequences leave the training coverage, and [`generate`], which writes it all in the
//! real datasets' layouts so that the same loaders ([`hrapr_io::dataset`]) read real and
//! synthetic data.
//!
//! ```
//! use hrapr_synth::{render::{render, RenderOptions}, scene::{Scene, SceneKind}};
//! use hrapr_geometry::{look_at, Intrinsics};
//! use nalgebra::Point3;
//! let scene = Scene::build(SceneKind::Room, 7);
//! let k = Intrinsics::seven_scenes_like(32, 24);
//! let pose = look_at(Point3::new(1.5, 1.4, 1.5), Point3::new(3.0, 1.2, 3.0), 0.0);
//! let img = render(&scene, &pose, &k, RenderOptions::default());
//! assert!(img.depth.iter().all(|&d| d > 0.0 && d < 6.0)); // a closed room of a few metres
//! ```
#![deny(missing_docs)]

pub mod generate;
pub mod preview;
pub mod render;
pub mod scene;
pub mod texture;
pub mod trajectory;

/// Errors of dataset generation.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// Writing a file failed.
    #[error(transparent)]
    Format(#[from] hrapr_io::FormatError),
    /// Bad settings.
    #[error("{0}")]
    Config(String),
}
