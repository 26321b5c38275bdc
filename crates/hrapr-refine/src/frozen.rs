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

use crate::field::FeatureField;
use crate::render::{grid_directions, RenderConfig};

/// Below this transmittance the rest of a ray is skipped: what follows contributes less than
/// this fraction of a feature to the pixel (and to its gradient).
pub const DEFAULT_CUTOFF: f32 = 1e-4;

/// A [`FeatureField`]'s grids copied out of burn, with the render grid of a refinement.
#[derive(Debug, Clone)]
pub struct FrozenField {
    levels: Vec<Vec<f32>>,
    resolutions: Vec<usize>,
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

/// Per-channel sums over rays from which the loss and its gradient follow.
#[derive(Clone)]
struct Sums {
    /// Σ_i F_ic t_ic, Σ_i F_ic², Σ_i t_ic² per channel.
    dot: Vec<f64>,
    ff: Vec<f64>,
    tt: Vec<f64>,
    /// Σ_i t_ic ∂F_ic/∂ξ and Σ_i F_ic ∂F_ic/∂ξ, `[D][6]`.
    tj: Vec<[f64; 6]>,
    fj: Vec<[f64; 6]>,
}

impl Sums {
    fn new(d: usize) -> Self {
        Sums {
            dot: vec![0.0; d],
            ff: vec![0.0; d],
            tt: vec![0.0; d],
            tj: vec![[0.0; 6]; d],
            fj: vec![[0.0; 6]; d],
        }
    }

