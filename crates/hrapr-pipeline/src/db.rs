//! The feature database (`hrapr db build|info`): built from a pose file and embeddings, or
//! from a trained model run over a dataset's training split; described.

use crate::util::Record;
use anyhow::{bail, Context, Result};
use hrapr_io::dataset::{DatasetOptions, DatasetSplit};
use hrapr_io::features::read_features;
use hrapr_io::npy::Matrix;
use hrapr_io::pose_file::read_pose_file;
use hrapr_learn::posenet::EMBED_DIM;
pub use hrapr_uncertainty::EmbeddingDtype;
use hrapr_uncertainty::{DbMetadata, FeatureDb};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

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

impl Default for FilesDbSettings {
    /// Float32 embeddings of an unnamed extractor, the scene named after the pose file.
    fn default() -> Self {
        Self {
            dtype: EmbeddingDtype::F32,
            extractor: "unknown".into(),
            extractor_version: "unknown".into(),
            scene: None,
        }
    }
}

impl FilesDbSettings {
    /// The names the database keeps: the extractor, its version and a given scene each a
    /// non-empty line.
    pub fn validate(&self) -> Result<()> {
        let names = [
            ("the extractor's name", Some(&self.extractor)),
            ("the extractor's version", Some(&self.extractor_version)),
            ("the scene's name", self.scene.as_ref()),
        ];
        for (what, v) in names {
            if let Some(v) = v.filter(|v| v.trim().is_empty() || v.contains(['\n', '\r'])) {
                bail!("{what} must be a non-empty line, got {v:?}");
            }
        }
        Ok(())
    }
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
    s.validate()?;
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
    pub read: DatasetOptions,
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
    pub fn new(read: DatasetOptions) -> Self {
        ModelDbSettings {
            read,
            batch: crate::predict_job::PredictJob::BATCH,
            gpu: false,
            engine: Default::default(),
            dtype: EmbeddingDtype::F32,
            scene: None,
        }
    }
}

impl Default for ModelDbSettings {
    /// [`ModelDbSettings::new`] with the dataset read by default.
    fn default() -> Self {
        Self::new(DatasetOptions::default())
    }
}

impl ModelDbSettings {
    /// At least one image a batch.
    pub fn validate(&self) -> Result<()> {
        anyhow::ensure!(self.batch >= 1, "a batch holds at least one image");
        Ok(())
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
    s.validate()?;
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
        &s.read,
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

/// What a database file holds, as `hrapr db info` shows it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DbDescription {
    /// The file.
    pub file: PathBuf,
    /// Training images in it.
    pub entries: usize,
    /// Embedding dimension.
    pub dim: usize,
    /// Storage type of the embeddings.
    pub dtype: EmbeddingDtype,
    /// Bytes the embeddings take.
    pub embedding_bytes: usize,
    /// Extractor, scene, creation time.
    pub metadata: DbMetadata,
    /// The file format's version.
    pub format_version: u32,
    /// The smallest position on each axis.
    pub bounds_min: [f64; 3],
    /// The largest position on each axis.
    pub bounds_max: [f64; 3],
    /// The first entry's image name.
    #[serde(skip)]
    pub first: Option<String>,
}

/// Reads a database file and describes it.
pub fn describe(path: &Path) -> Result<DbDescription> {
    let db = FeatureDb::load(path)?;
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in db.positions() {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    Ok(DbDescription {
        file: path.to_path_buf(),
        entries: db.len(),
        dim: db.dim(),
        dtype: db.dtype(),
        embedding_bytes: db.embedding_bytes(),
        metadata: db.metadata().clone(),
        format_version: hrapr_uncertainty::db::FORMAT_VERSION,
        bounds_min: lo,
        bounds_max: hi,
        first: db.names().first().cloned(),
    })
}

impl DbDescription {
    /// The description as aligned `key: value` lines.
    pub fn text(&self) -> String {
        let m = &self.metadata;
        let mut out = String::new();
        let _ = writeln!(out, "file:        {}", self.file.display());
        let _ = writeln!(
            out,
            "format:      {} v{}",
            hrapr_uncertainty::db::FORMAT,
            self.format_version
        );
        let _ = writeln!(out, "scene:       {}", m.scene);
        let _ = writeln!(
            out,
            "extractor:   {} ({})",
            m.extractor, m.extractor_version
        );
        let _ = writeln!(
            out,
            "created:     {} ({} unix seconds)",
            crate::util::iso8601_utc(m.created_unix_s),
            m.created_unix_s
        );
        let _ = writeln!(out, "entries:     {}", self.entries);
        let _ = writeln!(out, "dimension:   {}", self.dim);
        let _ = writeln!(
            out,
            "dtype:       {} ({:.1} MiB of embeddings)",
            self.dtype,
            self.embedding_bytes as f64 / (1 << 20) as f64
        );
        if let Some(first) = &self.first {
            let (lo, hi) = (self.bounds_min, self.bounds_max);
            let _ = writeln!(
                out,
                "positions:   x {:.3}..{:.3}  y {:.3}..{:.3}  z {:.3}..{:.3} m",
                lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]
            );
            let _ = writeln!(out, "first entry: {first}");
        }
        out
    }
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
