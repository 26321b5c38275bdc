//! Test-time pose refinement. [`Refiner`] is what the hierarchical schedule drives; it does not
//! know how a refiner works. [`FieldRefiner`] is NeFeS's pose mode: render the feature field at
//! the current pose, compare with G's map of the query by a per-channel spatial cosine, and take
//! an Adam step on a twist `(r, τ)` with separate rates for rotation and translation.

use burn::tensor::{Device, Tensor, TensorData};
use hrapr_geometry::Pose;
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::dense::DenseExtractor;
use crate::field::FeatureField;
use crate::frozen::{FrozenField, GaussNewton};
use crate::render::{directions_tensor, render_view, RenderConfig};
use crate::twist::{apply_twist, pose_tensors, so3_exp};
use crate::RefineError;
use hrapr_geometry::Intrinsics;

/// A query to refine.
#[derive(Debug, Clone)]
pub struct Query<'a> {
    /// Its image.
    pub image: &'a RgbImage,
    /// The APR's pose.
    pub initial: Pose,
}

/// What one refinement produced.
#[derive(Debug, Clone)]
pub struct Refined {
    /// Pose after every step: `poses[0]` is the initial pose, `poses[k]` the pose after k steps.
    pub poses: Vec<Pose>,
    /// Loss at each of `poses`.
    pub losses: Vec<f64>,
}

impl Refined {
    /// The pose after `n` steps (the last one when the refiner stopped earlier); with `verify`,
    /// the initial pose when the loss got worse (NeFeS keeps the APR's pose then, indoors).
    pub fn pose_after(&self, n: usize, verify: bool) -> Pose {
        let n = n.min(self.poses.len() - 1);
        if verify && self.losses[n] > self.losses[0] {
            self.poses[0]
        } else {
            self.poses[n]
        }
    }

    /// Steps actually taken.
    pub fn steps(&self) -> usize {
        self.poses.len() - 1
    }
}

/// A test-time pose refiner.
pub trait Refiner {
    /// A short name for logs and reports.
    fn name(&self) -> String;
    /// Refines `query` for `steps` steps (fewer when it stops early, e.g. once converged:
    /// [`Refined::steps`] says how many). A refiner that cannot start from the query's pose
    /// says so with [`RefineError::OutsideBounds`] (the caller may keep the pose).
    fn refine(&self, query: &Query<'_>, steps: usize) -> Result<Refined, RefineError> {
        self.refine_until(query, steps, &|_: &[Pose], _: &[f64]| false)
    }

    /// [`Refiner::refine`] that also stops once `stop(poses, losses)` holds after a step (both
    /// slices cover the initial pose and every step so far, `losses[k]` the loss at `poses[k]`):
    /// what the escalating schedule uses to end a query at its short budget.
    fn refine_until(
        &self,
        query: &Query<'_>,
        steps: usize,
        stop: &dyn Fn(&[Pose], &[f64]) -> bool,
    ) -> Result<Refined, RefineError>;
}

/// Adam rates and options of the pose mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseModeConfig {
    /// Learning rate of the axis-angle (0.0087 indoors, 0.01 outdoors in NeFeS).
    pub lr_rotation: f64,
    /// Learning rate of the translation (0.01 indoors, 0.1 outdoors).
    pub lr_translation: f64,
    /// Adam β₁.
    pub beta1: f64,
    /// Adam β₂.
    pub beta2: f64,
    /// Coarse-to-fine: Gaussian blur (render-grid pixels) of both maps at step 1, falling
    /// linearly to 0 at step `blur_steps + 1`; 0 = off (NeFeS). Widens the loss's basin for
    /// poses far from the truth.
    #[serde(default)]
    pub blur_sigma: f64,
    /// Steps over which the blur falls to 0.
    #[serde(default)]
    pub blur_steps: usize,
    /// How a step is taken (Adam as NeFeS, or Levenberg–Marquardt).
    #[serde(default)]
    pub optimizer: PoseOptimizer,
    /// Stop early once the pose has moved less than [`Self::stop_translation`] and
    /// [`Self::stop_rotation`] over this many steps (after the blur has faded); 0 = never.
    /// Converged queries, and stalled ones, then stop spending steps.
    #[serde(default)]
    pub stop_patience: usize,
    /// Translation under which the pose counts as still (m).
    #[serde(default)]
    pub stop_translation: f64,
    /// Rotation under which the pose counts as still (degrees).
    #[serde(default)]
    pub stop_rotation: f64,
}

