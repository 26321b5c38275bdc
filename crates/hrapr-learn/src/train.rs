//! Training E / PoseNet on a dataset's training split (`hrapr train`).
//!
//! Frozen mode (the default, fast on a CPU) passes every training image through the backbone
//! once — a centred view plus `aug_copies` randomly cropped and jittered ones — and trains the
//! head on the cached pooled activations. Full mode fine-tunes backbone and head on augmented
//! images. Both use Adam (lr 1e-4, weight decay 5e-4 by default) on the learnable-weight loss,
//! checkpoint after every epoch (head or whole network, optimizer state, epoch) and resume from
//! the checkpoint when the configuration is unchanged.

use std::ops::ControlFlow;
use std::path::Path;
use std::time::Instant;

use burn::module::Module;
use burn::optim::decay::WeightDecayConfig;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use hrapr_geometry::{quantile_sorted, rotation_error_deg, translation_error_m, Pose};
use hrapr_io::dataset::{load_rgb, Dataset, DatasetFrame};
use indicatif::ProgressBar;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::data::{load_batch, targets, to_vec, PoseNormalizer};
use crate::efficientnet::{stage_start, EfficientNet, HEAD_CHANNELS};
use crate::loss::pose_loss;
use crate::model::{
    load_checkpoint_module, save_checkpoint_module, save_module, ModelConfig, ModelDir, TrainMode,
};
use crate::posenet::{PoseHead, PoseNet};
use crate::tract::TractBackbone;
use crate::weights::load_backbone;
use crate::LearnError;
use hrapr_io::rows::RowFile;

/// One epoch's figures (a row of `history.csv`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// Epoch number, from 1.
    pub epoch: usize,
    /// Mean weighted loss over the epoch's batches.
    pub loss: f64,
    /// Mean position loss `Lx` (normalised units).
    pub loss_position: f64,
    /// Mean rotation loss `Lq`.
    pub loss_rotation: f64,
    /// `sx` at the end of the epoch.
    pub sx: f64,
    /// `sq` at the end of the epoch.
    pub sq: f64,
    /// Median translation error on the test split (m), NaN without one.
    #[serde(with = "crate::checkpoint::nan_as_null")]
    pub val_median_t_m: f64,
    /// Median rotation error on the test split (°), NaN without one.
    #[serde(with = "crate::checkpoint::nan_as_null")]
    pub val_median_r_deg: f64,
}

/// What a finished training run reports.
#[derive(Debug, Clone)]
pub struct TrainReport {
    /// Every epoch's figures, resumed ones included.
    pub history: Vec<EpochRecord>,
    /// Seconds spent computing the frozen backbone's activations (0 in full mode).
    pub cache_secs: f64,
    /// Seconds spent in the epochs of this run.
    pub train_secs: f64,
    /// First epoch of this run (> 1 when resumed).
    pub resumed_from: usize,
    /// Whether all epochs ran and the model was saved.
    pub finished: bool,
}

/// How training reports progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// Progress bars on stderr.
    Bars,
    /// Nothing.
    Quiet,
}

fn bar(len: u64, msg: &str, progress: Progress) -> ProgressBar {
    if progress == Progress::Quiet {
        return ProgressBar::hidden();
    }
    hrapr_io::progress::bar(len, msg)
}

/// Median translation and rotation errors of predictions against ground truth.
pub fn median_errors(pred: &[Pose], gt: &[Pose]) -> (f64, f64) {
    if pred.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let sorted = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        quantile_sorted(&v, 0.5)
    };
    let t = pred.iter().zip(gt).map(|(p, g)| translation_error_m(p, g));
    let r = pred.iter().zip(gt).map(|(p, g)| rotation_error_deg(p, g));
    (sorted(t.collect()), sorted(r.collect()))
}

/// Pooled backbone activations of frames, `[N·views, 1280]` row-major: view 0 is the centred
/// crop, views 1.. are augmented with seeds derived from `seed`.
pub fn pooled_activations(
    backbone: &EfficientNet,
    frames: &[DatasetFrame],
    cfg: &ModelConfig,
    views: usize,
    device: &Device,
    pb: &ProgressBar,
) -> Result<Vec<f32>, LearnError> {
    Cache::of(
        backbone,
        frames,
        &cfg.transform,
        cfg.seed,
        views,
        None,
        device,
        pb,
    )?
    .to_vec()
}

/// Images per batch of the fixed part on burn; the augmentation seeds follow it.
const CACHE_BATCH: usize = 16;

#[derive(Debug, Serialize, Deserialize)]
struct CheckpointState {
    config: ModelConfig,
    history: Vec<EpochRecord>,
}

/// Trains a model on `dataset` into `out` (a [`ModelDir`]), resuming from a checkpoint there.
/// `config.normalizer` is refitted to the training poses.
///
/// ```no_run
/// # use hrapr_learn::{model::ModelConfig, train::{train, Progress}};
/// # fn f(ds: &hrapr_io::dataset::Dataset, cfg: ModelConfig) {
/// let report = train(ds, cfg, std::path::Path::new("model"), &burn::tensor::Device::flex(), Progress::Bars).unwrap();
/// println!("final loss {}", report.history.last().unwrap().loss);
/// # }
/// ```
pub fn train(
    dataset: &Dataset,
    cfg: ModelConfig,
    out: &Path,
    device: &Device,
    progress: Progress,
) -> Result<TrainReport, LearnError> {
    train_with(dataset, cfg, out, device, progress, &mut |_| {
        ControlFlow::Continue(())
    })
}

