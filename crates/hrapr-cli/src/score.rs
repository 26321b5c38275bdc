//! `hrapr score` and `hrapr perturb`: the flags of the two pose-file stages that need no
//! model.

use crate::arg_enums::{parser, FormatFlag};
use anyhow::bail;
use clap::Args;
use hrapr_pipeline::convert::PoseFormat;
use hrapr_pipeline::db::Embeddings;
use hrapr_pipeline::perturb::PerturbSettings;
use hrapr_pipeline::score::{score, score_config, ScoreFiles, ScoreSettings, FALLBACK_GAMMA};
use std::path::PathBuf;

/// Arguments of `hrapr score`.
#[derive(Args, Debug)]
pub struct ScoreArgs {
    /// The feature database (`hrapr db build`).
    #[arg(long)]
    pub db: PathBuf,
    /// APR predictions (HR-APR pose file).
    #[arg(long)]
    pub predictions: PathBuf,
    /// Query embeddings, `[N, D]` float32 .npy; row i belongs to line i of --predictions.
    #[arg(long, conflicts_with = "features_dir")]
    pub features: Option<PathBuf>,
    /// Folder with one .npy per query image (DIR/<name with .png → .npy>).
    #[arg(long)]
    pub features_dir: Option<PathBuf>,
    /// Retrieval radius d_th in metres (paper: 0.2 indoors, 1.5 outdoors).
    #[arg(long)]
    pub dth: f64,
    /// Keep only database entries whose rotation is within DEG of the predicted one.
    #[arg(long, value_name = "DEG")]
    pub max_angle: Option<f64>,
    /// Output similarity file (`name score`).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write a CSV with the neighbour count and best-matching database image per query.
    #[arg(long)]
    pub details: Option<PathBuf>,
    /// Also write the retrieval fallback's starting poses to this pose file: the APR's pose
    /// where S ≥ --fallback-gamma, else the pose of the training image whose embedding is the
    /// most similar to the query's over the whole database (no radius).
    #[arg(long)]
    pub fallback: Option<PathBuf>,
    /// γ of --fallback.
    #[arg(long, requires = "fallback", default_value_t = FALLBACK_GAMMA, value_parser = crate::parse::unit_interval)]
    pub fallback_gamma: f64,
    /// Redo outputs that already exist.
    #[arg(long)]
    pub overwrite: bool,
}

/// Runs `hrapr score`.
pub fn run_score(a: ScoreArgs) -> anyhow::Result<()> {
    let settings = ScoreSettings {
        config: score_config(a.dth, a.max_angle)?,
        fallback_gamma: a.fallback_gamma,
    };
    let embeddings = match (a.features, a.features_dir) {
        (Some(m), None) => Embeddings::Matrix(m),
        (None, Some(d)) => Embeddings::Folder(d),
        _ => bail!("give one of --features and --features-dir"),
    };
    let files = ScoreFiles {
        db: a.db,
        predictions: a.predictions,
        embeddings,
        out: a.out,
        details: a.details,
        fallback: a.fallback,
    };
    score(&settings, &files, a.overwrite)
}

/// Arguments of `hrapr perturb`.
#[derive(Args, Debug)]
pub struct PerturbArgs {
    /// Pose file, e.g. a test split's ground truth (Cambridge's `dataset_test.txt` with
    /// `--from cambridge`).
    #[arg(long)]
    pub poses: PathBuf,
    /// Its format (any `hrapr convert` reads).
    #[arg(long, default_value = "hrapr", value_parser = parser::<FormatFlag, PoseFormat>())]
    pub from: PoseFormat,
    /// Distance every camera centre moves (m), in a uniformly random direction.
    #[arg(long)]
    pub translation: f64,
    /// Angle every camera turns (°), about a uniformly random axis.
    #[arg(long)]
    pub rotation: f64,
    /// Seed of the directions.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output pose file.
    #[arg(long)]
    pub out: PathBuf,
    /// Redo when --out exists.
    #[arg(long)]
    pub overwrite: bool,
}

/// Runs `hrapr perturb`.
pub fn run_perturb(a: PerturbArgs) -> anyhow::Result<()> {
    let settings = PerturbSettings {
        translation: a.translation,
        rotation: a.rotation,
        seed: a.seed,
    };
    hrapr_pipeline::perturb::run(&settings, &a.poses, a.from, &a.out, a.overwrite)
}
