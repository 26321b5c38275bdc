//! The feature field frozen for refinement: the pose-mode loss and its exact gradient with
//! respect to the twist, computed by hand over contiguous `f32` grids, ray-parallel with rayon.
//!
//! Why by hand: during refinement the field does not change and only six numbers need a
//! gradient, but burn's autodiff records every gather of the trilinear interpolation (3 levels ×
//! 8 corners of `[M, C]`) and replays it backwards — 0.32 s a step at 30×40×48 on two cores.
//! Here each ray is rendered once, front to back, carrying the Jacobian of its composited
//! feature with respect to the twist along (forward-mode through the volume-rendering sums), so
//! nothing is stored per sample; the loss's gradient is then a reduction over rays. The
//! computation is the same function as [`crate::render::render_view`] +
//! [`crate::refine::feature_cosine_loss`] (same sampling, clamping, softplus density and box
//! mask); a test checks value and gradient against burn's autodiff and finite differences.
//!
//! Derivation, for one ray with samples k (depth z_k, spacing δ_k, density σ_k, feature f_k):
//! s_k = σ_k δ_k, S_k = Σ_{j≤k} s_j, weights w_k = e^{−S_{k−1}} − e^{−S_k}, F = Σ_k w_k f_k.
//! With P_k = Σ_{j≤k} w_j f_j, ∂F/∂s_k = e^{−S_k} f_k − (F − P_k), so
//! ∂F/∂p_k = w_k ∂f_k/∂p + (e^{−S_k} f_k + P_k − F) ⊗ ∂s_k/∂p — every term but F is known when
//! sample k is reached, and F's term sums to F ⊗ Σ_k ∂s_k/∂p at the end. A point is
//! p_k = t + z_k·exp(r)·R₀·d, so ∂F/∂τ = Σ_k ∂F/∂p_k and ∂F/∂r = d_w × Σ_k z_k ∂F/∂p_k
//! (per channel) with d_w the ray's world direction.

// The maths index several parallel arrays (channel c of F, t, J, …) with one loop variable.
#![allow(clippy::needless_range_loop)]

use hrapr_geometry::{Intrinsics, Pose};
use rayon::prelude::*;

use crate::field::{FeatureField, GridShape, BACKGROUND_RES, BACKGROUND_SHAPE};
use crate::render::{grid_directions, RenderConfig};

/// Below this transmittance the rest of a ray is skipped: what follows contributes less than
/// this fraction of a feature to the pixel (and to its gradient).
pub const DEFAULT_CUTOFF: f32 = 1e-4;

/// A [`FeatureField`]'s grids copied out of burn, with the render grid of a refinement.
#[derive(Debug, Clone)]
pub struct FrozenField {
    levels: Vec<Vec<f32>>,
    /// The background's `[8³, 3 + D]` direction grid, if the field has one.
    background: Option<Vec<f32>>,
    shapes: Vec<GridShape>,
    channels: usize,
    lo: [f32; 3],
    hi: [f32; 3],
    render: RenderConfig,
    dirs: Vec<[f32; 3]>,
    cutoff: f32,
}

/// The loss at a pose and its gradient with respect to the twist `(r, τ)` at zero.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossGradient {
    /// `1 − mean_c cos(F̂_c, F_c)`.
    pub loss: f64,
    /// `∂loss/∂(r, τ)`: rotation first (axis-angle, left-multiplied), then translation.
    pub gradient: [f64; 6],
}

/// Each ray's composited feature and its Jacobian with respect to the twist.
#[derive(Debug, Clone, PartialEq)]
pub struct RayFeatures {
    /// `[H·W, D]` row-major, rays in [`grid_directions`] order.
    pub features: Vec<f32>,
    /// `[H·W, D, 6]`: ∂F_ic/∂(r, τ); empty when rendered without gradient.
    pub jacobian: Vec<f32>,
}

/// Scratch of one ray: the sample's raw channels and their spatial derivatives, and the
/// running sums of the forward-mode Jacobian.
struct RayScratch {
    raw: Vec<f32>,
    /// `[3][C]`: ∂raw/∂x, ∂raw/∂y, ∂raw/∂z.
    jac: Vec<f32>,
    /// F (running prefix P), `[D]`.
    acc: Vec<f32>,
    /// This sample's `e^{−S_k} f_k + P_k`, `[D]`.
    h: Vec<f32>,
    /// Σ_k ∂F/∂p_k without F's term and Σ_k z_k (…), `[3][D]` each.
    a: Vec<f32>,
    za: Vec<f32>,
    /// The background's features along the ray, `[D]`, and their derivatives along the unit
    /// direction's x, y, z, `[3][D]`.
    bg: Vec<f32>,
    bg_jac: Vec<f32>,
}