/// Held for the whole of a training run (see [`train_with`]).
static TRAINING: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// [`train`] with a callback after every epoch; `ControlFlow::Break` stops the run, leaving
/// the checkpoint for a later call to resume from (the report's `finished` is then false).
/// Runs one at a time in a process (burn's RNG is shared).
pub fn train_with(
    dataset: &Dataset,
    mut cfg: ModelConfig,
    out: &Path,
    device: &Device,
    progress: Progress,
    on_epoch: &mut dyn FnMut(&EpochRecord) -> ControlFlow<()>,
) -> Result<TrainReport, LearnError> {
    // burn's flex RNG (initialisation, dropout) is one per process: two seeded trainings that
    // draw from it at once would each see the other's draws and stop being reproducible (a
    // resumed run would no longer repeat the straight one). One training at a time.
    let _one_at_a_time = TRAINING.lock().unwrap_or_else(|e| e.into_inner());
    if dataset.train.is_empty() {
        return Err(LearnError::file(
            &dataset.root,
            "the training split is empty",
        ));
    }
    if let Some(holdout) = &cfg.calibration_holdout {
        if cfg.mode == TrainMode::Full {
            return Err(LearnError::file(
                out,
                "a calibration model trains on cached activations: it needs the frozen, partial or adapted mode, not full fine-tuning",
            ));
        }
        let names: Vec<&str> = dataset.train.iter().map(|f| f.name.as_str()).collect();
        crate::calibration::split_holdout(&names, holdout)
            .map_err(|m| LearnError::file(&dataset.root, m))?;
    }
    let dir = ModelDir(out.to_path_buf());
    std::fs::create_dir_all(dir.checkpoint()).map_err(|e| LearnError::file(out, e.to_string()))?;
    let train_poses: Vec<Pose> = dataset.train.iter().map(|f| f.pose).collect();
    cfg.normalizer = PoseNormalizer::fit(&train_poses);
    device.seed(cfg.seed);

    let mut backbone = EfficientNet::new(cfg.backbone, device);
    if cfg.weights != "none" {
        load_backbone(&mut backbone, Path::new(&cfg.weights), cfg.backbone.name())?;
    }
    let ad = device.clone().autodiff();
    let optim: ModuleOptimizer = AdamConfig::new()
        .with_weight_decay(Some(WeightDecayConfig::new(cfg.weight_decay as f32)))
        .init();

    // Resume when a checkpoint of the same configuration is there.
    let ckpt_state = dir.checkpoint().join("state.json");
    let resumable = std::fs::read_to_string(&ckpt_state)
        .ok()
        .and_then(|t| crate::checkpoint::parsed::<CheckpointState>(&ckpt_state, &t))
        .filter(|s| same_config(&s.config, &cfg));
    if let Some(s) = &resumable {
        tracing::info!(
            "{}: resuming after epoch {}",
            out.display(),
            s.history.len()
        );
    }
    let start = Start {
        dataset,
        cfg: &cfg,
        dir: &dir,
        device,
        ad,
        backbone,
        optim,
        resume: resumable.map(|s| s.history),
        progress,
    };
    let report = match cfg.mode {
        TrainMode::Frozen | TrainMode::Partial { .. } | TrainMode::Adapted { .. } => {
            train_cached(start, on_epoch)?
        }
        TrainMode::Full => train_full(start, on_epoch)?,
    };
    if report.finished {
        write_history(&dir.history(), &report.history)?;
        write_config(&dir.config(), &cfg)?;
        let _ = std::fs::remove_dir_all(dir.checkpoint());
    }
    Ok(report)
}

/// What [`train_with`] hands the loop of each mode: the data, the configuration with its
/// refitted normaliser, the model folder, the pretrained backbone, a fresh (or resumed) optimiser
/// and, when resuming, the history so far.
struct Start<'a> {
    dataset: &'a Dataset,
    cfg: &'a ModelConfig,
    dir: &'a ModelDir,
    device: &'a Device,
    ad: Device,
    backbone: EfficientNet,
    optim: ModuleOptimizer,
    resume: Option<Vec<EpochRecord>>,
    progress: Progress,
}

