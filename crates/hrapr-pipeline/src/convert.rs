//! `hrapr convert`: pose files between the conventions hrapr reads and writes.

use crate::util::{given, Record};
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use hrapr_io::{PoseList, SimilarityList};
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
    /// Map-free benchmark submission zip, `pose_SCENE.txt` lines `frame qw qx qy qz tx ty tz
    /// confidence` (world-to-camera; the confidence is S from --similarity).
    Mapfree,
    /// NeFeS/DFNet `name` + 3 × 4 camera-to-world `[R | c]` row-major, OpenGL camera axes.
    Nefes,
    /// DSAC*/ACE `poses/` folder, one 4 × 4 camera-to-world `<frame>.pose.txt` per image.
    Dsac,
    /// ACE estimates `frame qw qx qy qz tx ty tz rot_err trans_err inliers` (input only).
    Ace,
    /// kapture folder (`sensors/trajectories.txt`, `records_camera.txt`; world-to-camera).
    Kapture,
}

impl PoseFormat {
    /// Whether the format carries a per-image confidence.
    fn has_confidence(self) -> bool {
        matches!(self, PoseFormat::Mapfree | PoseFormat::Ace)
    }
}

/// Arguments of `hrapr convert`.
#[derive(Args, Debug, serde::Serialize)]
pub struct ConvertArgs {
    /// Input file (a folder for dsac and kapture).
    #[arg(long)]
    pub input: PathBuf,
    /// Its format.
    #[arg(long, value_enum, default_value = "hrapr")]
    pub from: PoseFormat,
    /// Output format.
    #[arg(long, value_enum)]
    pub to: PoseFormat,
    /// Output file (a folder for dsac and kapture, a .zip for mapfree).
    #[arg(long)]
    pub out: PathBuf,
    /// Scores (`name score`, S of `hrapr score`) written as the confidence column (--to mapfree).
    #[arg(long)]
    pub similarity: Option<PathBuf>,
    /// With --to mapfree: the scene of every pose (else a name's first folder is its scene).
    #[arg(long)]
    pub scene: Option<String>,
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
    if a.similarity.is_some() && a.to != PoseFormat::Mapfree {
        bail!("--similarity is the confidence column of --to mapfree");
    }
    if a.scene.is_some() && a.to != PoseFormat::Mapfree {
        bail!("--scene names the map-free scene of --to mapfree");
    }
    if a.confidence_out.is_some() && !a.from.has_confidence() {
        bail!("--confidence-out needs a format with a confidence column (--from mapfree or ace)");
    }
    let inputs = given(&[
        ("the input", Some(a.input.as_path())),
        ("the scores", a.similarity.as_deref()),
    ]);
    let record = Record::beside(&a.out, "convert", &a, &inputs)?;
    let mut outputs = vec![a.out.as_path()];
    outputs.extend(a.confidence_out.as_deref());
    if record.reuse(&outputs, a.overwrite) {
        return Ok(());
    }
    let (poses, confidence): (PoseList, Option<SimilarityList>) = match a.from {
        PoseFormat::Hrapr => (hrapr_io::pose_file::read_pose_file(&a.input)?, None),
        PoseFormat::Cambridge => (hrapr_io::cambridge::read_cambridge_split(&a.input)?, None),
        PoseFormat::SfmPgt => (hrapr_io::sfm_pgt::read_sfm_pgt(&a.input)?.poses, None),
        PoseFormat::Submission => (hrapr_io::submission::read_submission(&a.input)?, None),
        PoseFormat::Mapfree => {
            let (p, c) = hrapr_io::mapfree::read_mapfree(&a.input)?;
            (p, Some(c))
        }
        PoseFormat::Nefes => (hrapr_io::nefes::read_nefes(&a.input)?, None),
        PoseFormat::Dsac => (hrapr_io::dsac::read_pose_folder(&a.input)?, None),
        PoseFormat::Ace => {
            let (p, c) = hrapr_io::dsac::read_ace_poses(&a.input)?;
            (p, Some(c))
        }
        PoseFormat::Kapture => (hrapr_io::kapture::read_kapture(&a.input)?, None),
    };
    match a.to {
        PoseFormat::Hrapr => hrapr_io::pose_file::write_pose_file(&a.out, &poses)?,
        PoseFormat::Cambridge => hrapr_io::cambridge::write_cambridge_split(&a.out, &poses)?,
        PoseFormat::Submission => hrapr_io::submission::write_submission(&a.out, &poses)?,
        PoseFormat::Mapfree => {
            let scores = match (&a.similarity, &confidence) {
                (Some(p), _) => hrapr_io::similarity::read_similarity_file(p)?,
                (None, Some(c)) => c.clone(),
                (None, None) => bail!("--to mapfree needs --similarity (S as the confidence)"),
            };
            hrapr_io::mapfree::write_mapfree(&a.out, &poses, &scores, a.scene.as_deref())?;
            let check = hrapr_io::mapfree::check_mapfree(&a.out)
                .context("the written submission fails the benchmark's rules")?;
            tracing::info!(
                "{} scenes pass the benchmark's format rules",
                check.frames.len()
            );
        }
        PoseFormat::Nefes => hrapr_io::nefes::write_nefes(&a.out, &poses)?,
        PoseFormat::Dsac => hrapr_io::dsac::write_pose_folder(&a.out, &poses)?,
        PoseFormat::Kapture => hrapr_io::kapture::write_kapture(&a.out, &poses)?,
        PoseFormat::SfmPgt => {
            bail!("sfm-pgt needs a focal length per image and is an input format only")
        }
        PoseFormat::Ace => {
            bail!("ace's error columns need the ground truth: it is an input format only")
        }
    }
    if let (Some(path), Some(c)) = (&a.confidence_out, &confidence) {
        hrapr_io::similarity::write_similarity_file(path, c)?;
    }
    tracing::info!("wrote {} poses to {}", poses.len(), a.out.display());
    record.done()
}
