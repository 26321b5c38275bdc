//! A trained field folder (`FIELD`): `field.json` ([`FieldMeta`]), `field.safetensors` (the
//! grids), `g_backbone.safetensors` (the backbone whose early blocks are G, so the folder is
//! self-contained), `history.csv` (training curves) and `curves.png`/`.svg`.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::Device;
use hrapr_geometry::Intrinsics;
use hrapr_io::dataset::Dataset;
use hrapr_learn::efficientnet::{EfficientNet, EfficientNetKind};
use hrapr_learn::model::{load_module, save_module};
use serde::{Deserialize, Serialize};

use crate::dense::{DenseExtractor, Pca};
use crate::field::{FeatureField, FieldConfig};
use crate::fit::{FieldTrainConfig, FitRecord};
use crate::frozen::FrozenField;
use crate::refine::{FieldRefiner, PoseModeConfig};
use crate::render::RenderConfig;
use crate::RefineError;

/// Everything about a field except its grids.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FieldMeta {
    /// Folder format version.
    pub format: u32,
    /// The dataset folder it was trained on (for the record).
    pub dataset: String,
    /// Fingerprint of the training split (names and poses): refining another scene is an error.
    pub train_fingerprint: String,
    /// Intrinsics of the dataset's images.
    pub intrinsics: Intrinsics,
    /// Shape and bounds.
    pub field: FieldConfig,
    /// Render grid and depth range.
    pub render: RenderConfig,
    /// G's PCA.
    pub pca: Pca,
    /// G's backbone variant.
    pub backbone: EfficientNetKind,
    /// How it was trained.
    pub train: FieldTrainConfig,
    /// Seconds spent (targets + optimisation).
    pub train_secs: f64,
    /// Mean PSNR of the last 50 steps' batches (dB).
    pub final_psnr: f64,
    /// Mean feature L1 of the last 50 steps' batches.
    pub final_feature_l1: f64,
    /// The capture's box and depth range as measured from its sparse points or cameras, and
    /// whether it counted as unbounded (absent when depth bounded the field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extent: Option<hrapr_io::dataset::extent::SceneExtent>,
    /// What the dataset's coordinates measure (`m` or `units`).
    #[serde(default = "metres", skip_serializing_if = "is_metres")]
    pub units: hrapr_io::dataset::Units,
}

fn metres() -> hrapr_io::dataset::Units {
    hrapr_io::dataset::Units::Metres
}

fn is_metres(u: &hrapr_io::dataset::Units) -> bool {
    *u == hrapr_io::dataset::Units::Metres
}

impl FieldMeta {
    /// The folder format written by this version.
    pub const FORMAT: u32 = 1;
}

/// A fingerprint of a dataset's training split: FNV-1a over names and poses rounded to 0.1 mm.
pub fn train_fingerprint(ds: &Dataset) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for b in bytes {
            h ^= *b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for f in &ds.train {
        eat(f.name.as_bytes());
        for k in 0..3 {
            eat(&((f.pose.centre[k] * 1e4).round() as i64).to_le_bytes());
        }
    }
    format!("{h:016x}")
}

/// Paths of a field folder.
#[derive(Debug, Clone)]
pub struct FieldDir(pub PathBuf);

impl FieldDir {
    /// The training curves' figure, without its extension (`curves.png`, `curves.svg`).
    pub fn curves(&self) -> PathBuf {
        self.0.join("curves")
    }
    /// `curves.svg`.
    pub fn curves_svg(&self) -> PathBuf {
        self.curves().with_extension("svg")
    }
    /// `field.json`.
    pub fn meta(&self) -> PathBuf {
        self.0.join("field.json")
    }
    /// `field.safetensors`.
    pub fn grids(&self) -> PathBuf {
        self.0.join("field.safetensors")
    }
    /// `g_backbone.safetensors`.
    pub fn backbone(&self) -> PathBuf {
        self.0.join("g_backbone.safetensors")
    }
    /// `history.csv`.
    pub fn history(&self) -> PathBuf {
        self.0.join("history.csv")
    }
    /// Whether the folder holds a finished field.
    pub fn is_complete(&self) -> bool {
        self.meta().is_file() && self.grids().is_file() && self.backbone().is_file()
    }
}

