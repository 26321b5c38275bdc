//! How every stage reads `--dataset` (DatasetArgs), and `hrapr dataset info|gt`: a dataset
//! folder as the stages read it.

use crate::arg_enums::{parser, LayoutFlag, SplitFlag};
use clap::{Args, Subcommand};
use hrapr_pipeline::dataset::{info, write_gt, DatasetOptions, DatasetSplit, Layout, Scale};
use std::path::PathBuf;

/// How to read a dataset folder: flags beside every stage's `--dataset`.
#[derive(Args, Debug, Clone, PartialEq)]
pub struct DatasetArgs {
    /// The dataset's layout [default: detected from its files].
    #[arg(long, value_parser = parser::<LayoutFlag, Layout>())]
    pub layout: Option<Layout>,
    /// Without a split in the folder (COLMAP, a single transforms.json, kapture without
    /// mapping/query): every N-th image in name order, from the first, is a test image.
    #[arg(long, default_value_t = DatasetOptions::default().holdout_every)]
    pub holdout_every: usize,
    /// `fx,fy,cx,cy` in pixels for every image, replacing the layout's camera (its lens
    /// distortion kept).
    #[arg(long, value_name = "FX,FY,CX,CY", value_parser = parse_intrinsics)]
    pub intrinsics: Option<[f64; 4]>,
    /// Leave out images that the layout lists but the folder lacks (else an error names the
    /// first).
    #[arg(long)]
    pub skip_missing: bool,
    /// Metres per unit of the dataset's coordinates (a COLMAP or transforms.json capture has
    /// arbitrary units): positions are scaled into metres on reading, and the thresholds,
    /// tables and report speak of metres.
    #[arg(long, value_name = "X", conflicts_with = "scale_from")]
    pub metres_per_unit: Option<f64>,
    /// The scale from two images and the distance between their cameras in metres, e.g.
    /// `IMG_0001.jpg,IMG_0020.jpg,4.5` (as --metres-per-unit).
    #[arg(long, value_name = "A,B,DIST", value_parser = parse_scale_from)]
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
            (Some(s), _) => Some(Scale::MetresPerUnit(*s)),
            (None, Some((a, b, metres))) => Some(Scale::From {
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

/// `hrapr dataset …`
#[derive(Subcommand, Debug)]
pub enum DatasetCommand {
    /// What a dataset folder holds, as hrapr reads it: layout, split sizes, cameras, warnings.
    Info(DatasetInfoArgs),
    /// A split's ground-truth poses as an HR-APR pose file (camera-to-world, OpenCV axes).
    Gt(DatasetGtArgs),
}

/// Arguments of `hrapr dataset info`.
#[derive(Args, Debug)]
pub struct DatasetInfoArgs {
    /// Dataset folder.
    #[arg(long)]
    pub dataset: PathBuf,
    /// How to read it.
    #[command(flatten)]
    pub read: DatasetArgs,
}

/// Arguments of `hrapr dataset gt`.
#[derive(Args, Debug)]
pub struct DatasetGtArgs {
    /// Dataset folder.
    #[arg(long)]
    pub dataset: PathBuf,
    /// How to read it.
    #[command(flatten)]
    pub read: DatasetArgs,
    /// Which split.
    #[arg(long, default_value = "test", value_parser = parser::<SplitFlag, DatasetSplit>())]
    pub split: DatasetSplit,
    /// Output pose file.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs a `dataset` subcommand; returns what it prints.
pub fn run(c: DatasetCommand) -> anyhow::Result<String> {
    match c {
        DatasetCommand::Info(a) => {
            let info = info(&a.dataset, &a.read.options())?;
            Ok(format!("{}\n", serde_json::to_string_pretty(&info)?))
        }
        DatasetCommand::Gt(a) => {
            write_gt(&a.dataset, &a.read.options(), a.split, &a.out)?;
            Ok(String::new())
        }
    }
}