/// Frozen, partial and adapted training: the fixed part of the network runs once per
/// (augmented) view, the epochs train the rest on its cached output; then the calibration model,
/// when asked for, from the same cache.
fn train_cached(
    s: Start,
    on_epoch: &mut dyn FnMut(&EpochRecord) -> ControlFlow<()>,
) -> Result<TrainReport, LearnError> {
    let Start {
        dataset,
        cfg,
        dir,
        device,
        ad,
        backbone,
        optim,
        resume,
        progress,
    } = s;
    let from_block = match cfg.mode {
        TrainMode::Partial { from_stage } | TrainMode::Adapted { from_stage } => {
            Some(stage_start(from_stage).ok_or_else(|| {
                LearnError::file(&dir.0, format!("stage {from_stage} is not within 1..=8"))
            })?)
        }
        _ => None,
    };
    let train_weights = matches!(cfg.mode, TrainMode::Partial { .. });
    let views = 1 + cfg.aug_copies;
    let test_frames = &dataset.test;
    let t0 = Instant::now();
    let pb = bar(
        (dataset.train.len() * views + test_frames.len()) as u64,
        "backbone",
        progress,
    );
    let cache = Cache::of(
        &backbone,
        &dataset.train,
        &cfg.transform,
        cfg.seed,
        views,
        from_block,
        device,
        &pb,
    )?;
    let cache_test = Cache::of(
        &backbone,
        test_frames,
        &cfg.transform,
        cfg.seed,
        1,
        from_block,
        device,
        &pb,
    )?;
    pb.finish_and_clear();
    let cache_secs = t0.elapsed().as_secs_f64();
    let all_poses: Vec<Pose> = (0..views)
        .flat_map(|_| dataset.train.iter().map(|f| f.pose))
        .collect();
    let test_poses: Vec<Pose> = test_frames.iter().map(|f| f.pose).collect();
    let run = CachedRun {
        dir,
        cfg,
        cache: &cache,
        cache_test: &cache_test,
        poses: &all_poses,
        test_poses: &test_poses,
        progress,
    };
    let fitted = fit_on_cache(
        &run,
        &backbone,
        from_block,
        train_weights,
        resume,
        optim,
        on_epoch,
        &ad,
    )?;
    if fitted.fit.finished {
        save_module(&fitted.backbone, &dir.backbone())?;
        save_module(&fitted.head, &dir.head())?;
        if let Some(holdout) = &cfg.calibration_holdout {
            crate::calibration::calibrate(
                crate::calibration::Calibrating {
                    dataset,
                    cfg,
                    holdout,
                    cache: &cache,
                    views,
                    from_block,
                    train_weights,
                    dir,
                    progress,
                },
                &backbone,
                device,
            )?;
        }
    }
    Ok(TrainReport {
        history: fitted.fit.history,
        cache_secs,
        train_secs: fitted.fit.secs,
        resumed_from: fitted.fit.resumed_from,
        finished: fitted.fit.finished,
    })
}

/// Full fine-tuning: backbone and head on augmented images, every epoch.
fn train_full(
    s: Start,
    on_epoch: &mut dyn FnMut(&EpochRecord) -> ControlFlow<()>,
) -> Result<TrainReport, LearnError> {
    let (dataset, cfg, dir, device, ad, progress) =
        (s.dataset, s.cfg, s.dir, s.device, s.ad, s.progress);
    let mut optim = s.optim;
    let test_frames = &dataset.test;
    let test_poses: Vec<Pose> = test_frames.iter().map(|f| f.pose).collect();
    let mut net = PoseNet {
        backbone: s.backbone.fork(&ad).train(),
        head: PoseHead::new(cfg.sx, cfg.sq, &ad),
    };
    let mut history = Vec::new();
    if let Some(h) = s.resume {
        load_checkpoint_module(&mut net, &dir.checkpoint().join("posenet.bpk"))?;
        optim = optim
            .load(dir.checkpoint().join("optim"))
            .map_err(|e| LearnError::file(&dir.checkpoint(), format!("optimizer state: {e:?}")))?;
        history = h;
    }
    let resumed_from = history.len() + 1;
    let t1 = Instant::now();
    let steps_per_epoch = dataset.train.len().div_ceil(cfg.batch_size.max(1));
    let pb = bar(
        (cfg.epochs * steps_per_epoch) as u64,
        "fine-tuning",
        progress,
    );
    pb.set_position((history.len() * steps_per_epoch) as u64);
    let mut last_checkpoint = Instant::now();
    let mut finished = true;
    for epoch in resumed_from..=cfg.epochs {
        ad.seed(cfg.seed.wrapping_add(1000 + epoch as u64));
        let mut order: Vec<usize> = (0..dataset.train.len()).collect();
        order.shuffle(&mut StdRng::seed_from_u64(
            cfg.seed.wrapping_add(epoch as u64),
        ));
        let mut sums = LossSums::default();
        for (b, idx) in order.chunks(cfg.batch_size.max(1)).enumerate() {
            let frames: Vec<&DatasetFrame> = idx.iter().map(|&i| &dataset.train[i]).collect();
            let seed = cfg.seed ^ ((epoch as u64) << 32) ^ (b as u64 * 1_000_003);
            let x = load_batch(&frames, &cfg.transform, Some(seed), &ad)?;
            let poses: Vec<Pose> = frames.iter().map(|f| f.pose).collect();
            let o = net.forward(x);
            let w = weights_of(&net.head, cfg.learn_weights);
            net = train_step(net, o, w, &poses, cfg, &mut optim, &mut sums);
            pb.inc(1);
        }
        let (vt, vr) = if test_frames.is_empty() {
            (f64::NAN, f64::NAN)
        } else {
            let valid = net.valid();
            let model = crate::model::TrainedModel::from_parts(
                cfg.clone(),
                valid.backbone,
                valid.head,
                device,
            );
            let inf = model.infer(test_frames, 16, None)?;
            median_errors(&inf.poses, &test_poses)
        };
        let record = epoch_record(epoch, &net.head, &sums, vt, vr);
        history.push(record);
        pb.set_message(format!("loss {:.3}", record.loss));
        if end_epoch(
            dir,
            &net,
            &optim,
            cfg,
            &history,
            &mut last_checkpoint,
            on_epoch,
        )? {
            finished = false;
            break;
        }
    }
    pb.finish_and_clear();
    if finished {
        let valid = net.valid();
        save_module(&valid.backbone, &dir.backbone())?;
        save_module(&valid.head, &dir.head())?;
    }
    Ok(TrainReport {
        history,
        cache_secs: 0.0,
        train_secs: t1.elapsed().as_secs_f64(),
        resumed_from,
        finished,
    })
}

