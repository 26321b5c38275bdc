//! Opening a dataset for a stage (its layout's options, the warnings it gives, its frames
//! remapped into one pinhole camera), and `hrapr dataset info|gt`.

use crate::util::progress;
use anyhow::{Context, Result};
use hrapr_io::dataset::{frames_with_poses, Dataset};
pub use hrapr_io::dataset::{DatasetOptions, DatasetSplit, Layout, Scale};
use std::path::Path;

/// Opens a dataset as the stages use it: read with `options`, its warnings logged, every
/// frame in [`Dataset::intrinsics`]' pinhole camera (remapped frames cached under
/// `$HRAPR_CACHE/undistorted`).
pub fn open_dataset(root: &Path, options: &DatasetOptions) -> Result<Dataset> {
    prepare(open_checked(root, options)?)
}

/// Reads a dataset folder and logs the reader's warnings (no image is decoded).
pub fn open_checked(root: &Path, options: &DatasetOptions) -> Result<Dataset> {
    let ds = Dataset::open_with(root, options)?;
    ds.check_image_sizes()?;
    for w in &ds.warnings {
        tracing::warn!("{}: {w}", root.display());
    }
    Ok(ds)
}

/// The dataset with every frame in its working pinhole camera (remapped frames cached under
/// `$HRAPR_CACHE/undistorted`).
pub fn prepare(ds: Dataset) -> Result<Dataset> {
    let root = ds.root.clone();
    if ds.frames_to_remap() == 0 {
        return Ok(ds);
    }
    let cache = hrapr_learn::weights::cache_dir().join("undistorted");
    tracing::info!(
        "{}: {} images remapped into one pinhole camera ({}×{}, f {:.1}/{:.1}), once, cached under {}",
        root.display(),
        ds.frames_to_remap(),
        ds.intrinsics.width,
        ds.intrinsics.height,
        ds.intrinsics.fx,
        ds.intrinsics.fy,
        cache.display()
    );
    let pb = progress(0, "undistort");
    let out = ds
        .undistorted(&cache, &pb)
        .with_context(|| format!("remapping the images of {}", root.display()))?;
    pb.finish_and_clear();
    Ok(out)
}

/// Writes a split's ground-truth poses as an HR-APR pose file (camera-to-world, OpenCV axes);
/// returns how many.
pub fn write_gt(
    root: &Path,
    options: &DatasetOptions,
    split: DatasetSplit,
    out: &Path,
) -> Result<usize> {
    let ds = open_checked(root, options)?;
    let frames = ds.frames(split);
    anyhow::ensure!(
        !frames.is_empty(),
        "{}: the {split:?} split is empty",
        root.display()
    );
    let list = frames_with_poses(frames, None)?;
    hrapr_io::pose_file::write_pose_file(out, &list)?;
    tracing::info!("{} poses → {}", list.len(), out.display());
    Ok(list.len())
}

/// `hrapr dataset info`'s report.
pub fn info(root: &Path, options: &DatasetOptions) -> Result<serde_json::Value> {
    let ds = Dataset::open_with(root, options)?;
    let mut cameras: Vec<hrapr_geometry::Camera> = Vec::new();
    for f in ds.train.iter().chain(&ds.test) {
        if !cameras.contains(&f.camera) {
            cameras.push(f.camera);
        }
    }
    let shown = 5;
    Ok(serde_json::json!({
        "dataset": root.display().to_string(),
        "layout": ds.layout.name(),
        "train": ds.train.len(),
        "test": ds.test.len(),
        "with_depth": ds.train.iter().chain(&ds.test).filter(|f| f.depth.is_some()).count(),
        "distinct_cameras": cameras.len(),
        "cameras": cameras.iter().take(shown).collect::<Vec<_>>(),
        "working_camera": ds.intrinsics,
        "frames_to_remap": ds.frames_to_remap(),
        "units": ds.units.label(),
        "metres_per_unit": ds.metres_per_unit,
        "points": ds.points.len(),
        "extent": ds.extent(),
        "warnings": ds.warnings,
    }))
}
