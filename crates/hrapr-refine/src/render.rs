//! Differentiable volume rendering of the feature field at a camera pose, on a coarse pixel grid
//! (1/8 of the image in NeFeS; 30×40 here by default).
//!
//! Rays go through pixel centres of the render grid with the dataset's intrinsics scaled to it;
//! samples are spaced uniformly in depth along the optical axis between `near` and `far`
//! (stratified with jitter in training). Colour and depth are composited with the density
//! weights; features with the weights **detached**, as in NeFeS, so that the feature loss does
//! not shape the geometry.

use burn::tensor::{Device, Tensor, TensorData};
use hrapr_geometry::Intrinsics;
use serde::{Deserialize, Serialize};

use crate::field::{FeatureField, RadianceField};

/// Where and how densely rays are sampled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RenderConfig {
    /// Render grid height (rows).
    pub height: usize,
    /// Render grid width (columns).
    pub width: usize,
    /// Nearest sample depth (m).
    pub near: f64,
    /// Farthest sample depth (m).
    pub far: f64,
    /// Samples per ray.
    pub samples: usize,
}

/// Camera-frame ray directions `(x, y, 1)` through the centres of an `h × w` grid, for
/// intrinsics of the full image.
///
/// ```
/// let k = hrapr_geometry::Intrinsics { width: 80, height: 60, fx: 100.0, fy: 100.0, cx: 40.0, cy: 30.0 };
/// let d = hrapr_refine::render::grid_directions(&k, 6, 8);
/// assert_eq!(d.len(), 48);
/// assert!((d[0][0] + 0.35).abs() < 1e-9 && d[0][2] == 1.0); // pixel centre 5 of 80 → x = −0.35
/// ```
pub fn grid_directions(k: &Intrinsics, h: usize, w: usize) -> Vec<[f64; 3]> {
    let (sx, sy) = (k.width as f64 / w as f64, k.height as f64 / h as f64);
    let mut out = Vec::with_capacity(h * w);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = ((x as f64 + 0.5) * sx, (y as f64 + 0.5) * sy);
            out.push([(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0]);
        }
    }
    out
}

/// Composited values for a batch of rays.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// `[N, 3]` colour.
    pub rgb: Tensor<2>,
    /// `[N, D]` features (weights detached).
    pub features: Tensor<2>,
    /// `[N]` expected depth (m).
    pub depth: Tensor<1>,
    /// `[N]` accumulated opacity.
    pub opacity: Tensor<1>,
}

/// How features are composited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FeatureWeights {
    /// With the density weights detached (training, as NeFeS: the feature loss does not shape
    /// the geometry).
    Detached,
    /// With the weights as they are: the exact gradient of the rendered features, used for the
    /// pose (the loss that refinement minimises is then the function it differentiates).
    Attached,
}

/// Renders rays with world directions `dirs` `[N, 3]` (camera z = 1 scaled) from centres
/// `origins` `[N, 3]` at depths `z` `[N, K]` (increasing along each ray).
pub fn render_rays<F: RadianceField + ?Sized>(
    field: &F,
    origins: Tensor<2>,
    dirs: Tensor<2>,
    z: Tensor<2>,
    weights: FeatureWeights,
) -> Rendered {
    let [n, k] = z.dims();
    let device = z.device();
    let points = origins.unsqueeze_dim::<3>(1)
        + dirs.clone().unsqueeze_dim::<3>(1) * z.clone().unsqueeze_dim::<3>(2);
    let s = field.query(points.reshape([n * k, 3]));
    let sigma = s.density.reshape([n, k]);
    // δ along the ray: depth step times the direction's length; the last sample closes the ray.
    let len = dirs.clone().powi_scalar(2).sum_dim(1).sqrt(); // [N, 1]
    let dz = z.clone().slice([0..n, 1..k]) - z.clone().slice([0..n, 0..k - 1]);
    let last = Tensor::<2>::full([n, 1], 1e3, &device);
    let delta = Tensor::cat(vec![dz, last], 1) * len;
    let sd = sigma * delta;
    let alpha = sd.clone().neg().exp().neg().add_scalar(1.0);
    let trans = (sd.clone().cumsum(1) - sd.clone()).neg().exp();
    let w = trans * alpha; // [N, K]
    let wd = match weights {
        FeatureWeights::Detached => w.clone().detach(),
        FeatureWeights::Attached => w.clone(),
    };
    let c = s.rgb.dims()[1];
    let d = s.features.dims()[1];
    let mut rgb = (s.rgb.reshape([n, k, c]) * w.clone().unsqueeze_dim::<3>(2))
        .sum_dim(1)
        .reshape([n, c]);
    let mut features = (s.features.reshape([n, k, d]) * wd.unsqueeze_dim::<3>(2))
        .sum_dim(1)
        .reshape([n, d]);
    if let Some(bg) = field.background(dirs) {
        // What is left of each ray shows the background: T_end = e^{−Σ s_k}.
        let t_end = sd.sum_dim(1).neg().exp(); // [N, 1]
        let bg_rgb = burn::tensor::activation::sigmoid(bg.clone().slice([0..n, 0..c]));
        rgb = rgb + bg_rgb * t_end.clone();
        let te = match weights {
            FeatureWeights::Detached => t_end.detach(),
            FeatureWeights::Attached => t_end,
        };
        features = features + bg.slice([0..n, c..c + d]) * te;
    }
    let depth = (w.clone() * z).sum_dim(1).reshape([n]);
    let opacity = w.sum_dim(1).reshape([n]);
    Rendered {
        rgb,
        features,
        depth,
        opacity,
    }
}