impl FrozenField {
    /// Copies `field`'s grids for refinement at `render` with `intrinsics` (of the full image).
    ///
    /// ```
    /// use burn::tensor::Device;
    /// use hrapr_geometry::{Intrinsics, Pose};
    /// use hrapr_refine::{field::{FeatureField, FieldConfig}, frozen::FrozenField, render::RenderConfig};
    /// let cfg = FieldConfig { resolutions: vec![4, 8], feature_dim: 2, bounds_min: [-1.0; 3], bounds_max: [1.0; 3], isotropic: false, background: false };
    /// let field = FeatureField::new(&cfg, &Device::flex());
    /// let k = Intrinsics { width: 80, height: 60, fx: 60.0, fy: 60.0, cx: 40.0, cy: 30.0 };
    /// let render = RenderConfig { height: 6, width: 8, near: 0.1, far: 2.0, samples: 16 };
    /// let frozen = FrozenField::new(&field, &k, render);
    /// let pose = Pose::from_centre_wxyz([0.0, 0.0, -0.5], [1.0, 0.0, 0.0, 0.0]).unwrap();
    /// let target = vec![1.0f32; 6 * 8 * 2];
    /// let out = frozen.loss_and_gradient(&target, &pose, true);
    /// assert!(out.loss.is_finite() && out.gradient.iter().all(|g| g.is_finite()));
    /// ```
    pub fn new(field: &FeatureField, intrinsics: &Intrinsics, render: RenderConfig) -> Self {
        let levels: Vec<Vec<f32>> = field
            .levels
            .iter()
            .map(|l| hrapr_learn::data::to_vec(l.val()))
            .collect();
        let shapes = field.shapes();
        let channels = levels[0].len() / shapes[0].voxels();
        let background = field
            .background
            .as_ref()
            .map(|b| hrapr_learn::data::to_vec(b.val()));
        let (lo, hi) = field.bounds();
        let dirs = grid_directions(intrinsics, render.height, render.width)
            .into_iter()
            .map(|d| d.map(|v| v as f32))
            .collect();
        FrozenField {
            levels,
            background,
            shapes,
            channels,
            lo,
            hi,
            render,
            dirs,
            cutoff: DEFAULT_CUTOFF,
        }
    }

    /// The same with another early-termination threshold (0 renders every sample, as
    /// [`crate::render::render_view`] does).
    pub fn with_cutoff(mut self, cutoff: f32) -> Self {
        self.cutoff = cutoff;
        self
    }

