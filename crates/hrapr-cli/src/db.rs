//! `hrapr db build|info`: the flags of the feature database.

use crate::arg_enums::{parser, EngineFlag};
use crate::dataset::DatasetArgs;
use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use hrapr_pipeline::db::{
    build_from_files, build_from_model, describe, EmbeddingDtype, Embeddings, FilesDbSettings,
    ModelDbSettings,
};
use hrapr_pipeline::learn::Engine;
use hrapr_pipeline::learn::PredictJob;

use std::path::PathBuf;

/// `hrapr db …`
#[derive(Subcommand, Debug)]
// Parsed once per run: the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
pub enum DbCommand {
    /// Build a feature database from training poses and embeddings.
    Build(BuildArgs),
    /// Print what a database holds.
    Info(InfoArgs),
}

/// Arguments of `hrapr db build`.
#[derive(Args, Debug)]
pub struct BuildArgs {
    /// Training ground truth (HR-APR pose file); with --model the dataset's training poses are used.
    #[arg(long, required_unless_present = "model")]
    pub poses: Option<PathBuf>,
    /// A trained model folder (`hrapr train`): extract the embeddings of --dataset's training
    /// images and build the database from them in one go.
    #[arg(long, requires = "dataset", conflicts_with_all = ["poses", "features", "features_dir"])]
    pub model: Option<PathBuf>,
    /// Dataset folder for --model.
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// How to read --dataset.
    #[command(flatten)]
    pub read: DatasetArgs,
    /// Images per batch with --model.
    #[arg(long, default_value_t = PredictJob::BATCH)]
    pub batch: usize,
    /// Run --model on GPU 0 (needs the cuda feature).
    #[arg(long)]
    pub gpu: bool,
    /// Inference engine of --model.
    #[arg(long, default_value = "auto", value_parser = parser::<EngineFlag, Engine>())]
    pub engine: Engine,
    /// `[N, D]` float32 .npy matrix; row i belongs to line i of --poses.
    #[arg(long)]
    pub features: Option<PathBuf>,
    /// Folder with one .npy per image at DIR/<image name with .png → .npy>.
    #[arg(long)]
    pub features_dir: Option<PathBuf>,
    /// Output database file.
    #[arg(long)]
    pub out: PathBuf,
    /// Storage type of the embeddings: f32 or f16 (half the memory).
    #[arg(long, default_value = "f32")]
    pub dtype: EmbeddingDtype,
    /// Name of the feature extractor, recorded in the database.
    #[arg(long, default_value = "unknown")]
    pub extractor: String,
    /// Version of the feature extractor.
    #[arg(long, default_value = "unknown")]
    pub extractor_version: String,
    /// Scene name.
    #[arg(long)]
    pub scene: Option<String>,
    /// Rebuild when --out exists.
    #[arg(long)]
    pub overwrite: bool,
}

/// Arguments of `hrapr db info`.
#[derive(Args, Debug)]
pub struct InfoArgs {
    /// The database file.
    pub db: PathBuf,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs a `db` subcommand; returns what it prints (nothing for `build`).
pub fn run(c: DbCommand) -> anyhow::Result<String> {
    match c {
        DbCommand::Build(a) => build(a).map(|()| String::new()),
        DbCommand::Info(a) => {
            let d = describe(&a.db)?;
            Ok(if a.json {
                serde_json::to_string_pretty(&d)? + "\n"
            } else {
                d.text()
            })
        }
    }
}

fn build(a: BuildArgs) -> anyhow::Result<()> {
    if let (Some(model), Some(dataset)) = (&a.model, &a.dataset) {
        let settings = ModelDbSettings {
            batch: a.batch,
            gpu: a.gpu,
            engine: a.engine,
            dtype: a.dtype,
            scene: a.scene.clone(),
            ..ModelDbSettings::new(a.read.options())
        };
        return build_from_model(model, dataset, &settings, &a.out, a.overwrite);
    }
    let poses = a.poses.context("--poses is required without --model")?;
    let embeddings = match (a.features, a.features_dir) {
        (Some(m), None) => Embeddings::Matrix(m),
        (None, Some(d)) => Embeddings::Folder(d),
        _ => bail!("give one of --features and --features-dir"),
    };
    let settings = FilesDbSettings {
        dtype: a.dtype,
        extractor: a.extractor,
        extractor_version: a.extractor_version,
        scene: a.scene,
    };
    build_from_files(&poses, &embeddings, &settings, &a.out, a.overwrite)
}