/// Cached activations of the fixed part of the network: one `[C, H, W]` item per (frame, view),
/// views outermost (view 0 the centred crop). Pooled activations are `[1280, 1, 1]`. The items
/// live in a temporary file ([`RowFile`]): they grow with the dataset (61 KB a view at a
/// 224-pixel crop from Lite0's last stage), and training reads a batch of them at a time.
pub(crate) struct Cache {
    rows: RowFile,
    dims: [usize; 3],
}

/// Frames whose activations are held in memory at once while the cache is written.
const CACHE_CHUNK: usize = 256;

impl Cache {
    fn empty(dims: [usize; 3]) -> Result<Self, LearnError> {
        let rows = RowFile::new(dims.iter().product()).map_err(LearnError::Scratch)?;
        Ok(Cache { rows, dims })
    }

    fn push(&mut self, values: &[f32]) -> Result<(), LearnError> {
        self.rows.extend(values).map_err(LearnError::Scratch)
    }

    /// Adds the cached activations to a checkpoint key.
    pub(crate) fn digest_into(
        &self,
        key: &mut crate::checkpoint::KeyDigest,
    ) -> Result<(), LearnError> {
        key.add(&self.dims)
            .begin_f32s(self.rows.len() * self.rows.width());
        self.rows
            .for_each_block(CACHE_CHUNK, |_, block| {
                key.add_f32_values(block);
            })
            .map_err(LearnError::Scratch)
    }

