//! The neural feature field: density, colour and a D_f-channel feature at every point of the
//! scene's bounding box, stored as a multiresolution stack of dense voxel grids whose trilinear
//! interpolations are summed (a hash grid without the hashing: at CPU sizes — 16³ to 64³ — the
//! dense levels fit in memory, and the coarse levels give the pose optimisation a wide basin).
//!
//! Channel layout of every level: `[density, r, g, b, f_1 … f_D]`. Density goes through
//! softplus, colour through a sigmoid; features are used raw.

use burn::module::{Module, Param};
use burn::tensor::{Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

/// Shape of a field, saved beside its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FieldConfig {
    /// Grid resolutions per level, coarse to fine (e.g. `[16, 32, 64]`).
    pub resolutions: Vec<usize>,
    /// Feature channels D_f.
    pub feature_dim: usize,
    /// Lower corner of the bounding box (world, metres).
    pub bounds_min: [f64; 3],
    /// Upper corner.
    pub bounds_max: [f64; 3],
    /// Voxels as near cubes: each resolution counts the voxels along the box's longest side and
    /// the other sides get as many as their extent needs (a street's 25 × 20 × 80 m box at 256
    /// gives 81 × 65 × 256 voxels, 0.31-m cells). Off: every level is R × R × R over the box, whatever
    /// its shape (the indoor default, and what fields saved without this key are).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub isotropic: bool,
    /// A background behind the box that depends on the ray's direction only (the sky): what a
    /// ray's remaining transmittance shows, `T_end · b(d)`, colour and features from a
    /// [`BACKGROUND_RES`]³ grid over the cube `[−1, 1]³` sampled at the unit direction. Without
    /// it, light that leaves the box renders black and the field must paint the sky onto
    /// density inside the box, which moves with the camera. Off: what fields saved without this
    /// key are.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub background: bool,
}

/// Voxels per side of the background's direction grid.
pub const BACKGROUND_RES: usize = 8;

/// The background's direction grid: [`BACKGROUND_RES`]³ voxels over `[−1, 1]³`.
pub const BACKGROUND_SHAPE: GridShape = GridShape([BACKGROUND_RES; 3]);

/// Voxels along x, y and z of one level; voxel `(x, y, z)` is row `x + X·(y + Y·z)` of the
/// level's `[X·Y·Z, C]` grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GridShape(pub [usize; 3]);

impl GridShape {
    /// Number of voxels.
    pub fn voxels(&self) -> usize {
        self.0.iter().product()
    }

    /// The row of voxel `v`.
    #[inline]
    pub fn index(&self, v: [usize; 3]) -> usize {
        v[0] + self.0[0] * (v[1] + self.0[1] * v[2])
    }

    /// The row offset of trilinear corner `corner` (bits x, y, z) from its base voxel.
    #[inline]
    pub fn offset(&self, corner: usize) -> usize {
        self.index([corner & 1, (corner >> 1) & 1, (corner >> 2) & 1])
    }
}

impl FieldConfig {
    /// Channels per voxel: density, RGB and the features.
    pub fn channels(&self) -> usize {
        4 + self.feature_dim
    }

    /// Channels of the background's voxels: RGB and the features (no density).
    pub fn background_channels(&self) -> usize {
        3 + self.feature_dim
    }

    /// Every level's shape, coarse to fine.
    ///
    /// ```
    /// use hrapr_refine::field::{FieldConfig, GridShape};
    /// let mut cfg = FieldConfig { resolutions: vec![9, 33], feature_dim: 1, bounds_min: [0.0; 3],
    ///     bounds_max: [8.0, 2.0, 1.0], isotropic: false, background: false };
    /// assert_eq!(cfg.shapes()[0], GridShape([9, 9, 9]));
    /// cfg.isotropic = true; // 1-m and 0.25-m cells
    /// assert_eq!(cfg.shapes(), [GridShape([9, 3, 2]), GridShape([33, 9, 5])]);
    /// ```
    pub fn shapes(&self) -> Vec<GridShape> {
        let extent: [f64; 3] = std::array::from_fn(|k| self.bounds_max[k] - self.bounds_min[k]);
        let longest = extent.iter().cloned().fold(0.0, f64::max);
        self.resolutions
            .iter()
            .map(|&r| {
                if !self.isotropic || longest <= 0.0 {
                    return GridShape([r; 3]);
                }
                // (n − 1) cells of at most the longest side's size along each axis.
                GridShape(extent.map(|e| {
                    ((((r - 1) as f64 * e / longest) - 1e-9).ceil().max(1.0) as usize + 1).min(r)
                }))
            })
            .collect()
    }

