//! Training, prediction and extraction (`hrapr train|predict|extract`): the built-in E /
//! PoseNet on a dataset folder, dispatching to DFNet and MS-Transformer.

pub use crate::predict_job::{DatasetSplit, Engine, PredictJob};
pub use crate::train_settings::{
    AprKind, DfnetSettings, EfficientNetKind, FeatureMatching, Heads, Holdout,
    MsTransformerSettings, Optimisation, PoseLoss, PoseNetSettings, Synthesis, TrainJob, TrainMode,
    TrainSettings, Weights,
};
use crate::util::{progress, Record};
use anyhow::{bail, Context, Result};
use hrapr_io::dataset::DatasetFrame;
use hrapr_io::npy::{write_npy_matrix, Matrix};
use hrapr_io::pose_file::write_pose_file;
use hrapr_learn::calibration::CalibrationDir;
pub use hrapr_learn::data::ImageTransform;
use hrapr_learn::data::PoseNormalizer;
pub use hrapr_learn::dfnet::train::DfModelDir;
use hrapr_learn::model::{ModelConfig, ModelDir, TrainedModel};
pub use hrapr_learn::mstransformer::model::MsModel;
use hrapr_learn::posenet::EMBED_DIM;
use hrapr_learn::tract::TractPoseNet;
use hrapr_learn::train::Progress;
use std::path::{Path, PathBuf};

/// Runs a training job (the built-in PoseNet, DFNet or MS-Transformer); a finished model of
/// the same job is reused unless `overwrite`.
pub fn train(job: &TrainJob, overwrite: bool) -> Result<()> {
    job.validate()?;
    match &job.settings {
        TrainSettings::Posenet(s) => train_posenet(job, s, overwrite),
        TrainSettings::Mstransformer(s) => crate::mstransformer::run_train(job, s, overwrite),
        TrainSettings::Dfnet { field, settings } => {
            crate::dfnet::run_train(job, field, settings, overwrite)
        }
    }
}

/// The built-in PoseNet's training.
fn train_posenet(job: &TrainJob, s: &PoseNetSettings, overwrite: bool) -> Result<()> {
    let dir = ModelDir(job.out.clone());
    let record = Record::inside(&job.out, "train", job, &job.inputs())?;
    let mut outputs = vec![dir.config(), dir.head(), dir.backbone()];
    if s.calibration_holdout.is_some() {
        outputs.extend(CalibrationDir::of(&job.out).files());
    }
    if record.reuse(
        &outputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
        overwrite,
    ) {
        return Ok(());
    }
    if dir.is_complete() {
        for f in [dir.config(), dir.head(), dir.backbone(), dir.history()] {
            let _ = std::fs::remove_file(f);
        }
        let _ = std::fs::remove_dir_all(CalibrationDir::of(&job.out).0);
    }
    let ds = crate::dataset::open_dataset(&job.dataset, &job.read)?;
    let o = &s.optimisation;
    let cfg = ModelConfig {
        format: ModelConfig::FORMAT,
        backbone: s.backbone,
        weights: s.weights.resolved_name(s.backbone)?,
        mode: s.mode,
        transform: s.transform,
        normalizer: PoseNormalizer {
            mean: [0.0; 3],
            scale: 1.0,
        },
        epochs: o.epochs,
        batch_size: o.batch_size,
        lr: o.lr,
        weight_decay: o.weight_decay,
        learn_weights: s.learn_loss_weights,
        sx: s.loss.sx,
        sq: s.loss.sq,
        aug_copies: s.aug_copies,
        seed: job.seed,
        dataset: job.dataset.display().to_string(),
        calibration_holdout: s.calibration_holdout.as_ref().map(Holdout::to_string),
    };
    let device = hrapr_learn::device::select(job.gpu)?;
    tracing::info!(
        "training {} ({:?}) on {} training images of {}",
        s.backbone.name(),
        cfg.mode,
        ds.train.len(),
        job.dataset.display()
    );
    let report = hrapr_learn::train::train(&ds, cfg, &job.out, &device, Progress::Bars)?;
    let last = report.history.last().context("no epoch ran")?;
    tracing::info!(
        "trained in {:.0} s (backbone pass {:.0} s); final loss {:.3}, test median {:.3} m / {:.2}°; wrote {}",
        report.train_secs + report.cache_secs,
        report.cache_secs,
        last.loss,
        last.val_median_t_m,
        last.val_median_r_deg,
        job.out.display()
    );
    record.done()
}

/// What the split gave: frames, poses (predict) and embeddings with their dimension, from the
/// trained model or the ONNX graph.
fn infer(a: &PredictJob, poses: bool) -> Result<Inferred> {
    let split = a.split;
    match (&a.onnx, &a.model) {
        (Some(path), _) => {
            let config = a.onnx_io.config(poses, a.batch);
            let (frames, out) =
                crate::onnx::infer_split(path, &config, &a.dataset, &a.read, split)?;
            Ok(Inferred {
                frames,
                poses: out.poses.unwrap_or_default(),
                embeddings: out.embeddings,
                dim: out.embedding_dim,
            })
        }
        (None, Some(model)) => {
            let (frames, inf, _) =
                infer_split(model, &a.dataset, &a.read, split, a.batch, a.gpu, a.engine)?;
            Ok(Inferred {
                frames,
                poses: inf.poses,
                embeddings: Some(inf.embeddings),
                dim: EMBED_DIM,
            })
        }
        (None, None) => bail!("a prediction needs a trained model or an ONNX graph"),
    }
}

