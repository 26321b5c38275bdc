//! Any absolute pose regressor (APR) or feature extractor E exported to ONNX, run by tract
//! (pure Rust, no runtime to install), as HR-APR's APR or E.
//!
//! The graph's first input is a float32 NCHW RGB batch. [`OnnxConfig`] says how images become
//! that batch ([`Normalize`], an input size) and which outputs hold the position, the rotation
//! ([`RotationFormat`]) and the embedding; [`OnnxModel`] checks the graph against it when it
//! loads, so that a wrong input rank or a missing output is an error naming the file and the
//! graph's own inputs and outputs.
//!
//! ```no_run
//! use hrapr_onnx::{OnnxConfig, OnnxModel};
//! let model = OnnxModel::load("apr.onnx".as_ref(), &OnnxConfig::default()).unwrap();
//! let img = image::open("frame.png").unwrap().to_rgb8();
//! let out = model.run(&[img]).unwrap();
//! println!("{:?}", out.poses.unwrap()[0]);
//! ```
#![deny(missing_docs)]

mod config;
mod decode;
pub mod graph;
mod model;
mod preprocess;

pub use config::{Normalize, OnnxConfig, RotationFormat};
pub use model::{OnnxError, OnnxModel, Outputs};
pub use preprocess::to_nchw;

/// Runs `f` with tract's matrix products (convolutions, linear layers) spread over rayon's
/// global pool: for one image at a time, where running images side by side is not possible
/// (a camera's latest frame). Several images are faster side by side, one per core, each
/// single-threaded (tract's default, outside this call).
///
/// ```
/// assert_eq!(hrapr_onnx::multithreaded(|| 1 + 1), 2);
/// ```
pub fn multithreaded<R>(f: impl FnOnce() -> R) -> R {
    use tract_linalg::multithread::{
        multithread_tract_scope, set_threading_element_threshold, Executor,
    };
    static THRESHOLD: std::sync::Once = std::sync::Once::new();
    THRESHOLD.call_once(|| set_threading_element_threshold(ELEMENT_THRESHOLD));
    multithread_tract_scope(Executor::RayonGlobal, f)
}

/// Element-wise and depthwise operations on at least this many elements are split over the
/// cores inside [`multithreaded`] (tract's default: 32768). On 2 cores at batch 1, 224 px:
/// B0 28.8 → 23.8 ms, Lite0 21.9 → 20.0 ms; 4096 and 16384 measure the same, 0 is slower, and
/// the matrix-product thresholds gain nothing (docs/performance.md).
const ELEMENT_THRESHOLD: usize = 8192;
