//! A trained model folder (`MODEL_DIR`) and inference from it: embeddings for the feature
//! database and poses for the built-in APR.
//!
//! Layout: `config.json` ([`ModelConfig`]), `backbone.safetensors` (the backbone as trained or
//! as loaded, so the folder does not depend on the weights cache), `head.safetensors` (the pose
//! head with `sx`, `sq`), `history.csv` (one row per epoch), and while training
//! `checkpoint/` (head, optimizer state, epoch).

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::store::{BurnpackStore, ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;
use hrapr_geometry::Pose;
use hrapr_io::dataset::DatasetFrame;
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use crate::data::{load_batch, to_vec, ImageTransform, PoseNormalizer};
use crate::efficientnet::{EfficientNet, EfficientNetKind};
use crate::posenet::{PoseHead, EMBED_DIM};
use crate::LearnError;

/// Frozen backbone (train the head on cached activations), partial or full fine-tuning.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrainMode {
    /// The backbone is fixed; its pooled activations are computed once.
    Frozen,
    /// The stem and the stages before `from_stage` are fixed and their output is computed once
    /// per (augmented) view; stages `from_stage..=7`, the head convolution (stage 8) and the
    /// head are trained.
    Partial {
        /// First trained stage, 1..=8 ([`crate::efficientnet::stage_start`]).
        from_stage: usize,
    },
    /// The backbone's weights stay fixed, but the BatchNorm statistics of stages
    /// `from_stage..` and of the head convolution are re-estimated on the scene's images while
    /// the head trains on their output (the input of `from_stage` is cached as in
    /// [`TrainMode::Partial`]): a cheap adaptation of ImageNet features to the scene.
    Adapted {
        /// First stage whose BatchNorm statistics are re-estimated, 1..=8.
        from_stage: usize,
    },
    /// Backbone and head are trained together.
    Full,
}

/// Everything needed to rebuild, resume or reproduce a model; saved as `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Format version of the folder.
    pub format: u32,
    /// Backbone variant.
    pub backbone: EfficientNetKind,
    /// The pretrained weights the backbone started from (`none` for random initialisation).
    pub weights: String,
    /// Training mode.
    pub mode: TrainMode,
    /// Image preprocessing.
    pub transform: ImageTransform,
    /// Position normalisation of the training scene.
    pub normalizer: PoseNormalizer,
    /// Epochs over the training set.
    pub epochs: usize,
    /// Batch size.
    pub batch_size: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam weight decay (L2 penalty).
    pub weight_decay: f64,
    /// Whether `sx`, `sq` are learnt (otherwise fixed at their initial values).
    pub learn_weights: bool,
    /// Initial `sx`.
    pub sx: f32,
    /// Initial `sq`.
    pub sq: f32,
    /// Augmented views per training image cached in frozen mode, besides the centred one.
    pub aug_copies: usize,
    /// Seed of the initialisation, the augmentation and the batch order.
    pub seed: u64,
    /// The dataset it was trained on (for the record).
    pub dataset: String,
    /// Cached modes: after the model, train a calibration model the same way on every
    /// training sequence but this one (`last`: the last sequence), into `calibration/`
    /// ([`crate::calibration`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration_holdout: Option<String>,
}

impl ModelConfig {
    /// The folder format written by this version.
    pub const FORMAT: u32 = 1;

    /// The configuration of a model folder whose weights come from elsewhere (not trained by
    /// `hrapr train`): what inference needs, the training fields at `hrapr train`'s defaults
    /// for the record, `dataset` naming where the weights came from.
    ///
    /// ```
    /// use hrapr_learn::data::{ImageTransform, PoseNormalizer};
    /// use hrapr_learn::efficientnet::EfficientNetKind;
    /// use hrapr_learn::model::ModelConfig;
    /// let t = ImageTransform { resize_short: 256, crop: 224, jitter: 0.0 };
    /// let n = PoseNormalizer { mean: [0.0; 3], scale: 1.0 };
    /// let c = ModelConfig::imported(EfficientNetKind::Lite0, t, n, "converted");
    /// assert_eq!(c.transform.crop, 224);
    /// ```
    pub fn imported(
        backbone: EfficientNetKind,
        transform: ImageTransform,
        normalizer: PoseNormalizer,
        dataset: &str,
    ) -> Self {
        ModelConfig {
            format: Self::FORMAT,
            backbone,
            weights: "none".into(),
            mode: TrainMode::Frozen,
            transform,
            normalizer,
            epochs: 0,
            batch_size: 64,
            lr: 1e-4,
            weight_decay: 5e-4,
            learn_weights: true,
            sx: 0.0,
            sq: -3.0,
            aug_copies: 0,
            seed: 0,
            dataset: dataset.into(),
            calibration_holdout: None,
        }
    }
}