    /// The fixed part's output for every (augmented) view of `frames`: the input of block
    /// `from_block`, or the pooled features with `None`. On the CPU it runs on tract, one image
    /// per core (several times faster than burn's batches; docs/performance.md); elsewhere on
    /// burn. Image `j` of a view is augmented with the seed burn's batch `j / 16` would give
    /// it, so both give the same views.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn of(
        backbone: &EfficientNet,
        frames: &[DatasetFrame],
        transform: &crate::data::ImageTransform,
        seed: u64,
        views: usize,
        from_block: Option<usize>,
        device: &Device,
        pb: &ProgressBar,
    ) -> Result<Self, LearnError> {
        let base = seed;
        let seed = |view: usize, batch: usize| {
            (view > 0).then(|| base ^ ((view as u64) << 40) ^ ((batch * CACHE_BATCH) as u64))
        };
        if *device == Device::flex() {
            let net = TractBackbone::new(backbone, transform.crop, from_block)?;
            let mut cache = Cache::empty(net.dims())?;
            for view in 0..views {
                for (c, chunk) in frames.chunks(CACHE_CHUNK).enumerate() {
                    let rows: Vec<Vec<f32>> = chunk
                        .par_iter()
                        .enumerate()
                        .map(|(k, f)| {
                            let j = c * CACHE_CHUNK + k;
                            let mut rng = seed(view, j / CACHE_BATCH).map(|s| {
                                StdRng::seed_from_u64(s.wrapping_add((j % CACHE_BATCH) as u64))
                            });
                            let x = transform.apply(&load_rgb(f)?, rng.as_mut());
                            let out = net
                                .forward(&x)
                                .map_err(|e| LearnError::file(&f.image, e.to_string()))?;
                            pb.inc(1);
                            Ok(out)
                        })
                        .collect::<Result<_, LearnError>>()?;
                    cache.push(&rows.concat())?;
                }
            }
            return Ok(cache);
        }
        let mut cache: Option<Cache> = None;
        for view in 0..views {
            for (k, chunk) in frames.chunks(CACHE_BATCH).enumerate() {
                let refs: Vec<&DatasetFrame> = chunk.iter().collect();
                let x = load_batch(&refs, transform, seed(view, k), device)?;
                cache = Some(append(cache, fixed_part(backbone, x, from_block))?);
                pb.inc(chunk.len() as u64);
            }
        }
        finished(cache, from_block)
    }

    /// The fixed part's output for in-memory images (one centred view each, no augmentation):
    /// the renderings a DFNet trains on. On tract on the CPU, elsewhere on burn.
    pub(crate) fn of_images(
        backbone: &EfficientNet,
        images: &[&image::RgbImage],
        transform: &crate::data::ImageTransform,
        from_block: Option<usize>,
        device: &Device,
        pb: &ProgressBar,
    ) -> Result<Self, LearnError> {
        if *device == Device::flex() {
            let net = TractBackbone::new(backbone, transform.crop, from_block)?;
            let mut cache = Cache::empty(net.dims())?;
            for chunk in images.chunks(CACHE_CHUNK) {
                let rows: Vec<Vec<f32>> = chunk
                    .par_iter()
                    .map(|img| {
                        let out = net.forward(&transform.apply(img, None))?;
                        pb.inc(1);
                        Ok(out)
                    })
                    .collect::<Result<_, LearnError>>()?;
                cache.push(&rows.concat())?;
            }
            return Ok(cache);
        }
        let c = transform.crop as usize;
        let mut cache: Option<Cache> = None;
        for chunk in images.chunks(CACHE_BATCH) {
            let planes: Vec<f32> = chunk
                .par_iter()
                .flat_map_iter(|img| transform.apply(img, None))
                .collect();
            let x = Tensor::<4>::from_data(TensorData::new(planes, [chunk.len(), 3, c, c]), device);
            cache = Some(append(cache, fixed_part(backbone, x, from_block))?);
            pb.inc(chunk.len() as u64);
        }
        finished(cache, from_block)
    }

    /// The items `picks` names as `(part, item)` of `parts` (all of the same dims), in order.
    pub(crate) fn gather(parts: &[&Cache], picks: &[(usize, usize)]) -> Result<Cache, LearnError> {
        let dims = parts.first().map_or([0; 3], |c| c.dims);
        let mut out = Cache::empty(dims)?;
        for &(part, item) in picks {
            let c = parts[part];
            debug_assert_eq!(c.dims, dims);
            out.push(&c.rows.row(item).map_err(LearnError::Scratch)?)?;
        }
        Ok(out)
    }

    /// The items of `self` followed by those of `other` (same dims).
    pub(crate) fn concat(mut self, other: &Cache) -> Result<Cache, LearnError> {
        if self.rows.is_empty() && self.dims != other.dims {
            self = Cache::empty(other.dims)?;
        }
        debug_assert_eq!(self.dims, other.dims);
        let mut failed = None;
        other
            .rows
            .for_each_block(CACHE_CHUNK, |_, block| {
                if failed.is_none() {
                    failed = self.rows.extend(block).err();
                }
            })
            .map_err(LearnError::Scratch)?;
        match failed {
            Some(e) => Err(LearnError::Scratch(e)),
            None => Ok(self),
        }
    }

    /// The items `idx`, in that order.
    pub(crate) fn subset(&self, idx: &[usize]) -> Result<Cache, LearnError> {
        let mut out = Cache::empty(self.dims)?;
        for chunk in idx.chunks(CACHE_CHUNK) {
            out.push(&self.rows.gather(chunk).map_err(LearnError::Scratch)?)?;
        }
        Ok(out)
    }

    pub(crate) fn len(&self) -> usize {
        self.rows.len()
    }

    /// Every item, one after another (for small caches: pooled features).
    fn to_vec(&self) -> Result<Vec<f32>, LearnError> {
        let mut out = vec![0f32; self.rows.len() * self.rows.width()];
        self.rows
            .read_into(0, &mut out)
            .map_err(LearnError::Scratch)?;
        Ok(out)
    }

    pub(crate) fn batch(&self, idx: &[usize], device: &Device) -> Result<Tensor<4>, LearnError> {
        let [c, h, w] = self.dims;
        let rows = self.rows.gather(idx).map_err(LearnError::Scratch)?;
        Ok(Tensor::<4>::from_data(
            TensorData::new(rows, [idx.len(), c, h, w]),
            device,
        ))
    }
}

/// The fixed part's output on burn as `[B, C, H, W]`: the input of block `from_block`, or the
/// pooled features as `[B, 1280, 1, 1]`.
fn fixed_part(backbone: &EfficientNet, x: Tensor<4>, from_block: Option<usize>) -> Tensor<4> {
    let n = x.dims()[0];
    match from_block {
        None => backbone.pooled(x).reshape([n, HEAD_CHANNELS, 1, 1]),
        Some(b) => backbone.early_features(x, b),
    }
}

/// The cache written on burn, or an empty one when there were no images.
fn finished(cache: Option<Cache>, from_block: Option<usize>) -> Result<Cache, LearnError> {
    match cache {
        Some(cache) => Ok(cache),
        None => Cache::empty(match from_block {
            None => [HEAD_CHANNELS, 1, 1],
            Some(_) => [0, 0, 0],
        }),
    }
}

/// `cache` (or a new one of `f`'s item shape) with the items of `f` (`[B, C, H, W]`) after its own.
fn append(cache: Option<Cache>, f: Tensor<4>) -> Result<Cache, LearnError> {
    let [_, c, h, w] = f.dims();
    let mut cache = match cache {
        Some(cache) => cache,
        None => Cache::empty([c, h, w])?,
    };
    cache.push(&to_vec(f))?;
    Ok(cache)
}

