//! A trained MS-Transformer folder and inference from it.
//!
//! Layout: `config.json` ([`MsModelConfig`]: the network's sizes, the scenes' names in index
//! order, the preprocessing and the schedule it was trained with), `mstransformer.safetensors`
//! (the authors' names and layouts, [`MsTransformer::save`]) and `history.csv` (one row per
//! epoch). `config.json` is written last, so a folder that has it is complete.

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use hrapr_io::dataset::DatasetFrame;
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

pub use super::predictions::MsPredictions;
use super::tract::TractMsTransformer;
use super::train::{fit, BackboneMaps, MsEpoch, MsTrainConfig};
use super::{MsTransformer, MsTransformerConfig};
use crate::checkpoint::{KeyDigest, Resume};
use crate::data::{load_batch, to_vec};
use crate::weights::load_backbone;

/// The checkpoint folder inside a model folder while it trains.
const CHECKPOINT: &str = "checkpoint";
use crate::LearnError;

/// Everything needed to rebuild and run a trained MS-Transformer; saved as `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MsModelConfig {
    /// Always `"mstransformer"`: tells this folder from a PoseNet's.
    pub apr: String,
    /// Format version of the folder.
    pub format: u32,
    /// The network's sizes.
    pub net: MsTransformerConfig,
    /// The scenes' names; index `i` is the network's scene `i`.
    pub scenes: Vec<String>,
    /// The backbone weights it started from (`none`: random).
    pub weights: String,
    /// How it was trained (its `transform` is also the inference preprocessing).
    pub train: MsTrainConfig,
}

impl MsModelConfig {
    /// The folder format this version writes.
    pub const FORMAT: u32 = 1;
}

/// A trained MS-Transformer with its configuration.
pub struct MsModel {
    /// The configuration.
    pub config: MsModelConfig,
    /// The network.
    pub net: MsTransformer,
}

/// An MS-Transformer model folder: `config.json`, `mstransformer.safetensors`, `history.csv`.
#[derive(Debug, Clone)]
pub struct MsModelDir(pub PathBuf);

impl MsModelDir {
    /// `config.json`.
    pub fn config(&self) -> PathBuf {
        self.0.join("config.json")
    }
    /// `mstransformer.safetensors`.
    pub fn weights(&self) -> PathBuf {
        self.0.join("mstransformer.safetensors")
    }
    /// `history.csv`.
    pub fn history(&self) -> PathBuf {
        self.0.join("history.csv")
    }
    /// The three, in that order.
    pub fn files(&self) -> [PathBuf; 3] {
        [self.config(), self.weights(), self.history()]
    }
}

/// The files of a model folder.
fn paths(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let d = MsModelDir(dir.to_path_buf());
    (d.config(), d.weights(), d.history())
}

impl MsModel {
    /// Whether `dir` holds an MS-Transformer (its `config.json` says so).
    pub fn is_model_dir(dir: &Path) -> bool {
        std::fs::read_to_string(paths(dir).0)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .is_some_and(|v| v["apr"] == "mstransformer")
    }

    /// Loads a folder written by [`MsModel::train`].
    pub fn load(dir: &Path, device: &Device) -> Result<Self, LearnError> {
        let (config_path, weights, _) = paths(dir);
        let text = std::fs::read_to_string(&config_path)
            .map_err(|e| LearnError::file(&config_path, e.to_string()))?;
        let config: MsModelConfig = serde_json::from_str(&text).map_err(|e| {
            LearnError::file(&config_path, format!("not an MS-Transformer config: {e}"))
        })?;
        if config.format != MsModelConfig::FORMAT {
            return Err(LearnError::file(
                &config_path,
                format!(
                    "folder format {} (this hrapr reads {})",
                    config.format,
                    MsModelConfig::FORMAT
                ),
            ));
        }
        let mut net = config.net.init(device);
        net.load(&weights)?;
        Ok(MsModel { config, net })
    }

