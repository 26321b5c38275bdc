//! Training MS-Transformer over several scenes with its backbone fixed: the two activation
//! maps of every (augmented) training view are computed once ([`BackboneMaps::of`]), then the
//! projections, transformers, scene classifier and heads train on them ([`MsStep`] is one
//! optimisation step, [`fit`] the epoch loop) with the authors' loss: their learnable-weight
//! pose loss with L2 norms plus the NLL of the true scene, whose heads regress the pose.
//!
//! The authors fine-tune the backbone too (ImageNet B0, 30 epochs); with it fixed, an epoch
//! costs the transformers only, which is what makes training possible on a laptop CPU.

use burn::module::{Module, Param};
use burn::optim::decay::WeightDecayConfig;
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::tensor::{Device, Int, Tensor, TensorData};
use hrapr_geometry::Pose;
use hrapr_io::dataset::DatasetFrame;
use indicatif::ProgressBar;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use super::MsTransformer;
use crate::checkpoint::Resume;
use crate::data::{load_batch, to_vec, ImageTransform};
use crate::efficientnet::EfficientNet;
use crate::loss::hemisphere;
use crate::LearnError;

/// The training schedule; the defaults are the authors' 7Scenes configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MsTrainConfig {
    /// Epochs (30).
    pub epochs: usize,
    /// Batch size (8).
    pub batch_size: usize,
    /// Adam's learning rate (1e-4).
    pub lr: f64,
    /// Adam's weight decay (1e-4).
    pub weight_decay: f64,
    /// The learning rate is multiplied by `lr_gamma` every `lr_step` epochs (10, 0.1).
    pub lr_step: usize,
    /// See `lr_step`.
    pub lr_gamma: f64,
    /// Initial log-variance weight of the position loss (0).
    pub sx: f32,
    /// Initial log-variance weight of the orientation loss (−3).
    pub sq: f32,
    /// Image preprocessing (resize, random crop and colour jitter for the cached views).
    pub transform: ImageTransform,
    /// Augmented views cached per training image (view 0 is the centred crop).
    pub views: usize,
    /// Seed of the augmentations and the batch order.
    pub seed: u64,
}

impl Default for MsTrainConfig {
    fn default() -> Self {
        MsTrainConfig {
            epochs: 30,
            batch_size: 8,
            lr: 1e-4,
            weight_decay: 1e-4,
            lr_step: 10,
            lr_gamma: 0.1,
            sx: 0.0,
            sq: -3.0,
            transform: ImageTransform::default(),
            views: 1,
            seed: 0,
        }
    }
}

impl MsTrainConfig {
    /// The learning rate of `epoch` (from 1) under the step schedule.
    ///
    /// ```
    /// let c = hrapr_learn::mstransformer::train::MsTrainConfig::default();
    /// assert_eq!(c.lr_at(10), 1e-4);
    /// assert!((c.lr_at(11) - 1e-5).abs() < 1e-12);
    /// assert!((c.lr_at(30) - 1e-6).abs() < 1e-12);
    /// ```
    pub fn lr_at(&self, epoch: usize) -> f64 {
        let steps = (epoch.max(1) - 1) / self.lr_step.max(1);
        self.lr * self.lr_gamma.powi(steps as i32)
    }
}

/// The fixed backbone's maps of every training view with its pose and scene: items are
/// (view, frame) with views outermost.
pub struct BackboneMaps {
    r3: Vec<f32>,
    r4: Vec<f32>,
    dims3: [usize; 3],
    dims4: [usize; 3],
    /// Each item's scene index.
    pub scenes: Vec<usize>,
    /// Each item's ground-truth pose.
    pub poses: Vec<Pose>,
}

const MAP_BATCH: usize = 16;