/// `[B, C, 1, 1]` → `[B, C]`.
fn flat(x: Tensor<4>) -> Tensor<2> {
    let [b, c, _, _] = x.dims();
    x.reshape([b, c])
}

/// What [`CachedRun::fit`] reports.
pub(crate) struct Fit {
    pub(crate) history: Vec<EpochRecord>,
    pub(crate) resumed_from: usize,
    pub(crate) secs: f64,
    pub(crate) finished: bool,
}

/// The epochs of frozen and partial training: a module trained on cached activations.
pub(crate) struct CachedRun<'a> {
    pub(crate) dir: &'a ModelDir,
    pub(crate) cfg: &'a ModelConfig,
    pub(crate) cache: &'a Cache,
    pub(crate) cache_test: &'a Cache,
    pub(crate) poses: &'a [Pose],
    pub(crate) test_poses: &'a [Pose],
    pub(crate) progress: Progress,
}

impl CachedRun<'_> {
    /// Trains `module` (resuming from the checkpoint when `resume` holds its history) and
    /// returns it with the run's figures.
    #[allow(clippy::too_many_arguments)]
    fn fit<M: Module>(
        &self,
        mut module: M,
        resume: Option<Vec<EpochRecord>>,
        mut optim: ModuleOptimizer,
        forward: &dyn Fn(&M, Tensor<4>) -> crate::posenet::HeadOutput,
        head: &dyn Fn(&M) -> &PoseHead,
        on_epoch: &mut dyn FnMut(&EpochRecord) -> ControlFlow<()>,
    ) -> Result<(M, Fit), LearnError> {
        let cfg = self.cfg;
        let ad = head(&module).sx.val().device();
        let mut history = Vec::new();
        if let Some(h) = resume {
            load_checkpoint_module(
                &mut module,
                &self.dir.checkpoint().join(checkpoint_name(cfg)),
            )?;
            optim = optim
                .load(self.dir.checkpoint().join("optim"))
                .map_err(|e| {
                    LearnError::file(&self.dir.checkpoint(), format!("optimizer state: {e:?}"))
                })?;
            history = h;
        }
        let resumed_from = history.len() + 1;
        let n = self.cache.len();
        let t1 = Instant::now();
        let pb = bar(cfg.epochs as u64, "epochs", self.progress);
        pb.set_position(history.len() as u64);
        let mut last_checkpoint = Instant::now();
        let mut finished = true;
        for epoch in resumed_from..=cfg.epochs {
            // Seeded per epoch, so a resumed run repeats the straight one exactly.
            ad.seed(cfg.seed.wrapping_add(1000 + epoch as u64));
            let mut order: Vec<usize> = (0..n).collect();
            order.shuffle(&mut StdRng::seed_from_u64(
                cfg.seed.wrapping_add(epoch as u64),
            ));
            let mut sums = LossSums::default();
            for idx in order.chunks(cfg.batch_size.max(1)) {
                let x = self.cache.batch(idx, &ad)?;
                let poses: Vec<Pose> = idx.iter().map(|&i| self.poses[i]).collect();
                let o = forward(&module, x);
                let w = weights_of(head(&module), cfg.learn_weights);
                module = train_step(module, o, w, &poses, cfg, &mut optim, &mut sums);
            }
            let (vt, vr) = if self.test_poses.is_empty() {
                (f64::NAN, f64::NAN)
            } else {
                let valid = module.valid();
                let vdev = head(&valid).sx.val().device();
                let (mut xs, mut qs) = (Vec::new(), Vec::new());
                let all: Vec<usize> = (0..self.cache_test.len()).collect();
                for idx in all.chunks(64) {
                    let o = forward(&valid, self.cache_test.batch(idx, &vdev)?);
                    xs.extend(to_vec(o.position));
                    qs.extend(to_vec(o.quaternion));
                }
                median_errors(&head_poses(&cfg.normalizer, xs, qs), self.test_poses)
            };
            let record = epoch_record(epoch, head(&module), &sums, vt, vr);
            history.push(record);
            pb.set_message(format!(
                "loss {:.3} val {:.2} m {:.1}°",
                record.loss, vt, vr
            ));
            pb.inc(1);
            if end_epoch(
                self.dir,
                &module,
                &optim,
                cfg,
                &history,
                &mut last_checkpoint,
                on_epoch,
            )? {
                finished = false;
                break;
            }
        }
        pb.finish_and_clear();
        Ok((
            module,
            Fit {
                history,
                resumed_from,
                secs: t1.elapsed().as_secs_f64(),
                finished,
            },
        ))
    }
}

/// A model trained on cached activations, without autodiff: the backbone (its later stages
/// trained or their BatchNorm statistics re-estimated, or as it came for a head alone) and the
/// head.
pub(crate) struct Fitted {
    pub(crate) backbone: EfficientNet,
    pub(crate) head: PoseHead,
    pub(crate) fit: Fit,
}

