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
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::tensor::Device;
use hrapr_geometry::Pose;
use hrapr_io::dataset::{Dataset, DatasetFrame};
use indicatif::ProgressBar;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;

use crate::cache::Cache;
use crate::data::{load_batch, PoseNormalizer};
use crate::efficientnet::{stage_start, EfficientNet};
use crate::fit::{fit_on_cache, CachedRun};
use crate::history::write_history;
use crate::model::{
    load_checkpoint_module, save_module, write_config, ModelConfig, ModelDir, TrainMode,
};
use crate::posenet::{PoseHead, PoseNet};
use crate::progress::bar;
use crate::step::{end_epoch, epoch_record, train_step, weights_of, CheckpointState, LossSums};
use crate::weights::load_backbone;
use crate::LearnError;

pub use crate::history::{median_errors, read_history, EpochRecord};
pub use crate::progress::Progress;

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
