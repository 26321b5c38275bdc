//! `hrapr predict --onnx` and `hrapr extract --onnx`: any APR or E exported to ONNX, run by
//! tract on a dataset split.

use crate::util::progress;
use anyhow::{bail, Result};
use hrapr_io::dataset::{load_rgb, DatasetFrame, DatasetSplit};
pub use hrapr_onnx::{Normalize, RotationFormat};
use hrapr_onnx::{OnnxConfig, OnnxModel, Outputs};
use rayon::prelude::*;
use std::path::Path;

/// How to feed and read an ONNX graph: what the graph itself does not say.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct OnnxIo {
    /// Input width × height (default: the graph's fixed size); images are resized to it
    /// (bilinear).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub input_size: Option<(u32, u32)>,
    /// Pixel normalisation: imagenet (torchvision's mean/std after /255) or unit (pixel / 255).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub normalize: Option<Normalize>,
    /// The output holding the position (default: the first).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position_output: Option<String>,
    /// The output holding the rotation (default: the second, or the first when it has 7 or 12
    /// values an image).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rotation_output: Option<String>,
    /// quaternion (w x y z, camera-to-world), matrix (3 × 4 camera-to-world, row-major) or
    /// matrix-opengl (the same in NeRF's camera axes, as DFNet regresses it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rotation_format: Option<RotationFormat>,
    /// The output holding the embedding (needed by extract, and by predict --embeddings).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub embedding_output: Option<String>,
}

impl OnnxIo {
    /// The model's configuration; `poses`: an APR (else a feature extractor); `batch`: images
    /// a run when the graph's batch is free.
    pub fn config(&self, poses: bool, batch: usize) -> OnnxConfig {
        OnnxConfig {
            input_size: self.input_size,
            normalize: self.normalize.unwrap_or_default(),
            position_output: self.position_output.clone(),
            rotation_output: self.rotation_output.clone(),
            rotation_format: self.rotation_format.unwrap_or_default(),
            embedding_output: self.embedding_output.clone(),
            poses,
            batch: Some(batch),
        }
    }
}

/// Runs the graph at `path` over a dataset split, with a progress bar: the frames and what the
/// graph gave for them.
pub fn infer_split(
    path: &Path,
    config: &OnnxConfig,
    dataset: &Path,
    options: &hrapr_io::dataset::DatasetOptions,
    split: DatasetSplit,
) -> Result<(Vec<DatasetFrame>, Outputs)> {
    let model = OnnxModel::load(path, config)?;
    let ds = crate::dataset::open_dataset(dataset, options)?;
    let frames = ds.frames(split).to_vec();
    if frames.is_empty() {
        bail!("{}: the split has no images", dataset.display());
    }
    let pb = progress(frames.len() as u64, "images");
    let mut all = Outputs {
        poses: config.poses.then(Vec::new),
        embeddings: config.embedding_output.as_ref().map(|_| Vec::new()),
        embedding_dim: model.embedding_dim().unwrap_or(0),
    };
    // Decode a few batches at a time on all cores; the graph runs batch by batch, its matrix
    // products on all cores.
    for chunk in frames.chunks(model.batch() * 4) {
        let images = chunk
            .par_iter()
            .map(load_rgb)
            .collect::<Result<Vec<_>, _>>()?;
        let out = hrapr_onnx::multithreaded(|| model.run(&images))?;
        if let (Some(a), Some(b)) = (&mut all.poses, out.poses) {
            a.extend(b);
        }
        if let (Some(a), Some(b)) = (&mut all.embeddings, out.embeddings) {
            a.extend(b);
        }
        pb.inc(chunk.len() as u64);
    }
    pb.finish_and_clear();
    Ok((frames, all))
}