    /// Whether a world point lies in the bounding box.
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|k| p[k] >= self.bounds_min[k] && p[k] <= self.bounds_max[k])
    }
}

/// The field's parameters.
#[derive(Module, Debug)]
pub struct FeatureField {
    /// One `[X·Y·Z, C]` grid per level (x fastest, then y, then z).
    pub levels: Vec<Param<Tensor<2>>>,
    /// With [`FieldConfig::background`]: the `[8³, 3 + D]` direction grid of the background.
    pub background: Option<Param<Tensor<2>>>,
    shapes: Vec<[usize; 3]>,
    lo: [f32; 3],
    hi: [f32; 3],
}

/// Anything volume rendering can query: density, colour and features at world points.
/// [`FeatureField`] (the grids hrapr trains) and [`crate::mlp::PeMlpField`] (the NeRF-style
/// alternative, kept for the comparison in `benches/field_compare.rs`) implement it.
pub trait RadianceField {
    /// Density, colour and features at world points `[M, 3]`.
    fn query(&self, points: Tensor<2>) -> FieldSample;

    /// The raw background `[N, 3 + D]` (colour before the sigmoid, then the features) along
    /// world directions `[N, 3]`, if the field has one.
    fn background(&self, _dirs: Tensor<2>) -> Option<Tensor<2>> {
        None
    }
}

impl RadianceField for FeatureField {
    fn query(&self, points: Tensor<2>) -> FieldSample {
        FeatureField::query(self, points)
    }

    fn background(&self, dirs: Tensor<2>) -> Option<Tensor<2>> {
        FeatureField::background(self, dirs)
    }
}

/// What the field gives at a batch of points.
#[derive(Debug, Clone)]
pub struct FieldSample {
    /// `[M]` density σ ≥ 0 (per metre), zero outside the box.
    pub density: Tensor<1>,
    /// `[M, 3]` colour in [0, 1].
    pub rgb: Tensor<2>,
    /// `[M, D]` features.
    pub features: Tensor<2>,
}

impl FeatureField {
    /// A field of the given shape with [`initial_levels`].
    ///
    /// ```
    /// use burn::tensor::{Device, Tensor};
    /// use hrapr_refine::field::{FeatureField, FieldConfig};
    /// let cfg = FieldConfig { resolutions: vec![4, 8], feature_dim: 2, bounds_min: [0.0; 3], bounds_max: [1.0; 3], isotropic: false, background: false };
    /// let f = FeatureField::new(&cfg, &Device::flex());
    /// let s = f.query(Tensor::from_floats([[0.5, 0.5, 0.5], [2.0, 0.0, 0.0]], &Device::flex()));
    /// assert_eq!(s.features.dims(), [2, 2]);
    /// assert_eq!(hrapr_learn::data::to_vec(s.density)[1], 0.0); // outside the box
    /// ```
    pub fn new(cfg: &FieldConfig, device: &Device) -> Self {
        Self::from_levels(cfg, initial_levels(cfg), device)
    }

    /// A field from raw level data (`[X·Y·Z·C]` each, as [`initial_levels`] lays them out;
    /// with [`FieldConfig::background`] the last entry is the background's `[8³·(3 + D)]`).
    pub fn from_levels(cfg: &FieldConfig, mut levels: Vec<Vec<f32>>, device: &Device) -> Self {
        let c = cfg.channels();
        let shapes = cfg.shapes();
        let background = (cfg.background && levels.len() > shapes.len()).then(|| {
            let v = levels.pop().expect("the background's grid");
            Param::from_tensor(Tensor::from_data(
                TensorData::new(v, [BACKGROUND_SHAPE.voxels(), cfg.background_channels()]),
                device,
            ))
        });
        let levels = levels
            .into_iter()
            .zip(&shapes)
            .map(|(v, shape)| {
                Param::from_tensor(Tensor::from_data(
                    TensorData::new(v, [shape.voxels(), c]),
                    device,
                ))
            })
            .collect();
        FeatureField {
            levels,
            background,
            shapes: shapes.iter().map(|s| s.0).collect(),
            lo: cfg.bounds_min.map(|v| v as f32),
            hi: cfg.bounds_max.map(|v| v as f32),
        }
    }

