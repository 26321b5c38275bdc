//! `hrapr train --apr mstransformer` and `hrapr predict` with an MS-Transformer model: one
//! network over every scene of a multi-scene dataset folder; and a model folder imported from
//! its authors' checkpoint (`hrapr import`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use hrapr_io::dataset::{frames_with_poses, open_scenes, Dataset, DatasetFrame};
use hrapr_io::pose_file::write_pose_file;
use hrapr_io::scenes::{write_predicted_scenes, PredictedScene};
use hrapr_learn::data::ImageTransform;
pub use hrapr_learn::efficientnet::EfficientNetKind;
use hrapr_learn::mstransformer::model::{MsModel, MsPredictions};
use hrapr_learn::mstransformer::tract::TractMsTransformer;
use hrapr_learn::mstransformer::train::MsTrainConfig;
pub use hrapr_learn::mstransformer::Heads;
use hrapr_learn::mstransformer::MsTransformerConfig;
use hrapr_learn::train::median_errors;
use indicatif::ProgressBar;

use crate::predict_job::{Engine, PredictJob};
use crate::train_settings::{MsTransformerSettings, TrainJob};
use crate::util::{progress, Record};

/// `hrapr train --apr mstransformer`: one network with `s` (validated by
/// [`crate::learn::train`]) over every scene of the job's multi-scene dataset.
pub(crate) fn run_train(a: &TrainJob, s: &MsTransformerSettings, overwrite: bool) -> Result<()> {
    let record = Record::inside(&a.out, "train", a, &a.inputs())?;
    let outputs = hrapr_learn::mstransformer::model::MsModelDir(a.out.clone()).files();
    if record.reuse(
        &outputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
        overwrite,
    ) {
        return Ok(());
    }
    let scenes = open_scenes(&a.dataset)?;
    let kind = s.backbone;
    let weights = s.weights.resolved_name(kind)?;
    let mut net = MsTransformerConfig::new(scenes.len());
    net.backbone = kind;
    net.heads = s.heads;
    let o = &s.optimisation;
    let train = MsTrainConfig {
        epochs: o.epochs,
        batch_size: o.batch_size,
        lr: o.lr,
        weight_decay: o.weight_decay,
        lr_step: s.lr_step(),
        lr_gamma: 0.1,
        sx: s.loss.sx,
        sq: s.loss.sq,
        transform: s.transform,
        views: s.aug_copies + 1,
        seed: a.seed,
    };
    let device = hrapr_learn::device::select(a.gpu)?;
    let frames: Vec<(String, &[DatasetFrame])> = scenes
        .iter()
        .map(|(n, d)| (n.clone(), d.train.as_slice()))
        .collect();
    let n_train: usize = frames.iter().map(|(_, f)| f.len()).sum();
    tracing::info!(
        "training MS-Transformer ({} backbone fixed, maps of {} view(s) per image) on {n_train} training images of {} scenes ({})",
        kind.name(),
        train.views,
        scenes.len(),
        frames.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(", ")
    );
    let t = std::time::Instant::now();
    let maps_bar = progress((n_train * train.views) as u64, "backbone maps");
    let epochs_bar = progress(train.epochs as u64, "epochs");
    let (model, history) = MsModel::train(
        &frames,
        net,
        &weights,
        train,
        &a.out,
        &device,
        (&maps_bar, &epochs_bar),
    )?;
    maps_bar.finish_and_clear();
    epochs_bar.finish_and_clear();
    let last = history.last().context("no epoch ran")?;
    tracing::info!(
        "trained in {:.0} s; final loss {:.3} (position {:.3} m, scene NLL {:.3}); wrote {}",
        t.elapsed().as_secs_f64(),
        last.loss,
        last.loss_position,
        last.loss_scene,
        a.out.display()
    );
    let engine = if a.gpu { Engine::Burn } else { Engine::Tract };
    let mut predictor = None;
    for (i, (name, ds)) in scenes.iter().enumerate() {
        if ds.test.is_empty() || !s.test_log {
            continue;
        }
        let p = predict(&model, engine, &mut predictor, &ds.test, 16, None)?;
        let (t, r, right) = summary(&ds.test, &p, i);
        tracing::info!(
            "{name}: test median {t:.3} m / {r:.2}°, scene right for {:.1} % of {} images",
            100.0 * right,
            ds.test.len()
        );
    }
    record.done()
}

