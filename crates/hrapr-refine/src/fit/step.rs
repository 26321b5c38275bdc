//! One step of field training: a batch of rays, the loss (L1 colour after the exposure
//! transform, L1 features composited with detached weights, L1 depth), its gradient with
//! respect to every voxel of every level and to the exposure transform, and Adam.
//!
//! Two implementations of the same step. [`GridStep`] computes the gradient by hand on the
//! CPU (the default of `hrapr field train`): each ray is rendered front to back, its outputs'
//! gradients come straight from the L1 losses, and a second pass over the ray's samples turns
//! them into each sample's raw-channel gradient; those are scattered into the grids by tasks
//! that own disjoint voxel ranges (so no two threads add into one voxel, and the sums do not
//! depend on the number of threads), and a fused Adam pass updates the grids. [`BurnStep`]
//! records the same computation with burn's autodiff ([`crate::render::render_rays`] and
//! [`Exposure`]); it runs on other devices and is the reference a test compares against.
//!
//! Density gradient, for one ray with samples k (s_k = σ_k δ_k, S_k = Σ_{j≤k} s_j, weights
//! w_k = e^{−S_{k−1}}(1 − e^{−s_k})): any composite X = Σ_k w_k x_k has
//! ∂X/∂s_k = e^{−S_k} x_k − (X − P_k) with P_k = Σ_{j≤k} w_j x_j. With q_k = g_C·c_k + g_D z_k
//! (the loss's gradients with respect to the ray's colour and depth) and Q = Σ_k w_k q_k,
//! ∂L/∂s_k = e^{−S_k} q_k − (Q − Σ_{j≤k} w_j q_j); features add nothing (their weights are
//! detached, as NeFeS does).

// The maths index several parallel arrays (channel c of F, t, J, …) with one loop variable.
#![allow(clippy::needless_range_loop)]

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;

use super::{Exposure, HISTOGRAM_BINS};
use crate::field::{FeatureField, FieldConfig, GridShape, BACKGROUND_SHAPE};
use crate::render::{render_rays, FeatureWeights};

/// Parameters of the exposure transform: the linear layer's weight `[10, 12]` (burn's
/// `[in, out]` layout) and its bias `[12]`.
const EXPOSURE_PARAMS: usize = HISTOGRAM_BINS * 12 + 12;

/// Adam's moments (burn's defaults and hrapr's ε: β₁ 0.9, β₂ 0.999, ε 1e-8).
const BETA_1: f32 = 0.9;
const BETA_2: f32 = 0.999;
const EPSILON: f32 = 1e-8;

/// Rays per rayon task of the ray pass.
const RAY_CHUNK: usize = 32;
/// Voxel-range tasks per level of the scatter.
const SCATTER_TASKS: usize = 4;

/// The rays of one step and what each should render.
#[derive(Debug, Clone, Default)]
pub struct RayBatch {
    /// `[B, 3]` camera centres.
    pub origins: Vec<f32>,
    /// `[B, 3]` world directions (camera z = 1, scaled).
    pub dirs: Vec<f32>,
    /// `[B, K]` sample depths, increasing along each ray.
    pub z: Vec<f32>,
    /// `[B, 10]` the luma histogram of each ray's image.
    pub histograms: Vec<f32>,
    /// `[B, 3]` target colours.
    pub rgb: Vec<f32>,
    /// `[B, D]` target features.
    pub features: Vec<f32>,
    /// `[B]` target depths (0 where unknown).
    pub depth: Vec<f32>,
}

impl RayBatch {
    /// The number of rays B.
    pub fn rays(&self) -> usize {
        self.depth.len()
    }
}

/// Weights of the loss's terms in one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossWeights {
    /// Of the feature L1 (0 while colour only is trained).
    pub feature: f32,
    /// Of the depth L1; `None` without depth.
    pub depth: Option<f32>,
    /// Whether colours go through the exposure transform.
    pub exposure: bool,
}

/// The batch's loss terms (before the step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchLoss {
    /// Mean squared colour error (after the exposure transform).
    pub mse: f64,
    /// Mean absolute colour error.
    pub rgb_l1: f64,
    /// Mean absolute feature error.
    pub feature_l1: f64,
    /// Mean absolute depth error over rays with a depth (m); NaN without depth.
    pub depth_l1: f64,
}

impl BatchLoss {
    /// The loss that the step minimises.
    pub fn total(&self, w: &LossWeights) -> f64 {
        self.rgb_l1
            + w.feature as f64 * self.feature_l1
            + w.depth.map_or(0.0, |d| d as f64 * self.depth_l1)
    }
}