/// The optimiser of the pose mode.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PoseOptimizer {
    /// Adam on the twist with [`PoseModeConfig`]'s two rates (NeFeS).
    #[default]
    Adam,
    /// Levenberg–Marquardt on the loss written as least squares
    /// ([`crate::frozen::GaussNewton`]): each step solves `(H + λ diag H) δ = −g`, clips δ to
    /// the largest rotation / translation, and keeps the candidate only when the loss fell
    /// (λ ÷ 3), else stays and raises λ (× 4). One rendering with Jacobian per step, as Adam.
    LevenbergMarquardt {
        /// Largest rotation of one step (rad).
        max_rotation: f64,
        /// Largest translation of one step (m).
        max_translation: f64,
    },
}

impl PoseOptimizer {
    /// Levenberg–Marquardt's default step clip (rad): wide enough for the synthetic room's
    /// APR errors, small enough to stay in the blurred basin (docs/results.md).
    pub const LM_MAX_ROTATION: f64 = 0.1;
    /// Levenberg–Marquardt's default step clip (m).
    pub const LM_MAX_TRANSLATION: f64 = 0.25;
}

impl Default for PoseModeConfig {
    /// NeFeS's indoor preset ([`PoseModeConfig::indoor`]).
    fn default() -> Self {
        Self::indoor()
    }
}

impl PoseModeConfig {
    /// Default translation under which a pose counts as still, when the early stop is on (m).
    pub const STOP_TRANSLATION: f64 = 0.005;
    /// Default rotation under which a pose counts as still (°).
    pub const STOP_ROTATION: f64 = 0.1;

    /// Checks what the types leave open: positive rates, a blur that has both a width and a
    /// duration (or neither), non-negative stillness thresholds, a positive step clip.
    pub fn validate(&self) -> Result<(), RefineError> {
        let bad = |m: &str| Err(RefineError::Input(m.into()));
        if !(self.lr_rotation > 0.0 && self.lr_translation > 0.0) {
            return bad("the pose's rotation and translation rates must be positive");
        }
        if !(self.blur_sigma >= 0.0 && self.blur_sigma.is_finite()) {
            return bad("the blur's width must be a finite number of pixels ≥ 0");
        }
        if (self.blur_sigma > 0.0) != (self.blur_steps > 0) {
            return bad("a blur needs both a width and the steps it fades over (or neither)");
        }
        if !(self.stop_translation >= 0.0 && self.stop_rotation >= 0.0) {
            return bad("the early stop's translation and rotation must be ≥ 0");
        }
        if let PoseOptimizer::LevenbergMarquardt {
            max_rotation,
            max_translation,
        } = self.optimizer
        {
            if !(max_rotation > 0.0 && max_translation > 0.0) {
                return bad("Levenberg–Marquardt's largest rotation and translation of a step must be positive");
            }
        }
        Ok(())
    }

    /// NeFeS's indoor rates.
    pub fn indoor() -> Self {
        PoseModeConfig {
            lr_rotation: 0.0087,
            lr_translation: 0.01,
            beta1: 0.9,
            beta2: 0.999,
            blur_sigma: 0.0,
            blur_steps: 0,
            optimizer: PoseOptimizer::Adam,
            stop_patience: 0,
            // Inert until a patience is set; then the thresholds a patience means by default.
            stop_translation: Self::STOP_TRANSLATION,
            stop_rotation: Self::STOP_ROTATION,
        }
    }
    /// NeFeS's outdoor rates.
    pub fn outdoor() -> Self {
        PoseModeConfig {
            lr_rotation: 0.01,
            lr_translation: 0.1,
            ..Self::indoor()
        }
    }

