//! Training hrapr's DFNet on a scene, with the ingredients of the authors' recipe each
//! switchable: (a) the pose loss on the training images, (b) random view synthesis — extra
//! training pairs rendered by the scene model at perturbed training poses (given here as
//! images with their poses), and (c) direct feature matching — the scene model rendered at the
//! network's predicted pose and compared with the image's features, a loss that needs no pose
//! label and so also runs on unlabelled query images.
//!
//! The scene model sits to the right of this crate (`hrapr-refine`'s feature field), so it
//! comes in as a [`FeatureMatcher`]: the loss of one image at a pose and its gradient with
//! respect to the pose's twist. [`super::pose::matrix_gradient`] carries that gradient to the
//! twelve numbers the network regresses, and the step backpropagates it into the network.
//!
//! As the built-in PoseNet's demo, the backbone's early part is fixed and computed once per
//! image (tract on the CPU): the network trains from stage `K` (`TrainMode::Partial`) or
//! only re-estimates those stages' BatchNorm statistics (`TrainMode::Adapted`), with the
//! pose head `fc_pose` on top. The pose loss is the authors' mean squared error over the
//! twelve numbers (`R` camera-to-world, `t` the normalised centre). The feature branches are not
//! trained: hrapr's direct matching compares the field's rendered features with G's (the
//! refiner's), not DFNet's own maps.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::decay::WeightDecayConfig;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use hrapr_geometry::Pose;
use hrapr_io::dataset::DatasetFrame;
use image::RgbImage;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use super::pose::{matrix_gradient, pose_of_matrix, target_matrix};
use super::{DfBackbone, DfNet, DfNetConfig};
use crate::cache::Cache;
use crate::checkpoint::{pose_values, KeyDigest, Resume};
use crate::data::{to_vec, ImageTransform, PoseNormalizer};
use crate::efficientnet::{stage_start, EfficientNet, EfficientNetKind};
use crate::history::median_errors;
use crate::model::{load_module, save_module};
use crate::progress::{bar, Progress};
use crate::weights::load_backbone;
use crate::LearnError;

/// The checkpoint folder inside a model folder while it trains.
const CHECKPOINT: &str = "checkpoint";

/// The scene model seen from DFNet's training: how well item `i`'s image matches the scene
/// rendered at a pose.
pub trait FeatureMatcher: Sync {
    /// Number of images it holds (the order of [`DfTrainData::matched`]).
    fn len(&self) -> usize;

    /// Whether it holds none.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The matching loss of image `item` at `pose` and its gradient with respect to the twist
    /// `(r, τ)` at `pose` (`r` left-multiplies the camera-to-world rotation, `τ` shifts the
    /// centre in metres), both maps blurred by `sigma` render-grid pixels (0: none).
    fn loss_and_gradient(&self, item: usize, pose: &Pose, sigma: f64) -> (f64, [f64; 6]);
}

/// DFNet's training settings; the defaults are hrapr's recipe on the room.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DfTrainConfig {
    /// First trained backbone stage (1..=8; 8: the head convolution), the earlier ones cached.
    pub from_stage: usize,
    /// Keep stages `from_stage..`'s weights, re-estimate only their BatchNorm statistics.
    pub adapt_bn: bool,
    /// Epochs of the pose loss over the labelled images (real and synthetic).
    pub epochs: usize,
    /// Epochs of direct feature matching after them (0: none).
    pub feature_epochs: usize,
    /// Batch size (labelled and matched batches alike).
    pub batch_size: usize,
    /// Adam learning rate of the pose epochs.
    pub lr: f64,
    /// Adam learning rate of the first feature-matching epoch; it falls linearly to a tenth of
    /// it at the last, so that the last epochs settle rather than jitter.
    pub feature_lr: f64,
    /// Adam weight decay.
    pub weight_decay: f64,
    /// Weight of the matching loss against the pose loss of a labelled batch in the
    /// feature-matching epochs (the pose loss keeps the labelled images fitted).
    pub feature_weight: f64,
    /// Blur of the matching (render-grid pixels) at the first feature epoch; it falls linearly
    /// to none at the last, coarse to fine as the refiner's.
    pub feature_blur: f64,
    /// Augmented views cached per real training image besides the centred one.
    pub aug_copies: usize,
    /// Seed of the initialisation, the augmentation and the batch order.
    pub seed: u64,
}