/// The field-training step by hand on the CPU: the grids, the exposure transform and their
/// Adam moments as contiguous `f32`.
#[derive(Debug, Clone)]
pub struct GridStep {
    /// The levels, then the background's grid when there is one.
    levels: Vec<Vec<f32>>,
    shapes: Vec<GridShape>,
    /// Whether `levels` ends with the background's grid.
    background: bool,
    channels: usize,
    lo: [f32; 3],
    hi: [f32; 3],
    exposure: Vec<f32>,
    /// One gradient, first and second moment per parameter group: the levels, then exposure.
    grads: Vec<Vec<f32>>,
    m1: Vec<Vec<f32>>,
    m2: Vec<Vec<f32>>,
    time: i32,
    /// `[B·K, C]` each sample's raw-channel gradient (reused between steps).
    sample_grads: Vec<f32>,
}

/// What one ray contributes to the batch's sums.
#[derive(Debug, Clone, Copy, Default)]
struct RaySums {
    abs_rgb: f64,
    sq_rgb: f64,
    abs_feature: f64,
    abs_depth: f64,
}

/// Scratch of one ray: per sample its weight, `e^{−S_k}`, spacing, colour and the logistic of
/// its raw density; whether it lies in the box; its raw channels.
struct RayScratch {
    w: Vec<f32>,
    after: Vec<f32>,
    delta: Vec<f32>,
    rgb: Vec<f32>,
    sig0: Vec<f32>,
    inside: Vec<bool>,
    raw: Vec<f32>,
    /// The background's raw channels along the ray, then their gradient, `[2·(C − 1)]`.
    bg: Vec<f32>,
}

impl GridStep {
    /// A step over `levels` (laid out as [`crate::field::initial_levels`]) with the exposure
    /// transform at the identity.
    ///
    /// ```
    /// use hrapr_refine::field::{initial_levels, FieldConfig};
    /// use hrapr_refine::fit::step::{GridStep, LossWeights, RayBatch};
    /// let cfg = FieldConfig { resolutions: vec![4, 8], feature_dim: 2, bounds_min: [-1.0; 3], bounds_max: [1.0; 3], isotropic: false, background: false };
    /// let mut step = GridStep::new(&cfg, initial_levels(&cfg));
    /// // One ray along z through the box, 8 samples, a grey target.
    /// let batch = RayBatch {
    ///     origins: vec![0.0, 0.0, -1.5],
    ///     dirs: vec![0.0, 0.0, 1.0],
    ///     z: (0..8).map(|k| 0.2 + 0.3 * k as f32).collect(),
    ///     histograms: vec![0.1; 10],
    ///     rgb: vec![0.2, 0.4, 0.6],
    ///     features: vec![0.5, -0.5],
    ///     depth: vec![1.5],
    /// };
    /// let w = LossWeights { feature: 1.0, depth: Some(0.2), exposure: true };
    /// let first = step.step(&batch, &w, 0.05);
    /// for _ in 0..20 {
    ///     step.step(&batch, &w, 0.05);
    /// }
    /// assert!(step.step(&batch, &w, 0.05).total(&w) < first.total(&w));
    /// ```
    pub fn new(cfg: &FieldConfig, levels: Vec<Vec<f32>>) -> Self {
        let mut sizes: Vec<usize> = levels.iter().map(Vec::len).collect();
        sizes.push(EXPOSURE_PARAMS);
        let zeros = || sizes.iter().map(|&n| vec![0f32; n]).collect::<Vec<_>>();
        let shapes = cfg.shapes();
        GridStep {
            channels: cfg.channels(),
            background: cfg.background && levels.len() > shapes.len(),
            shapes,
            lo: cfg.bounds_min.map(|v| v as f32),
            hi: cfg.bounds_max.map(|v| v as f32),
            levels,
            exposure: vec![0.0; EXPOSURE_PARAMS],
            grads: zeros(),
            m1: zeros(),
            m2: zeros(),
            time: 0,
            sample_grads: Vec::new(),
        }
    }

    /// The grids.
    pub fn into_levels(self) -> Vec<Vec<f32>> {
        self.levels
    }

    /// Computes the batch's loss and one Adam step of rate `lr`.
    pub fn step(&mut self, batch: &RayBatch, w: &LossWeights, lr: f64) -> BatchLoss {
        let loss = self.gradient(batch, w);
        self.adam(lr);
        loss
    }