    /// Whether a trajectory (`poses[0]` initial, one pose per step since) has come to rest.
    ///
    /// ```
    /// use hrapr_geometry::Pose;
    /// let mut c = hrapr_refine::refine::PoseModeConfig::indoor();
    /// (c.stop_patience, c.stop_translation, c.stop_rotation) = (2, 0.01, 0.5);
    /// let at = |x: f64| Pose::from_centre_wxyz([x, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]).unwrap();
    /// assert!(!c.is_still(&[at(0.0), at(0.5), at(0.505)])); // moved 0.5 m within 2 steps
    /// assert!(c.is_still(&[at(0.0), at(0.5), at(0.505), at(0.507)]));
    /// ```
    pub fn is_still(&self, poses: &[Pose]) -> bool {
        let k = poses.len().saturating_sub(1);
        if self.stop_patience == 0 || k < self.stop_patience || k <= self.blur_steps {
            return false;
        }
        let (a, b) = (&poses[k - self.stop_patience], &poses[k]);
        hrapr_geometry::translation_error_m(a, b) < self.stop_translation
            && hrapr_geometry::rotation_error_deg(a, b) < self.stop_rotation
    }

    /// The blur at step `step` (from 1): depends on the step only, so a short run is the
    /// start of a long one.
    ///
    /// ```
    /// let mut c = hrapr_refine::refine::PoseModeConfig::indoor();
    /// (c.blur_sigma, c.blur_steps) = (2.0, 4);
    /// assert_eq!([c.blur_at(1), c.blur_at(3), c.blur_at(5)], [2.0, 1.0, 0.0]);
    /// ```
    pub fn blur_at(&self, step: usize) -> f64 {
        if self.blur_steps == 0 || step > self.blur_steps {
            return 0.0;
        }
        self.blur_sigma * (1.0 - (step - 1) as f64 / self.blur_steps as f64)
    }
}

/// `1 − mean_c cos(F̂_c, F_c)` with each channel's whole map flattened (NeFeS's feature loss).
/// `rendered`, `target`: `[H·W, D]`.
pub fn feature_cosine_loss(rendered: Tensor<2>, target: Tensor<2>) -> Tensor<1> {
    let dot = (rendered.clone() * target.clone()).sum_dim(0); // [1, D]
    let na = rendered.powi_scalar(2).sum_dim(0).sqrt();
    let nb = target.powi_scalar(2).sum_dim(0).sqrt();
    let cos = dot / (na * nb).clamp_min(1e-8);
    cos.mean().neg().add_scalar(1.0)
}

/// NeFeS's pose mode over a [`FeatureField`].
///
/// Steps use [`FrozenField`]'s hand-written loss and gradient;
/// [`FieldRefiner::loss_and_gradient_autodiff`] computes the same through burn's autodiff (the
/// reference the tests compare against, ~10× slower).
#[derive(Debug)]
pub struct FieldRefiner {
    field: FeatureField,
    frozen: FrozenField,
    g: DenseExtractor,
    render: RenderConfig,
    dirs: Tensor<2>,
    config: PoseModeConfig,
    device: Device,
}

impl FieldRefiner {
    /// A refiner; `device` must have autodiff (`Device::flex().autodiff()`), the field must be on it.
    pub fn new(
        field: FeatureField,
        g: DenseExtractor,
        intrinsics: &Intrinsics,
        render: RenderConfig,
        config: PoseModeConfig,
        device: &Device,
    ) -> Self {
        let dirs = directions_tensor(intrinsics, &render, device);
        let frozen = FrozenField::new(&field, intrinsics, render);
        FieldRefiner {
            field,
            frozen,
            g,
            render,
            dirs,
            config,
            device: device.clone(),
        }
    }

    /// The query's G map, `[H·W, D]` row-major in render-grid order.
    pub fn query_features(&self, image: &RgbImage) -> Vec<f32> {
        self.g
            .features(image, self.render.height, self.render.width)
    }

    /// The loss at a pose and, with `grad`, its gradient with respect to the twist `(r, τ)` at 0.
    pub fn loss_and_gradient(
        &self,
        target: &[f32],
        pose: &Pose,
        grad: bool,
    ) -> (f64, Option<[f64; 6]>) {
        let out = self.frozen.loss_and_gradient(target, pose, grad);
        (out.loss, grad.then_some(out.gradient))
    }