impl BackboneMaps {
    /// Adds what a training run on these maps is computed from to a checkpoint key.
    pub(crate) fn digest_into(&self, key: &mut crate::checkpoint::KeyDigest) {
        key.add(&self.dims3)
            .add(&self.dims4)
            .add(&self.scenes)
            .add(&crate::checkpoint::pose_values(&self.poses))
            .add_f32s(&self.r3)
            .add_f32s(&self.r4);
    }

    /// Runs `backbone` over `views` views of every frame of every scene (`scenes[i]` are the
    /// training frames of scene `i`), in batches of 16; view 0 is the centred crop, the others
    /// are augmented with seeds derived from `seed`, the view and the batch.
    pub fn of(
        backbone: &EfficientNet,
        scenes: &[&[DatasetFrame]],
        cfg: &MsTrainConfig,
        device: &Device,
        pb: &ProgressBar,
    ) -> Result<Self, LearnError> {
        let items: Vec<(usize, &DatasetFrame)> = scenes
            .iter()
            .enumerate()
            .flat_map(|(s, frames)| frames.iter().map(move |f| (s, f)))
            .collect();
        let (mut r3, mut r4) = (Vec::new(), Vec::new());
        let (mut dims3, mut dims4) = ([0; 3], [0; 3]);
        let (mut scene_of, mut poses) = (Vec::new(), Vec::new());
        for view in 0..cfg.views.max(1) {
            for (k, chunk) in items.chunks(MAP_BATCH).enumerate() {
                let refs: Vec<&DatasetFrame> = chunk.iter().map(|(_, f)| *f).collect();
                let seed =
                    (view > 0).then(|| cfg.seed ^ ((view as u64) << 40) ^ ((k * MAP_BATCH) as u64));
                let x = load_batch(&refs, &cfg.transform, seed, device)?;
                let (a, b) = backbone.reductions_3_4(x);
                let [_, c3, h3, w3] = a.dims();
                let [_, c4, h4, w4] = b.dims();
                (dims3, dims4) = ([c3, h3, w3], [c4, h4, w4]);
                r3.extend(to_vec(a));
                r4.extend(to_vec(b));
                scene_of.extend(chunk.iter().map(|(s, _)| *s));
                poses.extend(chunk.iter().map(|(_, f)| f.pose));
                pb.inc(chunk.len() as u64);
            }
        }
        Ok(BackboneMaps {
            r3,
            r4,
            dims3,
            dims4,
            scenes: scene_of,
            poses,
        })
    }

    /// Number of items.
    pub fn len(&self) -> usize {
        self.scenes.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.scenes.is_empty()
    }

    /// The maps of items `idx`, `([B, 40, H/8, W/8], [B, 112, H/16, W/16])`.
    pub fn batch(&self, idx: &[usize], device: &Device) -> (Tensor<4>, Tensor<4>) {
        let gather = |data: &[f32], [c, h, w]: [usize; 3]| {
            let n = c * h * w;
            let v: Vec<f32> = idx
                .iter()
                .flat_map(|&i| data[i * n..(i + 1) * n].iter().copied())
                .collect();
            Tensor::<4>::from_data(TensorData::new(v, [idx.len(), c, h, w]), device)
        };
        (gather(&self.r3, self.dims3), gather(&self.r4, self.dims4))
    }
}

/// The training target of a pose as the authors' labels hold it: the camera centre in metres
/// and the camera-to-world quaternion (w, x, y, z) on the `w ≥ 0` hemisphere.
pub fn pose_target(p: &Pose) -> [f32; 7] {
    let q = p.rotation.quaternion();
    let q = hemisphere([q.w as f32, q.i as f32, q.j as f32, q.k as f32]);
    [
        p.centre[0] as f32,
        p.centre[1] as f32,
        p.centre[2] as f32,
        q[0],
        q[1],
        q[2],
        q[3],
    ]
}

/// The parts of one batch's loss.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MsLoss {
    /// The weighted total that is minimised.
    pub total: f64,
    /// Mean L2 position error (m).
    pub position: f64,
    /// Mean L2 distance of the unit quaternions.
    pub rotation: f64,
    /// NLL of the true scene.
    pub scene: f64,
}