    /// Whether a world point lies in the field's bounding box.
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|a| p[a] >= self.lo[a] as f64 && p[a] <= self.hi[a] as f64)
    }

    /// The bounding box's corners.
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        (self.lo, self.hi)
    }

    /// Feature channels D.
    pub fn feature_dim(&self) -> usize {
        self.channels - 4
    }

    /// The render configuration.
    pub fn render_config(&self) -> &RenderConfig {
        &self.render
    }

    /// The loss against `target` (`[H·W, D]` row-major, rays in [`grid_directions`] order) at
    /// `pose`, and with `grad` its twist gradient (zeros without).
    ///
    /// # Panics
    /// When `target` is not `H·W·D` long ([`crate::refine::FieldRefiner`] checks it first).
    pub fn loss_and_gradient(&self, target: &[f32], pose: &Pose, grad: bool) -> LossGradient {
        self.loss_and_gradient_smoothed(target, pose, grad, 0.0)
    }

    /// The same loss between both maps blurred by a Gaussian of `sigma` render-grid pixels
    /// (0: not blurred). Blurring is linear, so the rendered map's Jacobian is blurred with it:
    /// the gradient stays exact for the smoothed loss, whose basin is wider (coarse-to-fine).
    ///
    /// # Panics
    /// As [`Self::loss_and_gradient`].
    pub fn loss_and_gradient_smoothed(
        &self,
        target: &[f32],
        pose: &Pose,
        grad: bool,
        sigma: f64,
    ) -> LossGradient {
        let d = self.feature_dim();
        let n = self.dirs.len();
        assert_eq!(
            target.len(),
            n * d,
            "target map is not [H·W = {n}, D = {d}]"
        );
        let maps = self.render(pose, grad);
        self.smoothed(&maps, target, grad, sigma)
    }

    /// What a refinement step needs from one rendering: the loss itself (for the record and
    /// the verification) and the smoothed loss's gradient.
    pub(crate) fn step_terms(
        &self,
        target: &[f32],
        pose: &Pose,
        sigma: f64,
    ) -> (f64, LossGradient) {
        let d = self.feature_dim();
        let maps = self.render(pose, true);
        let smoothed = self.smoothed(&maps, target, true, sigma);
        if sigma > 0.0 {
            (cosine_loss(&maps, target, d, false).loss, smoothed)
        } else {
            (smoothed.loss, smoothed)
        }
    }

    /// The loss of `maps` against `target`, both blurred by `sigma` (0: not blurred), its
    /// gradient and its Gauss–Newton matrix with respect to the twist (see [`GaussNewton`]).
    ///
    /// # Panics
    /// When `maps` was rendered without its Jacobian or `target` is not `H·W·D` long.
    pub fn gauss_newton(&self, maps: &RayFeatures, target: &[f32], sigma: f64) -> GaussNewton {
        let d = self.feature_dim();
        assert_eq!(
            target.len(),
            self.dirs.len() * d,
            "target map is not [H·W, D]"
        );
        assert_eq!(
            maps.jacobian.len(),
            target.len() * 6,
            "maps rendered without Jacobian"
        );
        if sigma <= 0.0 {
            return gauss_newton_terms(maps, target, d);
        }
        let (m, t) = self.blurred(maps, target, true, sigma);
        gauss_newton_terms(&m, &t, d)
    }

    /// The loss of already rendered `maps` (blurred by `sigma` with the target).
    pub fn loss_of(&self, maps: &RayFeatures, target: &[f32], sigma: f64) -> f64 {
        self.smoothed(maps, target, false, sigma).loss
    }

    fn smoothed(&self, maps: &RayFeatures, target: &[f32], grad: bool, sigma: f64) -> LossGradient {
        let d = self.feature_dim();
        if sigma <= 0.0 {
            return cosine_loss(maps, target, d, grad);
        }
        let (m, t) = self.blurred(maps, target, grad, sigma);
        cosine_loss(&m, &t, d, grad)
    }

    /// Blurred copies of the rendered map (its Jacobian too with `jacobian`, else left empty:
    /// no copy of the largest array when only the loss is wanted) and of the target.
    fn blurred(
        &self,
        maps: &RayFeatures,
        target: &[f32],
        jacobian: bool,
        sigma: f64,
    ) -> (RayFeatures, Vec<f32>) {
        let (h, w, d) = (self.render.height, self.render.width, self.feature_dim());
        let mut t = target.to_vec();
        gaussian_blur(&mut t, h, w, d, sigma);
        let mut features = maps.features.clone();
        gaussian_blur(&mut features, h, w, d, sigma);
        let mut jac = Vec::new();
        if jacobian {
            jac = maps.jacobian.clone();
            gaussian_blur(&mut jac, h, w, 6 * d, sigma);
        }
        (
            RayFeatures {
                features,
                jacobian: jac,
            },
            t,
        )
    }

    /// Every ray's composited colour at `pose`, `[H·W, 3]` in `[0, 1]` row-major in
    /// [`grid_directions`] order: the field as a renderer of images (DFNet's synthetic views).
    /// The same compositing as [`crate::render::render_view`]'s colour (test); only density and
    /// colour are read, so it costs a fraction of a feature rendering.
    ///
    /// ```
    /// use burn::tensor::Device;
    /// use hrapr_geometry::{Intrinsics, Pose};
    /// use hrapr_refine::{field::{FeatureField, FieldConfig}, frozen::FrozenField, render::RenderConfig};
    /// let cfg = FieldConfig { resolutions: vec![4, 8], feature_dim: 2, bounds_min: [-1.0; 3], bounds_max: [1.0; 3], isotropic: false, background: false };
    /// let field = FeatureField::new(&cfg, &Device::flex());
    /// let k = Intrinsics { width: 80, height: 60, fx: 60.0, fy: 60.0, cx: 40.0, cy: 30.0 };
    /// let render = RenderConfig { height: 6, width: 8, near: 0.1, far: 2.0, samples: 16 };
    /// let frozen = FrozenField::new(&field, &k, render);
    /// let pose = Pose::from_centre_wxyz([0.0, 0.0, -0.5], [1.0, 0.0, 0.0, 0.0]).unwrap();
    /// let rgb = frozen.render_colour(&pose);
    /// assert!(rgb.len() == 6 * 8 * 3 && rgb.iter().all(|v| (0.0..=1.0).contains(v)));
    /// ```
    pub fn render_colour(&self, pose: &Pose) -> Vec<f32> {
        let rot = pose.rotation.to_rotation_matrix();
        let m = rot.matrix();
        let r: [[f32; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)] as f32));
        let o = [
            pose.centre.x as f32,
            pose.centre.y as f32,
            pose.centre.z as f32,
        ];
        let mut out = vec![0f32; self.dirs.len() * 3];
        out.par_chunks_mut(3 * 64)
            .enumerate()
            .for_each(|(ci, chunk)| {
                for (k, px) in chunk.chunks_exact_mut(3).enumerate() {
                    let dc = self.dirs[ci * 64 + k];
                    let dw: [f32; 3] = std::array::from_fn(|a| {
                        r[a][0] * dc[0] + r[a][1] * dc[1] + r[a][2] * dc[2]
                    });
                    px.copy_from_slice(&self.colour_ray(o, dw));
                }
            });
        out
    }

    /// One ray's composited colour (see [`Self::render_colour`]).
    fn colour_ray(&self, o: [f32; 3], dw: [f32; 3]) -> [f32; 3] {
        let cfg = &self.render;
        let k_n = cfg.samples;
        let step = ((cfg.far - cfg.near) / k_n as f64) as f32;
        let len = (dw[0] * dw[0] + dw[1] * dw[1] + dw[2] * dw[2]).sqrt();
        let sigmoid = |x: f32| 1.0 / (1.0 + (-x).exp());
        let mut rgb = [0f32; 3];
        let mut big_s = 0f32;
        for k in 0..k_n {
            let trans = (-big_s).exp();
            if trans < self.cutoff {
                break;
            }
            let z = (cfg.near as f32) + (k as f32 + 0.5) * step;
            let p = [o[0] + dw[0] * z, o[1] + dw[1] * z, o[2] + dw[2] * z];
            if !(0..3).all(|a| p[a] >= self.lo[a] && p[a] <= self.hi[a]) {
                continue;
            }
            let raw = self.sample_colour(p);
            let sigma = raw[0].max(0.0) + (-raw[0].abs()).exp().ln_1p();
            let delta = if k + 1 < k_n { step } else { 1e3 } * len;
            let sk = sigma * delta;
            let w = trans - (-(big_s + sk)).exp();
            for c in 0..3 {
                rgb[c] += w * sigmoid(raw[1 + c]);
            }
            big_s += sk;
        }
        if let Some(bg) = self.background_colour(dw) {
            let t_end = (-big_s).exp();
            for c in 0..3 {
                rgb[c] += t_end * sigmoid(bg[c]);
            }
        }
        rgb
    }

    /// Density and colour logits at `p`: [`Self::sample`]'s first four channels.
    fn sample_colour(&self, p: [f32; 3]) -> [f32; 4] {
        let c = self.channels;
        let mut raw = [0f32; 4];
        for (grid, shape) in self.levels.iter().zip(&self.shapes) {
            let mut base = [0usize; 3];
            let mut frac = [0f32; 3];
            for a in 0..3 {
                let n = (shape.0[a] - 1) as f32;
                let g = (p[a] - self.lo[a]) / (self.hi[a] - self.lo[a]) * n;
                let gc = g.clamp(0.0, n - 1e-3);
                let b = gc.floor();
                base[a] = b as usize;
                frac[a] = gc - b;
            }
            for corner in 0..8 {
                let bits = [corner & 1, (corner >> 1) & 1, (corner >> 2) & 1];
                let w: f32 = (0..3)
                    .map(|a| if bits[a] == 1 { frac[a] } else { 1.0 - frac[a] })
                    .product();
                let idx = shape.index([base[0] + bits[0], base[1] + bits[1], base[2] + bits[2]]);
                let v = &grid[idx * c..idx * c + 4];
                for ch in 0..4 {
                    raw[ch] += w * v[ch];
                }
            }
        }
        raw
    }

    /// The background's colour logits along world direction `dw`, if the field has one.
    fn background_colour(&self, dw: [f32; 3]) -> Option<[f32; 3]> {
        let grid = self.background.as_ref()?;
        let cb = self.channels - 4 + 3;
        let len = (dw[0] * dw[0] + dw[1] * dw[1] + dw[2] * dw[2])
            .sqrt()
            .max(1e-12);
        let n = (BACKGROUND_RES - 1) as f32;
        let mut base = [0usize; 3];
        let mut frac = [0f32; 3];
        for a in 0..3 {
            let g = (dw[a] / len + 1.0) / 2.0 * n;
            let gc = g.clamp(0.0, n - 1e-3);
            let b = gc.floor();
            base[a] = b as usize;
            frac[a] = gc - b;
        }
        let mut out = [0f32; 3];
        for corner in 0..8 {
            let bits = [corner & 1, (corner >> 1) & 1, (corner >> 2) & 1];
            let w: f32 = (0..3)
                .map(|a| if bits[a] == 1 { frac[a] } else { 1.0 - frac[a] })
                .product();
            let idx =
                BACKGROUND_SHAPE.index([base[0] + bits[0], base[1] + bits[1], base[2] + bits[2]]);
            for ch in 0..3 {
                out[ch] += w * grid[idx * cb + ch];
            }
        }
        Some(out)
    }

    /// Every ray's composited feature at `pose` and, with `grad`, its Jacobian with respect to
    /// the twist `(r, τ)` at zero.
    pub fn render(&self, pose: &Pose, grad: bool) -> RayFeatures {
        self.render_with(pose, grad, RayKernel::select(self.channels))
    }

    fn render_with(&self, pose: &Pose, grad: bool, kernel: RayKernel) -> RayFeatures {
        let d = self.feature_dim();
        let n = self.dirs.len();
        let rot = pose.rotation.to_rotation_matrix();
        let m = rot.matrix();
        let r: [[f32; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)] as f32));
        let origin = [
            pose.centre.x as f32,
            pose.centre.y as f32,
            pose.centre.z as f32,
        ];
        let mut features = vec![0f32; n * d];
        let mut jacobian = vec![0f32; if grad { n * d * 6 } else { 0 }];
        // Rays in chunks: a task per chunk keeps rayon's overhead small.
        let chunk = 32;
        let jchunk = if grad { chunk * d * 6 } else { 1 };
        let body = |ci: usize, fo: &mut [f32], jo: &mut [f32], scratch: &mut RayScratch| {
            let rays = RayChunk {
                first: ci * chunk,
                end: ((ci + 1) * chunk).min(n),
                origin,
                rotation: r,
                grad,
            };
            kernel.run(self, &rays, scratch, fo, jo);
        };
        if grad {
            features
                .par_chunks_mut(chunk * d)
                .zip(jacobian.par_chunks_mut(jchunk))
                .enumerate()
                .for_each_init(
                    || self.scratch(),
                    |scratch, (ci, (fo, jo))| body(ci, fo, jo, scratch),
                );
        } else {
            features
                .par_chunks_mut(chunk * d)
                .enumerate()
                .for_each_init(
                    || self.scratch(),
                    |scratch, (ci, fo)| body(ci, fo, &mut [], scratch),
                );
        }
        RayFeatures { features, jacobian }
    }

    /// Renders the rays of `rays` into `fo` (features) and `jo` (Jacobians), `C` channels
    /// known at compile time (0: `self.channels`, known at run time).
    #[inline(always)]
    fn rays<const C: usize>(
        &self,
        rays: &RayChunk,
        scratch: &mut RayScratch,
        fo: &mut [f32],
        jo: &mut [f32],
    ) {
        let d = self.feature_dim();
        let r = &rays.rotation;
        for (k, i) in (rays.first..rays.end).enumerate() {
            let dc = self.dirs[i];
            let dw: [f32; 3] =
                std::array::from_fn(|a| r[a][0] * dc[0] + r[a][1] * dc[1] + r[a][2] * dc[2]);
            let j = if rays.grad {
                &mut jo[k * d * 6..(k + 1) * d * 6]
            } else {
                &mut []
            };
            self.ray::<C>(
                rays.origin,
                dw,
                rays.grad,
                scratch,
                &mut fo[k * d..(k + 1) * d],
                j,
            );
        }
    }

    fn scratch(&self) -> RayScratch {
        let c = self.channels;
        let d = c - 4;
        RayScratch {
            raw: vec![0.0; c],
            jac: vec![0.0; 3 * c],
            acc: vec![0.0; d],
            h: vec![0.0; d],
            a: vec![0.0; 3 * d],
            za: vec![0.0; 3 * d],
            bg: vec![0.0; d],
            bg_jac: vec![0.0; 3 * d],
        }
    }

    /// Renders one ray: its feature into `f_out` and, with `grad`, its Jacobian into `j_out`.
    #[inline(always)]
    fn ray<const C: usize>(
        &self,
        o: [f32; 3],
        dw: [f32; 3],
        grad: bool,
        s: &mut RayScratch,
        f_out: &mut [f32],
        j_out: &mut [f32],
    ) {
        let c = if C == 0 { self.channels } else { C };
        let d = c - 4;
        let cfg = &self.render;
        let k_n = cfg.samples;
        let step = ((cfg.far - cfg.near) / k_n as f64) as f32;
        let len = (dw[0] * dw[0] + dw[1] * dw[1] + dw[2] * dw[2]).sqrt();
        s.acc.fill(0.0);
        s.a.fill(0.0);
        s.za.fill(0.0);
        // Σ_k ∂s_k/∂p and Σ_k z_k ∂s_k/∂p (F's term of ∂F/∂p_k, added at the end).
        let mut es = [0f32; 3];
        let mut zes = [0f32; 3];
        let mut big_s = 0f32; // S_{k−1}
        for k in 0..k_n {
            let trans = (-big_s).exp();
            if trans < self.cutoff {
                break;
            }
            let z = (cfg.near as f32) + (k as f32 + 0.5) * step;
            let p = [o[0] + dw[0] * z, o[1] + dw[1] * z, o[2] + dw[2] * z];
            if !(0..3).all(|a| p[a] >= self.lo[a] && p[a] <= self.hi[a]) {
                continue; // density 0 outside the box: no weight, no gradient
            }
            self.sample::<C>(p, grad, &mut s.raw, &mut s.jac);
            let x0 = s.raw[0];
            let sigma = x0.max(0.0) + (-x0.abs()).exp().ln_1p();
            let delta = if k + 1 < k_n { step } else { 1e3 } * len;
            let sk = sigma * delta;
            let after = (-(big_s + sk)).exp(); // e^{−S_k}
            let w = trans - after;
            let f = &s.raw[4..c];
            if grad {
                // ∂s_k/∂p = δ σ'(x0) ∂x0/∂p, σ' the logistic function.
                let ds_scale = delta / (1.0 + (-x0).exp());
                let e = [
                    ds_scale * s.jac[0],
                    ds_scale * s.jac[c],
                    ds_scale * s.jac[2 * c],
                ];
                let (acc, h) = (&mut s.acc[..d], &mut s.h[..d]);
                for ch in 0..d {
                    // P_k includes this sample's w f.
                    let pk = acc[ch] + w * f[ch];
                    h[ch] = after * f[ch] + pk;
                    acc[ch] = pk;
                }
                // Axis by axis, so that the channel loop is contiguous (vectorised).
                for a in 0..3 {
                    let jrow = &s.jac[a * c + 4..a * c + c];
                    let arow = &mut s.a[a * d..(a + 1) * d];
                    let zrow = &mut s.za[a * d..(a + 1) * d];
                    for ch in 0..d {
                        let g = w * jrow[ch] + h[ch] * e[a];
                        arow[ch] += g;
                        zrow[ch] += z * g;
                    }
                }
                for a in 0..3 {
                    es[a] += e[a];
                    zes[a] += z * e[a];
                }
            } else {
                for (acc, f) in s.acc[..d].iter_mut().zip(f) {
                    *acc += w * f;
                }
            }
            big_s += sk;
        }
        // The background: F gains T_end · b(d̂), which enters every sample's density term
        // through F and turns with the ray (∂b/∂r = d̂ × ∇b).
        let t_end = (-big_s).exp();
        let unit = self.background_at(dw, grad, s);
        if unit.is_some() {
            for ch in 0..d {
                s.acc[ch] += t_end * s.bg[ch];
            }
        }
        f_out.copy_from_slice(&s.acc);
        if grad {
            for ch in 0..d {
                let fc = s.acc[ch];
                let mut jt = [0f32; 3];
                let mut jz = [0f32; 3];
                for a in 0..3 {
                    jt[a] = s.a[a * d + ch] - fc * es[a];
                    jz[a] = s.za[a * d + ch] - fc * zes[a];
                }
                // ∂F/∂r = d_w × Σ z ∂F/∂p; ∂F/∂τ = Σ ∂F/∂p.
                let j = &mut j_out[ch * 6..(ch + 1) * 6];
                j[0] = dw[1] * jz[2] - dw[2] * jz[1];
                j[1] = dw[2] * jz[0] - dw[0] * jz[2];
                j[2] = dw[0] * jz[1] - dw[1] * jz[0];
                if let Some(u) = unit {
                    let g = [s.bg_jac[ch], s.bg_jac[d + ch], s.bg_jac[2 * d + ch]];
                    j[0] += t_end * (u[1] * g[2] - u[2] * g[1]);
                    j[1] += t_end * (u[2] * g[0] - u[0] * g[2]);
                    j[2] += t_end * (u[0] * g[1] - u[1] * g[0]);
                }
                j[3..6].copy_from_slice(&jt);
            }
        }
    }

    /// The background's features along world direction `dw` into `s.bg` and, with `grad`,
    /// their derivatives along the unit direction into `s.bg_jac` (clamped coordinates get
    /// none, as in [`crate::field::trilinear`]); the unit direction, or `None` without a
    /// background.
    #[inline(always)]
    fn background_at(&self, dw: [f32; 3], grad: bool, s: &mut RayScratch) -> Option<[f32; 3]> {
        let grid = self.background.as_ref()?;
        let d = self.channels - 4;
        let cb = d + 3;
        let len = (dw[0] * dw[0] + dw[1] * dw[1] + dw[2] * dw[2])
            .sqrt()
            .max(1e-12);
        let u = dw.map(|x| x / len);
        let n = (BACKGROUND_RES - 1) as f32;
        let mut base = [0usize; 3];
        let mut frac = [0f32; 3];
        let mut scale = [0f32; 3];
        for a in 0..3 {
            let g = (u[a] + 1.0) / 2.0 * n;
            let gc = g.clamp(0.0, n - 1e-3);
            scale[a] = if g == gc { n / 2.0 } else { 0.0 };
            let b = gc.floor();
            base[a] = b as usize;
            frac[a] = gc - b;
        }
        s.bg.fill(0.0);
        s.bg_jac.fill(0.0);
        for corner in 0..8 {
            let bits = [corner & 1, (corner >> 1) & 1, (corner >> 2) & 1];
            let wt: [f32; 3] =
                std::array::from_fn(|a| if bits[a] == 1 { frac[a] } else { 1.0 - frac[a] });
            let idx =
                BACKGROUND_SHAPE.index([base[0] + bits[0], base[1] + bits[1], base[2] + bits[2]]);
            let v = &grid[idx * cb + 3..(idx + 1) * cb];
            let w = wt[0] * wt[1] * wt[2];
            for ch in 0..d {
                s.bg[ch] += w * v[ch];
            }
            if grad {
                let sg: [f32; 3] =
                    std::array::from_fn(|a| if bits[a] == 1 { 1.0 } else { -1.0 } * scale[a]);
                let gw = [
                    sg[0] * wt[1] * wt[2],
                    wt[0] * sg[1] * wt[2],
                    wt[0] * wt[1] * sg[2],
                ];
                for a in 0..3 {
                    for ch in 0..d {
                        s.bg_jac[a * d + ch] += gw[a] * v[ch];
                    }
                }
            }
        }
        Some(u)
    }

    /// Raw channels at `p` (sum over levels of trilinear interpolation) and, with `grad`, their
    /// derivatives along x, y, z. Matches [`crate::field::trilinear`]: voxel coordinates are
    /// clamped into `[0, R − 1 − 10⁻³]` (no derivative where clamped).
    #[inline(always)]
    fn sample<const C: usize>(&self, p: [f32; 3], grad: bool, raw: &mut [f32], jac: &mut [f32]) {
        let c = if C == 0 { self.channels } else { C };
        let (raw, jac) = (&mut raw[..c], &mut jac[..3 * c]);
        raw.fill(0.0);
        if grad {
            jac.fill(0.0);
        }
        for (grid, shape) in self.levels.iter().zip(&self.shapes) {
            let mut base = [0usize; 3];
            let mut frac = [0f32; 3];
            let mut scale = [0f32; 3];
            for a in 0..3 {
                let n = (shape.0[a] - 1) as f32;
                let s = n / (self.hi[a] - self.lo[a]);
                let g = (p[a] - self.lo[a]) / (self.hi[a] - self.lo[a]) * n;
                let gc = g.clamp(0.0, n - 1e-3);
                scale[a] = if g == gc { s } else { 0.0 };
                let b = gc.floor();
                base[a] = b as usize;
                frac[a] = gc - b;
            }
            for corner in 0..8 {
                let dx = corner & 1;
                let dy = (corner >> 1) & 1;
                let dz = (corner >> 2) & 1;
                let wx = if dx == 1 { frac[0] } else { 1.0 - frac[0] };
                let wy = if dy == 1 { frac[1] } else { 1.0 - frac[1] };
                let wz = if dz == 1 { frac[2] } else { 1.0 - frac[2] };
                let idx = shape.index([base[0] + dx, base[1] + dy, base[2] + dz]);
                let v = &grid[idx * c..][..c];
                let w = wx * wy * wz;
                for ch in 0..c {
                    raw[ch] += w * v[ch];
                }
                if grad {
                    let sx = if dx == 1 { 1.0 } else { -1.0 } * scale[0];
                    let sy = if dy == 1 { 1.0 } else { -1.0 } * scale[1];
                    let sz = if dz == 1 { 1.0 } else { -1.0 } * scale[2];
                    let (gx, gy, gz) = (sx * wy * wz, wx * sy * wz, wx * wy * sz);
                    let (jx, rest) = jac.split_at_mut(c);
                    let (jy, jz) = rest.split_at_mut(c);
                    for ch in 0..c {
                        jx[ch] += gx * v[ch];
                        jy[ch] += gy * v[ch];
                        jz[ch] += gz * v[ch];
                    }
                }
            }
        }
    }
}