    /// [`Self::loss_and_gradient`] through burn's rendering and autodiff (every sample rendered).
    pub fn loss_and_gradient_autodiff(
        &self,
        target: &[f32],
        pose: &Pose,
        grad: bool,
    ) -> (f64, Option<[f64; 6]>) {
        let n = self.render.height * self.render.width;
        let target = Tensor::<2>::from_data(
            TensorData::new(target.to_vec(), [n, target.len() / n]),
            &self.device,
        );
        let (r0, t0) = pose_tensors(pose, &self.device);
        let r = Tensor::<1>::zeros([3], &self.device);
        let tau = Tensor::<1>::zeros([3], &self.device);
        let (r, tau) = if grad {
            (r.require_grad(), tau.require_grad())
        } else {
            (r, tau)
        };
        let rot = so3_exp(r.clone()).matmul(r0);
        let out = render_view(&self.field, rot, t0 + tau.clone(), &self.dirs, &self.render);
        let loss = feature_cosine_loss(out.features, target);
        let value = loss.clone().into_scalar::<f32>() as f64;
        if !grad {
            return (value, None);
        }
        let grads = loss.backward();
        let gr = r
            .grad(&grads)
            .map(hrapr_learn::data::to_vec)
            .unwrap_or_default();
        let gt = tau
            .grad(&grads)
            .map(hrapr_learn::data::to_vec)
            .unwrap_or_default();
        let mut g = [0.0; 6];
        for k in 0..3 {
            g[k] = gr.get(k).copied().unwrap_or(0.0) as f64;
            g[3 + k] = gt.get(k).copied().unwrap_or(0.0) as f64;
        }
        (value, Some(g))
    }

    /// The render configuration.
    pub fn render_config(&self) -> &RenderConfig {
        &self.render
    }

    /// The frozen field the steps use.
    pub fn frozen(&self) -> &FrozenField {
        &self.frozen
    }
}

impl Refiner for FieldRefiner {
    fn name(&self) -> String {
        format!(
            "feature-field pose mode ({}×{})",
            self.render.height, self.render.width
        )
    }

    fn refine_until(
        &self,
        query: &Query<'_>,
        steps: usize,
        stop: &dyn Fn(&[Pose], &[f64]) -> bool,
    ) -> Result<Refined, RefineError> {
        let centre: [f64; 3] = query.initial.centre.coords.into();
        if !self.frozen.contains(centre) {
            let (lo, hi) = self.frozen.bounds();
            return Err(RefineError::OutsideBounds { centre, lo, hi });
        }
        let target = self.query_features(query.image);
        let expected = self.render.height * self.render.width * self.frozen.feature_dim();
        if target.len() != expected {
            return Err(RefineError::Input(format!(
                "G gives {} values for the {}×{} render grid, the field has {} feature channels \
                 (G and the field come from different trainings)",
                target.len(),
                self.render.height,
                self.render.width,
                self.frozen.feature_dim()
            )));
        }
        match self.config.optimizer {
            PoseOptimizer::Adam => self.refine_adam(query.initial, &target, steps, stop),
            PoseOptimizer::LevenbergMarquardt {
                max_rotation,
                max_translation,
            } => self.refine_lm(
                query.initial,
                &target,
                steps,
                (max_rotation, max_translation),
                stop,
            ),
        }
    }
}

