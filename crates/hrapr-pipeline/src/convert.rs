//! `hrapr convert`: pose files between the conventions hrapr reads and writes.

use crate::dataset::{open_checked, DatasetArgs};
use crate::util::{given, parse_wxh, Record};
use anyhow::{bail, Context, Result};
use clap::Args;
use hrapr_geometry::{Camera, Intrinsics};
pub use hrapr_io::format::PoseFormat;
use hrapr_io::format::{read_poses, write_poses, WriteOptions};
use hrapr_io::kapture::SensorCamera;
use hrapr_io::mapfree::{rename_frames, write_frame_names};
use hrapr_io::PoseList;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

fn formats() -> impl clap::builder::TypedValueParser<Value = PoseFormat> {
    crate::arg_enums::parser::<crate::arg_enums::FormatFlag, PoseFormat>()
}

/// Arguments of `hrapr convert`.
#[derive(Args, Debug, serde::Serialize)]
pub struct ConvertArgs {
    /// Input file (a folder for dsac and kapture).
    #[arg(long)]
    pub input: PathBuf,
    /// Its format.
    #[arg(long, default_value = "hrapr", value_parser = formats())]
    pub from: PoseFormat,
    /// Output format.
    #[arg(long, value_parser = formats())]
    pub to: PoseFormat,
    /// Output file (a folder for dsac and kapture, a .zip for mapfree).
    #[arg(long)]
    pub out: PathBuf,
    /// Scores (`name score`, S of `hrapr score`) written as the confidence column (--to
    /// mapfree; without it, a --from mapfree input keeps its own).
    #[arg(long)]
    pub similarity: Option<PathBuf>,
    /// With --to mapfree: the scene of every pose (else a name's first folder is its scene).
    #[arg(long)]
    pub scene: Option<String>,
    /// With --to mapfree: rename every frame to the benchmark's `SCENE/frame_NNNNN.jpg`
    /// (numbered in name order within its scene) and write the mapping `new original` here, so
    /// that any names (7-Scenes', Cambridge's) can be submitted.
    #[arg(long, value_name = "MAP.txt")]
    pub rename_frames: Option<PathBuf>,
    /// With --to kapture: the dataset the poses' images belong to; each image's sensor gets its
    /// camera (model, intrinsics, distortion) from it, by name.
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// How to read --dataset (and, without it, `--intrinsics` for every image).
    #[command(flatten)]
    pub read: DatasetArgs,
    /// With --to kapture: the folder the poses' image names are relative to; each sensor's size
    /// is read from the images.
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// With --to kapture: every image's size, WxH.
    #[arg(long, value_name = "WxH", value_parser = parse_wxh)]
    pub image_size: Option<(u32, u32)>,
    /// With --from mapfree or ace: also write the confidence column (inliers for ace) as a
    /// `name score` file.
    #[arg(long)]
    pub confidence_out: Option<PathBuf>,
    /// Redo when --out exists.
    #[arg(long)]
    #[serde(skip)]
    pub overwrite: bool,
}

