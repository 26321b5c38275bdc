//! Opening a dataset for a stage (its layout's options, the warnings it gives, its frames
//! remapped into one pinhole camera), and `hrapr dataset info|gt`.

use crate::util::progress;
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use hrapr_io::dataset::{frames_with_poses, Dataset, DatasetOptions, DatasetSplit, Layout};
use std::path::Path;

/// Which split of a dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, serde::Serialize)]
pub enum SplitArg {
    /// Training images.
    Train,
    /// Test (query) images.
    Test,
}

impl From<SplitArg> for DatasetSplit {
    fn from(s: SplitArg) -> Self {
        match s {
            SplitArg::Train => DatasetSplit::Train,
            SplitArg::Test => DatasetSplit::Test,
        }
    }
}

/// How to read a dataset folder: flags beside every stage's `--dataset`.
#[derive(Args, Debug, Clone, PartialEq, serde::Serialize)]
pub struct DatasetArgs {
    /// The dataset's layout [default: detected from its files].
    #[arg(long, value_parser = crate::arg_enums::parser::<crate::arg_enums::LayoutFlag, Layout>())]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub layout: Option<Layout>,
    /// Without a split in the folder (COLMAP, a single transforms.json, kapture without
    /// mapping/query): every N-th image in name order, from the first, is a test image.
    #[arg(long, default_value_t = DatasetOptions::default().holdout_every)]
    pub holdout_every: usize,
    /// `fx,fy,cx,cy` in pixels for every image, replacing the layout's camera (its lens
    /// distortion kept).
    #[arg(long, value_name = "FX,FY,CX,CY", value_parser = parse_intrinsics)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub intrinsics: Option<[f64; 4]>,
    /// Leave out images that the layout lists but the folder lacks (else an error names the
    /// first).
    #[arg(long)]
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub skip_missing: bool,
    /// Metres per unit of the dataset's coordinates (a COLMAP or transforms.json capture has
    /// arbitrary units): positions are scaled into metres on reading, and the thresholds,
    /// tables and report speak of metres.
    #[arg(long, value_name = "X", conflicts_with = "scale_from")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub metres_per_unit: Option<f64>,
    /// The scale from two images and the distance between their cameras in metres, e.g.
    /// `IMG_0001.jpg,IMG_0020.jpg,4.5` (as --metres-per-unit).
    #[arg(long, value_name = "A,B,DIST", value_parser = parse_scale_from)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale_from: Option<(String, String, f64)>,
}

impl Default for DatasetArgs {
    fn default() -> Self {
        Self {
            layout: None,
            holdout_every: DatasetOptions::default().holdout_every,
            intrinsics: None,
            skip_missing: false,
            metres_per_unit: None,
            scale_from: None,
        }
    }
}

/// `--intrinsics FX,FY,CX,CY`: four numbers of pixels.
fn parse_intrinsics(s: &str) -> Result<[f64; 4], String> {
    let v = s
        .split(',')
        .map(|x| {
            x.trim()
                .parse::<f64>()
                .map_err(|_| format!("`{x}` is not a number"))
        })
        .collect::<Result<Vec<_>, _>>()?;
    <[f64; 4]>::try_from(v.as_slice()).map_err(|_| {
        format!(
            "--intrinsics takes four numbers fx,fy,cx,cy, found {}",
            v.len()
        )
    })
}

/// `--scale-from A,B,DIST`: two image names and a positive distance in metres.
fn parse_scale_from(s: &str) -> Result<(String, String, f64), String> {
    let parts: Vec<&str> = s.rsplitn(2, ',').collect();
    let [dist, names] = parts[..] else {
        return Err(
            "expected A,B,DIST: two image names and their cameras' distance in metres".into(),
        );
    };
    let Some((a, b)) = names.split_once(',') else {
        return Err(
            "expected A,B,DIST: two image names and their cameras' distance in metres".into(),
        );
    };
    let d: f64 = dist
        .trim()
        .parse()
        .map_err(|_| format!("the distance `{dist}` is not a number of metres"))?;
    if !(d > 0.0 && d.is_finite()) {
        return Err(format!("the distance must be positive, found {d}"));
    }
    Ok((a.trim().to_string(), b.trim().to_string(), d))
}

impl DatasetArgs {
    /// The reader's options.
    pub fn options(&self) -> DatasetOptions {
        let scale = match (&self.metres_per_unit, &self.scale_from) {
            (Some(s), _) => Some(hrapr_io::dataset::Scale::MetresPerUnit(*s)),
            (None, Some((a, b, metres))) => Some(hrapr_io::dataset::Scale::From {
                a: a.clone(),
                b: b.clone(),
                metres: *metres,
            }),
            (None, None) => None,
        };
        DatasetOptions {
            layout: self.layout,
            holdout_every: self.holdout_every,
            intrinsics: self.intrinsics,
            skip_missing: self.skip_missing,
            scale,
        }
    }
}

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