    /// A field whose level `l` holds, at the voxel of unit-cube position `p` ∈ [0, 1]³, the raw
    /// channels `f(l, p, out)` writes into `out` (`[density, r, g, b, f_1 … f_D]` before
    /// activation; levels add up). For tests, benchmarks and analytic scenes.
    ///
    /// ```
    /// use burn::tensor::{Device, Tensor};
    /// use hrapr_refine::field::{FeatureField, FieldConfig};
    /// let cfg = FieldConfig { resolutions: vec![4, 8], feature_dim: 1, bounds_min: [0.0; 3], bounds_max: [1.0; 3], isotropic: false, background: false };
    /// let f = FeatureField::from_fn(&cfg, &Device::flex(), |_, p, out| out[4] = p[0]);
    /// let s = f.query(Tensor::from_floats([[0.25, 0.5, 0.5]], &Device::flex()));
    /// assert!((hrapr_learn::data::to_vec(s.features)[0] - 0.5).abs() < 1e-5); // 0.25 on each level
    /// ```
    pub fn from_fn(
        cfg: &FieldConfig,
        device: &Device,
        f: impl Fn(usize, [f32; 3], &mut [f32]),
    ) -> Self {
        let c = cfg.channels();
        let levels = cfg
            .shapes()
            .iter()
            .enumerate()
            .map(|(l, &GridShape([nx, ny, nz]))| {
                let mut v = vec![0f32; nx * ny * nz * c];
                for (i, out) in v.chunks_mut(c).enumerate() {
                    let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
                    let p = [(x, nx), (y, ny), (z, nz)].map(|(a, n)| a as f32 / (n - 1) as f32);
                    f(l, p, out);
                }
                v
            })
            .collect();
        Self::from_levels(cfg, levels, device)
    }

    /// Raw channel values `[M, C]` at world points `[M, 3]`: the sum over levels of trilinear
    /// interpolation, differentiable in the points and in the grids.
    pub fn raw(&self, points: Tensor<2>) -> Tensor<2> {
        let device = points.device();
        let lo = Tensor::<1>::from_floats(self.lo, &device).reshape([1, 3]);
        let span = Tensor::<1>::from_floats(
            [
                self.hi[0] - self.lo[0],
                self.hi[1] - self.lo[1],
                self.hi[2] - self.lo[2],
            ],
            &device,
        )
        .reshape([1, 3]);
        let unit = (points - lo) / span;
        let mut out: Option<Tensor<2>> = None;
        for (grid, &shape) in self.levels.iter().zip(&self.shapes) {
            let top =
                Tensor::<1>::from_floats(shape.map(|n| (n - 1) as f32), &device).reshape([1, 3]);
            let v = trilinear(grid.val(), GridShape(shape), unit.clone() * top);
            out = Some(match out {
                None => v,
                Some(o) => o + v,
            });
        }
        out.expect("a field has at least one level")
    }

    /// The raw background `[N, 3 + D]` along world directions `[N, 3]` (any length): the
    /// direction grid's trilinear interpolation at the unit direction; `None` without one.
    ///
    /// ```
    /// use burn::tensor::{Device, Tensor};
    /// use hrapr_refine::field::{FeatureField, FieldConfig};
    /// let cfg = FieldConfig { resolutions: vec![4], feature_dim: 1, bounds_min: [0.0; 3],
    ///     bounds_max: [1.0; 3], isotropic: false, background: true };
    /// let f = FeatureField::new(&cfg, &Device::flex());
    /// let b = f.background(Tensor::from_floats([[0.0, 2.0, 0.0]], &Device::flex())).unwrap();
    /// assert_eq!(b.dims(), [1, 4]);
    /// ```
    pub fn background(&self, dirs: Tensor<2>) -> Option<Tensor<2>> {
        let grid = self.background.as_ref()?;
        let len = dirs
            .clone()
            .powi_scalar(2)
            .sum_dim(1)
            .sqrt()
            .clamp_min(1e-12);
        let unit = dirs / len;
        let top = (BACKGROUND_RES - 1) as f32 / 2.0;
        let g = unit.add_scalar(1.0).mul_scalar(top);
        Some(trilinear(grid.val(), BACKGROUND_SHAPE, g))
    }

    /// Density, colour and features at world points `[M, 3]`.
    pub fn query(&self, points: Tensor<2>) -> FieldSample {
        let inside = self.inside(points.clone());
        let raw = self.raw(points);
        let [m, c] = raw.dims();
        let density = softplus(raw.clone().slice([0..m, 0..1]).reshape([m])) * inside;
        let rgb = burn::tensor::activation::sigmoid(raw.clone().slice([0..m, 1..4]));
        let features = raw.slice([0..m, 4..c]);
        FieldSample {
            density,
            rgb,
            features,
        }
    }

    fn inside(&self, points: Tensor<2>) -> Tensor<1> {
        inside_box(points, self.lo, self.hi)
    }

    /// Every level's shape, coarse to fine.
    pub fn shapes(&self) -> Vec<GridShape> {
        self.shapes.iter().map(|&s| GridShape(s)).collect()
    }