/// Runs `hrapr convert`.
pub fn run(a: ConvertArgs) -> Result<()> {
    if a.confidence_out.is_some() && !a.from.has_confidence() {
        bail!("--confidence-out needs a format with a confidence column (--from mapfree or ace)");
    }
    if a.rename_frames.is_some() && a.to != PoseFormat::Mapfree {
        bail!("--rename-frames belongs to --to mapfree");
    }
    let camera_flags = a.dataset.is_some()
        || a.images.is_some()
        || a.image_size.is_some()
        || a.read.intrinsics.is_some();
    if camera_flags && a.to != PoseFormat::Kapture {
        bail!("--dataset, --images, --image-size and --intrinsics belong to --to kapture");
    }
    let inputs = given(&[
        ("the input", Some(a.input.as_path())),
        ("the scores", a.similarity.as_deref()),
        ("the dataset", a.dataset.as_deref()),
        ("the images", a.images.as_deref()),
    ]);
    let record = Record::beside(&a.out, "convert", &a, &inputs)?;
    let mut outputs = vec![a.out.as_path()];
    outputs.extend(a.confidence_out.as_deref());
    outputs.extend(a.rename_frames.as_deref());
    if record.reuse(&outputs, a.overwrite) {
        return Ok(());
    }
    let (poses, confidence) = read_poses(a.from, &a.input)?;
    let scores = match &a.similarity {
        Some(p) => Some(hrapr_io::similarity::read_similarity_file(p)?),
        None if a.to == PoseFormat::Mapfree => confidence.clone(),
        None => None,
    };
    if a.to == PoseFormat::Mapfree && scores.is_none() {
        bail!("--to mapfree needs --similarity (S as the confidence)");
    }
    let cameras = match a.to {
        PoseFormat::Kapture => Some(sensor_cameras(&a, &poses)?),
        _ => None,
    };
    let renamed = match &a.rename_frames {
        Some(_) => Some(rename_frames(
            &a.out,
            &poses,
            scores.as_ref().expect("checked above"),
            a.scene.as_deref(),
        )?),
        None => None,
    };
    let (poses, scores) = match &renamed {
        Some(r) => (&r.poses, Some(&r.confidence)),
        None => (&poses, scores.as_ref()),
    };
    let options = WriteOptions {
        confidence: scores,
        scene: a.scene.as_deref(),
        cameras: cameras.as_deref(),
    };
    write_poses(a.to, &a.out, poses, &options)?;
    if let (Some(path), Some(r)) = (&a.rename_frames, &renamed) {
        write_frame_names(path, &r.names)?;
    }
    if let (Some(path), Some(c)) = (&a.confidence_out, &confidence) {
        hrapr_io::similarity::write_similarity_file(path, c)?;
    }
    tracing::info!("wrote {} poses to {}", poses.len(), a.out.display());
    record.done()
}

/// Each pose's camera for a kapture: from `--dataset` by name, else `--intrinsics` at the size
/// `--image-size` gives or the image under `--images` has, else the size alone.
fn sensor_cameras(a: &ConvertArgs, poses: &PoseList) -> Result<Vec<SensorCamera>> {
    if let Some(root) = &a.dataset {
        let ds = open_checked(root, &a.read.options()?)?;
        let by_name: HashMap<&str, &Camera> = ds
            .train
            .iter()
            .chain(&ds.test)
            .map(|f| (f.name.as_str(), &f.camera))
            .collect();
        return poses
            .iter()
            .map(|e| match by_name.get(e.name.as_str()) {
                Some(c) => Ok(SensorCamera::Model(**c)),
                None => bail!("image `{}` is not a frame of {}", e.name, root.display()),
            })
            .collect();
    }
    let intrinsics = a.read.options()?.intrinsics;
    poses
        .iter()
        .map(|e| {
            let (width, height) = match (a.image_size, &a.images) {
                (Some(size), _) => size,
                (None, Some(dir)) => image_size(dir, &e.name)?,
                (None, None) => bail!(
                    "kapture's sensors need each image's camera: give --dataset DIR (its cameras), \
                     --images DIR (sizes read from the images) or --image-size WxH, with \
                     --intrinsics FX,FY,CX,CY where the intrinsics are known"
                ),
            };
            Ok(match intrinsics {
                Some(k) => SensorCamera::Model(Camera::pinhole(Intrinsics::from_size_and_params(
                    width, height, k,
                ))),
                None => SensorCamera::Unknown { width, height },
            })
        })
        .collect()
}

fn image_size(dir: &Path, name: &str) -> Result<(u32, u32)> {
    let path = dir.join(name);
    hrapr_io::dataset::image_size(&path)
        .with_context(|| format!("the size of image `{name}` for its kapture sensor"))
}