impl Default for DfTrainConfig {
    fn default() -> Self {
        DfTrainConfig {
            from_stage: 8,
            adapt_bn: false,
            epochs: 40,
            feature_epochs: 10,
            batch_size: 64,
            lr: 5e-4,
            feature_lr: 5e-4,
            weight_decay: 5e-4,
            feature_weight: 1.0,
            feature_blur: 4.0,
            aug_copies: 0,
            seed: 0,
        }
    }
}

/// Everything needed to rebuild a trained DFNet; `config.json` of its folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DfModelConfig {
    /// Format version of the folder.
    pub format: u32,
    /// Always `dfnet` (tells the folder from a PoseNet's or an MS-Transformer's).
    pub apr: String,
    /// The network's sizes.
    pub net: DfNetConfig,
    /// The pretrained weights the backbone started from.
    pub weights: String,
    /// Image preprocessing.
    pub transform: ImageTransform,
    /// Position normalisation of the training scene.
    pub normalizer: PoseNormalizer,
    /// Training settings.
    pub train: DfTrainConfig,
    /// The ingredients used, for the record: synthetic views, matched training images,
    /// matched unlabelled images.
    pub ingredients: Ingredients,
    /// The dataset it was trained on.
    pub dataset: String,
}

/// What a DFNet was trained with (recorded in its configuration).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ingredients {
    /// Synthetic views (random view synthesis).
    pub synthetic_views: usize,
    /// Images matched against the scene model (direct feature matching).
    pub matched: usize,
    /// Of them, unlabelled (test) images.
    pub matched_unlabelled: usize,
}

impl DfModelConfig {
    /// The folder format written by this version.
    pub const FORMAT: u32 = 1;
}

/// A DFNet model folder: `config.json`, `dfnet.safetensors` (the whole network under hrapr's
/// names), `history.csv`.
#[derive(Debug, Clone)]
pub struct DfModelDir(pub PathBuf);

impl DfModelDir {
    /// `config.json`.
    pub fn config(&self) -> PathBuf {
        self.0.join("config.json")
    }

    /// `dfnet.safetensors`.
    pub fn weights(&self) -> PathBuf {
        self.0.join("dfnet.safetensors")
    }

    /// `history.csv`.
    pub fn history(&self) -> PathBuf {
        self.0.join("history.csv")
    }

    /// The three, in that order.
    pub fn files(&self) -> [PathBuf; 3] {
        [self.config(), self.weights(), self.history()]
    }

    /// Whether `dir` holds a DFNet (its `config.json` says `"apr": "dfnet"`).
    pub fn is_dfnet(dir: &Path) -> bool {
        std::fs::read_to_string(dir.join("config.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .is_some_and(|v| v.get("apr").and_then(|a| a.as_str()) == Some("dfnet"))
    }
}

/// What DFNet trains on.
pub struct DfTrainData<'a> {
    /// The labelled training frames (real images).
    pub train: &'a [DatasetFrame],
    /// Synthetic views with their poses (random view synthesis); may be empty.
    pub synthetic: &'a [(RgbImage, Pose)],
    /// The images of direct feature matching, in the matcher's order (training frames and,
    /// on unlabelled queries, test frames); may be empty.
    pub matched: &'a [DatasetFrame],
    /// How many of `matched` are unlabelled (for the record).
    pub matched_unlabelled: usize,
    /// The scene model, when `matched` is not empty.
    pub matcher: Option<&'a dyn FeatureMatcher>,
    /// Frames whose median errors each epoch logs (the test split); may be empty.
    pub validation: &'a [DatasetFrame],
    /// What else the run is computed from (the scene model's files, say: a stage record's
    /// input fingerprints); a checkpoint resumes only a run with the same key, settings and
    /// data.
    pub inputs_key: &'a str,
}

/// One epoch's figures (a row of `history.csv`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DfEpoch {
    /// Epoch number, from 1, over both phases.
    pub epoch: usize,
    /// Whether it was a feature-matching epoch.
    pub matching: bool,
    /// Mean pose loss (MSE over the twelve numbers) of its labelled batches.
    pub pose_loss: f64,
    /// Mean matching loss (`1 − cos`, blurred as that epoch's) of its matched images; NaN in a
    /// pose epoch.
    #[serde(with = "crate::checkpoint::nan_as_null")]
    pub feature_loss: f64,
    /// Median translation error on the validation frames (m), NaN without them.
    #[serde(with = "crate::checkpoint::nan_as_null")]
    pub val_median_t_m: f64,
    /// Median rotation error on the validation frames (°), NaN without them.
    #[serde(with = "crate::checkpoint::nan_as_null")]
    pub val_median_r_deg: f64,
}