impl FieldRefiner {
    fn refine_adam(
        &self,
        initial: Pose,
        target: &[f32],
        steps: usize,
        stop: &dyn Fn(&[Pose], &[f64]) -> bool,
    ) -> Result<Refined, RefineError> {
        let c = self.config;
        let mut pose = initial;
        let (mut m, mut v) = ([0.0f64; 6], [0.0f64; 6]);
        let mut poses = vec![pose];
        let mut losses = Vec::with_capacity(steps + 1);
        // The twist is re-centred on the current pose every step (the gradient is taken at 0):
        // the same iterates as accumulating r and τ for small steps, without the series' error
        // growing with the total rotation.
        for step in 1..=steps {
            // The loss recorded is the sharp one; the step follows the smoothed one's gradient.
            let (loss, out) = self.frozen.step_terms(target, &pose, c.blur_at(step));
            let g = out.gradient;
            if !loss.is_finite() || g.iter().any(|x| !x.is_finite()) {
                return Err(RefineError::NonFinite { step });
            }
            losses.push(loss);
            // The loss at the current pose is known only now: the caller's stop is asked here.
            if step > 1 && stop(&poses, &losses) {
                return Ok(Refined { poses, losses });
            }
            let mut delta = [0.0; 6];
            for k in 0..6 {
                m[k] = c.beta1 * m[k] + (1.0 - c.beta1) * g[k];
                v[k] = c.beta2 * v[k] + (1.0 - c.beta2) * g[k] * g[k];
                let mh = m[k] / (1.0 - c.beta1.powi(step as i32));
                let vh = v[k] / (1.0 - c.beta2.powi(step as i32));
                let lr = if k < 3 {
                    c.lr_rotation
                } else {
                    c.lr_translation
                };
                delta[k] = -lr * mh / (vh.sqrt() + 1e-8);
            }
            pose = apply_twist(
                &pose,
                [delta[0], delta[1], delta[2]],
                [delta[3], delta[4], delta[5]],
            );
            poses.push(pose);
            if c.is_still(&poses) {
                break;
            }
        }
        let (last, _) = self.loss_and_gradient(target, &pose, false);
        losses.push(last);
        Ok(Refined { poses, losses })
    }

    fn refine_lm(
        &self,
        initial: Pose,
        target: &[f32],
        steps: usize,
        (max_rotation, max_translation): (f64, f64),
        stop: &dyn Fn(&[Pose], &[f64]) -> bool,
    ) -> Result<Refined, RefineError> {
        let frozen = &self.frozen;
        let mut best = initial;
        let mut maps = frozen.render(&best, true);
        let mut lambda = 1e-3;
        let mut poses = vec![best];
        let mut losses = vec![frozen.loss_of(&maps, target, 0.0)];
        for step in 1..=steps {
            let sigma = self.config.blur_at(step);
            let gn = frozen.gauss_newton(&maps, target, sigma);
            let delta = lm_step(&gn, lambda, max_rotation, max_translation);
            if !gn.value.loss.is_finite() || delta.iter().any(|x| !x.is_finite()) {
                return Err(RefineError::NonFinite { step });
            }
            let candidate = apply_twist(
                &best,
                [delta[0], delta[1], delta[2]],
                [delta[3], delta[4], delta[5]],
            );
            let cand_maps = frozen.render(&candidate, true);
            // Compared at this step's blur, where the step was computed.
            if frozen.loss_of(&cand_maps, target, sigma) < gn.value.loss {
                best = candidate;
                maps = cand_maps;
                lambda = (lambda / 3.0).max(1e-7);
            } else {
                lambda = (lambda * 4.0).min(1e7);
            }
            poses.push(best);
            losses.push(frozen.loss_of(&maps, target, 0.0));
            if self.config.is_still(&poses) || stop(&poses, &losses) {
                break;
            }
        }
        Ok(Refined { poses, losses })
    }
}

/// `δ = −(H + λ diag H)⁻¹ g`, scaled down to the largest rotation and translation.
fn lm_step(gn: &GaussNewton, lambda: f64, max_rotation: f64, max_translation: f64) -> [f64; 6] {
    let h = nalgebra::Matrix6::from_fn(|a, b| gn.normal[a][b]);
    let g = nalgebra::Vector6::from_fn(|a, _| gn.value.gradient[a]);
    // A floor on the diagonal keeps directions the map does not see (zero rows) from blowing up.
    let floor = 1e-9 * h.diagonal().max().max(1e-12);
    let mut damped = h;
    for a in 0..6 {
        damped[(a, a)] += lambda * h[(a, a)].max(floor) + floor;
    }
    let delta = match damped.cholesky() {
        Some(ch) => -ch.solve(&g),
        None => return [0.0; 6],
    };
    let rot = delta.fixed_rows::<3>(0).norm();
    let tr = delta.fixed_rows::<3>(3).norm();
    let scale = 1f64
        .min(if rot > max_rotation {
            max_rotation / rot
        } else {
            1.0
        })
        .min(if tr > max_translation {
            max_translation / tr
        } else {
            1.0
        });
    std::array::from_fn(|a| delta[a] * scale)
}