    /// Trains on the training frames of `scenes` (name and frames, in scene-index order) with
    /// the backbone fixed at `weights` (a `.pth`/`.safetensors` with PyTorch EfficientNet names,
    /// or `none`), and writes the folder `dir`.
    pub fn train(
        scenes: &[(String, &[DatasetFrame])],
        net: MsTransformerConfig,
        weights: &str,
        train: MsTrainConfig,
        dir: &Path,
        device: &Device,
        bars: (&ProgressBar, &ProgressBar),
    ) -> Result<(Self, Vec<MsEpoch>), LearnError> {
        if net.num_scenes != scenes.len() {
            return Err(LearnError::Run(format!(
                "the network is configured for {} scenes, {} given",
                net.num_scenes,
                scenes.len()
            )));
        }
        if let Some((name, _)) = scenes.iter().find(|(_, f)| f.is_empty()) {
            return Err(LearnError::Run(format!(
                "scene `{name}` has no training frames"
            )));
        }
        device.seed(train.seed);
        let mut model = net.init(device);
        if weights != "none" {
            load_backbone(
                model.backbone_mut(),
                Path::new(weights),
                net.backbone.name(),
            )?;
        }
        let frames: Vec<&[DatasetFrame]> = scenes.iter().map(|(_, f)| *f).collect();
        let maps = BackboneMaps::of(model.backbone(), &frames, &train, device, bars.0)?;
        // A checkpoint after every epoch, for this network, backbone, settings and maps only.
        let mut key = KeyDigest::default();
        key.add(&net).add(weights).add(&train);
        maps.digest_into(&mut key);
        let resume = Resume::new(dir.join(CHECKPOINT), key.finish());
        let (model, history) = fit(model, &maps, &train, device, bars.1, Some(&resume))?;
        std::fs::create_dir_all(dir).map_err(|e| LearnError::file(dir, e.to_string()))?;
        let (config_path, weights_path, history_path) = paths(dir);
        let _ = std::fs::remove_file(&config_path);
        model.save(&weights_path)?;
        write_history(&history_path, &history)?;
        let config = MsModelConfig {
            apr: "mstransformer".into(),
            format: MsModelConfig::FORMAT,
            net,
            scenes: scenes.iter().map(|(n, _)| n.clone()).collect(),
            weights: weights.into(),
            train,
        };
        write_config(&config_path, &config)?;
        resume.clear();
        Ok((MsModel { config, net: model }, history))
    }

    /// A model folder `dir` from a checkpoint in the authors' layout ([`MsTransformer::load`]),
    /// for scenes `scenes` in the checkpoint's scene order, preprocessed by `transform` (theirs:
    /// resize to 256, centre crop 224).
    pub fn import(
        checkpoint: &Path,
        net: MsTransformerConfig,
        scenes: Vec<String>,
        transform: crate::data::ImageTransform,
        dir: &Path,
        device: &Device,
    ) -> Result<Self, LearnError> {
        if net.num_scenes != scenes.len() {
            return Err(LearnError::Run(format!(
                "the network is configured for {} scenes, {} named",
                net.num_scenes,
                scenes.len()
            )));
        }
        let mut model = net.init(device);
        model.load(checkpoint)?;
        std::fs::create_dir_all(dir).map_err(|e| LearnError::file(dir, e.to_string()))?;
        let (config_path, weights_path, _) = paths(dir);
        let _ = std::fs::remove_file(&config_path);
        model.save(&weights_path)?;
        let config = MsModelConfig {
            apr: "mstransformer".into(),
            format: MsModelConfig::FORMAT,
            net,
            scenes,
            weights: checkpoint.display().to_string(),
            train: MsTrainConfig {
                epochs: 0,
                transform,
                ..MsTrainConfig::default()
            },
        };
        write_config(&config_path, &config)?;
        Ok(MsModel { config, net: model })
    }

    /// The network on tract for this folder's image size, to predict on the CPU
    /// ([`TractMsTransformer::predict`]: the same outputs within 1e-4, faster).
    pub fn tract(&self) -> Result<TractMsTransformer, LearnError> {
        TractMsTransformer::new(&self.net, &self.config.net, self.config.train.transform)
    }

    /// Poses and scenes of `frames` (centred crops) on burn, `batch` images at a time.
    pub fn predict(
        &self,
        frames: &[DatasetFrame],
        batch: usize,
        pb: Option<&ProgressBar>,
    ) -> Result<MsPredictions, LearnError> {
        let device = self.net.device();
        let mut out = MsPredictions::with_capacity(frames.len());
        for chunk in frames.chunks(batch.max(1)) {
            let refs: Vec<&DatasetFrame> = chunk.iter().collect();
            let x = load_batch(&refs, &self.config.train.transform, None, &device)?;
            let o = self.net.forward(x, None)?;
            let pose = to_vec(o.pose);
            let logp = to_vec(o.scene_log_probs);
            let s = self.net.num_scenes();
            for (i, &scene) in o.scenes.iter().enumerate() {
                out.push(&pose[7 * i..7 * i + 7], scene, logp[s * i + scene]);
            }
            if let Some(pb) = pb {
                pb.inc(chunk.len() as u64);
            }
        }
        Ok(out)
    }
}

fn write_config(path: &Path, config: &MsModelConfig) -> Result<(), LearnError> {
    let text = serde_json::to_string_pretty(config).expect("a config serialises");
    hrapr_io::atomic::write_bytes_atomically(path, text)
        .map_err(|e| LearnError::file(path, e.to_string()))
}

fn write_history(path: &Path, history: &[MsEpoch]) -> Result<(), LearnError> {
    let mut text = String::from("epoch,loss,loss_position,loss_rotation,loss_scene,sx,sq\n");
    for e in history {
        text.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            e.epoch, e.loss, e.loss_position, e.loss_rotation, e.loss_scene, e.sx, e.sq
        ));
    }
    hrapr_io::atomic::write_bytes_atomically(path, text)
        .map_err(|e| LearnError::file(path, e.to_string()))
}