/// What a finished training reports.
#[derive(Debug, Clone)]
pub struct DfTrainReport {
    /// Every epoch's figures.
    pub history: Vec<DfEpoch>,
    /// Seconds spent computing the fixed part's output.
    pub cache_secs: f64,
    /// Seconds spent in the epochs.
    pub train_secs: f64,
}

/// The trained part: the backbone (from the cached block on) and the pose head.
#[derive(Module, Debug)]
struct DfHead {
    backbone: EfficientNet,
    fc_pose: Linear,
}

impl DfHead {
    fn forward(&self, x: Tensor<4>, from_block: usize) -> Tensor<2> {
        self.fc_pose
            .forward(self.backbone.pooled_from(x, from_block))
    }
}

/// Trains a DFNet (Lite0 backbone from `weights`, a PyTorch-named file, or randomly
/// initialised with `None`) on `data` into `out`.
///
/// ```no_run
/// # use hrapr_learn::dfnet::train::{train_dfnet, DfTrainConfig, DfTrainData};
/// # fn f(ds: &hrapr_io::dataset::Dataset, weights: &std::path::Path) {
/// let data = DfTrainData { train: &ds.train, synthetic: &[], matched: &[], matched_unlabelled: 0, matcher: None, validation: &ds.test, inputs_key: "" };
/// let t = hrapr_learn::data::ImageTransform { resize_short: 256, crop: 224, jitter: 0.3 };
/// let report = train_dfnet(&data, &DfTrainConfig::default(), t, Some(weights), "room", std::path::Path::new("dfnet"),
///     &burn::tensor::Device::flex(), hrapr_learn::train::Progress::Bars).unwrap();
/// println!("{:?}", report.history.last());
/// # }
/// ```
#[allow(clippy::too_many_arguments)]
pub fn train_dfnet(
    data: &DfTrainData,
    cfg: &DfTrainConfig,
    transform: ImageTransform,
    weights: Option<&Path>,
    dataset: &str,
    out: &Path,
    device: &Device,
    progress: Progress,
) -> Result<DfTrainReport, LearnError> {
    let from_block = stage_start(cfg.from_stage).ok_or_else(|| {
        LearnError::file(out, format!("stage {} is not within 1..=8", cfg.from_stage))
    })?;
    if data.train.is_empty() {
        return Err(LearnError::file(out, "the training split is empty"));
    }
    let matcher = checked_matcher(data, out)?;
    std::fs::create_dir_all(out).map_err(|e| LearnError::file(out, e.to_string()))?;
    let train_poses: Vec<Pose> = data.train.iter().map(|f| f.pose).collect();
    let normalizer = PoseNormalizer::fit(&train_poses);
    device.seed(cfg.seed);
    let mut backbone = EfficientNet::new(EfficientNetKind::Lite0, device);
    if let Some(w) = weights {
        load_backbone(&mut backbone, w, EfficientNetKind::Lite0.name())?;
    }
    let caches = DfCaches::of(
        &backbone, data, cfg, &transform, from_block, device, progress,
    )?;
    let views = 1 + cfg.aug_copies;
    let labels: Vec<[f32; 12]> = (0..views)
        .flat_map(|_| data.train.iter().map(|f| f.pose))
        .chain(data.synthetic.iter().map(|(_, p)| *p))
        .map(|p| target_matrix(&p, &normalizer))
        .collect();
    let val_poses: Vec<Pose> = data.validation.iter().map(|f| f.pose).collect();

    let ad = device.clone().autodiff();
    let forked = backbone.clone().fork(&ad);
    let head = DfHead {
        backbone: if cfg.adapt_bn { forked } else { forked.train() },
        fc_pose: LinearConfig::new(crate::efficientnet::HEAD_CHANNELS, 12).init(&ad),
    };
    let optim: ModuleOptimizer = AdamConfig::new()
        .with_weight_decay(Some(WeightDecayConfig::new(cfg.weight_decay as f32)))
        .init();
    let mut key = KeyDigest::default();
    key.add(cfg)
        .add(&transform)
        .add(&weights)
        .add(data.inputs_key)
        .add(&labels)
        .add(&pose_values(&val_poses));
    for c in [&caches.labelled, &caches.matched, &caches.validation] {
        c.digest_into(&mut key)?;
    }
    let resume = Resume::new(out.join(CHECKPOINT), key.finish());
    let (head, optim, history) = resume.load(head, optim)?;
    let run = DfRun {
        cfg,
        from_block,
        caches: &caches,
        labels: &labels,
        val_poses: &val_poses,
        normalizer: &normalizer,
        matcher,
        ad: &ad,
    };
    let t1 = Instant::now();
    let (head, history) = run.epochs(head, optim, history, &resume, progress)?;
    let train_secs = t1.elapsed().as_secs_f64();
    let config = DfModelConfig {
        format: DfModelConfig::FORMAT,
        apr: "dfnet".into(),
        net: DfNetConfig::new(DfBackbone::Lite0),
        weights: weights.map_or_else(|| "none".into(), |w| w.display().to_string()),
        transform,
        normalizer,
        train: cfg.clone(),
        ingredients: Ingredients {
            synthetic_views: data.synthetic.len(),
            matched: data.matched.len(),
            matched_unlabelled: data.matched_unlabelled,
        },
        dataset: dataset.to_string(),
    };
    let dir = DfModelDir(out.to_path_buf());
    write_model(&dir, head.valid(), &config, &history, device)?;
    resume.clear();
    Ok(DfTrainReport {
        history,
        cache_secs: caches.secs,
        train_secs,
    })
}