/// The rays of one rayon task.
struct RayChunk {
    first: usize,
    end: usize,
    origin: [f32; 3],
    rotation: [[f32; 3]; 3],
    grad: bool,
}

/// The ray loop compiled for the field's channel count and the CPU: the fields of
/// [`FieldConfig::feature_dim`](crate::field::FieldConfig) 16 (20 raw channels, the default) get
/// a loop whose length the compiler knows, and AVX2 + FMA where the CPU has them (detected
/// once per rendering), which lets it keep a sample's channels in vector registers.
#[derive(Debug, Clone, Copy)]
enum RayKernel {
    /// Any channel count, the target's baseline instructions.
    Generic,
    /// 20 channels, baseline instructions.
    C20,
    /// 20 channels, AVX2 + FMA.
    #[cfg(target_arch = "x86_64")]
    C20Avx2,
}

impl RayKernel {
    fn select(channels: usize) -> Self {
        if channels != 20 {
            return RayKernel::Generic;
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return RayKernel::C20Avx2;
        }
        RayKernel::C20
    }

    fn run(
        self,
        field: &FrozenField,
        rays: &RayChunk,
        scratch: &mut RayScratch,
        fo: &mut [f32],
        jo: &mut [f32],
    ) {
        match self {
            RayKernel::Generic => field.rays::<0>(rays, scratch, fo, jo),
            RayKernel::C20 => field.rays::<20>(rays, scratch, fo, jo),
            // SAFETY: selected only where the CPU has AVX2 and FMA.
            #[cfg(target_arch = "x86_64")]
            RayKernel::C20Avx2 => unsafe { rays_avx2_c20(field, rays, scratch, fo, jo) },
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn rays_avx2_c20(
    field: &FrozenField,
    rays: &RayChunk,
    scratch: &mut RayScratch,
    fo: &mut [f32],
    jo: &mut [f32],
) {
    field.rays::<20>(rays, scratch, fo, jo)
}

/// The loss and gradient of a rendered map against `target`:
/// `∂L/∂ξ = −(1/D) Σ_c [Σ_i t_ic J_ic / (|F_c||t_c|) − cos_c Σ_i F_ic J_ic / |F_c|²]`.
fn cosine_loss(maps: &RayFeatures, target: &[f32], d: usize, grad: bool) -> LossGradient {
    let n = target.len() / d;
    // Per channel: Σ F t, Σ F², Σ t², Σ t J, Σ F J (f64: sums over all rays).
    let mut dot = vec![0f64; d];
    let mut ff = vec![0f64; d];
    let mut tt = vec![0f64; d];
    let mut tj = vec![[0f64; 6]; d];
    let mut fj = vec![[0f64; 6]; d];
    for i in 0..n {
        for c in 0..d {
            let (f, t) = (maps.features[i * d + c] as f64, target[i * d + c] as f64);
            dot[c] += f * t;
            ff[c] += f * f;
            tt[c] += t * t;
            if grad {
                let j = &maps.jacobian[(i * d + c) * 6..(i * d + c + 1) * 6];
                for q in 0..6 {
                    tj[c][q] += t * j[q] as f64;
                    fj[c][q] += f * j[q] as f64;
                }
            }
        }
    }
    let mut cos_sum = 0.0;
    let mut gradient = [0.0; 6];
    for c in 0..d {
        let (nf, nt) = (ff[c].sqrt(), tt[c].sqrt());
        let denom = (nf * nt).max(1e-8);
        let cos = dot[c] / denom;
        cos_sum += cos;
        if grad && nf * nt > 1e-8 {
            for q in 0..6 {
                gradient[q] -= (tj[c][q] / denom - cos * fj[c][q] / (nf * nf)) / d as f64;
            }
        }
    }
    LossGradient {
        loss: 1.0 - cos_sum / d as f64,
        gradient,
    }
}

/// The loss written as least squares, for Gauss–Newton / Levenberg–Marquardt steps.
///
/// With unit vectors f̂_c = F_c/|F_c| and t̂_c, `1 − cos_c = |f̂_c − t̂_c|²/2`, so the loss is
/// `(1/2D) Σ_c |r_c|²` with residuals `r_c = f̂_c − t̂_c`, whose Jacobian is
/// `(I − f̂f̂ᵀ) J_c / |F_c|`. Then `JᵀJ = (J_cᵀJ_c − q qᵀ/|F_c|²)/|F_c|²` with `q = J_cᵀF_c`,
/// and `Jᵀr` is the loss's gradient.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaussNewton {
    /// The loss and its gradient `(1/D) Σ_c J_rᵀ r_c`.
    pub value: LossGradient,
    /// `(1/D) Σ_c J_rᵀ J_r`, rotation first.
    pub normal: [[f64; 6]; 6],
}

fn gauss_newton_terms(maps: &RayFeatures, target: &[f32], d: usize) -> GaussNewton {
    let n = target.len() / d;
    let value = cosine_loss(maps, target, d, true);
    // Per channel Σ_i J_icᵀ J_ic (upper triangle), Σ_i J_ic F_ic and |F_c|².
    let mut jj = vec![[0f64; 21]; d];
    let mut q = vec![[0f64; 6]; d];
    let mut ff = vec![0f64; d];
    for i in 0..n {
        for c in 0..d {
            let f = maps.features[i * d + c] as f64;
            let j = &maps.jacobian[(i * d + c) * 6..(i * d + c + 1) * 6];
            ff[c] += f * f;
            let mut u = 0;
            for a in 0..6 {
                let ja = j[a] as f64;
                q[c][a] += ja * f;
                for b in a..6 {
                    jj[c][u] += ja * j[b] as f64;
                    u += 1;
                }
            }
        }
    }
    let mut normal = [[0f64; 6]; 6];
    for c in 0..d {
        if ff[c] <= 1e-16 {
            continue;
        }
        let mut u = 0;
        for a in 0..6 {
            for b in a..6 {
                let v = (jj[c][u] - q[c][a] * q[c][b] / ff[c]) / ff[c] / d as f64;
                normal[a][b] += v;
                if a != b {
                    normal[b][a] += v;
                }
                u += 1;
            }
        }
    }
    GaussNewton { value, normal }
}

/// Blurs an `h × w` map of `channels` interleaved values per pixel with a Gaussian of `sigma`
/// pixels (separable, truncated at 3σ, weights renormalised at the borders).
///
/// ```
/// let mut m = vec![0f32; 9 * 9];
/// m[40] = 1.0; // the centre pixel spreads symmetrically, falling off with distance
/// hrapr_refine::frozen::gaussian_blur(&mut m, 9, 9, 1, 1.0);
/// assert!(m[40] > m[41] && m[41] > m[42] && m[41] == m[39] && m[31] == m[41]);
/// let mut flat = vec![0.5f32; 9 * 9]; // a constant map stays constant, borders included
/// hrapr_refine::frozen::gaussian_blur(&mut flat, 9, 9, 1, 1.0);
/// assert!(flat.iter().all(|v| (v - 0.5).abs() < 1e-6));
/// ```
pub fn gaussian_blur(map: &mut [f32], h: usize, w: usize, channels: usize, sigma: f64) {
    assert_eq!(map.len(), h * w * channels, "map is not h·w·channels");
    if sigma <= 0.0 {
        return;
    }
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f32> = (-radius..=radius)
        .map(|x| (-(x * x) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let mut tmp = vec![0f32; map.len()];
    // One pass along an axis of `len` pixels `stride` apart.
    let pass = |src: &[f32], dst: &mut [f32], len: usize, lines: usize, along: bool| {
        for line in 0..lines {
            for i in 0..len {
                let (lo, hi) = (
                    (i as isize - radius).max(0),
                    (i as isize + radius).min(len as isize - 1),
                );
                let out = if along {
                    line * len + i
                } else {
                    i * lines + line
                } * channels;
                let dst = &mut dst[out..out + channels];
                dst.fill(0.0);
                let mut wsum = 0f32;
                for j in lo..=hi {
                    let k = kernel[(j - i as isize + radius) as usize];
                    wsum += k;
                    let at = if along {
                        line * len + j as usize
                    } else {
                        j as usize * lines + line
                    } * channels;
                    for (o, v) in dst.iter_mut().zip(&src[at..at + channels]) {
                        *o += k * v;
                    }
                }
                dst.iter_mut().for_each(|o| *o /= wsum);
            }
        }
    };
    pass(map, &mut tmp, w, h, true); // along rows
    pass(&tmp, map, h, w, false); // along columns
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The kernels compiled for 20 channels (baseline and AVX2 + FMA) render what the generic
    /// loop renders, features and Jacobians.
    #[test]
    fn channel_specialised_kernels_equal_the_generic_loop() {
        use crate::field::{FeatureField, FieldConfig};
        let cfg = FieldConfig {
            resolutions: vec![8, 16],
            feature_dim: 16,
            bounds_min: [-2.0, -1.0, -2.0],
            bounds_max: [2.0, 2.0, 2.0],
            isotropic: false,
            background: false,
        };
        let field = FeatureField::from_fn(&cfg, &burn::tensor::Device::flex(), |_, p, out| {
            out[0] = 3.0 * (p[2] - 0.5).cos() - 1.0;
            for (k, v) in out.iter_mut().enumerate().skip(1) {
                *v = (2.0 * p[0] * k as f32 + p[1] - 0.3 * p[2]).sin() / 2.0;
            }
        });
        let k = Intrinsics {
            width: 80,
            height: 60,
            fx: 70.0,
            fy: 70.0,
            cx: 40.0,
            cy: 30.0,
        };
        let render = RenderConfig {
            height: 6,
            width: 8,
            near: 0.1,
            far: 4.0,
            samples: 32,
        };
        let frozen = FrozenField::new(&field, &k, render);
        let pose = Pose::from_centre_wxyz([0.1, 0.4, -1.5], [0.99, 0.05, -0.1, 0.02]).unwrap();
        let generic = frozen.render_with(&pose, true, RayKernel::Generic);
        let scale = generic.jacobian.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(scale > 1e-3, "a flat field tests nothing");
        let mut kernels = vec![RayKernel::C20];
        #[cfg(target_arch = "x86_64")]
        if matches!(RayKernel::select(20), RayKernel::C20Avx2) {
            kernels.push(RayKernel::C20Avx2);
        }
        for kernel in kernels {
            let out = frozen.render_with(&pose, true, kernel);
            for (name, a, b) in [
                ("features", &generic.features, &out.features),
                ("jacobian", &generic.jacobian, &out.jacobian),
            ] {
                let worst = a
                    .iter()
                    .zip(b)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0f32, f32::max);
                assert!(
                    worst <= 1e-5 * scale.max(1.0),
                    "{kernel:?} {name}: off by {worst}"
                );
            }
        }
    }

    /// The blur as one 2-D sum with the 2-D Gaussian weights normalised over the pixels in
    /// the map: what the separable passes must equal.
    fn blur_2d(map: &[f32], h: usize, w: usize, c: usize, sigma: f64) -> Vec<f32> {
        let r = (3.0 * sigma).ceil() as i64;
        let mut out = vec![0f32; map.len()];
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let mut wsum = 0f64;
                let mut acc = vec![0f64; c];
                for j in (y - r).max(0)..=(y + r).min(h as i64 - 1) {
                    for i in (x - r).max(0)..=(x + r).min(w as i64 - 1) {
                        let k = (-(((j - y).pow(2) + (i - x).pow(2)) as f64)
                            / (2.0 * sigma * sigma))
                            .exp();
                        wsum += k;
                        for ch in 0..c {
                            acc[ch] += k * map[((j * w as i64 + i) as usize) * c + ch] as f64;
                        }
                    }
                }
                for ch in 0..c {
                    out[((y * w as i64 + x) as usize) * c + ch] = (acc[ch] / wsum) as f32;
                }
            }
        }
        out
    }

    #[test]
    fn separable_blur_equals_the_2d_sum() {
        let (h, w, c) = (7, 11, 3);
        let map: Vec<f32> = (0..h * w * c)
            .map(|i| ((i * 53 % 97) as f32 / 48.0) - 1.0)
            .collect();
        for sigma in [0.6, 1.5, 4.0] {
            let mut fast = map.clone();
            gaussian_blur(&mut fast, h, w, c, sigma);
            let slow = blur_2d(&map, h, w, c, sigma);
            let worst = fast
                .iter()
                .zip(&slow)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(worst < 1e-5, "σ = {sigma}: off by {worst}");
        }
        // A constant map stays constant (weights renormalised at the borders).
        let mut ones = vec![1f32; h * w * c];
        gaussian_blur(&mut ones, h, w, c, 2.0);
        assert!(ones.iter().all(|v| (v - 1.0).abs() < 1e-6));
    }
}