/// Median translation and rotation errors and the share of frames given `scene`.
fn summary(frames: &[DatasetFrame], p: &MsPredictions, scene: usize) -> (f64, f64, f64) {
    let gt: Vec<hrapr_geometry::Pose> = frames.iter().map(|f| f.pose).collect();
    let (t, r) = median_errors(&p.poses, &gt);
    let right = p.scenes.iter().filter(|&&s| s == scene).count() as f64 / frames.len() as f64;
    (t, r, right)
}

/// Poses and scenes of `frames` on `engine` (resolved): tract's graph is built on first use
/// into `tract`, then reused.
fn predict(
    model: &MsModel,
    engine: Engine,
    tract: &mut Option<TractMsTransformer>,
    frames: &[DatasetFrame],
    batch: usize,
    pb: Option<&ProgressBar>,
) -> Result<MsPredictions> {
    Ok(match engine {
        Engine::Burn => model.predict(frames, batch, pb)?,
        _ => {
            if tract.is_none() {
                *tract = Some(model.tract()?);
            }
            tract.as_ref().expect("built above").predict(frames, pb)?
        }
    })
}

/// `hrapr predict --model MS_MODEL`: poses and predicted scenes of one scene (`--scene`, into
/// the file `--out`) or of every scene (into the folder `--out`).
pub fn run_predict(a: &PredictJob, model_dir: &Path, overwrite: bool) -> Result<()> {
    if a.embeddings.is_some() {
        bail!("an MS-Transformer gives no embeddings (E is the PoseNet's)");
    }
    let scenes = open_scenes(&a.dataset)?;
    let chosen: Vec<&(String, Dataset)> = match &a.scene {
        Some(name) => vec![scenes.iter().find(|(n, _)| n == name).with_context(|| {
            format!(
                "scene {name}: {} holds {}",
                a.dataset.display(),
                scenes
                    .iter()
                    .map(|(n, _)| n.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })?],
        None => scenes.iter().collect(),
    };
    let files = |name: &str| -> (PathBuf, PathBuf) {
        let pose = match &a.scene {
            Some(_) => a.out.clone(),
            None => a.out.join(format!("{name}.txt")),
        };
        let stem = pose
            .file_stem()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        let scenes_file = pose.with_file_name(format!("{stem}.scenes.txt"));
        (pose, scenes_file)
    };
    let outputs: Vec<PathBuf> = chosen
        .iter()
        .flat_map(|(n, _)| {
            let (p, s) = files(n);
            [p, s]
        })
        .collect();
    let record = a.record("predict")?;
    if record.reuse(
        &outputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
        overwrite,
    ) {
        return Ok(());
    }
    let engine = a.engine.resolve(a.gpu)?;
    let device = hrapr_learn::device::select(a.gpu)?;
    let model = MsModel::load(model_dir, &device)?;
    let mut predictor = None;
    if a.scene.is_none() {
        std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    }
    for (name, ds) in chosen {
        let frames = ds.frames(a.split);
        let pb = progress(frames.len() as u64, "images");
        let p = predict(&model, engine, &mut predictor, frames, a.batch, Some(&pb))?;
        pb.finish_and_clear();
        let (pose_file, scenes_file) = files(name);
        write_pose_file(&pose_file, &frames_with_poses(frames, Some(&p.poses))?)?;
        let predicted: Vec<PredictedScene> = frames
            .iter()
            .zip(&p.scenes)
            .zip(&p.scene_log_probs)
            .map(|((f, &s), &lp)| PredictedScene {
                name: f.name.clone(),
                scene: model.config.scenes[s].clone(),
                log_probability: lp as f64,
            })
            .collect();
        write_predicted_scenes(&scenes_file, &predicted)?;
        let known = model.config.scenes.iter().position(|n| n == name);
        let right = known.map_or(0.0, |i| {
            p.scenes.iter().filter(|&&s| s == i).count() as f64 / frames.len().max(1) as f64
        });
        tracing::info!(
            "{name}: wrote {} ({} poses) and {}; scene right for {:.1} %",
            pose_file.display(),
            frames.len(),
            scenes_file.display(),
            100.0 * right
        );
    }
    record.done()
}

/// How an MS-Transformer checkpoint of its authors is read: what its file does not say.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportSettings {
    /// The scenes in the checkpoint's order (the authors number the scenes of their labels
    /// file alphabetically).
    pub scenes: Vec<String>,
    /// `Shared` (EMSTransPoseNet, their released checkpoints) or `PerScene` (MSTransPoseNet).
    pub heads: Heads,
    /// The backbone the checkpoint holds.
    pub backbone: EfficientNetKind,
    /// Shorter image side after resizing.
    pub resize: u32,
    /// Side of the centred crop.
    pub crop: u32,
}

impl Default for ImportSettings {
    /// The authors' released 7Scenes checkpoint: its seven scenes in their order.
    fn default() -> Self {
        Self::authors(
            [
                "chess",
                "fire",
                "heads",
                "office",
                "pumpkin",
                "redkitchen",
                "stairs",
            ]
            .map(String::from)
            .to_vec(),
        )
    }
}

impl ImportSettings {
    /// The authors' released configuration (shared heads, B0, resize 256, crop 224) for these
    /// scenes.
    pub fn authors(scenes: Vec<String>) -> Self {
        Self {
            scenes,
            heads: Heads::Shared,
            backbone: EfficientNetKind::B0,
            resize: 256,
            crop: 224,
        }
    }

    /// At least one scene, each named once; the crop within the resized image.
    pub fn validate(&self) -> Result<()> {
        if self.scenes.is_empty() {
            bail!("a checkpoint holds at least one scene; none is named");
        }
        let mut seen = std::collections::HashSet::new();
        if let Some(s) = self.scenes.iter().find(|s| !seen.insert(*s)) {
            bail!("scene `{s}` is named twice");
        }
        if self.crop > self.resize {
            bail!(
                "the crop ({} pixels) is larger than the resized image's shorter side ({})",
                self.crop,
                self.resize
            );
        }
        Ok(())
    }
}

/// What an import's record keeps (as `hrapr import`'s flags name it).
#[derive(serde::Serialize)]
struct ImportRecord<'a> {
    apr: &'static str,
    checkpoint: &'a Path,
    scenes: &'a [String],
    heads: Heads,
    backbone: &'static str,
    resize: u32,
    crop: u32,
    out: &'a Path,
}