/// The scene model, when there are images to match and it holds exactly them.
fn checked_matcher<'a>(
    data: &DfTrainData<'a>,
    out: &Path,
) -> Result<Option<&'a dyn FeatureMatcher>, LearnError> {
    match (data.matched.is_empty(), data.matcher) {
        (true, _) => Ok(None),
        (false, Some(m)) if m.len() == data.matched.len() => Ok(Some(m)),
        (false, Some(m)) => Err(LearnError::file(
            out,
            format!(
                "the scene model holds {} images, {} are to be matched",
                m.len(),
                data.matched.len()
            ),
        )),
        (false, None) => Err(LearnError::file(
            out,
            "images to match but no scene model to match them against",
        )),
    }
}

/// The fixed part's output, computed once: the labelled items (real views, centred and
/// augmented, then the synthetic ones), the matched images, the validation images.
struct DfCaches {
    labelled: Cache,
    matched: Cache,
    validation: Cache,
    secs: f64,
}

impl DfCaches {
    fn of(
        backbone: &EfficientNet,
        data: &DfTrainData,
        cfg: &DfTrainConfig,
        transform: &ImageTransform,
        from_block: usize,
        device: &Device,
        progress: Progress,
    ) -> Result<Self, LearnError> {
        let views = 1 + cfg.aug_copies;
        let t0 = Instant::now();
        let total = data.train.len() * views + data.synthetic.len() + data.validation.len();
        let pb = bar(total as u64, "backbone", progress);
        let fb = Some(from_block);
        let real = Cache::of(
            backbone, data.train, transform, cfg.seed, views, fb, device, &pb,
        )?;
        let synthetic_images: Vec<&RgbImage> = data.synthetic.iter().map(|(i, _)| i).collect();
        let synthetic = Cache::of_images(backbone, &synthetic_images, transform, fb, device, &pb)?;
        let centred = |frames: &[DatasetFrame]| {
            Cache::of(backbone, frames, transform, cfg.seed, 1, fb, device, &pb)
        };
        let validation = centred(data.validation)?;
        // Matched images are mostly training or validation frames, whose centred views (the
        // first of `real`'s views, and `validation`) are cached already: only the others go
        // through the backbone.
        let known: HashMap<&Path, (usize, usize)> = data
            .train
            .iter()
            .enumerate()
            .map(|(i, f)| (f.image.as_path(), (0, i)))
            .chain(
                data.validation
                    .iter()
                    .enumerate()
                    .map(|(i, f)| (f.image.as_path(), (1, i))),
            )
            .collect();
        let others: Vec<DatasetFrame> = data
            .matched
            .iter()
            .filter(|f| !known.contains_key(f.image.as_path()))
            .cloned()
            .collect();
        pb.inc_length(others.len() as u64);
        let extra = centred(&others)?;
        pb.finish_and_clear();
        let mut next_extra = 0..;
        let picks: Vec<(usize, usize)> = data
            .matched
            .iter()
            .map(|f| {
                known
                    .get(f.image.as_path())
                    .copied()
                    .unwrap_or_else(|| (2, next_extra.next().expect("unbounded")))
            })
            .collect();
        let matched = Cache::gather(&[&real, &validation, &extra], &picks)?;
        let secs = t0.elapsed().as_secs_f64();
        Ok(DfCaches {
            labelled: real.concat(&synthetic)?,
            matched,
            validation,
            secs,
        })
    }
}

