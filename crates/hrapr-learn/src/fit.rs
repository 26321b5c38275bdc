//! The epochs of frozen, partial and adapted training: a head (and the backbone's later blocks
//! or their statistics) trained on a [`Cache`] of the fixed part's output.

use std::ops::ControlFlow;
use std::time::Instant;

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::{Device, Tensor};
use hrapr_geometry::Pose;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;

use crate::cache::{flat, Cache};
use crate::data::to_vec;
use crate::efficientnet::EfficientNet;
use crate::history::{median_errors, EpochRecord};
use crate::model::{load_checkpoint_module, ModelConfig, ModelDir};
use crate::posenet::{PoseHead, PoseNet};
use crate::progress::{bar, Progress};
use crate::step::{
    checkpoint_name, end_epoch, epoch_record, head_poses, train_step, weights_of, LossSums,
};
use crate::LearnError;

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

fn head_itself(h: &PoseHead) -> &PoseHead {
    h
}

fn head_of_net(n: &PoseNet) -> &PoseHead {
    &n.head
}