    /// The batch's loss; its gradient is left in `self.grads`.
    fn gradient(&mut self, batch: &RayBatch, lw: &LossWeights) -> BatchLoss {
        let b = batch.rays();
        let k = batch.z.len() / b.max(1);
        let c = self.channels;
        let d = c - 4;
        let mut sample_grads = std::mem::take(&mut self.sample_grads);
        sample_grads.clear();
        sample_grads.resize(b * k * c, 0.0);
        let depth_count = batch.depth.iter().filter(|&&z| z > 0.0).count().max(1) as f32;
        let scale = Scales {
            rgb: 1.0 / (3 * b) as f32,
            feature: lw.feature / (d * b) as f32,
            depth: lw.depth.map_or(0.0, |dw| dw / depth_count),
        };
        let exposure = lw.exposure.then_some(self.exposure.as_slice());
        let this = &*self;
        let parts: Vec<(RaySums, Vec<f32>, Vec<f32>)> = sample_grads
            .par_chunks_mut(RAY_CHUNK * k * c)
            .enumerate()
            .map(|(ci, out)| {
                let mut scratch = RayScratch {
                    w: vec![0.0; k],
                    after: vec![0.0; k],
                    delta: vec![0.0; k],
                    rgb: vec![0.0; 3 * k],
                    sig0: vec![0.0; k],
                    inside: vec![false; k],
                    raw: vec![0.0; k * c],
                    bg: vec![0.0; 2 * (c - 1)],
                };
                let mut sums = RaySums::default();
                let mut eg = vec![
                    0f32;
                    if exposure.is_some() {
                        EXPOSURE_PARAMS
                    } else {
                        0
                    }
                ];
                let mut bg = vec![0f32; this.background_grid().map_or(0, <[f32]>::len)];
                let first = ci * RAY_CHUNK;
                for (r, g) in out.chunks_mut(k * c).enumerate() {
                    let s = this.ray(
                        batch,
                        first + r,
                        k,
                        exposure,
                        &scale,
                        &mut scratch,
                        g,
                        (&mut eg, &mut bg),
                    );
                    sums.abs_rgb += s.abs_rgb;
                    sums.sq_rgb += s.sq_rgb;
                    sums.abs_feature += s.abs_feature;
                    sums.abs_depth += s.abs_depth;
                }
                (sums, eg, bg)
            })
            .collect();
        // Summed in chunk order: the same result whatever the number of threads.
        let mut sums = RaySums::default();
        let groups = self.grads.len();
        let (rest, eg) = self.grads.split_at_mut(groups - 1);
        let eg = &mut eg[0];
        eg.fill(0.0);
        let mut bgg = self.background.then(|| &mut rest[groups - 2]);
        if let Some(g) = bgg.as_mut() {
            g.fill(0.0);
        }
        for (s, e, b) in &parts {
            sums.abs_rgb += s.abs_rgb;
            sums.sq_rgb += s.sq_rgb;
            sums.abs_feature += s.abs_feature;
            sums.abs_depth += s.abs_depth;
            for (a, v) in eg.iter_mut().zip(e) {
                *a += v;
            }
            if let Some(g) = bgg.as_mut() {
                for (a, v) in g.iter_mut().zip(b) {
                    *a += v;
                }
            }
        }
        self.sample_grads = sample_grads;
        self.scatter(batch, k);
        BatchLoss {
            mse: sums.sq_rgb / (3 * b) as f64,
            rgb_l1: sums.abs_rgb / (3 * b) as f64,
            feature_l1: sums.abs_feature / (d * b) as f64,
            depth_l1: if lw.depth.is_some() {
                sums.abs_depth / depth_count as f64
            } else {
                f64::NAN
            },
        }
    }

    /// The background's grid, if the field has one.
    fn background_grid(&self) -> Option<&[f32]> {
        self.background.then(|| {
            self.levels
                .last()
                .expect("the background's grid")
                .as_slice()
        })
    }