/// The epochs of a DFNet run: pose epochs on the labelled items, then feature-matching epochs.
struct DfRun<'a> {
    cfg: &'a DfTrainConfig,
    from_block: usize,
    caches: &'a DfCaches,
    labels: &'a [[f32; 12]],
    val_poses: &'a [Pose],
    normalizer: &'a PoseNormalizer,
    matcher: Option<&'a dyn FeatureMatcher>,
    ad: &'a Device,
}

/// Running sums of an epoch's losses.
#[derive(Default)]
struct DfSums {
    pose: f64,
    feature: f64,
    batches: usize,
    matched: usize,
}

impl DfRun<'_> {
    /// Runs the epochs after `history`, checkpointing after each; returns the head and the
    /// whole history.
    fn epochs(
        &self,
        mut head: DfHead,
        mut optim: ModuleOptimizer,
        mut history: Vec<DfEpoch>,
        resume: &Resume,
        progress: Progress,
    ) -> Result<(DfHead, Vec<DfEpoch>), LearnError> {
        let cfg = self.cfg;
        let epochs = cfg.epochs + self.feature_epochs();
        let pb = bar(epochs as u64, "epochs", progress);
        pb.set_position(history.len() as u64);
        for epoch in history.len() + 1..=epochs {
            self.ad.seed(cfg.seed.wrapping_add(1000 + epoch as u64));
            let mut rng = StdRng::seed_from_u64(cfg.seed.wrapping_add(epoch as u64));
            let mut order: Vec<usize> = (0..self.caches.labelled.len()).collect();
            order.shuffle(&mut rng);
            let mut sums = DfSums::default();
            let matching = epoch > cfg.epochs;
            head = if matching {
                let k = epoch - cfg.epochs;
                self.matching_epoch(head, &mut optim, k, &order, &mut rng, &mut sums)?
            } else {
                self.pose_epoch(head, &mut optim, &order, &mut sums)?
            };
            let (vt, vr) = self.validate(&head)?;
            let record = DfEpoch {
                epoch,
                matching,
                pose_loss: sums.pose / sums.batches.max(1) as f64,
                feature_loss: if matching {
                    sums.feature / sums.matched.max(1) as f64
                } else {
                    f64::NAN
                },
                val_median_t_m: vt,
                val_median_r_deg: vr,
            };
            pb.set_message(format!(
                "loss {:.4} val {:.2} m {:.1}°",
                record.pose_loss, vt, vr
            ));
            pb.inc(1);
            history.push(record);
            resume.save(&head, &optim, &history)?;
        }
        pb.finish_and_clear();
        Ok((head, history))
    }

    /// Feature-matching epochs run only with a scene model.
    fn feature_epochs(&self) -> usize {
        if self.matcher.is_some() {
            self.cfg.feature_epochs
        } else {
            0
        }
    }

    /// One epoch of the pose loss on the labelled items, in `order`.
    fn pose_epoch(
        &self,
        mut head: DfHead,
        optim: &mut ModuleOptimizer,
        order: &[usize],
        sums: &mut DfSums,
    ) -> Result<DfHead, LearnError> {
        for idx in order.chunks(self.cfg.batch_size.max(1)) {
            let out = head.forward(self.caches.labelled.batch(idx, self.ad)?, self.from_block);
            let loss = pose_mse(out, idx, self.labels, self.ad);
            sums.pose += loss.clone().into_scalar::<f32>() as f64;
            sums.batches += 1;
            let grads = GradientsParams::from_grads(loss.backward(), &head);
            head = optim.step(self.cfg.lr, head, grads);
        }
        Ok(head)
    }

    /// Feature-matching epoch `k` (from 1): every matched image once, each batch beside a
    /// labelled batch's pose loss; the blur and the rate fall linearly over these epochs.
    fn matching_epoch(
        &self,
        mut head: DfHead,
        optim: &mut ModuleOptimizer,
        k: usize,
        order: &[usize],
        rng: &mut StdRng,
        sums: &mut DfSums,
    ) -> Result<DfHead, LearnError> {
        let cfg = self.cfg;
        let m = self
            .matcher
            .expect("feature epochs only with a scene model");
        let feature_epochs = self.feature_epochs();
        let sigma = if feature_epochs > 1 {
            cfg.feature_blur * (feature_epochs - k) as f64 / (feature_epochs - 1) as f64
        } else {
            0.0
        };
        let lr = if feature_epochs > 1 {
            let f = (k - 1) as f64 / (feature_epochs - 1) as f64;
            cfg.feature_lr * (1.0 - 0.9 * f)
        } else {
            cfg.feature_lr
        };
        let batch = cfg.batch_size.max(1);
        let mut items: Vec<usize> = (0..self.caches.matched.len()).collect();
        items.shuffle(rng);
        let mut labelled_batches = order.chunks(batch).cycle();
        for idx in items.chunks(batch) {
            // Matching: the network's poses of this batch, each one's loss gradient from the
            // scene model, carried to the twelve outputs; a surrogate Σ out · ∂L/∂out
            // backpropagates it.
            let out = head.forward(self.caches.matched.batch(idx, self.ad)?, self.from_block);
            let values = to_vec(out.clone().detach());
            let mut grad = Vec::with_capacity(idx.len() * 12);
            for (j, &i) in idx.iter().enumerate() {
                let mm: [f32; 12] = std::array::from_fn(|c| values[12 * j + c]);
                let pose = pose_of_matrix(&mm, self.normalizer);
                let (l, g) = m.loss_and_gradient(i, &pose, sigma);
                sums.feature += l;
                grad.extend(matrix_gradient(&mm, &g, self.normalizer));
            }
            sums.matched += idx.len();
            let g = Tensor::<2>::from_data(TensorData::new(grad, [idx.len(), 12]), self.ad);
            let surrogate = (out * g).sum() * (cfg.feature_weight / idx.len() as f64);
            let lidx = labelled_batches.next().unwrap_or(&[]);
            let loss = if lidx.is_empty() {
                surrogate
            } else {
                let x = self.caches.labelled.batch(lidx, self.ad)?;
                let pl = pose_mse(head.forward(x, self.from_block), lidx, self.labels, self.ad);
                sums.pose += pl.clone().into_scalar::<f32>() as f64;
                sums.batches += 1;
                pl + surrogate
            };
            let grads = GradientsParams::from_grads(loss.backward(), &head);
            head = optim.step(lr, head, grads);
        }
        Ok(head)
    }

    /// Median errors on the validation frames (NaN without them).
    fn validate(&self, head: &DfHead) -> Result<(f64, f64), LearnError> {
        if self.val_poses.is_empty() {
            return Ok((f64::NAN, f64::NAN));
        }
        let valid = head.valid();
        let vdev = valid.fc_pose.weight.val().device();
        let cache = &self.caches.validation;
        let poses = head_poses(&valid, cache, self.from_block, self.normalizer, &vdev)?;
        Ok(median_errors(&poses, self.val_poses))
    }
}