/// What trains: the network and the loss's learnable weights, which the authors' single Adam
/// (with its weight decay) updates together.
#[derive(burn::module::Module, Debug)]
struct Trainable {
    net: MsTransformer,
    sx: Param<Tensor<1>>,
    sq: Param<Tensor<1>>,
}

/// The network with the loss's learnable weights and the optimiser: one [`MsStep::step`] per
/// batch.
pub struct MsStep {
    module: Option<Trainable>,
    optim: ModuleOptimizer,
}

impl MsStep {
    /// Starts from `net` (moved to the autodiff device `ad`) with the configuration's weights.
    pub fn new(net: MsTransformer, cfg: &MsTrainConfig, ad: &Device) -> Self {
        let module = Trainable {
            net: net.fork(ad).train(),
            sx: Param::from_tensor(Tensor::from_floats([cfg.sx], ad)),
            sq: Param::from_tensor(Tensor::from_floats([cfg.sq], ad)),
        };
        MsStep {
            module: Some(module),
            optim: AdamConfig::new()
                .with_weight_decay(Some(WeightDecayConfig::new(cfg.weight_decay as f32)))
                .init(),
        }
    }

    fn module(&self) -> &Trainable {
        self.module
            .as_ref()
            .expect("the module is back after every step")
    }

    /// One step on the maps `(r3, r4)` of a batch with its true `scenes` and `targets`
    /// (`[B, 7]` rows of [`pose_target`]).
    pub fn step(
        &mut self,
        (r3, r4): (Tensor<4>, Tensor<4>),
        scenes: &[usize],
        targets: &[[f32; 7]],
        lr: f64,
    ) -> Result<MsLoss, LearnError> {
        let device = r3.device();
        let b = scenes.len();
        let m = self.module();
        let (out, tape) = m.net.forward_maps_tape(r3, r4, scenes)?;
        let target = Tensor::<2>::from_data(
            TensorData::new(targets.iter().flatten().copied().collect(), [b, 7]),
            &device,
        );
        let l2 = |x: Tensor<2>| x.powi_scalar(2).sum_dim(1).sqrt();
        let lx = l2(out.pose.clone().narrow(1, 0, 3) - target.clone().narrow(1, 0, 3)).mean();
        let q = out.pose.narrow(1, 3, 4);
        let q = q.clone() / l2(q).clamp_min(1e-12);
        let lq = l2(q - target.narrow(1, 3, 4)).mean();
        let idx = Tensor::<2, Int>::from_data(
            TensorData::new(scenes.iter().map(|&s| s as i64).collect(), [b, 1]),
            &device,
        );
        let nll = out.scene_log_probs.gather(1, idx).mean().neg();
        let (sx, sq) = (m.sx.val(), m.sq.val());
        let total = lx.clone() * sx.clone().neg().exp()
            + sx
            + lq.clone() * sq.clone().neg().exp()
            + sq
            + nll.clone();
        let scalar = |t: Tensor<1>| t.into_scalar::<f32>() as f64;
        let loss = MsLoss {
            total: scalar(total.clone()),
            position: scalar(lx),
            rotation: scalar(lq),
            scene: scalar(nll),
        };
        let grads = tape.backward(total.backward(), m, &m.net);
        let module = self
            .module
            .take()
            .expect("the module is back after every step");
        self.module = Some(self.optim.step(lr, module, grads));
        Ok(loss)
    }

    /// The loss weights `(sx, sq)` now.
    pub fn loss_weights(&self) -> (f64, f64) {
        let v = |t: Tensor<1>| t.into_scalar::<f32>() as f64;
        let m = self.module();
        (v(m.sx.val()), v(m.sq.val()))
    }