    /// Renders ray `i`, adds its exposure gradient to `eg` and its background gradient to `bg`,
    /// and writes each sample's raw-channel gradient into `g` (`[K, C]`).
    ///
    /// The one long function of the crate on purpose: the hot kernel of field training, whose
    /// forward compositing and hand-written backward pass share the ray's per-sample values
    /// on the stack; split, they would hand them through buffers on every ray.
    #[allow(clippy::too_many_arguments)]
    fn ray(
        &self,
        batch: &RayBatch,
        i: usize,
        k_n: usize,
        exposure: Option<&[f32]>,
        scale: &Scales,
        s: &mut RayScratch,
        g: &mut [f32],
        (eg, bg): (&mut [f32], &mut [f32]),
    ) -> RaySums {
        let c = self.channels;
        let d = c - 4;
        let o: [f32; 3] = std::array::from_fn(|a| batch.origins[3 * i + a]);
        let dw: [f32; 3] = std::array::from_fn(|a| batch.dirs[3 * i + a]);
        let z = &batch.z[i * k_n..(i + 1) * k_n];
        let len = (dw[0] * dw[0] + dw[1] * dw[1] + dw[2] * dw[2]).sqrt();
        let mut colour = [0f32; 3];
        let mut feature = vec![0f32; d];
        let mut depth = 0f32;
        let mut big_s = 0f32;
        for k in 0..k_n {
            let p: [f32; 3] = std::array::from_fn(|a| o[a] + dw[a] * z[k]);
            let inside = (0..3).all(|a| p[a] >= self.lo[a] && p[a] <= self.hi[a]);
            s.inside[k] = inside;
            let gap = if k + 1 < k_n { z[k + 1] - z[k] } else { 1e3 };
            s.delta[k] = gap * len;
            if !inside {
                // Density 0 outside the box: no weight, no gradient.
                s.w[k] = 0.0;
                s.after[k] = (-big_s).exp();
                continue;
            }
            let raw = &mut s.raw[k * c..(k + 1) * c];
            self.sample(p, raw);
            let x0 = raw[0];
            let sigma = x0.max(0.0) + (-x0.abs()).exp().ln_1p();
            let sk = sigma * s.delta[k];
            let trans = (-big_s).exp();
            let keep = (-sk).exp();
            let w = trans * (1.0 - keep);
            s.w[k] = w;
            s.after[k] = trans * keep;
            s.sig0[k] = logistic(x0);
            for a in 0..3 {
                let v = logistic(raw[1 + a]);
                s.rgb[3 * k + a] = v;
                colour[a] += w * v;
            }
            for (f, &r) in feature.iter_mut().zip(&raw[4..c]) {
                *f += w * r;
            }
            depth += w * z[k];
            big_s += sk;
        }
        // The background behind the box: T_end · b(d), colour through the sigmoid.
        let t_end = (-big_s).exp();
        let bg_at = self.background_grid().map(|grid| {
            let cb = c - 1;
            let (base, wts) = direction_corners(dw);
            let raw = &mut s.bg[..cb];
            raw.fill(0.0);
            for (corner, &cw) in wts.iter().enumerate() {
                let v = &grid[(base + BACKGROUND_SHAPE.offset(corner)) * cb..][..cb];
                for (r, &x) in raw.iter_mut().zip(v) {
                    *r += cw * x;
                }
            }
            let rgb: [f32; 3] = std::array::from_fn(|a| logistic(raw[a]));
            for a in 0..3 {
                colour[a] += t_end * rgb[a];
            }
            for (f, &r) in feature.iter_mut().zip(&raw[3..]) {
                *f += t_end * r;
            }
            (base, wts, rgb)
        });

        // The exposure transform rgb' = (I + A)·rgb + b, [A | b] = W·h + β.
        let mut sums = RaySums::default();
        let hist = &batch.histograms[i * HISTOGRAM_BINS..(i + 1) * HISTOGRAM_BINS];
        let mut pe = [0f32; 12];
        if let Some(e) = exposure {
            for (o, pe) in pe.iter_mut().enumerate() {
                *pe = e[HISTOGRAM_BINS * 12 + o]
                    + (0..HISTOGRAM_BINS)
                        .map(|j| hist[j] * e[j * 12 + o])
                        .sum::<f32>();
            }
        }
        let mut out = colour;
        for r in 0..3 {
            out[r] += (0..3).map(|col| pe[3 * r + col] * colour[col]).sum::<f32>() + pe[9 + r];
        }
        // Gradients of the loss with respect to the ray's outputs.
        let mut g_out = [0f32; 3];
        for a in 0..3 {
            let err = out[a] - batch.rgb[3 * i + a];
            sums.abs_rgb += err.abs() as f64;
            sums.sq_rgb += (err * err) as f64;
            g_out[a] = sign(err) * scale.rgb;
        }
        let mut g_colour = g_out;
        if exposure.is_some() {
            let mut dp = [0f32; 12];
            for r in 0..3 {
                for col in 0..3 {
                    g_colour[col] += pe[3 * r + col] * g_out[r];
                    dp[3 * r + col] = g_out[r] * colour[col];
                }
                dp[9 + r] = g_out[r];
            }
            for j in 0..HISTOGRAM_BINS {
                for o in 0..12 {
                    eg[j * 12 + o] += hist[j] * dp[o];
                }
            }
            for o in 0..12 {
                eg[HISTOGRAM_BINS * 12 + o] += dp[o];
            }
        }
        let mut g_feature = vec![0f32; d];
        for ch in 0..d {
            let err = feature[ch] - batch.features[d * i + ch];
            sums.abs_feature += err.abs() as f64;
            g_feature[ch] = sign(err) * scale.feature;
        }
        let target_depth = batch.depth[i];
        let mut g_depth = 0.0;
        if target_depth > 0.0 {
            let err = depth - target_depth;
            sums.abs_depth += err.abs() as f64;
            g_depth = sign(err) * scale.depth;
        }

        // Second pass: each sample's raw-channel gradient.
        let q_of = |k: usize, s: &RayScratch| {
            g_colour[0] * s.rgb[3 * k]
                + g_colour[1] * s.rgb[3 * k + 1]
                + g_colour[2] * s.rgb[3 * k + 2]
                + g_depth * z[k]
        };
        let mut big_q: f32 = (0..k_n)
            .filter(|&k| s.inside[k])
            .map(|k| s.w[k] * q_of(k, s))
            .sum();
        if let Some((base, wts, rgb)) = bg_at {
            // The background is the rest of every ray: its share of Q enters every sample's
            // density gradient; its own channels get T_end times the outputs' gradients.
            big_q += t_end * (0..3).map(|a| g_colour[a] * rgb[a]).sum::<f32>();
            let cb = c - 1;
            let gb = &mut s.bg[cb..2 * cb];
            for a in 0..3 {
                gb[a] = t_end * g_colour[a] * rgb[a] * (1.0 - rgb[a]);
            }
            for (x, &gf) in gb[3..].iter_mut().zip(&g_feature) {
                *x = t_end * gf;
            }
            for (corner, &cw) in wts.iter().enumerate() {
                let dst = &mut bg[(base + BACKGROUND_SHAPE.offset(corner)) * cb..][..cb];
                for (d, &x) in dst.iter_mut().zip(&*gb) {
                    *d += cw * x;
                }
            }
        }
        let mut prefix = 0f32;
        for k in 0..k_n {
            let gk = &mut g[k * c..(k + 1) * c];
            if !s.inside[k] {
                gk.fill(0.0);
                continue;
            }
            let q = q_of(k, s);
            let w = s.w[k];
            prefix += w * q;
            let ds = s.after[k] * q - (big_q - prefix);
            gk[0] = ds * s.delta[k] * s.sig0[k];
            for a in 0..3 {
                let v = s.rgb[3 * k + a];
                gk[1 + a] = w * g_colour[a] * v * (1.0 - v);
            }
            for (gf, &gc) in gk[4..c].iter_mut().zip(&g_feature) {
                *gf = w * gc;
            }
        }
        sums
    }