/// Frames of a split with their poses and embeddings (`[N, dim]`).
struct Inferred {
    frames: Vec<DatasetFrame>,
    poses: Vec<hrapr_geometry::Pose>,
    embeddings: Option<Vec<f32>>,
    dim: usize,
}

/// Embeddings and poses of a dataset split by the trained model in `model_dir`, with a progress
/// bar; `batch` is burn's batch (tract runs one image per core).
pub fn infer_split(
    model_dir: &Path,
    dataset: &Path,
    options: &hrapr_io::dataset::DatasetOptions,
    split: DatasetSplit,
    batch: usize,
    gpu: bool,
    engine: Engine,
) -> Result<(
    Vec<DatasetFrame>,
    hrapr_learn::model::Inference,
    ModelConfig,
)> {
    let engine = engine.resolve(gpu)?;
    let ds = crate::dataset::open_dataset(dataset, options)?;
    let frames = ds.frames(split).to_vec();
    let pb = progress(frames.len() as u64, "images");
    let (inf, config) = match engine {
        Engine::Tract => {
            let model = TractPoseNet::load(model_dir)?;
            (model.infer(&frames, Some(&pb))?, model.config().clone())
        }
        _ => {
            let device = hrapr_learn::device::select(gpu)?;
            let model = TrainedModel::load(model_dir, &device)?;
            (model.infer(&frames, batch, Some(&pb))?, model.config)
        }
    };
    pb.finish_and_clear();
    Ok((frames, inf, config))
}

fn names_path(out: &Path) -> PathBuf {
    let mut name = out
        .file_stem()
        .map(|s| s.to_os_string())
        .unwrap_or_default();
    name.push(".names.txt");
    out.with_file_name(name)
}

/// The model's embeddings of the split (`hrapr extract`): an `[N, D]` float32 .npy in the
/// split's order plus `<out>.names.txt`; reused as [`predict`]'s outputs are.
pub fn extract(a: &PredictJob, overwrite: bool) -> Result<()> {
    let names = names_path(&a.out);
    let record = a.record("extract")?;
    if record.reuse(&[&a.out, &names], overwrite) {
        return Ok(());
    }
    let inf = infer(a, false)?;
    let embeddings = inf.embeddings.context("the model gave no embeddings")?;
    write_embeddings(&a.out, &inf.frames, embeddings, inf.dim)?;
    record.done()
}

fn write_embeddings(
    out: &Path,
    frames: &[DatasetFrame],
    embeddings: Vec<f32>,
    dim: usize,
) -> Result<()> {
    let names = names_path(out);
    write_npy_matrix(
        out,
        &Matrix {
            rows: frames.len(),
            cols: dim,
            data: embeddings,
        },
    )?;
    let text: String = frames.iter().map(|f| format!("{}\n", f.name)).collect();
    hrapr_io::atomic::write_bytes_atomically(&names, text)?;
    tracing::info!(
        "wrote {} ({} × {}) and {}",
        out.display(),
        frames.len(),
        dim,
        names.display()
    );
    Ok(())
}

/// Runs a prediction: the model's poses (and embeddings, when asked) of the split; finished
/// outputs of the same job are reused unless `overwrite`.
pub fn predict(a: &PredictJob, overwrite: bool) -> Result<()> {
    a.validate()?;
    if let Some(model) = a.model.as_ref().filter(|m| DfModelDir::is_dfnet(m)) {
        return crate::dfnet::run_predict(a, model, overwrite);
    }
    if let Some(model) = a.model.as_ref().filter(|m| MsModel::is_model_dir(m)) {
        return crate::mstransformer::run_predict(a, model, overwrite);
    }
    if a.scene.is_some() {
        bail!("a scene is chosen only for an MS-Transformer model (over a multi-scene dataset)");
    }
    let mut outputs = vec![a.out.clone()];
    outputs.extend(a.embeddings.iter().cloned());
    let record = a.record("predict")?;
    if record.reuse(
        &outputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
        overwrite,
    ) {
        return Ok(());
    }
    let inf = infer(a, true)?;
    let list = hrapr_io::dataset::frames_with_poses(&inf.frames, Some(&inf.poses))?;
    write_pose_file(&a.out, &list)?;
    tracing::info!("wrote {} ({} poses)", a.out.display(), list.len());
    if let Some(e) = &a.embeddings {
        let embeddings = inf.embeddings.context("the model gave no embeddings")?;
        write_embeddings(e, &inf.frames, embeddings, inf.dim)?;
    }
    record.done()
}