/// Paths inside a model folder.
#[derive(Debug, Clone)]
pub struct ModelDir(pub PathBuf);

impl ModelDir {
    /// `config.json`.
    pub fn config(&self) -> PathBuf {
        self.0.join("config.json")
    }
    /// `backbone.safetensors`.
    pub fn backbone(&self) -> PathBuf {
        self.0.join("backbone.safetensors")
    }
    /// `head.safetensors`.
    pub fn head(&self) -> PathBuf {
        self.0.join("head.safetensors")
    }
    /// `history.csv`.
    pub fn history(&self) -> PathBuf {
        self.0.join("history.csv")
    }
    /// `checkpoint/`.
    pub fn checkpoint(&self) -> PathBuf {
        self.0.join("checkpoint")
    }
    /// Whether the folder holds a finished model.
    pub fn is_complete(&self) -> bool {
        self.config().is_file() && self.backbone().is_file() && self.head().is_file()
    }
}

/// Saves a module as safetensors, atomically (temporary file, then rename).
pub fn save_module<M: Module>(module: &M, path: &Path) -> Result<(), LearnError> {
    let tmp = path.with_extension("safetensors.partial");
    let mut store = SafetensorsStore::from_file(&tmp);
    module
        .save_into(&mut store)
        .map_err(|e| LearnError::file(path, format!("cannot save: {e}")))?;
    std::fs::rename(&tmp, path).map_err(|e| LearnError::file(path, e.to_string()))
}

/// Loads a module saved by [`save_module`] into `module` (all tensors must be there).
pub fn load_module<M: Module>(module: &mut M, path: &Path) -> Result<(), LearnError> {
    if !path.is_file() {
        return Err(LearnError::file(path, "file not found"));
    }
    let mut store = SafetensorsStore::from_file(path);
    applied(path, module.load_from(&mut store))
}

/// Every tensor of the module found in the file and applied.
fn applied<E: std::fmt::Display>(
    path: &Path,
    r: Result<burn::store::ApplyResult, E>,
) -> Result<(), LearnError> {
    let r = r.map_err(|e| LearnError::file(path, format!("does not fit the model: {e}")))?;
    if !r.missing.is_empty() || !r.errors.is_empty() {
        return Err(LearnError::file(
            path,
            format!(
                "does not fit the model: {} tensors missing, {} errors",
                r.missing.len(),
                r.errors.len()
            ),
        ));
    }
    Ok(())
}

/// Saves a module for resuming training: burnpack keeps the parameter ids, which the
/// optimizer's saved state is keyed by (safetensors does not).
pub fn save_checkpoint_module<M: Module>(module: &M, path: &Path) -> Result<(), LearnError> {
    let tmp = path.with_extension("bpk.partial");
    let mut store = BurnpackStore::from_file(&tmp)
        .overwrite(true)
        .auto_extension(false);
    module
        .save_into(&mut store)
        .map_err(|e| LearnError::file(path, format!("cannot save: {e}")))?;
    std::fs::rename(&tmp, path).map_err(|e| LearnError::file(path, e.to_string()))
}

/// Loads a module saved by [`save_checkpoint_module`], parameter ids included.
pub fn load_checkpoint_module<M: Module>(module: &mut M, path: &Path) -> Result<(), LearnError> {
    let mut store = BurnpackStore::from_file(path).auto_extension(false);
    applied(path, module.load_from(&mut store))
}

/// Reads `config.json`.
pub fn read_config(dir: &Path) -> Result<ModelConfig, LearnError> {
    let path = ModelDir(dir.to_path_buf()).config();
    let text = std::fs::read_to_string(&path)
        .map_err(|e| LearnError::file(&path, format!("cannot read: {e}")))?;
    let cfg: ModelConfig = serde_json::from_str(&text)
        .map_err(|e| LearnError::file(&path, format!("line {}: {e}", e.line())))?;
    if cfg.format != ModelConfig::FORMAT {
        return Err(LearnError::file(
            &path,
            format!(
                "format {} (this hrapr reads {})",
                cfg.format,
                ModelConfig::FORMAT
            ),
        ));
    }
    Ok(cfg)
}