    /// Raw channels at world point `p`: the sum over levels of trilinear interpolation, as
    /// [`crate::field::trilinear`] computes it.
    #[inline]
    fn sample(&self, p: [f32; 3], raw: &mut [f32]) {
        let c = self.channels;
        raw.fill(0.0);
        for (grid, shape) in self.levels.iter().zip(&self.shapes) {
            let (base, wts) = corners(p, self.lo, self.hi, shape);
            for (corner, &w) in wts.iter().enumerate() {
                let v = &grid[(base + shape.offset(corner)) * c..][..c];
                for (r, &x) in raw.iter_mut().zip(v) {
                    *r += w * x;
                }
            }
        }
    }

    /// Adds every sample's raw-channel gradient into the grids' gradients with its trilinear
    /// weights. Each task owns a voxel range of one level and scans every sample: no two tasks
    /// write one voxel, and a voxel's additions come in sample order.
    fn scatter(&mut self, batch: &RayBatch, k_n: usize) {
        let c = self.channels;
        let (lo, hi) = (self.lo, self.hi);
        let sample_grads = &self.sample_grads;
        let n_levels = self.levels.len();
        let mut tasks = Vec::new();
        for (grad, &shape) in self.grads[..n_levels].iter_mut().zip(&self.shapes) {
            let block = shape.voxels().div_ceil(SCATTER_TASKS);
            for (bi, g) in grad.chunks_mut(block * c).enumerate() {
                tasks.push((shape, bi * block, g));
            }
        }
        tasks.into_par_iter().for_each(|(shape, v0, g)| {
            g.fill(0.0);
            let v1 = v0 + g.len() / c;
            let reach = shape.offset(7);
            for i in 0..batch.rays() {
                let o = &batch.origins[3 * i..3 * i + 3];
                let dw = &batch.dirs[3 * i..3 * i + 3];
                for k in 0..k_n {
                    let gk = &sample_grads[(i * k_n + k) * c..][..c];
                    let z = batch.z[i * k_n + k];
                    let p: [f32; 3] = std::array::from_fn(|a| o[a] + dw[a] * z);
                    if !(0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]) {
                        continue;
                    }
                    let (base, wts) = corners(p, lo, hi, &shape);
                    if base + reach < v0 || base >= v1 {
                        continue;
                    }
                    for (corner, &w) in wts.iter().enumerate() {
                        let idx = base + shape.offset(corner);
                        if idx < v0 || idx >= v1 {
                            continue;
                        }
                        let dst = &mut g[(idx - v0) * c..][..c];
                        for (d, &x) in dst.iter_mut().zip(gk) {
                            *d += w * x;
                        }
                    }
                }
            }
        });
    }

    /// One Adam step (burn's formulation) over every group, all parameters each step.
    fn adam(&mut self, lr: f64) {
        self.time += 1;
        let t = self.time;
        let bc2 = (1.0 - BETA_2.powi(t)).sqrt();
        let factor = bc2 / (1.0 - BETA_1.powi(t));
        let eps = EPSILON * bc2;
        let lr = lr as f32;
        let update = |p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]| {
            for i in 0..p.len() {
                let gi = g[i];
                m[i] = m[i] * BETA_1 + gi * (1.0 - BETA_1);
                v[i] = v[i] * BETA_2 + gi * gi * (1.0 - BETA_2);
                p[i] -= lr * (m[i] * factor / (v[i].sqrt() + eps));
            }
        };
        let groups = self
            .levels
            .iter_mut()
            .chain(std::iter::once(&mut self.exposure));
        for (((p, m), v), g) in groups.zip(&mut self.m1).zip(&mut self.m2).zip(&self.grads) {
            const CHUNK: usize = 1 << 14;
            p.par_chunks_mut(CHUNK)
                .zip(m.par_chunks_mut(CHUNK))
                .zip(v.par_chunks_mut(CHUNK))
                .zip(g.par_chunks(CHUNK))
                .for_each(|(((p, m), v), g)| update(p, m, v, g));
        }
    }
}

