//! Calibration data for choosing γ without test labels: a second model trained exactly like the
//! first but without one training sequence, whose predictions on that sequence have errors like
//! those of unseen queries, and whose embeddings of the other sequences form the database they
//! are scored against.
//!
//! It trains on the activations the first model's run already cached, so it costs the epochs
//! alone. `hrapr train --calibration-holdout SEQ` writes, under `<model>/calibration/`:
//!
//! | file | what |
//! |---|---|
//! | `config.json`, `backbone.safetensors`, `head.safetensors` | the calibration model |
//! | `holdout_predictions.txt` | its poses of the held-out sequence (HR-APR pose file) |
//! | `holdout_gt.txt` | their ground truth |
//! | `holdout_embeddings.npy` | their embeddings, `[N, 1024]`, rows in file order |
//! | `others_gt.txt`, `others_embeddings.npy` | the other training frames: the database |

use std::path::{Path, PathBuf};

use burn::optim::decay::WeightDecayConfig;
use burn::optim::AdamConfig;
use burn::tensor::Device;
use hrapr_geometry::Pose;
use hrapr_io::dataset::{frames_with_poses, Dataset, DatasetFrame};
use hrapr_io::npy::{write_npy_matrix, Matrix};
use hrapr_io::pose_file::write_pose_file;

use crate::cache::Cache;
use crate::data::PoseNormalizer;
use crate::efficientnet::EfficientNet;
use crate::fit::{fit_on_cache, CachedRun};
use crate::model::{save_module, write_config, ModelConfig, ModelDir};
use crate::posenet::EMBED_DIM;
use crate::progress::Progress;
use crate::step::head_poses;
use crate::LearnError;

/// The files of a model's calibration folder.
#[derive(Debug, Clone)]
pub struct CalibrationDir(pub PathBuf);

impl CalibrationDir {
    /// `<model>/calibration`.
    pub fn of(model: &Path) -> Self {
        CalibrationDir(model.join("calibration"))
    }
    /// The calibration model's folder (the same folder).
    pub fn model(&self) -> ModelDir {
        ModelDir(self.0.clone())
    }
    /// Its poses of the held-out frames.
    pub fn holdout_predictions(&self) -> PathBuf {
        self.0.join("holdout_predictions.txt")
    }
    /// The held-out frames' ground truth.
    pub fn holdout_gt(&self) -> PathBuf {
        self.0.join("holdout_gt.txt")
    }
    /// The held-out frames' embeddings.
    pub fn holdout_embeddings(&self) -> PathBuf {
        self.0.join("holdout_embeddings.npy")
    }
    /// The other training frames' ground truth (the database's poses).
    pub fn others_gt(&self) -> PathBuf {
        self.0.join("others_gt.txt")
    }
    /// The other training frames' embeddings (the database's).
    pub fn others_embeddings(&self) -> PathBuf {
        self.0.join("others_embeddings.npy")
    }
    /// Every file it holds once complete.
    pub fn files(&self) -> Vec<PathBuf> {
        let m = self.model();
        vec![
            m.config(),
            m.backbone(),
            m.head(),
            self.holdout_predictions(),
            self.holdout_gt(),
            self.holdout_embeddings(),
            self.others_gt(),
            self.others_embeddings(),
        ]
    }
}

/// The sequence of a frame: its name up to the first `/` (`seq-01`, `seq1`).
pub fn sequence_of(name: &str) -> &str {
    name.split('/').next().unwrap_or(name)
}

/// Indices of the training frames of sequence `holdout` (`last`: the last frame's sequence) and
/// of the others; an error when either is empty. A capture of one sequence (a phone's photos,
/// a COLMAP folder) has no sequence to spare: `last` then holds out its last quarter of
/// frames, a stretch of the capture as a sequence would be. Names without a folder
/// (`0001.jpg`, as COLMAP's `images/` holds them) are one sequence.
///
/// ```
/// use hrapr_learn::calibration::split_holdout;
/// let names = ["seq-01/a.png", "seq-02/b.png", "seq-02/c.png"];
/// let (held, others) = split_holdout(&names, "last").unwrap();
/// assert_eq!((held, others), (vec![1, 2], vec![0]));
/// assert!(split_holdout(&names, "seq-09").is_err());
/// let photos = ["images/1.jpg", "images/2.jpg", "images/3.jpg", "images/4.jpg", "images/5.jpg"];
/// assert_eq!(split_holdout(&photos, "last").unwrap(), (vec![3, 4], vec![0, 1, 2]));
/// let flat = ["0001.jpg", "0002.jpg", "0003.jpg", "0004.jpg", "0005.jpg"];
/// assert_eq!(split_holdout(&flat, "last").unwrap(), (vec![3, 4], vec![0, 1, 2]));
/// ```
pub fn split_holdout(names: &[&str], holdout: &str) -> Result<(Vec<usize>, Vec<usize>), String> {
    let flat = names.iter().all(|n| !n.contains('/'));
    let one_sequence = flat
        || names
            .first()
            .is_some_and(|f| names.iter().all(|n| sequence_of(n) == sequence_of(f)));
    if holdout == "last" && one_sequence && names.len() >= 2 {
        let held = names.len().div_ceil(4);
        let cut = names.len() - held;
        return Ok(((cut..names.len()).collect(), (0..cut).collect()));
    }
    let seq = match holdout {
        "last" => names
            .last()
            .map(|n| sequence_of(n))
            .ok_or("the training split is empty")?,
        s => s,
    };
    let (held, others): (Vec<usize>, Vec<usize>) =
        (0..names.len()).partition(|&i| sequence_of(names[i]) == seq);
    if held.is_empty() {
        let mut seqs: Vec<&str> = names.iter().map(|n| sequence_of(n)).collect();
        seqs.dedup();
        return Err(format!(
            "no training frame is in sequence `{seq}` (sequences: {})",
            seqs.join(", ")
        ));
    }
    if others.is_empty() {
        return Err(format!(
            "every training frame is in sequence `{seq}`: nothing is left to train on"
        ));
    }
    Ok((held, others))
}

