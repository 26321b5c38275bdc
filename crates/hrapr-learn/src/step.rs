//! One optimisation step apart from the loop that feeds it, and what ends an epoch: its record,
//! the callback, the checkpoint a later run resumes from.

use std::ops::ControlFlow;
use std::path::Path;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::Tensor;
use hrapr_geometry::Pose;
use serde::{Deserialize, Serialize};

use crate::data::{targets, PoseNormalizer};
use crate::history::EpochRecord;
use crate::loss::pose_loss;
use crate::model::{save_checkpoint_module, ModelConfig, ModelDir, TrainMode};
use crate::posenet::PoseHead;
use crate::LearnError;

#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct CheckpointState {
    pub(crate) config: ModelConfig,
    pub(crate) history: Vec<EpochRecord>,
}

pub(crate) fn checkpoint_name(cfg: &ModelConfig) -> &'static str {
    if cfg.mode == TrainMode::Frozen {
        "head.bpk"
    } else {
        "posenet.bpk"
    }
}

pub(crate) fn weights_of(head: &PoseHead, learn: bool) -> (Tensor<1>, Tensor<1>) {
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
pub(crate) struct LossSums {
    total: f64,
    position: f64,
    rotation: f64,
    batches: usize,
}

/// One optimisation step, apart from the loop that feeds it: the learnable-weight loss of
/// `out` against `poses`, its gradient, and Adam's update of `module` (whose forward pass gave
/// `out`); the losses are added to `sums`.
pub(crate) fn train_step<M: Module>(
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

pub(crate) fn epoch_record(
    epoch: usize,
    head: &PoseHead,
    sums: &LossSums,
    vt: f64,
    vr: f64,
) -> EpochRecord {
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
pub(crate) fn end_epoch<M: Module>(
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

pub(crate) fn checkpoint<M: Module>(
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