/// The loss's scale factors: 1/(3B) for colour, the feature weight / (DB), the depth weight /
/// (rays with a depth).
struct Scales {
    rgb: f32,
    feature: f32,
    depth: f32,
}

fn logistic(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The derivative of |x| as burn takes it (0 at 0).
fn sign(x: f32) -> f32 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The base voxel's row of world point `p` in a grid of `shape` over `lo`–`hi`, and the eight
/// corners' trilinear weights: voxel coordinates clamped into `[0, N − 1 − 10⁻³]` per axis.
#[inline]
fn corners(p: [f32; 3], lo: [f32; 3], hi: [f32; 3], shape: &GridShape) -> (usize, [f32; 8]) {
    let mut base = [0usize; 3];
    let mut frac = [0f32; 3];
    for a in 0..3 {
        let n = (shape.0[a] - 1) as f32;
        let g = ((p[a] - lo[a]) / (hi[a] - lo[a]) * n).clamp(0.0, n - 1e-3);
        let b = g.floor();
        base[a] = b as usize;
        frac[a] = g - b;
    }
    let wts = std::array::from_fn(|corner| {
        let pick = |bit: usize, f: f32| if bit == 1 { f } else { 1.0 - f };
        pick(corner & 1, frac[0])
            * pick((corner >> 1) & 1, frac[1])
            * pick((corner >> 2) & 1, frac[2])
    });
    (shape.index(base), wts)
}

/// The base voxel and corner weights of a world direction in the background's grid: the unit
/// direction in `[−1, 1]³`, as [`FeatureField::background`] samples it.
#[inline]
pub(crate) fn direction_corners(d: [f32; 3]) -> (usize, [f32; 8]) {
    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-12);
    corners(d.map(|x| x / len), [-1.0; 3], [1.0; 3], &BACKGROUND_SHAPE)
}

/// The same step through burn's autodiff and optimisers, on any device.
pub struct BurnStep {
    field: FeatureField,
    exposure: Exposure,
    optim: ModuleOptimizer,
    exposure_optim: ModuleOptimizer,
}

impl BurnStep {
    /// A step over `levels` on the autodiff version of `device` (a plain device).
    pub fn new(cfg: &FieldConfig, levels: Vec<Vec<f32>>, device: &Device) -> Self {
        let ad = device.clone().autodiff();
        let adam = || {
            burn::optim::AdamConfig::new()
                .with_beta_1(BETA_1)
                .with_beta_2(BETA_2)
                .with_epsilon(EPSILON)
                .init()
        };
        BurnStep {
            field: FeatureField::from_levels(cfg, levels, &ad),
            exposure: Exposure::new(&ad),
            optim: adam(),
            exposure_optim: adam(),
        }
    }

    /// The field, without autodiff.
    pub fn into_field(self) -> FeatureField {
        self.field.valid()
    }

    /// The batch's loss through burn's autodiff; `backward` gives its gradients.
    fn loss(&self, batch: &RayBatch, w: &LossWeights) -> (Tensor<1>, BatchLoss) {
        let b = batch.rays();
        let k = batch.z.len() / b.max(1);
        let d = batch.features.len() / b.max(1);
        let device = self.field.levels[0].val().device();
        let t2 = |v: &[f32], cols: usize| {
            Tensor::<2>::from_data(TensorData::new(v.to_vec(), [b, cols]), &device)
        };
        let out = render_rays(
            &self.field,
            t2(&batch.origins, 3),
            t2(&batch.dirs, 3),
            t2(&batch.z, k),
            FeatureWeights::Detached,
        );
        let rgb = if w.exposure {
            self.exposure
                .apply(out.rgb, t2(&batch.histograms, HISTOGRAM_BINS))
        } else {
            out.rgb
        };
        let rgb_err = rgb - t2(&batch.rgb, 3);
        let mse = rgb_err.clone().powi_scalar(2).mean().into_scalar::<f32>() as f64;
        let l_rgb = rgb_err.abs().mean();
        let rgb_l1 = l_rgb.clone().into_scalar::<f32>() as f64;
        let l_feat = (out.features - t2(&batch.features, d)).abs().mean();
        let feature_l1 = l_feat.clone().into_scalar::<f32>() as f64;
        let mut loss = l_rgb;
        if w.feature != 0.0 {
            loss = loss + l_feat.mul_scalar(w.feature);
        }
        let mut depth_l1 = f64::NAN;
        if let Some(dw) = w.depth {
            let mask: Vec<f32> = batch
                .depth
                .iter()
                .map(|&z| if z > 0.0 { 1.0 } else { 0.0 })
                .collect();
            let count = mask.iter().sum::<f32>().max(1.0);
            let m = Tensor::<1>::from_data(TensorData::new(mask, [b]), &device);
            let target = Tensor::<1>::from_data(TensorData::new(batch.depth.clone(), [b]), &device);
            let l_depth = ((out.depth - target).abs() * m).sum().div_scalar(count);
            depth_l1 = l_depth.clone().into_scalar::<f32>() as f64;
            loss = loss + l_depth.mul_scalar(dw);
        }
        (
            loss,
            BatchLoss {
                mse,
                rgb_l1,
                feature_l1,
                depth_l1,
            },
        )
    }