/// What [`calibrate`] needs from the main model's run.
pub(crate) struct Calibrating<'a> {
    pub(crate) dataset: &'a Dataset,
    pub(crate) cfg: &'a ModelConfig,
    pub(crate) holdout: &'a str,
    /// The main run's cache: `views` items per training frame, views outermost.
    pub(crate) cache: &'a Cache,
    pub(crate) views: usize,
    pub(crate) from_block: Option<usize>,
    pub(crate) train_weights: bool,
    pub(crate) dir: &'a ModelDir,
    pub(crate) progress: Progress,
}

/// Trains the calibration model from `pretrained` on the cached views of every training
/// sequence but the held-out one and writes the calibration folder.
pub(crate) fn calibrate(
    c: Calibrating,
    pretrained: &EfficientNet,
    device: &Device,
) -> Result<(), LearnError> {
    let train = &c.dataset.train;
    let names: Vec<&str> = train.iter().map(|f| f.name.as_str()).collect();
    let (held, others) =
        split_holdout(&names, c.holdout).map_err(|m| LearnError::file(&c.dataset.root, m))?;
    let n = train.len();
    let other_views: Vec<usize> = (0..c.views)
        .flat_map(|v| others.iter().map(move |&i| v * n + i))
        .collect();
    let cache = c.cache.subset(&other_views)?;
    let cache_held = c.cache.subset(&held)?;
    let poses: Vec<Pose> = other_views.iter().map(|&k| train[k % n].pose).collect();
    let held_poses: Vec<Pose> = held.iter().map(|&i| train[i].pose).collect();
    let mut cfg = c.cfg.clone();
    cfg.normalizer =
        PoseNormalizer::fit(&others.iter().map(|&i| train[i].pose).collect::<Vec<_>>());
    cfg.calibration_holdout = None;
    cfg.dataset = format!(
        "{} without sequence {}",
        cfg.dataset,
        sequence_of(&train[held[0]].name)
    );
    let cal = CalibrationDir::of(&c.dir.0);
    let dir = cal.model();
    std::fs::create_dir_all(dir.checkpoint())
        .map_err(|e| LearnError::file(&dir.0, e.to_string()))?;
    tracing::info!(
        "calibration model: trained on {} frames, sequence {} ({} frames) held out",
        others.len(),
        sequence_of(&train[held[0]].name),
        held.len()
    );
    // Its own seed, so that it does not repeat the first model's draws.
    device.seed(cfg.seed ^ 0xca11_b7a7e);
    let ad = device.clone().autodiff();
    let optim = AdamConfig::new()
        .with_weight_decay(Some(WeightDecayConfig::new(cfg.weight_decay as f32)))
        .init();
    let run = CachedRun {
        dir: &dir,
        cfg: &cfg,
        cache: &cache,
        cache_test: &cache_held,
        poses: &poses,
        test_poses: &held_poses,
        progress: c.progress,
    };
    let fitted = fit_on_cache(
        &run,
        pretrained,
        c.from_block,
        c.train_weights,
        None,
        optim,
        &mut |_| std::ops::ControlFlow::Continue(()),
        &ad,
    )?;
    save_module(&fitted.backbone, &dir.backbone())?;
    save_module(&fitted.head, &dir.head())?;
    write_config(&dir.config(), &cfg)?;
    let _ = std::fs::remove_dir_all(dir.checkpoint());

    // Centred views (view 0) of every training frame.
    let write = |idx: &[usize], gt: &Path, emb: &Path, preds: Option<&Path>| {
        let (es, xs, qs) = fitted.outputs(c.cache, idx, c.from_block, device)?;
        let frames: Vec<DatasetFrame> = idx.iter().map(|&i| train[i].clone()).collect();
        write_pose_file(gt, &frames_with_poses(&frames, None)?)?;
        if let Some(p) = preds {
            let poses = head_poses(&cfg.normalizer, xs, qs);
            write_pose_file(p, &frames_with_poses(&frames, Some(&poses))?)?;
        }
        write_npy_matrix(
            emb,
            &Matrix {
                rows: idx.len(),
                cols: EMBED_DIM,
                data: es,
            },
        )?;
        Ok::<(), LearnError>(())
    };
    write(
        &held,
        &cal.holdout_gt(),
        &cal.holdout_embeddings(),
        Some(&cal.holdout_predictions()),
    )?;
    write(&others, &cal.others_gt(), &cal.others_embeddings(), None)?;
    Ok(())
}
