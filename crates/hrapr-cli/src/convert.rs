//! `hrapr convert`: the flags of a pose-file conversion.

use crate::arg_enums::{parser, FormatFlag};
use crate::dataset::DatasetArgs;
use anyhow::bail;
use clap::Args;
use hrapr_pipeline::convert::{run as convert, Conversion, PoseFormat, Sensors};
use std::path::PathBuf;

fn formats() -> impl clap::builder::TypedValueParser<Value = PoseFormat> {
    parser::<FormatFlag, PoseFormat>()
}

/// Arguments of `hrapr convert`.
#[derive(Args, Debug)]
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
    #[arg(long, value_name = "WxH", value_parser = hrapr_pipeline::util::parse_wxh)]
    pub image_size: Option<(u32, u32)>,
    /// With --from mapfree or ace: also write the confidence column (inliers for ace) as a
    /// `name score` file.
    #[arg(long)]
    pub confidence_out: Option<PathBuf>,
    /// Redo when --out exists.
    #[arg(long)]
    pub overwrite: bool,
}

impl ConvertArgs {
    /// The conversion the flags describe, their combinations checked in their own terms.
    pub fn conversion(self) -> anyhow::Result<Conversion> {
        if self.confidence_out.is_some() && !self.from.has_confidence() {
            bail!(
                "--confidence-out needs a format with a confidence column (--from mapfree or ace)"
            );
        }
        if self.rename_frames.is_some() && self.to != PoseFormat::Mapfree {
            bail!("--rename-frames belongs to --to mapfree");
        }
        let read = self.read.options();
        let camera_flags = self.dataset.is_some()
            || self.images.is_some()
            || self.image_size.is_some()
            || read.intrinsics.is_some();
        if camera_flags && self.to != PoseFormat::Kapture {
            bail!("--dataset, --images, --image-size and --intrinsics belong to --to kapture");
        }
        if self.to == PoseFormat::Mapfree
            && self.similarity.is_none()
            && !self.from.has_confidence()
        {
            bail!("--to mapfree needs --similarity (S as the confidence)");
        }
        let intrinsics = read.intrinsics;
        let sensors = match (self.dataset, self.images, self.image_size) {
            _ if self.to != PoseFormat::Kapture => None,
            (Some(root), ..) => Some(Sensors::Dataset { root, read }),
            (None, _, Some(size)) => Some(Sensors::Size { size, intrinsics }),
            (None, Some(dir), None) => Some(Sensors::Images { dir, intrinsics }),
            (None, None, None) => bail!(
                "kapture's sensors need each image's camera: give --dataset DIR (its cameras), \
                 --images DIR (sizes read from the images) or --image-size WxH, with \
                 --intrinsics FX,FY,CX,CY where the intrinsics are known"
            ),
        };
        Ok(Conversion {
            input: self.input,
            from: self.from,
            to: self.to,
            out: self.out,
            similarity: self.similarity,
            scene: self.scene,
            rename_frames: self.rename_frames,
            sensors,
            confidence_out: self.confidence_out,
        })
    }
}

/// Runs `hrapr convert`.
pub fn run(a: ConvertArgs) -> anyhow::Result<()> {
    let overwrite = a.overwrite;
    convert(&a.conversion()?, overwrite)
}