    fn merge(mut self, o: Sums) -> Sums {
        for c in 0..self.dot.len() {
            self.dot[c] += o.dot[c];
            self.ff[c] += o.ff[c];
            self.tt[c] += o.tt[c];
            for k in 0..6 {
                self.tj[c][k] += o.tj[c][k];
                self.fj[c][k] += o.fj[c][k];
            }
        }
        self
    }
}

/// Scratch of one ray: the sample's raw channels and their spatial derivatives, and the
/// running sums of the forward-mode Jacobian.
struct RayScratch {
    raw: Vec<f32>,
    /// `[3][C]`: ∂raw/∂x, ∂raw/∂y, ∂raw/∂z.
    jac: Vec<f32>,
    /// F (running prefix P), `[D]`.
    acc: Vec<f32>,
    /// Σ_k ∂F/∂p_k without F's term and Σ_k z_k (…), `[D][3]` each.
    a: Vec<f32>,
    za: Vec<f32>,
}

impl FrozenField {
    /// Copies `field`'s grids for refinement at `render` with `intrinsics` (of the full image).
    ///
    /// ```
    /// use burn::tensor::Device;
    /// use hrapr_geometry::{Intrinsics, Pose};
    /// use hrapr_refine::{field::{FeatureField, FieldConfig}, frozen::FrozenField, render::RenderConfig};
    /// let cfg = FieldConfig { resolutions: vec![4, 8], feature_dim: 2, bounds_min: [-1.0; 3], bounds_max: [1.0; 3] };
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
        let resolutions = field.resolutions().to_vec();
        let channels = levels[0].len() / resolutions[0].pow(3);
        let (lo, hi) = field.bounds();
        let dirs = grid_directions(intrinsics, render.height, render.width)
            .into_iter()
            .map(|d| d.map(|v| v as f32))
            .collect();
        FrozenField {
            levels,
            resolutions,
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
        let d = self.feature_dim();
        let n = self.dirs.len();
        assert_eq!(
            target.len(),
            n * d,
            "target map is not [H·W = {n}, D = {d}]"
        );
        let rot = pose.rotation.to_rotation_matrix();
        let m = rot.matrix();
        let r: [[f32; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)] as f32));
        let origin = [
            pose.centre.x as f32,
            pose.centre.y as f32,
            pose.centre.z as f32,
        ];
        // Rays in chunks: a task per chunk keeps rayon's overhead small and the sums few.
        let chunk = 32;
        let sums = (0..n.div_ceil(chunk))
            .into_par_iter()
            .fold(
                || (Sums::new(d), self.scratch()),
                |(mut sums, mut scratch), ci| {
                    for i in ci * chunk..((ci + 1) * chunk).min(n) {
                        let dc = self.dirs[i];
                        let dw: [f32; 3] = std::array::from_fn(|a| {
                            r[a][0] * dc[0] + r[a][1] * dc[1] + r[a][2] * dc[2]
                        });
                        let t = &target[i * d..(i + 1) * d];
                        self.ray(origin, dw, t, grad, &mut scratch, &mut sums);
                    }
                    (sums, scratch)
                },
            )
            .map(|(s, _)| s)
            .reduce(|| Sums::new(d), Sums::merge);
        finish(&sums, d, grad)
    }

    fn scratch(&self) -> RayScratch {
        let c = self.channels;
        let d = c - 4;
        RayScratch {
            raw: vec![0.0; c],
            jac: vec![0.0; 3 * c],
            acc: vec![0.0; d],
            a: vec![0.0; 3 * d],
            za: vec![0.0; 3 * d],
        }
    }

    /// Renders one ray and adds its terms to `sums`.
    fn ray(
        &self,
        o: [f32; 3],
        dw: [f32; 3],
        t: &[f32],
        grad: bool,
        s: &mut RayScratch,
        sums: &mut Sums,
    ) {
        let c = self.channels;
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
            self.sample(p, grad, &mut s.raw, &mut s.jac);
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
                for ch in 0..d {
                    // P_k includes this sample's w f.
                    let pk = s.acc[ch] + w * f[ch];
                    let h = after * f[ch] + pk;
                    for a in 0..3 {
                        let g = w * s.jac[a * c + 4 + ch] + h * e[a];
                        s.a[ch * 3 + a] += g;
                        s.za[ch * 3 + a] += z * g;
                    }
                    s.acc[ch] = pk;
                }
                for a in 0..3 {
                    es[a] += e[a];
                    zes[a] += z * e[a];
                }
            } else {
                for ch in 0..d {
                    s.acc[ch] += w * f[ch];
                }
            }
            big_s += sk;
        }
        for ch in 0..d {
            let fc = s.acc[ch];
            let tc = t[ch];
            sums.dot[ch] += (fc * tc) as f64;
            sums.ff[ch] += (fc * fc) as f64;
            sums.tt[ch] += (tc * tc) as f64;
            if grad {
                let mut jt = [0f32; 3];
                let mut jz = [0f32; 3];
                for a in 0..3 {
                    jt[a] = s.a[ch * 3 + a] - fc * es[a];
                    jz[a] = s.za[ch * 3 + a] - fc * zes[a];
                }
                // ∂F/∂r = d_w × Σ z ∂F/∂p; ∂F/∂τ = Σ ∂F/∂p.
                let jr = [
                    dw[1] * jz[2] - dw[2] * jz[1],
                    dw[2] * jz[0] - dw[0] * jz[2],
                    dw[0] * jz[1] - dw[1] * jz[0],
                ];
                let j = [jr[0], jr[1], jr[2], jt[0], jt[1], jt[2]];
                for q in 0..6 {
                    sums.tj[ch][q] += (tc * j[q]) as f64;
                    sums.fj[ch][q] += (fc * j[q]) as f64;
                }
            }
        }
    }

    /// Raw channels at `p` (sum over levels of trilinear interpolation) and, with `grad`, their
    /// derivatives along x, y, z. Matches [`crate::field::trilinear`]: voxel coordinates are
    /// clamped into `[0, R − 1 − 10⁻³]` (no derivative where clamped).
    #[inline]
    fn sample(&self, p: [f32; 3], grad: bool, raw: &mut [f32], jac: &mut [f32]) {
        let c = self.channels;
        raw.fill(0.0);
        if grad {
            jac.fill(0.0);
        }
        for (grid, &res) in self.levels.iter().zip(&self.resolutions) {
            let top = (res - 1) as f32 - 1e-3;
            let mut base = [0usize; 3];
            let mut frac = [0f32; 3];
            let mut scale = [0f32; 3];
            for a in 0..3 {
                let s = (res - 1) as f32 / (self.hi[a] - self.lo[a]);
                let g = (p[a] - self.lo[a]) / (self.hi[a] - self.lo[a]) * (res - 1) as f32;
                let gc = g.clamp(0.0, top);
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
                let idx = (base[0] + dx) + res * ((base[1] + dy) + res * (base[2] + dz));
                let v = &grid[idx * c..(idx + 1) * c];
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

/// The loss and gradient from the per-channel sums:
/// `∂L/∂ξ = −(1/D) Σ_c [Σ_i t_ic J_ic / (|F_c||t_c|) − cos_c Σ_i F_ic J_ic / |F_c|²]`.
fn finish(s: &Sums, d: usize, grad: bool) -> LossGradient {
    let mut cos_sum = 0.0;
    let mut gradient = [0.0; 6];
    for c in 0..d {
        let (nf, nt) = (s.ff[c].sqrt(), s.tt[c].sqrt());
        let denom = (nf * nt).max(1e-8);
        let cos = s.dot[c] / denom;
        cos_sum += cos;
        if grad && nf * nt > 1e-8 {
            for q in 0..6 {
                gradient[q] -= (s.tj[c][q] / denom - cos * s.fj[c][q] / (nf * nf)) / d as f64;
            }
        }
    }
    LossGradient {
        loss: 1.0 - cos_sum / d as f64,
        gradient,
    }
}