    /// Computes the batch's loss and one Adam step of rate `lr`.
    pub fn step(&mut self, batch: &RayBatch, w: &LossWeights, lr: f64) -> BatchLoss {
        let (loss, value) = self.loss(batch, w);
        let mut grads = loss.backward();
        if w.exposure {
            let eg = GradientsParams::from_module(&mut grads, &self.exposure);
            self.exposure = self.exposure_optim.step(lr, self.exposure.clone(), eg);
        }
        let grads = GradientsParams::from_grads(grads, &self.field);
        self.field = self.optim.step(lr, self.field.clone(), grads);
        value
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::initial_levels;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    fn config() -> FieldConfig {
        FieldConfig {
            resolutions: vec![4, 7],
            feature_dim: 3,
            bounds_min: [-1.0, -1.0, -1.0],
            bounds_max: [1.0, 1.0, 1.5],
            isotropic: false,
            background: false,
        }
    }

    /// Levels with structure (dense blobs, colours and features that vary), so that every
    /// term of the gradient is exercised.
    fn levels(cfg: &FieldConfig) -> Vec<Vec<f32>> {
        let mut rng = StdRng::seed_from_u64(3);
        initial_levels(cfg)
            .into_iter()
            .map(|l| {
                l.iter()
                    .enumerate()
                    .map(|(i, v)| {
                        let u: f32 = rng.random::<f32>() - 0.5;
                        if i % cfg.channels() == 0 {
                            v + 3.0 * u
                        } else {
                            v + 2.0 * u
                        }
                    })
                    .collect()
            })
            .collect()
    }

    fn batch(cfg: &FieldConfig, b: usize, k: usize) -> RayBatch {
        let mut rng = StdRng::seed_from_u64(5);
        let d = cfg.feature_dim;
        let mut batch = RayBatch::default();
        for i in 0..b {
            // Some rays start outside the box and enter it; one misses it.
            let o = [rng.random::<f32>() - 0.5, rng.random::<f32>() - 0.5, -1.6];
            let dir = if i == 3 {
                [3.0, 0.0, 1.0]
            } else {
                [
                    rng.random::<f32>() * 0.6 - 0.3,
                    rng.random::<f32>() * 0.6 - 0.3,
                    1.0,
                ]
            };
            batch.origins.extend(o);
            batch.dirs.extend(dir);
            let step = 3.0 / k as f32;
            batch
                .z
                .extend((0..k).map(|j| 0.1 + (j as f32 + rng.random::<f32>()) * step));
            let mut h: Vec<f32> = (0..HISTOGRAM_BINS).map(|_| rng.random()).collect();
            let sum: f32 = h.iter().sum();
            h.iter_mut().for_each(|v| *v /= sum);
            batch.histograms.extend(h);
            batch.rgb.extend((0..3).map(|_| rng.random::<f32>()));
            batch
                .features
                .extend((0..d).map(|_| rng.random::<f32>() * 2.0 - 1.0));
            batch.depth.push(if i % 4 == 1 {
                0.0
            } else {
                0.5 + 2.0 * rng.random::<f32>()
            });
        }
        batch
    }

    fn weights() -> LossWeights {
        LossWeights {
            feature: 0.7,
            depth: Some(0.2),
            exposure: true,
        }
    }

    #[test]
    fn the_hand_gradient_equals_burns_autodiff() {
        hand_gradient_equals_burns(config());
    }

    /// Levels of different shapes per axis: the scatter's voxel ranges, corners and offsets
    /// follow each axis's count.
    #[test]
    fn the_hand_gradient_equals_burns_on_isotropic_grids() {
        let cfg = FieldConfig {
            resolutions: vec![5, 9],
            bounds_min: [-1.0, -0.5, -1.0],
            bounds_max: [1.0, 0.5, 1.5],
            isotropic: true,
            ..config()
        };
        assert_eq!(cfg.shapes()[1].0, [8, 5, 9]);
        hand_gradient_equals_burns(cfg);
    }

    /// A background behind the box: its grid's gradient, and its share of every sample's
    /// density gradient (the rays leave the box).
    #[test]
    fn the_hand_gradient_equals_burns_with_a_background() {
        hand_gradient_equals_burns(FieldConfig {
            background: true,
            ..config()
        });
    }

    fn hand_gradient_equals_burns(cfg: FieldConfig) {
        let b = 40;
        let batch = batch(&cfg, b, 24);
        let w = weights();
        let mut hand = GridStep::new(&cfg, levels(&cfg));
        // A non-trivial exposure transform, the same in both.
        let mut rng = StdRng::seed_from_u64(9);
        hand.exposure = (0..EXPOSURE_PARAMS)
            .map(|_| (rng.random::<f32>() - 0.5) * 0.3)
            .collect();
        let loss = hand.gradient(&batch, &w);

        let device = Device::flex();
        let mut reference = BurnStep::new(&cfg, levels(&cfg), &device);
        let ad = device.clone().autodiff();
        let weight = Tensor::<2>::from_data(
            TensorData::new(
                hand.exposure[..HISTOGRAM_BINS * 12].to_vec(),
                [HISTOGRAM_BINS, 12],
            ),
            &ad,
        );
        let bias = Tensor::<1>::from_data(
            TensorData::new(hand.exposure[HISTOGRAM_BINS * 12..].to_vec(), [12]),
            &ad,
        );
        reference.exposure.fc.weight = burn::module::Param::from_tensor(weight);
        reference.exposure.fc.bias = Some(burn::module::Param::from_tensor(bias));
        let (total, value) = reference.loss(&batch, &w);
        assert!(
            (loss.total(&w) - value.total(&w)).abs() < 1e-5,
            "{loss:?} vs {value:?}"
        );
        assert!((loss.mse - value.mse).abs() < 1e-6);
        assert!((loss.depth_l1 - value.depth_l1).abs() < 1e-5);
        let mut grads = total.backward();
        let eg = GradientsParams::from_module(&mut grads, &reference.exposure);
        let fg = GradientsParams::from_grads(grads, &reference.field);
        let mut expected: Vec<Vec<f32>> = reference
            .field
            .levels
            .iter()
            .map(|l| hrapr_learn::data::to_vec(fg.get::<2>(l.id).expect("a level's gradient")))
            .collect();
        if let Some(bg) = &reference.field.background {
            expected.push(hrapr_learn::data::to_vec(
                fg.get::<2>(bg.id).expect("the background's gradient"),
            ));
        }
        assert_eq!(hand.grads.len(), expected.len() + 1);
        let fc = &reference.exposure.fc;
        let mut e = hrapr_learn::data::to_vec(eg.get::<2>(fc.weight.id).expect("weight gradient"));
        e.extend(hrapr_learn::data::to_vec(
            eg.get::<1>(fc.bias.as_ref().unwrap().id)
                .expect("bias gradient"),
        ));
        expected.push(e);
        for (group, (got, want)) in hand.grads.iter().zip(&expected).enumerate() {
            let norm = want.iter().map(|v| v * v).sum::<f32>().sqrt();
            let err = got
                .iter()
                .zip(want)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f32>()
                .sqrt();
            assert!(norm > 1e-4, "group {group}: the reference gradient is zero");
            assert!(
                err <= 1e-4 * norm,
                "group {group}: |Δ| {err:e} against |g| {norm:e}"
            );
        }
    }

    #[test]
    fn steps_follow_burns_adam_and_do_not_depend_on_the_threads() {
        let cfg = config();
        let batch = batch(&cfg, 40, 16);
        let w = weights();
        let mut hand = GridStep::new(&cfg, levels(&cfg));
        let mut reference = BurnStep::new(&cfg, levels(&cfg), &Device::flex());
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let mut single = GridStep::new(&cfg, levels(&cfg));
        let mut losses = Vec::new();
        for step in 0..5 {
            let lr = 0.02 * 0.8f64.powi(step);
            let a = hand.step(&batch, &w, lr);
            let b = reference.step(&batch, &w, lr);
            one.install(|| single.step(&batch, &w, lr));
            losses.push((a.total(&w), b.total(&w)));
        }
        for (a, b) in &losses {
            assert!((a - b).abs() < 1e-4 * b.abs().max(1.0), "losses {losses:?}");
        }
        assert!(
            losses[4].0 < losses[0].0,
            "the loss did not fall: {losses:?}"
        );
        let field = reference.into_field();
        for (got, want) in hand.levels.iter().zip(&field.levels) {
            let want = hrapr_learn::data::to_vec(want.val());
            let diff = got
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            assert!(diff < 1e-3, "levels differ by {diff}");
        }
        assert_eq!(
            hand.levels, single.levels,
            "the thread count changed the result"
        );
    }
}
