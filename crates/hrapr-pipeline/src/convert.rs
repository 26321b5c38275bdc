//! `hrapr convert`: pose files between the conventions hrapr reads and writes.

use crate::util::Record;
use anyhow::Result;
use clap::{Args, ValueEnum};
use hrapr_io::PoseList;
use std::path::PathBuf;

/// A pose file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, serde::Serialize)]
pub enum PoseFormat {
    /// HR-APR `name x y z qw qx qy qz` (centre, camera-to-world).
    Hrapr,
    /// Cambridge Landmarks `dataset_*.txt` (3 header lines, centre, world-to-camera W P Q R).
    Cambridge,
    /// 7Scenes SfM pseudo ground truth `rgb_file qw qx qy qz tx ty tz f` (world-to-camera; input only).
    SfmPgt,
    /// visuallocalization.net submission `name qw qx qy qz tx ty tz` (world-to-camera).
    Submission,
}

/// Arguments of `hrapr convert`.
#[derive(Args, Debug, serde::Serialize)]
pub struct ConvertArgs {
    /// Input file.
    #[arg(long)]
    pub input: PathBuf,
    /// Its format.
    #[arg(long, value_enum, default_value = "hrapr")]
    pub from: PoseFormat,
    /// Output format.
    #[arg(long, value_enum)]
    pub to: PoseFormat,
    /// Output file.
    #[arg(long)]
    pub out: PathBuf,
    /// Redo when --out exists.
    #[arg(long)]
    #[serde(skip)]
    pub overwrite: bool,
}

/// Runs `hrapr convert`.
pub fn run(a: ConvertArgs) -> Result<()> {
    let record = Record::beside(&a.out, "convert", &a, &[("the input", &a.input)])?;
    if record.reuse(&[&a.out], a.overwrite) {
        return Ok(());
    }
    let poses: PoseList = match a.from {
        PoseFormat::Hrapr => hrapr_io::pose_file::read_pose_file(&a.input)?,
        PoseFormat::Cambridge => hrapr_io::cambridge::read_cambridge_split(&a.input)?,
        PoseFormat::SfmPgt => hrapr_io::sfm_pgt::read_sfm_pgt(&a.input)?.poses,
        PoseFormat::Submission => hrapr_io::submission::read_submission(&a.input)?,
    };
    match a.to {
        PoseFormat::Hrapr => hrapr_io::pose_file::write_pose_file(&a.out, &poses)?,
        PoseFormat::Cambridge => hrapr_io::cambridge::write_cambridge_split(&a.out, &poses)?,
        PoseFormat::Submission => hrapr_io::submission::write_submission(&a.out, &poses)?,
        PoseFormat::SfmPgt => {
            anyhow::bail!("sfm-pgt needs a focal length per image and is an input format only")
        }
    }
    tracing::info!("wrote {} poses to {}", poses.len(), a.out.display());
    record.done()
}
