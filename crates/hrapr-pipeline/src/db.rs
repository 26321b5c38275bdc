//! `hrapr db build` and `hrapr db info`.

use crate::util::Record;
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
    #[arg(long, default_value_t = crate::apr_args::PredictJob::BATCH)]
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
    if let (Some(model), Some(dataset)) = (&a.model, &a.dataset) {
        let settings = ModelDbSettings {
            read: a.read.clone(),
            batch: a.batch,
            gpu: a.gpu,
            engine: a.engine,
            dtype: a.dtype,
            scene: a.scene.clone(),
        };
        return build_from_model(model, dataset, &settings, &a.out, a.overwrite);
    }
    let poses = a
        .poses
        .clone()
        .context("--poses is required without --model")?;
    let embeddings = match (a.features, a.features_dir) {
        (Some(m), None) => Embeddings::Matrix(m),
        (None, Some(d)) => Embeddings::Folder(d),
        _ => anyhow::bail!("give one of --features and --features-dir"),
    };
    let settings = FilesDbSettings {
        dtype: a.dtype,
        extractor: a.extractor,
        extractor_version: a.extractor_version,
        scene: a.scene,
    };
    build_from_files(&poses, &embeddings, &settings, &a.out, a.overwrite)
}

/// Where a database's embeddings come from.
#[derive(Debug, Clone)]
pub enum Embeddings {
    /// An `[N, D]` float32 .npy matrix; row i belongs to line i of the poses.
    Matrix(PathBuf),
    /// One .npy per image at DIR/<image name with .png → .npy>.
    Folder(PathBuf),
}

impl Embeddings {
    /// The matrix file or the folder.
    pub fn path(&self) -> &std::path::Path {
        match self {
            Embeddings::Matrix(p) | Embeddings::Folder(p) => p,
        }
    }

    /// (matrix, folder) as `hrapr_io::features::read_features` takes them.
    pub(crate) fn parts(&self) -> (Option<&std::path::Path>, Option<&std::path::Path>) {
        match self {
            Embeddings::Matrix(m) => (Some(m), None),
            Embeddings::Folder(d) => (None, Some(d)),
        }
    }
}

/// What a database built from a pose file and embeddings records about itself.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FilesDbSettings {
    /// Storage type of the embeddings.
    pub dtype: EmbeddingDtype,
    /// The feature extractor's name.
    pub extractor: String,
    /// Its version.
    pub extractor_version: String,
    /// Scene name [default: the pose file's name without `_train_gt`].
    pub scene: Option<String>,
}

/// `db build --poses P --features F|--features-dir D`: the database at `out` (reused when it
/// was built from these files with these settings, unless `overwrite`).
pub fn build_from_files(
    poses_path: &std::path::Path,
    embeddings: &Embeddings,
    s: &FilesDbSettings,
    out: &std::path::Path,
    overwrite: bool,
) -> Result<()> {
    let record = Record::beside(
        out,
        "db build",
        s,
        &[
            ("the poses", poses_path),
            ("the embeddings", embeddings.path()),
        ],
    )?;
    if record.reuse(&[out], overwrite) {
        return Ok(());
    }
    let poses = read_pose_file(poses_path)?;
    let (matrix, folder) = embeddings.parts();
    let feats = read_features(matrix, folder, &poses, poses_path)?;
    let scene = s.scene.clone().unwrap_or_else(|| {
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
        extractor: s.extractor.clone(),
        extractor_version: s.extractor_version.clone(),
        scene,
        ..Default::default()
    };
    let db = FeatureDb::from_poses(&poses, &feats, meta, s.dtype).with_context(|| {
        format!(
            "building from {} and {}",
            poses_path.display(),
            embeddings.path().display()
        )
    })?;
    save(&db, out)?;
    record.done()
}

/// How a database is built from a trained model's embeddings of a dataset's training split.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ModelDbSettings {
    /// How to read the dataset.
    #[serde(flatten)]
    pub read: crate::dataset::DatasetArgs,
    /// Images per batch.
    pub batch: usize,
    /// Run the model on GPU 0.
    pub gpu: bool,
    /// Inference engine.
    pub engine: crate::learn::Engine,
    /// Storage type of the embeddings.
    pub dtype: EmbeddingDtype,
    /// Scene name [default: the dataset folder's name].
    pub scene: Option<String>,
}

impl ModelDbSettings {
    /// 16 images a batch on the CPU's default engine, float32 embeddings, the dataset read as
    /// `read` says.
    pub fn new(read: crate::dataset::DatasetArgs) -> Self {
        ModelDbSettings {
            read,
            batch: crate::apr_args::PredictJob::BATCH,
            gpu: false,
            engine: Default::default(),
            dtype: EmbeddingDtype::F32,
            scene: None,
        }
    }
}

/// `db build --model MODEL --dataset DIR`: the embeddings of the training split, then the
/// database at `out` (reused when it was built from these files with these settings, unless
/// `overwrite`).
pub fn build_from_model(
    model: &std::path::Path,
    dataset: &std::path::Path,
    s: &ModelDbSettings,
    out: &std::path::Path,
    overwrite: bool,
) -> Result<()> {
    let record = Record::beside(
        out,
        "db build",
        s,
        &[("the model", model), ("the dataset", dataset)],
    )?;
    if record.reuse(&[out], overwrite) {
        return Ok(());
    }
    let (frames, inf, cfg) = crate::learn::infer_split(
        model,
        dataset,
        &s.read.options()?,
        DatasetSplit::Train,
        s.batch,
        s.gpu,
        s.engine,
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
        scene: s.scene.clone().unwrap_or_else(|| {
            dataset
                .file_name()
                .map(|s| s.to_string_lossy().to_string())
                .unwrap_or_default()
        }),
        ..Default::default()
    };
    let db = FeatureDb::from_poses(&poses, &feats, meta, s.dtype)?;
    save(&db, out)?;
    record.done()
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