/// Writes the model folder: the whole network, its history and its configuration.
fn write_model(
    dir: &DfModelDir,
    valid: DfHead,
    config: &DfModelConfig,
    history: &[DfEpoch],
    device: &Device,
) -> Result<(), LearnError> {
    let mut net = config.net.init(device);
    net.backbone = Some(valid.backbone);
    net.fc_pose = valid.fc_pose;
    save_module(&net, &dir.weights())?;
    write_history(&dir.history(), history)?;
    let text = serde_json::to_string_pretty(config)
        .map_err(|e| LearnError::file(&dir.config(), e.to_string()))?;
    hrapr_io::atomic::write_bytes_atomically(&dir.config(), text)?;
    Ok(())
}

/// MSE over the twelve numbers of a batch of outputs against the labels of items `idx`.
fn pose_mse(out: Tensor<2>, idx: &[usize], labels: &[[f32; 12]], device: &Device) -> Tensor<1> {
    let target: Vec<f32> = idx.iter().flat_map(|&i| labels[i]).collect();
    let t = Tensor::<2>::from_data(TensorData::new(target, [idx.len(), 12]), device);
    (out - t).powi_scalar(2).mean()
}

/// Poses of every cached item, 64 at a time.
fn head_poses(
    head: &DfHead,
    cache: &Cache,
    from_block: usize,
    norm: &PoseNormalizer,
    device: &Device,
) -> Result<Vec<Pose>, LearnError> {
    let all: Vec<usize> = (0..cache.len()).collect();
    let mut out = Vec::with_capacity(all.len());
    for idx in all.chunks(64) {
        let v = to_vec(head.forward(cache.batch(idx, device)?, from_block));
        for row in v.chunks_exact(12) {
            let m: [f32; 12] = std::array::from_fn(|c| row[c]);
            out.push(pose_of_matrix(&m, norm));
        }
    }
    Ok(out)
}

