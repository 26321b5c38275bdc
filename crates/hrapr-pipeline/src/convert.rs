//! `hrapr convert`: pose files between the conventions hrapr reads and writes.

use crate::util::{given, Record};
use anyhow::{bail, Result};
use clap::Args;
pub use hrapr_io::format::PoseFormat;
use hrapr_io::format::{read_poses, write_poses};
use std::path::PathBuf;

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
    /// Scores (`name score`, S of `hrapr score`) written as the confidence column (--to
    /// mapfree; without it, a --from mapfree input keeps its own).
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
    let (poses, confidence) = read_poses(a.from, &a.input)?;
    let scores = match &a.similarity {
        Some(p) => Some(hrapr_io::similarity::read_similarity_file(p)?),
        None if a.to == PoseFormat::Mapfree => confidence.clone(),
        None => None,
    };
    if a.to == PoseFormat::Mapfree && scores.is_none() {
        bail!("--to mapfree needs --similarity (S as the confidence)");
    }
    write_poses(a.to, &a.out, &poses, scores.as_ref(), a.scene.as_deref())?;
    if let (Some(path), Some(c)) = (&a.confidence_out, &confidence) {
        hrapr_io::similarity::write_similarity_file(path, c)?;
    }
    tracing::info!("wrote {} poses to {}", poses.len(), a.out.display());
    record.done()
}