/// `[N, K]` sample depths: uniform in `[near, far]`, or stratified with one uniform draw per bin
/// when `jitter` holds `N·K` values in `[0, 1)`.
pub fn sample_depths(
    n: usize,
    cfg: &RenderConfig,
    jitter: Option<&[f32]>,
    device: &Device,
) -> Tensor<2> {
    let z = sample_depth_values(n, cfg, jitter);
    Tensor::from_data(TensorData::new(z, [n, cfg.samples]), device)
}

/// [`sample_depths`] as plain values, `N·K` row-major.
///
/// ```
/// use hrapr_refine::render::{sample_depth_values, RenderConfig};
/// let cfg = RenderConfig { height: 1, width: 1, near: 1.0, far: 3.0, samples: 2 };
/// assert_eq!(sample_depth_values(1, &cfg, None), vec![1.5, 2.5]);
/// ```
pub fn sample_depth_values(n: usize, cfg: &RenderConfig, jitter: Option<&[f32]>) -> Vec<f32> {
    let k = cfg.samples;
    let step = (cfg.far - cfg.near) / k as f64;
    let mut z = Vec::with_capacity(n * k);
    for i in 0..n {
        for j in 0..k {
            let u = jitter.map_or(0.5, |j_| j_[i * k + j] as f64);
            z.push((cfg.near + (j as f64 + u) * step) as f32);
        }
    }
    z
}

/// `[N, K]` training sample depths concentrated where the surface is: for a ray whose surface
/// depth is known (`surfaces[i] > 0`), half of its samples are stratified over
/// `surface ± band` (clipped to `[near, far]`) and the other half over `[near, far]`, merged in
/// order; rays without a depth get `K` stratified samples as [`sample_depths`] draws them.
/// `jitter` holds `N·K` values in `[0, 1)`.
///
/// ```
/// use hrapr_refine::render::{band_depths, RenderConfig};
/// let cfg = RenderConfig { height: 1, width: 2, near: 0.0, far: 4.0, samples: 8 };
/// let z = band_depths(&cfg, &[2.0, 0.0], 0.25, &[0.5; 16]);
/// assert_eq!(z.len(), 16);
/// assert_eq!(z[..8].iter().filter(|&&v| (v - 2.0).abs() <= 0.25).count(), 4);
/// assert!(z[..8].windows(2).all(|p| p[0] <= p[1]));
/// assert_eq!(&z[8..], &[0.25, 0.75, 1.25, 1.75, 2.25, 2.75, 3.25, 3.75]);
/// ```
pub fn band_depths(cfg: &RenderConfig, surfaces: &[f32], band: f64, jitter: &[f32]) -> Vec<f32> {
    let k = cfg.samples;
    let n = surfaces.len();
    assert_eq!(jitter.len(), n * k, "jitter is not N·K");
    let stratified = |lo: f64, hi: f64, count: usize, u: &[f32], out: &mut Vec<f32>| {
        let step = (hi - lo) / count as f64;
        for (j, &uj) in u.iter().enumerate().take(count) {
            out.push((lo + (j as f64 + uj as f64) * step) as f32);
        }
    };
    let mut z = Vec::with_capacity(n * k);
    let mut ray = Vec::with_capacity(k);
    for (i, &s) in surfaces.iter().enumerate() {
        let u = &jitter[i * k..(i + 1) * k];
        ray.clear();
        let (lo, hi) = (
            (s as f64 - band).max(cfg.near),
            (s as f64 + band).min(cfg.far),
        );
        if s > 0.0 && band > 0.0 && hi > lo {
            let kb = k / 2;
            stratified(lo, hi, kb, &u[..kb], &mut ray);
            stratified(cfg.near, cfg.far, k - kb, &u[kb..], &mut ray);
            ray.sort_by(f32::total_cmp);
        } else {
            stratified(cfg.near, cfg.far, k, u, &mut ray);
        }
        z.extend_from_slice(&ray);
    }
    z
}

/// Renders the whole grid at a pose given as rotation `r` `[3, 3]` (camera-to-world) and centre
/// `t` `[3]` tensors, which may carry gradients (features composited with attached weights).
/// `dirs_cam` are [`grid_directions`].
pub fn render_view(
    field: &FeatureField,
    r: Tensor<2>,
    t: Tensor<1>,
    dirs_cam: &Tensor<2>,
    cfg: &RenderConfig,
) -> Rendered {
    let [n, _] = dirs_cam.dims();
    let device = dirs_cam.device();
    let dirs = dirs_cam.clone().matmul(r.transpose());
    let origins = t.reshape([1, 3]).expand([n, 3]);
    let z = sample_depths(n, cfg, None, &device);
    render_rays(field, origins, dirs, z, FeatureWeights::Attached)
}

/// [`grid_directions`] as a `[N, 3]` tensor.
pub fn directions_tensor(k: &Intrinsics, cfg: &RenderConfig, device: &Device) -> Tensor<2> {
    let d: Vec<f32> = grid_directions(k, cfg.height, cfg.width)
        .into_iter()
        .flat_map(|v| v.map(|x| x as f32))
        .collect();
    Tensor::from_data(TensorData::new(d, [cfg.height * cfg.width, 3]), device)
}