/// Embeddings and poses of a set of frames.
#[derive(Debug, Clone)]
pub struct Inference {
    /// Row-major `[N, 1024]` embeddings.
    pub embeddings: Vec<f32>,
    /// Predicted camera-to-world poses.
    pub poses: Vec<Pose>,
}

/// A trained E / PoseNet ready for inference.
#[derive(Debug)]
pub struct TrainedModel {
    /// Its configuration.
    pub config: ModelConfig,
    backbone: EfficientNet,
    head: PoseHead,
    device: Device,
}

impl TrainedModel {
    /// Loads a model folder onto `device`.
    ///
    /// ```no_run
    /// let m = hrapr_learn::model::TrainedModel::load(std::path::Path::new("model"), &burn::tensor::Device::flex()).unwrap();
    /// println!("{:?} backbone", m.config.backbone);
    /// ```
    pub fn load(dir: &Path, device: &Device) -> Result<Self, LearnError> {
        let config = read_config(dir)?;
        let paths = ModelDir(dir.to_path_buf());
        let mut backbone = EfficientNet::new(config.backbone, device);
        load_module(&mut backbone, &paths.backbone())?;
        let mut head = PoseHead::new(config.sx, config.sq, device);
        load_module(&mut head, &paths.head())?;
        Ok(TrainedModel {
            config,
            backbone,
            head,
            device: device.clone(),
        })
    }

    /// Assembles a model from parts (used by training).
    pub fn from_parts(
        config: ModelConfig,
        backbone: EfficientNet,
        head: PoseHead,
        device: &Device,
    ) -> Self {
        TrainedModel {
            config,
            backbone,
            head,
            device: device.clone(),
        }
    }

    /// Runs frames through the network in batches (centre crop), with an optional progress bar.
    pub fn infer(
        &self,
        frames: &[DatasetFrame],
        batch: usize,
        progress: Option<&ProgressBar>,
    ) -> Result<Inference, LearnError> {
        let mut embeddings = Vec::with_capacity(frames.len() * EMBED_DIM);
        let mut poses = Vec::with_capacity(frames.len());
        for chunk in frames.chunks(batch.max(1)) {
            let refs: Vec<&DatasetFrame> = chunk.iter().collect();
            let x = load_batch(&refs, &self.config.transform, None, &self.device)?;
            let out = self.head.forward(self.backbone.pooled(x));
            embeddings.extend(to_vec(out.embedding));
            let xs = to_vec(out.position);
            let qs = to_vec(out.quaternion);
            for i in 0..chunk.len() {
                poses.push(self.config.normalizer.pose(
                    [xs[3 * i], xs[3 * i + 1], xs[3 * i + 2]],
                    [qs[4 * i], qs[4 * i + 1], qs[4 * i + 2], qs[4 * i + 3]],
                ));
            }
            if let Some(pb) = progress {
                pb.inc(chunk.len() as u64);
            }
        }
        Ok(Inference { embeddings, poses })
    }

    /// The backbone (for dense features of the refiner).
    pub fn backbone(&self) -> &EfficientNet {
        &self.backbone
    }

    /// The backbone, taking the model apart.
    pub fn into_backbone(self) -> EfficientNet {
        self.backbone
    }

    /// The device it runs on.
    pub fn device(&self) -> &Device {
        &self.device
    }
}

/// Frames' embeddings as a model name for the feature database's metadata.
pub fn extractor_name(config: &ModelConfig) -> String {
    format!(
        "hrapr-posenet-{}-{}",
        config.backbone.name(),
        match config.mode {
            TrainMode::Frozen => "frozen".to_string(),
            TrainMode::Partial { from_stage } => format!("stage{from_stage}"),
            TrainMode::Adapted { from_stage } => format!("bn-adapted-stage{from_stage}"),
            TrainMode::Full => "full".to_string(),
        }
    )
}

/// Writes a model folder's `config.json` atomically.
pub(crate) fn write_config(path: &Path, cfg: &ModelConfig) -> Result<(), LearnError> {
    let text =
        serde_json::to_string_pretty(cfg).map_err(|e| LearnError::file(path, e.to_string()))?;
    Ok(hrapr_io::atomic::write_bytes_atomically(path, text)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn train_modes_round_trip_through_json() {
        for m in [
            TrainMode::Frozen,
            TrainMode::Partial { from_stage: 7 },
            TrainMode::Adapted { from_stage: 8 },
            TrainMode::Full,
        ] {
            let t = serde_json::to_string(&m).unwrap();
            assert_eq!(serde_json::from_str::<TrainMode>(&t).unwrap(), m, "{t}");
        }
    }
}