    /// The bounding box's lower and upper corners.
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        (self.lo, self.hi)
    }
}

/// The starting values of every level: densities low (softplus(−4) ≈ 0.018 /m on the coarsest
/// level, 0 elsewhere), colours grey, features zero, each with ±0.01 of SplitMix64 noise; with
/// [`FieldConfig::background`], the background's grid last (grey, features zero, the same noise).
pub fn initial_levels(cfg: &FieldConfig) -> Vec<Vec<f32>> {
    let c = cfg.channels();
    let noise = |n: usize, l: usize| -> Vec<f32> {
        let mut state = 0x9E37_79B9_7F4A_7C15u64 ^ (l as u64);
        (0..n)
            .map(|_| {
                state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
                let mut z = state;
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                let u = ((z ^ (z >> 31)) >> 11) as f32 / (1u64 << 53) as f32;
                (u - 0.5) * 0.02
            })
            .collect()
    };
    let shapes = cfg.shapes();
    let mut levels: Vec<Vec<f32>> = shapes
        .iter()
        .enumerate()
        .map(|(l, shape)| {
            let mut v = noise(shape.voxels() * c, l);
            if l == 0 {
                for x in v.iter_mut().step_by(c) {
                    *x -= 4.0;
                }
            }
            v
        })
        .collect();
    if cfg.background {
        levels.push(noise(
            BACKGROUND_SHAPE.voxels() * cfg.background_channels(),
            shapes.len(),
        ));
    }
    levels
}

/// `[M]` 1 where a point lies inside the box `lo`–`hi`, 0 outside (a constant: no gradient).
pub(crate) fn inside_box(points: Tensor<2>, lo: [f32; 3], hi: [f32; 3]) -> Tensor<1> {
    let [m, _] = points.dims();
    let p = points.detach();
    let device = p.device();
    let lo = Tensor::<1>::from_floats(lo, &device).reshape([1, 3]);
    let hi = Tensor::<1>::from_floats(hi, &device).reshape([1, 3]);
    let ok =
        p.clone().greater_equal(lo.expand([m, 3])).int() * p.lower_equal(hi.expand([m, 3])).int();
    ok.prod_dim(1).reshape([m]).float()
}

/// `ln(1 + eˣ)`, computed stably.
pub(crate) fn softplus(x: Tensor<1>) -> Tensor<1> {
    // max(x, 0) + ln(1 + e^{−|x|})
    x.clone().clamp_min(0.0) + x.abs().neg().exp().add_scalar(1.0).log()
}

/// Trilinear interpolation of `grid` `[X·Y·Z, C]` at voxel coordinates `g` `[M, 3]` (clamped
/// into the grid). The corner indices are constants; the weights carry the gradient to `g`.
pub fn trilinear(grid: Tensor<2>, shape: GridShape, g: Tensor<2>) -> Tensor<2> {
    let [m, _] = g.dims();
    let g = Tensor::cat(
        (0..3)
            .map(|k| {
                g.clone()
                    .slice([0..m, k..k + 1])
                    .clamp(0.0, (shape.0[k] - 1) as f32 - 1e-3)
            })
            .collect(),
        1,
    );
    let base = g.clone().detach().floor();
    let frac = g - base.clone();
    let base: Tensor<2, Int> = base.int();
    let col = |t: &Tensor<2, Int>, k: usize| t.clone().slice([0..m, k..k + 1]).reshape([m]);
    let (ix, iy, iz) = (col(&base, 0), col(&base, 1), col(&base, 2));
    let fcol = |k: usize| frac.clone().slice([0..m, k..k + 1]);
    let (fx, fy, fz) = (fcol(0), fcol(1), fcol(2));
    let (nx, ny) = (shape.0[0] as i64, shape.0[1] as i64);
    let mut out: Option<Tensor<2>> = None;
    for corner in 0..8 {
        let (dx, dy, dz) = (corner & 1, (corner >> 1) & 1, (corner >> 2) & 1);
        let idx = (ix.clone().add_scalar(dx as i64)
            + (iy.clone().add_scalar(dy as i64) + iz.clone().add_scalar(dz as i64).mul_scalar(ny))
                .mul_scalar(nx))
        .reshape([m]);
        let w = pick(&fx, dx) * pick(&fy, dy) * pick(&fz, dz);
        let v = grid.clone().select(0, idx) * w;
        out = Some(match out {
            None => v,
            Some(o) => o + v,
        });
    }
    out.expect("eight corners")
}

fn pick(f: &Tensor<2>, one: usize) -> Tensor<2> {
    if one == 1 {
        f.clone()
    } else {
        f.clone().neg().add_scalar(1.0)
    }
}