/// Saves a trained field (the meta last, so a folder with `field.json` is complete).
pub fn save_field(
    dir: &Path,
    meta: &FieldMeta,
    field: &FeatureField,
    backbone: &EfficientNet,
    history: &[FitRecord],
) -> Result<(), RefineError> {
    std::fs::create_dir_all(dir).map_err(|e| RefineError::file(dir, e.to_string()))?;
    let d = FieldDir(dir.to_path_buf());
    save_module(field, &d.grids())?;
    save_module(backbone, &d.backbone())?;
    let mut csv = String::from("step,psnr_db,feature_l1,depth_l1_m\n");
    for r in history {
        csv.push_str(&format!(
            "{},{:.4},{:.5},{:.5}\n",
            r.step, r.psnr, r.feature_l1, r.depth_l1
        ));
    }
    hrapr_io::atomic::write_bytes_atomically(&d.history(), csv)?;
    let json = serde_json::to_string_pretty(meta)
        .map_err(|e| RefineError::file(&d.meta(), e.to_string()))?;
    Ok(hrapr_io::atomic::write_bytes_atomically(&d.meta(), json)?)
}

/// A field folder loaded for refinement.
#[derive(Debug)]
pub struct LoadedField {
    /// Its metadata.
    pub meta: FieldMeta,
    field: FeatureField,
    g: DenseExtractor,
    device: Device,
}

impl LoadedField {
    /// Loads a field folder; the field goes to `device` with autodiff (for pose gradients), G
    /// to `device` without.
    pub fn load(dir: &Path, device: &Device) -> Result<Self, RefineError> {
        let d = FieldDir(dir.to_path_buf());
        let text = std::fs::read_to_string(d.meta())
            .map_err(|e| RefineError::file(&d.meta(), format!("cannot read: {e}")))?;
        let meta: FieldMeta = serde_json::from_str(&text)
            .map_err(|e| RefineError::file(&d.meta(), format!("line {}: {e}", e.line())))?;
        if meta.format != FieldMeta::FORMAT {
            return Err(RefineError::file(
                &d.meta(),
                format!(
                    "format {} (this hrapr reads {})",
                    meta.format,
                    FieldMeta::FORMAT
                ),
            ));
        }
        let ad = device.clone().autodiff();
        let mut field = FeatureField::new(&meta.field, &ad);
        load_module(&mut field, &d.grids())?;
        // Refinement differentiates the pose only: no gradient buffers for the grids.
        let field = field.no_grad();
        let mut backbone = EfficientNet::new(meta.backbone, device);
        load_module(&mut backbone, &d.backbone())?;
        let mut g = DenseExtractor::new(backbone, device);
        g.pca = Some(meta.pca.clone());
        Ok(LoadedField {
            meta,
            field,
            g,
            device: ad,
        })
    }

    /// Checks that `ds` is the dataset the field was trained on.
    pub fn check_dataset(&self, ds: &Dataset) -> Result<(), RefineError> {
        let fp = train_fingerprint(ds);
        if fp != self.meta.train_fingerprint {
            return Err(RefineError::Input(format!(
                "the field was trained on {} (training split {}), but {} has training split {}: a field for another scene",
                self.meta.dataset,
                self.meta.train_fingerprint,
                ds.root.display(),
                fp
            )));
        }
        Ok(())
    }

    /// The field frozen at another render grid (`height × width`, the field's depth range and
    /// samples): what renders DFNet's synthetic views.
    pub fn frozen_at(&self, height: usize, width: usize) -> FrozenField {
        let render = RenderConfig {
            height,
            width,
            ..self.meta.render
        };
        FrozenField::new(&self.field, &self.meta.intrinsics, render)
    }

    /// The pose-mode refiner over this field.
    pub fn refiner(self, config: PoseModeConfig) -> FieldRefiner {
        FieldRefiner::new(
            self.field,
            self.g,
            &self.meta.intrinsics,
            self.meta.render,
            config,
            &self.device,
        )
    }
}