/// Embeddings, positions and quaternions of items, one after another.
pub(crate) type Outputs = (Vec<f32>, Vec<f32>, Vec<f32>);

impl Fitted {
    /// Embeddings and poses of the cached items `idx`, 64 at a time: `[len·1024]` embeddings,
    /// `[len·3]` positions and `[len·4]` quaternions of the network's normalised output.
    pub(crate) fn outputs(
        &self,
        cache: &Cache,
        idx: &[usize],
        from_block: Option<usize>,
        device: &Device,
    ) -> Result<Outputs, LearnError> {
        let (mut es, mut xs, mut qs) = (Vec::new(), Vec::new(), Vec::new());
        for chunk in idx.chunks(64) {
            let x = cache.batch(chunk, device)?;
            let pooled = match from_block {
                None => flat(x),
                Some(b) => self.backbone.pooled_from(x, b),
            };
            let o = self.head.forward(pooled);
            es.extend(to_vec(o.embedding));
            xs.extend(to_vec(o.position));
            qs.extend(to_vec(o.quaternion));
        }
        Ok((es, xs, qs))
    }
}

/// Trains a fresh head — and, from `from_block`, the backbone's later blocks (`train_weights`)
/// or their BatchNorm statistics — on `run`'s cache, starting from `backbone`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn fit_on_cache(
    run: &CachedRun,
    backbone: &EfficientNet,
    from_block: Option<usize>,
    train_weights: bool,
    resume: Option<Vec<EpochRecord>>,
    optim: ModuleOptimizer,
    on_epoch: &mut dyn FnMut(&EpochRecord) -> ControlFlow<()>,
    ad: &Device,
) -> Result<Fitted, LearnError> {
    let cfg = run.cfg;
    match from_block {
        None => {
            let head = PoseHead::new(cfg.sx, cfg.sq, ad);
            let (head, fit) = run.fit(
                head,
                resume,
                optim,
                &|h: &PoseHead, x: Tensor<4>| h.forward(flat(x)),
                &head_itself,
                on_epoch,
            )?;
            Ok(Fitted {
                backbone: backbone.clone(),
                head: head.valid(),
                fit,
            })
        }
        Some(b) => {
            // Built and loaded on the plain device, a fork keeps the backbone's parameters
            // constants: only the BatchNorm statistics of the blocks it runs move (`Adapted`);
            // `train()` makes them autodiff tensors that take gradients (`Partial`).
            let forked = backbone.clone().fork(ad);
            let net = PoseNet {
                backbone: if train_weights {
                    forked.train()
                } else {
                    forked
                },
                head: PoseHead::new(cfg.sx, cfg.sq, ad),
            };
            let fwd = move |n: &PoseNet, x: Tensor<4>| n.head.forward(n.backbone.pooled_from(x, b));
            let (net, fit) = run.fit(net, resume, optim, &fwd, &head_of_net, on_epoch)?;
            let valid = net.valid();
            Ok(Fitted {
                backbone: valid.backbone,
                head: valid.head,
                fit,
            })
        }
    }
}

/// Whether a checkpoint's configuration is `cfg`: exactly, but for the refitted normaliser,
/// which JSON's float parsing may return an ulp off.
fn same_config(stored: &ModelConfig, cfg: &ModelConfig) -> bool {
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0);
    let (n, m) = (&stored.normalizer, &cfg.normalizer);
    let normaliser_close =
        close(n.scale, m.scale) && n.mean.iter().zip(&m.mean).all(|(a, b)| close(*a, *b));
    let mut c = stored.clone();
    c.normalizer = cfg.normalizer;
    normaliser_close && c == *cfg
}

fn head_itself(h: &PoseHead) -> &PoseHead {
    h
}

fn head_of_net(n: &PoseNet) -> &PoseHead {
    &n.head
}

fn checkpoint_name(cfg: &ModelConfig) -> &'static str {
    if cfg.mode == TrainMode::Frozen {
        "head.bpk"
    } else {
        "posenet.bpk"
    }
}

fn weights_of(head: &PoseHead, learn: bool) -> (Tensor<1>, Tensor<1>) {
    let (sx, sq) = (head.sx.val(), head.sq.val());
    if learn {
        (sx, sq)
    } else {
        (sx.detach(), sq.detach())
    }
}

pub(crate) fn head_poses(norm: &PoseNormalizer, xs: Vec<f32>, qs: Vec<f32>) -> Vec<Pose> {
    (0..xs.len() / 3)
        .map(|i| {
            norm.pose(
                [xs[3 * i], xs[3 * i + 1], xs[3 * i + 2]],
                [qs[4 * i], qs[4 * i + 1], qs[4 * i + 2], qs[4 * i + 3]],
            )
        })
        .collect()
}

/// Running sums of an epoch's losses.
#[derive(Debug, Default)]
struct LossSums {
    total: f64,
    position: f64,
    rotation: f64,
    batches: usize,
}