/// A model folder `out` from the authors' MS-Transformer checkpoint, every tensor checked by
/// name and shape (reused when imported from the same file and settings, unless `overwrite`).
pub fn import(s: &ImportSettings, checkpoint: &Path, out: &Path, overwrite: bool) -> Result<()> {
    s.validate()?;
    let recorded = ImportRecord {
        apr: "mstransformer",
        checkpoint,
        scenes: &s.scenes,
        heads: s.heads,
        backbone: s.backbone.name(),
        resize: s.resize,
        crop: s.crop,
        out,
    };
    let record = Record::inside(out, "import", &recorded, &[("the checkpoint", checkpoint)])?;
    let dir = hrapr_learn::mstransformer::model::MsModelDir(out.to_path_buf());
    let outputs = [dir.config(), dir.weights()];
    if record.reuse(
        &outputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
        overwrite,
    ) {
        return Ok(());
    }
    let mut net = MsTransformerConfig::new(s.scenes.len());
    net.backbone = s.backbone;
    net.heads = s.heads;
    let transform = ImageTransform {
        resize_short: s.resize,
        crop: s.crop,
        jitter: 0.0,
    };
    let device = hrapr_learn::device::select(false)?;
    MsModel::import(checkpoint, net, s.scenes.clone(), transform, out, &device)?;
    tracing::info!(
        "imported {} ({} scenes: {}) into {}",
        checkpoint.display(),
        s.scenes.len(),
        s.scenes.join(", "),
        out.display()
    );
    record.done()
}