    /// Resumes from `resume`'s checkpoint when it is this run's: the step with its weights and
    /// optimiser state, and the epochs done.
    fn resumed(self, resume: &Resume) -> Result<(Self, Vec<MsEpoch>), LearnError> {
        let module = self.module.expect("the module is back after every step");
        let (module, optim, history) = resume.load(module, self.optim)?;
        let step = MsStep {
            module: Some(module),
            optim,
        };
        Ok((step, history))
    }

    fn save(&self, resume: &Resume, history: &[MsEpoch]) -> Result<(), LearnError> {
        resume.save(self.module(), &self.optim, history)
    }

    /// The trained network, off the autodiff device.
    pub fn into_net(self) -> MsTransformer {
        self.module().net.valid()
    }
}

/// One epoch's figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MsEpoch {
    /// Epoch number, from 1.
    pub epoch: usize,
    /// Mean total loss.
    pub loss: f64,
    /// Mean position loss (m).
    pub loss_position: f64,
    /// Mean orientation loss.
    pub loss_rotation: f64,
    /// Mean scene NLL.
    pub loss_scene: f64,
    /// `sx` at the end of the epoch.
    pub sx: f64,
    /// `sq` at the end of the epoch.
    pub sq: f64,
}

/// Trains `net` on `maps` for the configured epochs (shuffled per epoch with a seeded order;
/// a last partial batch is kept) and returns it with one record per epoch. With `resume`, a
/// checkpoint is written after every epoch and a run killed midway continues from its last
/// one, to the same result as a run never stopped.
pub fn fit(
    net: MsTransformer,
    maps: &BackboneMaps,
    cfg: &MsTrainConfig,
    device: &Device,
    pb: &ProgressBar,
    resume: Option<&Resume>,
) -> Result<(MsTransformer, Vec<MsEpoch>), LearnError> {
    if maps.is_empty() {
        return Err(LearnError::Run("no training views".into()));
    }
    let ad = device.clone().autodiff();
    let mut step = MsStep::new(net, cfg, &ad);
    let mut history = Vec::new();
    if let Some(r) = resume {
        (step, history) = step.resumed(r)?;
    }
    let targets: Vec<[f32; 7]> = maps.poses.iter().map(pose_target).collect();
    let mut order: Vec<usize> = (0..maps.len()).collect();
    let shuffle = |order: &mut Vec<usize>, epoch: usize| {
        order.shuffle(&mut StdRng::seed_from_u64(cfg.seed ^ (epoch as u64) << 20));
    };
    // Each epoch shuffles the last one's order: replay the epochs done.
    for epoch in 1..=history.len() {
        shuffle(&mut order, epoch);
    }
    pb.inc(history.len() as u64);
    for epoch in history.len() + 1..=cfg.epochs {
        ad.seed(cfg.seed.wrapping_add(1000 + epoch as u64));
        shuffle(&mut order, epoch);
        let (mut sum, mut batches) = (MsLoss::default(), 0usize);
        for idx in order.chunks(cfg.batch_size.max(1)) {
            let scenes: Vec<usize> = idx.iter().map(|&i| maps.scenes[i]).collect();
            let t: Vec<[f32; 7]> = idx.iter().map(|&i| targets[i]).collect();
            let l = step.step(maps.batch(idx, &ad), &scenes, &t, cfg.lr_at(epoch))?;
            sum.total += l.total;
            sum.position += l.position;
            sum.rotation += l.rotation;
            sum.scene += l.scene;
            batches += 1;
        }
        let n = batches.max(1) as f64;
        let (sx, sq) = step.loss_weights();
        history.push(MsEpoch {
            epoch,
            loss: sum.total / n,
            loss_position: sum.position / n,
            loss_rotation: sum.rotation / n,
            loss_scene: sum.scene / n,
            sx,
            sq,
        });
        if let Some(r) = resume {
            step.save(r, &history)?;
        }
        pb.inc(1);
    }
    Ok((step.into_net(), history))
}