/// One optimisation step, apart from the loop that feeds it: the learnable-weight loss of
/// `out` against `poses`, its gradient, and Adam's update of `module` (whose forward pass gave
/// `out`); the losses are added to `sums`.
fn train_step<M: Module>(
    module: M,
    out: crate::posenet::HeadOutput,
    (sx, sq): (Tensor<1>, Tensor<1>),
    poses: &[Pose],
    cfg: &ModelConfig,
    optim: &mut ModuleOptimizer,
    sums: &mut LossSums,
) -> M {
    let (tx, tq) = targets(poses, &cfg.normalizer, &out.position.device());
    let l = pose_loss(out.position, out.quaternion, tx, tq, sx, sq);
    sums.total += l.total.clone().into_scalar::<f32>() as f64;
    sums.position += l.position.into_scalar::<f32>() as f64;
    sums.rotation += l.rotation.into_scalar::<f32>() as f64;
    sums.batches += 1;
    let grads = GradientsParams::from_grads(l.total.backward(), &module);
    optim.step(cfg.lr, module, grads)
}

fn epoch_record(epoch: usize, head: &PoseHead, sums: &LossSums, vt: f64, vr: f64) -> EpochRecord {
    let b = sums.batches.max(1) as f64;
    EpochRecord {
        epoch,
        loss: sums.total / b,
        loss_position: sums.position / b,
        loss_rotation: sums.rotation / b,
        sx: head.sx.val().into_scalar::<f32>() as f64,
        sq: head.sq.val().into_scalar::<f32>() as f64,
        val_median_t_m: vt,
        val_median_r_deg: vr,
    }
}

/// Calls `on_epoch` and checkpoints at most every 30 s (each checkpoint writes the optimizer
/// state too) and always at a stop. Returns whether to stop.
fn end_epoch<M: Module>(
    dir: &ModelDir,
    module: &M,
    optim: &ModuleOptimizer,
    cfg: &ModelConfig,
    history: &[EpochRecord],
    last: &mut Instant,
    on_epoch: &mut dyn FnMut(&EpochRecord) -> ControlFlow<()>,
) -> Result<bool, LearnError> {
    let stop = on_epoch(history.last().expect("an epoch was recorded")).is_break();
    if stop || last.elapsed().as_secs() >= 30 {
        checkpoint(dir, module, optim, cfg, history)?;
        *last = Instant::now();
    }
    Ok(stop)
}

fn checkpoint<M: Module>(
    dir: &ModelDir,
    module: &M,
    optim: &ModuleOptimizer,
    cfg: &ModelConfig,
    history: &[EpochRecord],
) -> Result<(), LearnError> {
    let state = CheckpointState {
        config: cfg.clone(),
        history: history.to_vec(),
    };
    let as_format = |path: &Path, e: String| hrapr_io::FormatError::file(path, e);
    // The folder is replaced whole: a kill midway leaves the previous checkpoint, never a
    // module of one epoch beside the state of another.
    hrapr_io::atomic::write_dir_atomically(&dir.checkpoint(), |ck| {
        save_checkpoint_module(module, &ck.join(checkpoint_name(cfg)))
            .map_err(|e| as_format(ck, e.to_string()))?;
        optim
            .save(ck.join("optim"))
            .map_err(|e| as_format(ck, format!("optimizer state: {e:?}")))?;
        hrapr_io::atomic::write_bytes_atomically(
            &ck.join("state.json"),
            serde_json::to_string_pretty(&state).unwrap_or_default(),
        )
    })?;
    Ok(())
}

pub(crate) fn write_config(path: &Path, cfg: &ModelConfig) -> Result<(), LearnError> {
    let text =
        serde_json::to_string_pretty(cfg).map_err(|e| LearnError::file(path, e.to_string()))?;
    Ok(hrapr_io::atomic::write_bytes_atomically(path, text)?)
}

fn write_history(path: &Path, history: &[EpochRecord]) -> Result<(), LearnError> {
    let mut s = String::from(
        "epoch,loss,loss_position,loss_rotation,sx,sq,val_median_t_m,val_median_r_deg\n",
    );
    for r in history {
        s.push_str(&format!(
            "{},{:.6},{:.6},{:.6},{:.4},{:.4},{:.4},{:.3}\n",
            r.epoch,
            r.loss,
            r.loss_position,
            r.loss_rotation,
            r.sx,
            r.sq,
            r.val_median_t_m,
            r.val_median_r_deg
        ));
    }
    Ok(hrapr_io::atomic::write_bytes_atomically(path, s)?)
}

/// Reads `history.csv` of a model folder.
pub fn read_history(path: &Path) -> Result<Vec<EpochRecord>, LearnError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| LearnError::file(path, format!("cannot read: {e}")))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let v: Vec<f64> = line
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| LearnError::file(path, format!("line {}: {e}", i + 1)))?;
        if v.len() != 8 {
            return Err(LearnError::file(
                path,
                format!("line {}: expected 8 fields, found {}", i + 1, v.len()),
            ));
        }
        out.push(EpochRecord {
            epoch: v[0] as usize,
            loss: v[1],
            loss_position: v[2],
            loss_rotation: v[3],
            sx: v[4],
            sq: v[5],
            val_median_t_m: v[6],
            val_median_r_deg: v[7],
        });
    }
    Ok(out)
}
