//! `hrapr map …`: the flags of the geometric refiner's map, turned into its stage's settings.

use crate::dataset::DatasetArgs;
use clap::{Args, Subcommand};
use hrapr_pipeline::map::{build, solve, MapBuildSettings, MapBuilt, MapSettings, PnpSettings};
use std::path::PathBuf;

/// `hrapr map …`
#[derive(Subcommand, Debug)]
pub enum MapCommand {
    /// Build the map of a dataset's training images for `hrapr refine --map`: SIFT keypoints and
    /// descriptors of each, and each keypoint's 3D point from the image's depth where the
    /// dataset has depth, else triangulated against the nearest training views.
    Build(MapBuildArgs),
    /// A camera's pose from its 2D–3D correspondences (a text file: `width height fx fy cx
    /// cy`, then `u v X Y Z` lines): PnP in RANSAC (OpenCV's USAC) and Levenberg–Marquardt on
    /// the inliers; prints the pose, the inliers and their RMS reprojection error as JSON.
    Solve(SolveArgs),
}

/// Arguments of `hrapr map solve`.
#[derive(Args, Debug)]
pub struct SolveArgs {
    /// The correspondences file.
    #[arg(long)]
    pub correspondences: PathBuf,
    /// Inlier threshold (pixels).
    #[arg(long, default_value_t = PnpSettings::default().threshold_px)]
    pub threshold: f64,
    /// RANSAC's seed.
    #[arg(long, default_value_t = PnpSettings::default().seed)]
    pub seed: i32,
}

/// Arguments of `hrapr map build`.
#[derive(Args, Debug)]
pub struct MapBuildArgs {
    /// Dataset folder.
    #[arg(long)]
    pub dataset: PathBuf,
    /// How to read the dataset.
    #[command(flatten)]
    pub read: DatasetArgs,
    /// Output map file (`.safetensors`).
    #[arg(long)]
    pub out: PathBuf,
    /// SIFT keypoints kept per training image (the strongest).
    #[arg(long, default_value_t = MapSettings::default().sift.max_features)]
    pub max_features: usize,
    /// SIFT's contrast threshold.
    #[arg(long, default_value_t = MapSettings::default().sift.contrast_threshold)]
    pub contrast_threshold: f64,
    /// Triangulate every image, ignoring the dataset's depth.
    #[arg(long)]
    pub no_depth: bool,
    /// Training views each image is triangulated against.
    #[arg(long, default_value_t = MapSettings::default().triangulation.pairs)]
    pub pairs: usize,
    /// Rebuild when the map exists.
    #[arg(long)]
    pub overwrite: bool,
}

/// Runs a `map` subcommand.
pub fn run(c: MapCommand) -> anyhow::Result<String> {
    match c {
        MapCommand::Build(a) => {
            let mut map = MapSettings {
                use_depth: !a.no_depth,
                ..MapSettings::default()
            };
            map.sift.max_features = a.max_features;
            map.sift.contrast_threshold = a.contrast_threshold;
            map.triangulation.pairs = a.pairs;
            let settings = MapBuildSettings {
                map,
                read: a.read.options(),
            };
            Ok(describe(&build(
                &settings,
                &a.dataset,
                &a.out,
                a.overwrite,
            )?))
        }
        MapCommand::Solve(a) => {
            let s = PnpSettings {
                threshold_px: a.threshold,
                seed: a.seed,
                ..PnpSettings::default()
            };
            let json = match solve(&a.correspondences, &s)? {
                None => serde_json::json!({"found": false}),
                Some(p) => {
                    let q = p.pose.rotation.quaternion();
                    serde_json::json!({
                        "found": true,
                        "centre": [p.pose.centre.x, p.pose.centre.y, p.pose.centre.z],
                        "wxyz": [q.w, q.i, q.j, q.k],
                        "inliers": p.inliers,
                        "rms_px": p.rms_px,
                    })
                }
            };
            Ok(format!("{json}\n"))
        }
    }
}

fn describe(m: &MapBuilt) -> String {
    format!(
        "{}: {} training images, {} points ({:?}, {:.0} per image)\n",
        m.path.display(),
        m.images,
        m.points,
        m.source,
        m.points as f64 / m.images.max(1) as f64
    )
}