fn write_history(path: &Path, history: &[DfEpoch]) -> Result<(), LearnError> {
    let mut s =
        String::from("epoch,matching,pose_loss,feature_loss,val_median_t_m,val_median_r_deg\n");
    for r in history {
        s.push_str(&format!(
            "{},{},{:.6},{:.6},{:.4},{:.3}\n",
            r.epoch,
            u8::from(r.matching),
            r.pose_loss,
            r.feature_loss,
            r.val_median_t_m,
            r.val_median_r_deg
        ));
    }
    Ok(hrapr_io::atomic::write_bytes_atomically(path, s)?)
}

/// A trained DFNet folder loaded for inference.
pub struct DfModel {
    /// Its configuration.
    pub config: DfModelConfig,
    net: DfNet,
    device: Device,
}

impl DfModel {
    /// Loads a folder written by [`train_dfnet`].
    pub fn load(dir: &Path, device: &Device) -> Result<Self, LearnError> {
        let d = DfModelDir(dir.to_path_buf());
        let text = std::fs::read_to_string(d.config())
            .map_err(|e| LearnError::file(&d.config(), format!("cannot read: {e}")))?;
        let config: DfModelConfig = serde_json::from_str(&text)
            .map_err(|e| LearnError::file(&d.config(), format!("line {}: {e}", e.line())))?;
        if config.format != DfModelConfig::FORMAT {
            return Err(LearnError::file(
                &d.config(),
                format!(
                    "format {} (this hrapr reads {})",
                    config.format,
                    DfModelConfig::FORMAT
                ),
            ));
        }
        let mut net = config.net.init(device);
        load_module(&mut net, &d.weights())?;
        Ok(DfModel {
            config,
            net,
            device: device.clone(),
        })
    }

    /// The poses of `frames` (centred crops), the backbone's fixed part on tract on the CPU.
    pub fn predict(
        &self,
        frames: &[DatasetFrame],
        progress: Progress,
    ) -> Result<Vec<Pose>, LearnError> {
        let backbone =
            self.net.backbone.as_ref().ok_or_else(|| {
                LearnError::Run("a VGG-16 DFNet has no cached inference here".into())
            })?;
        let from_block = stage_start(self.config.train.from_stage).unwrap_or(0);
        let pb = bar(frames.len() as u64, "dfnet", progress);
        let cache = Cache::of(
            backbone,
            frames,
            &self.config.transform,
            self.config.train.seed,
            1,
            Some(from_block),
            &self.device,
            &pb,
        )?;
        pb.finish_and_clear();
        let head = DfHead {
            backbone: backbone.clone(),
            fc_pose: self.net.fc_pose.clone(),
        };
        head_poses(
            &head,
            &cache,
            from_block,
            &self.config.normalizer,
            &self.device,
        )
    }
}
