//! `hrapr db build` and `hrapr db info`.

use crate::util::{given, Record};
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use hrapr_io::dataset::DatasetSplit;
use hrapr_io::features::read_features;
use hrapr_io::npy::Matrix;
use hrapr_io::pose_file::read_pose_file;
use hrapr_learn::posenet::EMBED_DIM;
use hrapr_uncertainty::{DbMetadata, EmbeddingDtype, FeatureDb};
use std::fmt::Write as _;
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
#[derive(Args, Debug, serde::Serialize)]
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
    #[serde(flatten)]
    pub read: crate::dataset::DatasetArgs,
    /// Images per batch with --model.
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Run --model on GPU 0 (needs the cuda feature).
    #[arg(long)]
    pub gpu: bool,
    /// Inference engine of --model.
    #[arg(long, value_enum, default_value = "auto")]
    pub engine: crate::learn::Engine,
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
    #[serde(skip)]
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
pub fn run(c: DbCommand) -> Result<String> {
    match c {
        DbCommand::Build(a) => build(a).map(|()| String::new()),
        DbCommand::Info(a) => info(a),
    }
}

fn build(a: BuildArgs) -> Result<()> {
    let record = Record::beside(
        &a.out,
        "db build",
        &a,
        &given(&[
            ("the poses", a.poses.as_deref()),
            ("the model", a.model.as_deref()),
            ("the dataset", a.dataset.as_deref()),
            ("the embeddings", a.features.as_deref()),
            ("the embeddings folder", a.features_dir.as_deref()),
        ]),
    )?;
    if record.reuse(&[&a.out], a.overwrite) {
        return Ok(());
    }
    if let (Some(model), Some(dataset)) = (&a.model, &a.dataset) {
        build_from_model(&a, model, dataset)?;
        return record.done();
    }
    let poses_path = a
        .poses
        .clone()
        .context("--poses is required without --model")?;
    let poses = read_pose_file(&poses_path)?;
    let feats = read_features(
        a.features.as_deref(),
        a.features_dir.as_deref(),
        &poses,
        &poses_path,
    )?;
    let scene = a.scene.unwrap_or_else(|| {
        poses_path
            .file_stem()
            .map(|s| {
                s.to_string_lossy()
                    .trim_end_matches("_train_gt")
                    .to_string()
            })
            .unwrap_or_default()
    });
    let meta = DbMetadata {
        extractor: a.extractor,
        extractor_version: a.extractor_version,
        scene,
        ..Default::default()
    };
    let db = FeatureDb::from_poses(&poses, &feats, meta, a.dtype).with_context(|| {
        format!(
            "building from {} and {}",
            poses_path.display(),
            a.features
                .as_ref()
                .or(a.features_dir.as_ref())
                .map(|p| p.display().to_string())
                .unwrap_or_default()
        )
    })?;
    save(&db, &a.out)?;
    record.done()
}

/// `db build --model MODEL --dataset DIR`: embeddings of the training split, then the database.
fn build_from_model(
    a: &BuildArgs,
    model: &std::path::Path,
    dataset: &std::path::Path,
) -> Result<()> {
    let (frames, inf, cfg) = crate::learn::infer_split(
        model,
        dataset,
        &a.read.options()?,
        DatasetSplit::Train,
        a.batch,
        a.gpu,
        a.engine,
    )?;
    let poses = hrapr_io::dataset::frames_with_poses(&frames, None)?;
    let feats = Matrix {
        rows: frames.len(),
        cols: EMBED_DIM,
        data: inf.embeddings,
    };
    let meta = DbMetadata {
        extractor: hrapr_learn::model::extractor_name(&cfg),
        extractor_version: format!("{} {}", env!("CARGO_PKG_VERSION"), model.display()),
        scene: a.scene.clone().unwrap_or_else(|| {
            dataset
                .file_name()
                .map(|s| s.to_string_lossy().to_string())
                .unwrap_or_default()
        }),
        ..Default::default()
    };
    let db = FeatureDb::from_poses(&poses, &feats, meta, a.dtype)?;
    save(&db, &a.out)
}

fn info(a: InfoArgs) -> Result<String> {
    let mut stdout = String::new();
    let db = FeatureDb::load(&a.db)?;
    let m = db.metadata();
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in db.positions() {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if a.json {
        let v = serde_json::json!({
            "file": a.db, "entries": db.len(), "dim": db.dim(), "dtype": db.dtype(),
            "embedding_bytes": db.embedding_bytes(), "metadata": m,
            "format_version": hrapr_uncertainty::db::FORMAT_VERSION,
            "bounds_min": lo, "bounds_max": hi,
        });
        let _ = writeln!(stdout, "{}", serde_json::to_string_pretty(&v)?);
        return Ok(stdout);
    }
    let _ = writeln!(stdout, "file:        {}", a.db.display());
    let _ = writeln!(
        stdout,
        "format:      {} v{}",
        hrapr_uncertainty::db::FORMAT,
        hrapr_uncertainty::db::FORMAT_VERSION
    );
    let _ = writeln!(stdout, "scene:       {}", m.scene);
    let _ = writeln!(
        stdout,
        "extractor:   {} ({})",
        m.extractor, m.extractor_version
    );
    let _ = writeln!(
        stdout,
        "created:     {} ({} unix seconds)",
        crate::util::iso8601_utc(m.created_unix_s),
        m.created_unix_s
    );
    let _ = writeln!(stdout, "entries:     {}", db.len());
    let _ = writeln!(stdout, "dimension:   {}", db.dim());
    let _ = writeln!(
        stdout,
        "dtype:       {} ({:.1} MiB of embeddings)",
        db.dtype(),
        db.embedding_bytes() as f64 / (1 << 20) as f64
    );
    if !db.is_empty() {
        let _ = writeln!(
            stdout,
            "positions:   x {:.3}..{:.3}  y {:.3}..{:.3}  z {:.3}..{:.3} m",
            lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]
        );
        let _ = writeln!(stdout, "first entry: {}", db.names()[0]);
    }
    Ok(stdout)
}

/// Writes the database and says what was written.
fn save(db: &FeatureDb, out: &std::path::Path) -> Result<()> {
    db.save(out)?;
    tracing::info!(
        "wrote {} ({} entries, D = {}, {})",
        out.display(),
        db.len(),
        db.dim(),
        db.dtype()
    );
    Ok(())
}
