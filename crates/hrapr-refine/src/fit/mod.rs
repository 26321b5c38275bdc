//! Training a feature field from a dataset's training images and poses (`hrapr field train`).
//!
//! 1. Targets per training image at the render grid: colour (the image resized), G's whitened
//!    features, and depth (the median of each cell's valid depths) when the dataset has depth.
//! 2. Bounds and depth range from the back-projected depths (or the camera centres).
//! 3. With depth, the finest level starts from the depth points: dense at surface voxels, their
//!    colour and features spread to the neighbours — a warm start that a CPU can afford.
//! 4. Adam on random rays with an exponentially decaying rate: colour (+ depth) loss first,
//!    then the L1 feature loss added, features composited with detached weights (NeFeS). On
//!    the CPU the step's gradient is computed by hand (`step::GridStep`, 4–5× faster than
//!    burn's autodiff); elsewhere burn's autodiff runs the same step.

use std::time::Instant;

use burn::tensor::{Device, Tensor};
use hrapr_geometry::Pose;
use hrapr_io::dataset::extent::{extent_of, SceneExtent, ELONGATED};
use hrapr_io::dataset::{load_depth, load_rgb, Dataset, DatasetFrame};
use hrapr_io::rows::RowFile;
use image::imageops::FilterType;
use indicatif::ProgressBar;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::dense::{DenseExtractor, Pca};
use crate::field::{initial_levels, FeatureField, FieldConfig};
use crate::render::{band_depths, grid_directions, sample_depth_values, RenderConfig};
use crate::RefineError;
use step::{BurnStep, GridStep, LossWeights, RayBatch};

pub mod step;

/// Which implementation of the training step [`fit_field`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum FieldEngine {
    /// The gradient by hand over `f32` grids (the CPU).
    Grid,
    /// burn's autodiff and optimisers (any device).
    Burn,
}

/// The step being run.
enum Trainer {
    Grid(Box<GridStep>),
    Burn(Box<BurnStep>),
}

/// How a field is trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FieldTrainConfig {
    /// Render grid rows (30 for 240-pixel-high images: 1/8).
    pub height: usize,
    /// Render grid columns (40).
    pub width: usize,
    /// Samples per ray.
    pub samples: usize,
    /// Grid resolutions, coarse to fine.
    pub resolutions: Vec<usize>,
    /// Feature channels D_f.
    pub feature_dim: usize,
    /// Optimisation steps.
    pub steps: usize,
    /// Rays per step.
    pub rays_per_step: usize,
    /// Initial learning rate.
    pub lr: f64,
    /// Final learning rate (exponential decay in between).
    pub lr_final: f64,
    /// Steps with colour (and depth) loss only, before the feature loss is added.
    pub colour_steps: usize,
    /// Weight of the feature loss.
    pub feature_weight: f64,
    /// Weight of the depth loss (used when the dataset has depth).
    pub depth_weight: f64,
    /// Use depth (supervision and the warm start) when the dataset has it.
    pub use_depth: bool,
    /// Seed of the ray draws.
    pub seed: u64,
    /// NeFeS's exposure compensation: the rendered colour goes through an affine transform
    /// predicted from the training image's 10-bin luma histogram before the colour loss, so
    /// that auto-exposure changes between images do not bend the field (7Scenes, Cambridge).
    #[serde(default = "default_true")]
    pub exposure: bool,
    /// With depth: half of each ray's samples within ± this many metres of its surface depth
    /// (samples concentrated where density is); 0 = uniform stratified samples only.
    #[serde(default)]
    pub depth_band: f64,
    /// Near-cubic voxels ([`FieldConfig::isotropic`]): each resolution counts the voxels along
    /// the box's longest side.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub isotropic: bool,
    /// A direction-only background behind the box ([`FieldConfig::background`]), for scenes
    /// with sky.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub background: bool,
    /// Whether the scene reaches beyond the box: on, the field gets the direction-only
    /// background, and near-cubic voxels when the box is long
    /// ([`hrapr_io::dataset::extent::ELONGATED`]). `None`: from the capture — on when the box
    /// comes from sparse points ([`SceneExtent::unbounded`]), off when depth or the cameras
    /// bound it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unbounded: Option<bool>,
}

impl FieldTrainConfig {
    /// Checks what the types leave open: a render grid, rays and samples to train with, grid
    /// resolutions of at least 2 voxels, a finite depth band.
    pub fn validate(&self) -> Result<(), RefineError> {
        let bad = |m: &str| Err(RefineError::Input(m.into()));
        if self.height < 2 || self.width < 2 {
            return bad("the render grid needs at least 2 × 2 cells");
        }
        if self.samples < 2 || self.rays_per_step == 0 || self.steps == 0 {
            return bad("field training needs steps, rays a step and at least 2 samples a ray");
        }
        if self.resolutions.is_empty() || self.resolutions.iter().any(|r| *r < 2) {
            return bad("a field needs at least one grid resolution of 2 voxels or more");
        }
        if !(self.depth_band >= 0.0 && self.depth_band.is_finite()) {
            return bad("the depth band must be a finite number of metres ≥ 0");
        }
        if !(self.lr > 0.0 && self.lr_final > 0.0) {
            return bad("the field's learning rates must be positive");
        }
        Ok(())
    }
}

fn default_true() -> bool {
    true
}

impl Default for FieldTrainConfig {
    fn default() -> Self {
        FieldTrainConfig {
            height: 30,
            width: 40,
            samples: 48,
            resolutions: vec![16, 32, 64],
            feature_dim: 16,
            steps: 1500,
            rays_per_step: 1024,
            lr: 0.02,
            lr_final: 0.002,
            colour_steps: 100,
            feature_weight: 1.0,
            depth_weight: 0.2,
            use_depth: true,
            seed: 0,
            exposure: true,
            depth_band: 0.0,
            isotropic: false,
            background: false,
            unbounded: None,
        }
    }
}

/// One row of the training curves.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FitRecord {
    /// Step, from 1.
    pub step: usize,
    /// PSNR of the batch's colours (dB).
    pub psnr: f64,
    /// L1 feature loss of the batch.
    pub feature_l1: f64,
    /// L1 depth error of the batch (m), NaN without depth.
    pub depth_l1: f64,
}

/// Every training image's targets at the render grid, in a temporary file ([`RowFile`]: they
/// grow with the dataset, 80 bytes a pixel at 16 feature channels, and a step reads one pixel
/// per ray): row `i · n_pix + p` holds pixel `p` of image `i` as its colour (3), G's whitened
/// features (`feature_dim`) and depth (1; 0 where unknown). The luma histograms stay in memory.
struct Targets {
    rows: RowFile,
    histograms: Vec<[f32; HISTOGRAM_BINS]>,
    n_pix: usize,
    feature_dim: usize,
    /// Every image has a depth map.
    has_depth: bool,
}

impl Targets {
    /// Values of one pixel's row.
    fn width(&self) -> usize {
        4 + self.feature_dim
    }

    /// Image `i`'s rows, pixel-major.
    fn image(&self, i: usize) -> Result<Vec<f32>, RefineError> {
        let mut out = vec![0f32; self.n_pix * self.width()];
        self.rows
            .read_into(i * self.n_pix, &mut out)
            .map_err(scratch)?;
        Ok(out)
    }

    /// Pixel `p` of image `i` into `row`.
    fn pixel(&self, i: usize, p: usize, row: &mut [f32]) -> Result<(), RefineError> {
        self.rows
            .read_into(i * self.n_pix + p, row)
            .map_err(scratch)
    }
}

/// An error of the temporary file the targets live in.
fn scratch(e: std::io::Error) -> RefineError {
    RefineError::Input(format!(
        "the temporary file of the field's targets (in {}): {e}",
        std::env::temp_dir().display()
    ))
}

/// G's raw maps of every training image (pixel-major, [`crate::dense::G_CHANNELS`] a pixel),
/// colour and depth at the render grid, each image's histogram; then the PCA fitted on every
/// `stride`-th image's map (at most ~200 images) and the targets with the projected features.
/// Raw maps and colours wait in temporary files, so memory holds one image at a time.
fn targets(
    frames: &[DatasetFrame],
    g: &DenseExtractor,
    cfg: &FieldTrainConfig,
    pb: &ProgressBar,
) -> Result<(Targets, Pca), RefineError> {
    let (h, w) = (cfg.height, cfg.width);
    let n_pix = h * w;
    let mut raw = RowFile::new(crate::dense::G_CHANNELS).map_err(scratch)?;
    let mut colour = RowFile::new(4).map_err(scratch)?;
    let mut histograms = Vec::with_capacity(frames.len());
    let mut has_depth = true;
    for f in frames {
        let img = load_rgb(f)?;
        raw.extend(&g.raw(&img, h, w)).map_err(scratch)?;
        let small = image::imageops::resize(&img, w as u32, h as u32, FilterType::Triangle);
        let depth = if cfg.use_depth {
            load_depth(f)?
                .map(|d| grid_depth(&d, h, w))
                .unwrap_or_default()
        } else {
            Vec::new()
        };
        has_depth &= depth.len() == n_pix;
        let rows: Vec<f32> = small
            .pixels()
            .enumerate()
            .flat_map(|(p, px)| {
                let [r, g, b] = px.0.map(|v| v as f32 / 255.0);
                [r, g, b, depth.get(p).copied().unwrap_or(0.0)]
            })
            .collect();
        colour.extend(&rows).map_err(scratch)?;
        histograms.push(luma_histogram(&img));
        pb.inc(1);
    }
    let stride = (frames.len() / 200).max(1);
    let mut sample = Vec::new();
    let mut block = vec![0f32; n_pix * crate::dense::G_CHANNELS];
    for i in (0..frames.len()).step_by(stride) {
        raw.read_into(i * n_pix, &mut block).map_err(scratch)?;
        sample.extend_from_slice(&block);
    }
    let pca = Pca::fit(&sample, cfg.feature_dim);
    drop(sample);
    let d = cfg.feature_dim;
    let mut rows = RowFile::new(4 + d).map_err(scratch)?;
    let mut pixels = vec![0f32; n_pix * 4];
    for i in 0..frames.len() {
        raw.read_into(i * n_pix, &mut block).map_err(scratch)?;
        colour.read_into(i * n_pix, &mut pixels).map_err(scratch)?;
        let features = crate::dense::project(&block, &pca);
        let mut out = Vec::with_capacity(n_pix * (4 + d));
        for p in 0..n_pix {
            out.extend_from_slice(&pixels[4 * p..4 * p + 3]);
            out.extend_from_slice(&features[d * p..d * p + d]);
            out.push(if has_depth { pixels[4 * p + 3] } else { 0.0 });
        }
        rows.extend(&out).map_err(scratch)?;
    }
    let targets = Targets {
        rows,
        histograms,
        n_pix,
        feature_dim: d,
        has_depth,
    };
    Ok((targets, pca))
}

/// Bins of the luma histogram that conditions the exposure transform (NeFeS: 10).
pub const HISTOGRAM_BINS: usize = 10;

/// The image's Rec. 601 luma histogram in [`HISTOGRAM_BINS`] bins, as shares of the pixels.
///
/// ```
/// let img = image::RgbImage::from_pixel(4, 4, image::Rgb([255, 255, 255]));
/// let h = hrapr_refine::fit::luma_histogram(&img);
/// assert_eq!(h[9], 1.0);
/// ```
pub fn luma_histogram(img: &image::RgbImage) -> [f32; HISTOGRAM_BINS] {
    let mut h = [0f32; HISTOGRAM_BINS];
    for p in img.pixels() {
        let [r, g, b] = p.0.map(|v| v as f32 / 255.0);
        let y = 0.299 * r + 0.587 * g + 0.114 * b;
        h[((y * HISTOGRAM_BINS as f32) as usize).min(HISTOGRAM_BINS - 1)] += 1.0;
    }
    let n = (img.width() * img.height()).max(1) as f32;
    h.map(|v| v / n)
}

/// The exposure transform: histogram → 3×3 matrix offset and bias, zero-initialised so that
/// training starts from the identity (`rgb' = (I + A)·rgb + b`).
#[derive(burn::module::Module, Debug)]
pub struct Exposure {
    fc: burn::nn::Linear,
}

impl Exposure {
    /// The identity transform.
    pub fn new(device: &Device) -> Self {
        Exposure {
            fc: burn::nn::LinearConfig::new(HISTOGRAM_BINS, 12)
                .with_initializer(burn::nn::Initializer::Zeros)
                .init(device),
        }
    }

    /// Applies the transform of each ray's histogram (`[B, 10]`) to its colour (`[B, 3]`).
    pub fn apply(&self, rgb: Tensor<2>, histograms: Tensor<2>) -> Tensor<2> {
        let [b, _] = rgb.dims();
        let p = self.fc.forward(histograms); // [B, 12]
        let a = p.clone().slice([0..b, 0..9]).reshape([b, 3, 3]);
        let bias = p.slice([0..b, 9..12]);
        let mixed = a.matmul(rgb.clone().reshape([b, 3, 1])).reshape([b, 3]);
        rgb + mixed + bias
    }
}

/// A trained field with what is needed to use it.
#[derive(Debug)]
pub struct FittedField {
    /// The field (on the device it was trained on, without autodiff).
    pub field: FeatureField,
    /// Its shape and bounds.
    pub field_config: FieldConfig,
    /// The render configuration it was trained with (near/far included).
    pub render: RenderConfig,
    /// G's PCA.
    pub pca: Pca,
    /// Training curves.
    pub history: Vec<FitRecord>,
    /// Seconds spent on targets (G over the training images).
    pub target_secs: f64,
    /// Seconds spent optimising.
    pub train_secs: f64,
    /// The box and depth range as measured without depth (`None` when depth bounded it).
    pub extent: Option<SceneExtent>,
}

fn grid_depth(depth: &hrapr_io::dataset::DepthMap, h: usize, w: usize) -> Vec<f32> {
    let (dw, dh) = (depth.width as usize, depth.height as usize);
    let mut out = vec![0f32; h * w];
    let mut cell = Vec::new();
    for gy in 0..h {
        for gx in 0..w {
            cell.clear();
            for y in gy * dh / h..((gy + 1) * dh / h).max(gy * dh / h + 1) {
                for x in gx * dw / w..((gx + 1) * dw / w).max(gx * dw / w + 1) {
                    let d = depth.metres[y.min(dh - 1) * dw + x.min(dw - 1)];
                    if d > 0.0 && d.is_finite() {
                        cell.push(d);
                    }
                }
            }
            if !cell.is_empty() {
                cell.sort_by(f32::total_cmp);
                out[gy * w + gx] = cell[cell.len() / 2];
            }
        }
    }
    out
}

fn world_dir(pose: &Pose, d: [f64; 3]) -> [f64; 3] {
    let v = pose.rotation * nalgebra::Vector3::new(d[0], d[1], d[2]);
    [v.x, v.y, v.z]
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Trains a field on `dataset`'s training split. `g` is G (its PCA is fitted here); `device`
/// must be a plain device (autodiff is added for the optimisation).
///
/// On the CPU (`Device::flex()`) the steps compute their gradient by hand; on other
/// devices burn's autodiff.
pub fn fit_field(
    dataset: &Dataset,
    g: &mut DenseExtractor,
    cfg: &FieldTrainConfig,
    device: &Device,
    pb: &ProgressBar,
) -> Result<FittedField, RefineError> {
    let engine = if *device == Device::flex() {
        FieldEngine::Grid
    } else {
        FieldEngine::Burn
    };
    fit_field_with(dataset, g, cfg, device, pb, engine)
}

/// [`fit_field`] with the step's implementation chosen.
pub(crate) fn fit_field_with(
    dataset: &Dataset,
    g: &mut DenseExtractor,
    cfg: &FieldTrainConfig,
    device: &Device,
    pb: &ProgressBar,
    engine: FieldEngine,
) -> Result<FittedField, RefineError> {
    cfg.validate()?;
    let frames = &dataset.train;
    if frames.is_empty() {
        return Err(RefineError::Input(format!(
            "{}: the training split is empty",
            dataset.root.display()
        )));
    }
    let dirs_cam = grid_directions(&dataset.intrinsics, cfg.height, cfg.width);
    let t0 = Instant::now();

    // 1. Targets: G's raw maps first (the PCA is fitted on them), colour, depth.
    pb.set_length((frames.len() + cfg.steps) as u64);
    pb.set_message("targets");
    let (targets, pca) = targets(frames, g, cfg, pb)?;
    g.pca = Some(pca.clone());
    let target_secs = t0.elapsed().as_secs_f64();

    // 2. Bounds and depth range: from depth when the targets have it, else from the
    // capture's sparse points or cameras.
    let (extent, bounds_min, bounds_max, near, far) = if targets.has_depth {
        let (lo, hi, far) = depth_bounds(frames, &targets, &dirs_cam)?;
        (None, lo, hi, (far * 0.01).max(0.05), far)
    } else {
        let e = extent_of(frames, &dataset.points).expect("training frames checked above");
        let (lo, hi, near, far) = (e.min, e.max, e.near, e.far);
        (Some(e), lo, hi, near, far)
    };
    let unbounded = cfg
        .unbounded
        .unwrap_or(extent.as_ref().is_some_and(|e| e.unbounded));
    let elongated = extent.as_ref().is_some_and(|e| e.elongation > ELONGATED);
    let field_config = FieldConfig {
        resolutions: cfg.resolutions.clone(),
        feature_dim: cfg.feature_dim,
        bounds_min,
        bounds_max,
        isotropic: cfg.isotropic || (unbounded && elongated),
        background: cfg.background || unbounded,
    };
    let render = RenderConfig {
        height: cfg.height,
        width: cfg.width,
        near,
        far,
        samples: cfg.samples,
    };

    // 3. Warm start of the finest level from depth.
    let levels = warm_levels(&field_config, frames, &targets, &dirs_cam)?;
    // 4. Optimisation.
    let t1 = Instant::now();
    let trainer = match engine {
        FieldEngine::Grid => Trainer::Grid(Box::new(GridStep::new(&field_config, levels))),
        FieldEngine::Burn => Trainer::Burn(Box::new(BurnStep::new(&field_config, levels, device))),
    };
    let rays = RaySource {
        frames,
        targets: &targets,
        dirs_cam: &dirs_cam,
        feature_dim: cfg.feature_dim,
    };
    let (trainer, history) = optimise(trainer, &rays, cfg, &render, pb)?;
    let field = match trainer {
        Trainer::Grid(t) => FeatureField::from_levels(&field_config, t.into_levels(), device),
        Trainer::Burn(t) => t.into_field(),
    };
    let train_secs = t1.elapsed().as_secs_f64();
    Ok(FittedField {
        field,
        field_config,
        render,
        pca,
        history,
        target_secs,
        train_secs,
        extent,
    })
}

/// The box that holds the training cameras and the surfaces their depth sees, and the far
/// plane: the 0.2–99.8 % box with a 0.3 margin, far at 1.15 × the 99.5th depth percentile.
#[allow(clippy::needless_range_loop)] // x, y, z of several arrays at once
fn depth_bounds(
    frames: &[DatasetFrame],
    targets: &Targets,
    dirs_cam: &[[f64; 3]],
) -> Result<([f64; 3], [f64; 3], f64), RefineError> {
    let mut pts: [Vec<f64>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    let mut depths = Vec::new();
    let width = targets.width();
    for (i, f) in frames.iter().enumerate() {
        for k in 0..3 {
            pts[k].push(f.pose.centre[k]);
        }
        let t = targets.image(i)?;
        let depth = t.chunks_exact(width).map(|row| row[width - 1]);
        for (p, z) in depth.enumerate().step_by(7) {
            if z > 0.0 {
                let d = world_dir(&f.pose, dirs_cam[p]);
                for k in 0..3 {
                    pts[k].push(f.pose.centre[k] + z as f64 * d[k]);
                }
                depths.push(z as f64);
            }
        }
    }
    if depths.is_empty() {
        return Err(RefineError::Input(
            "the training images' depth maps hold no valid reading".into(),
        ));
    }
    let (far, margin) = (percentile(&mut depths, 0.995) * 1.15, 0.3);
    let mut bounds_min = [0.0; 3];
    let mut bounds_max = [0.0; 3];
    for k in 0..3 {
        bounds_min[k] = percentile(&mut pts[k], 0.002) - margin;
        bounds_max[k] = percentile(&mut pts[k], 0.998) + margin;
    }
    Ok((bounds_min, bounds_max, far))
}

/// The initial levels, the finest warm-started from the targets' depth when they have it.
fn warm_levels(
    field_config: &FieldConfig,
    frames: &[DatasetFrame],
    targets: &Targets,
    dirs_cam: &[[f64; 3]],
) -> Result<Vec<Vec<f32>>, RefineError> {
    let mut levels = initial_levels(field_config);
    if !targets.has_depth {
        return Ok(levels);
    }
    let mut warm = WarmStart::new(field_config);
    let (d, width) = (field_config.feature_dim, targets.width());
    for (i, f) in frames.iter().enumerate() {
        let t = targets.image(i)?;
        for (p, row) in t.chunks_exact(width).enumerate() {
            let z = row[width - 1];
            if z > 0.0 {
                let dir = world_dir(&f.pose, dirs_cam[p]);
                warm.add(SurfacePoint {
                    point: [0, 1, 2].map(|k| f.pose.centre[k] + z as f64 * dir[k]),
                    rgb: &row[..3],
                    features: &row[3..3 + d],
                });
            }
        }
    }
    warm.finish(&mut levels);
    Ok(levels)
}

/// Where a step's rays come from: random pixels of random training images, with their targets.
struct RaySource<'a> {
    frames: &'a [DatasetFrame],
    targets: &'a Targets,
    dirs_cam: &'a [[f64; 3]],
    feature_dim: usize,
}

impl RaySource<'_> {
    /// Refills `batch` with `rays` random rays and their targets (colour, features, depth,
    /// the image's luma histogram).
    fn fill(
        &self,
        batch: &mut RayBatch,
        rays: usize,
        rng: &mut StdRng,
        row: &mut [f32],
    ) -> Result<(), RefineError> {
        let c = self.feature_dim;
        let width = row.len();
        batch.origins.clear();
        batch.dirs.clear();
        batch.histograms.clear();
        batch.rgb.clear();
        batch.features.clear();
        batch.depth.clear();
        for _ in 0..rays {
            let i = rng.random_range(0..self.frames.len());
            let p = rng.random_range(0..self.dirs_cam.len());
            let pose = &self.frames[i].pose;
            let dw = world_dir(pose, self.dirs_cam[p]);
            for (k, d) in dw.iter().enumerate() {
                batch.origins.push(pose.centre[k] as f32);
                batch.dirs.push(*d as f32);
            }
            self.targets.pixel(i, p, row)?;
            batch
                .histograms
                .extend_from_slice(&self.targets.histograms[i]);
            batch.rgb.extend_from_slice(&row[..3]);
            batch.features.extend_from_slice(&row[3..3 + c]);
            batch.depth.push(row[width - 1]);
        }
        Ok(())
    }
}

/// The optimisation: `cfg.steps` steps of random rays, features weighted in after the colour
/// steps, the rate decaying geometrically; returns the trainer and each step's record.
fn optimise(
    mut trainer: Trainer,
    rays: &RaySource,
    cfg: &FieldTrainConfig,
    render: &RenderConfig,
    pb: &ProgressBar,
) -> Result<(Trainer, Vec<FitRecord>), RefineError> {
    let has_depth = rays.targets.has_depth;
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let mut history = Vec::with_capacity(cfg.steps);
    pb.set_message("field");
    let mut batch = RayBatch::default();
    let mut row = vec![0f32; rays.targets.width()];
    for step in 1..=cfg.steps {
        let b = cfg.rays_per_step;
        rays.fill(&mut batch, b, &mut rng, &mut row)?;
        let jitter: Vec<f32> = (0..b * cfg.samples).map(|_| rng.random::<f32>()).collect();
        batch.z = if has_depth && cfg.depth_band > 0.0 {
            band_depths(render, &batch.depth, cfg.depth_band, &jitter)
        } else {
            sample_depth_values(b, render, Some(&jitter))
        };
        let weights = LossWeights {
            feature: if step > cfg.colour_steps {
                cfg.feature_weight as f32
            } else {
                0.0
            },
            depth: has_depth.then_some(cfg.depth_weight as f32),
            exposure: cfg.exposure,
        };
        let lr = cfg.lr * (cfg.lr_final / cfg.lr).powf((step - 1) as f64 / cfg.steps.max(2) as f64);
        let loss = match &mut trainer {
            Trainer::Grid(t) => t.step(&batch, &weights, lr),
            Trainer::Burn(t) => t.step(&batch, &weights, lr),
        };
        let rec = FitRecord {
            step,
            psnr: -10.0 * loss.mse.max(1e-10).log10(),
            feature_l1: loss.feature_l1,
            depth_l1: loss.depth_l1,
        };
        history.push(rec);
        if step % 10 == 0 {
            pb.set_message(format!("PSNR {:.1} feat {:.3}", rec.psnr, rec.feature_l1));
        }
        pb.inc(1);
    }
    Ok((trainer, history))
}

/// A point on a surface seen in a training image (back-projected depth) with what the image
/// shows there.
#[derive(Debug, Clone, Copy)]
pub struct SurfacePoint<'a> {
    /// World position.
    pub point: [f64; 3],
    /// Colour in [0, 1].
    pub rgb: &'a [f32],
    /// Features (may be empty: they stay at their initial values).
    pub features: &'a [f32],
}

/// Puts density at the voxels of the finest level that hold surface points, and the points'
/// mean colour (as a logit) and features into them and their 26 neighbours: the depth warm
/// start of `hrapr field train`.
pub fn warm_start<'a>(
    levels: &mut [Vec<f32>],
    cfg: &FieldConfig,
    surface: impl IntoIterator<Item = SurfacePoint<'a>>,
) {
    let mut warm = WarmStart::new(cfg);
    for sp in surface {
        warm.add(sp);
    }
    warm.finish(levels);
}

/// [`warm_start`]'s sums, fed one surface point at a time.
pub struct WarmStart {
    dims: [i64; 3],
    bounds_min: [f64; 3],
    bounds_max: [f64; 3],
    /// Channels of a voxel (density, colour, features).
    c: usize,
    /// Levels that are grids over the box (the finest last).
    grid_levels: usize,
    sum: Vec<f64>,
    count: Vec<f64>,
    hit: Vec<bool>,
    feature_count: Vec<f64>,
}

impl WarmStart {
    /// Empty sums over the finest level of `cfg`'s grids.
    pub fn new(cfg: &FieldConfig) -> Self {
        let shapes = cfg.shapes();
        let shape = shapes.last().copied();
        let dims = shape.map_or([0; 3], |s| s.0.map(|d| d as i64));
        let n = shape.map_or(0, |s| s.voxels());
        let c = cfg.channels();
        WarmStart {
            dims,
            bounds_min: cfg.bounds_min,
            bounds_max: cfg.bounds_max,
            c,
            grid_levels: shapes.len(),
            sum: vec![0f64; n * (c - 1)],
            count: vec![0f64; n],
            hit: vec![false; n],
            feature_count: vec![0f64; n],
        }
    }

    fn row(&self, q: [i64; 3]) -> usize {
        (q[0] + self.dims[0] * (q[1] + self.dims[1] * q[2])) as usize
    }

    /// Adds one surface point.
    pub fn add(&mut self, sp: SurfacePoint) {
        let (dims, c) = (self.dims, self.c);
        if self.hit.is_empty() {
            return;
        }
        let g: [f64; 3] = std::array::from_fn(|k| {
            (sp.point[k] - self.bounds_min[k]) / (self.bounds_max[k] - self.bounds_min[k])
                * (dims[k] - 1) as f64
        });
        if (0..3).any(|k| g[k] < 0.0 || g[k] > (dims[k] - 1) as f64) {
            return;
        }
        let v = g.map(|x| x.round() as i64);
        let centre = self.row(v);
        self.hit[centre] = true;
        for dz in -1..=1i64 {
            for dy in -1..=1i64 {
                for dx in -1..=1i64 {
                    let q = [v[0] + dx, v[1] + dy, v[2] + dz];
                    if (0..3).any(|k| q[k] < 0 || q[k] >= dims[k]) {
                        continue;
                    }
                    let idx = self.row(q);
                    let wgt = if dx == 0 && dy == 0 && dz == 0 {
                        1.0
                    } else {
                        0.25
                    };
                    self.count[idx] += wgt;
                    for ch in 0..3 {
                        self.sum[idx * (c - 1) + ch] += wgt * sp.rgb[ch] as f64;
                    }
                    if sp.features.len() >= c - 4 {
                        self.feature_count[idx] += wgt;
                        for ch in 0..c - 4 {
                            self.sum[idx * (c - 1) + 3 + ch] += wgt * sp.features[ch] as f64;
                        }
                    }
                }
            }
        }
    }

    /// Writes the sums into the finest of `levels`.
    pub fn finish(self, levels: &mut [Vec<f32>]) {
        // The finest grid level, not the direction-only background that may follow it.
        let Some(level) = levels.iter_mut().take(self.grid_levels).last() else {
            return;
        };
        let c = self.c;
        for i in 0..self.hit.len() {
            if self.hit[i] {
                level[i * c] = 30.0;
            }
            if self.count[i] > 0.0 {
                for ch in 0..3 {
                    let m = (self.sum[i * (c - 1) + ch] / self.count[i]).clamp(0.02, 0.98);
                    level[i * c + 1 + ch] = (m / (1.0 - m)).ln() as f32;
                }
                if self.feature_count[i] > 0.0 {
                    for ch in 0..c - 4 {
                        level[i * c + 4 + ch] =
                            (self.sum[i * (c - 1) + 3 + ch] / self.feature_count[i]) as f32;
                    }
                }
            }
        }
    }
}

/// One panel of [`CurvesFigure`]: area, title, y label, points, colour.
type Panel<'a, DB> = (
    &'a plotters::prelude::DrawingArea<DB, plotters::coord::Shift>,
    &'static str,
    &'static str,
    Vec<(f64, f64)>,
    plotters::style::RGBColor,
);

/// The training curves: PSNR and feature L1 against steps (`curves.png`/`.svg`).
#[derive(Debug, Clone)]
pub struct CurvesFigure {
    /// The records, one per step.
    pub history: Vec<FitRecord>,
}

impl hrapr_io::figure::Figure for CurvesFigure {
    fn size(&self) -> (u32, u32) {
        (900, 380)
    }

    fn draw<DB: plotters::prelude::DrawingBackend>(
        &self,
        root: plotters::prelude::DrawingArea<DB, plotters::coord::Shift>,
    ) -> Result<(), String> {
        use hrapr_io::figure::draw_err as e;
        use plotters::prelude::*;
        root.fill(&WHITE).map_err(e)?;
        let (left, right) = root.split_horizontally(450);
        let n = self.history.len().max(2) as f64;
        // A running mean over 25 steps: the per-batch values are noisy.
        let smooth = |f: &dyn Fn(&FitRecord) -> f64| -> Vec<(f64, f64)> {
            let v: Vec<f64> = self.history.iter().map(f).collect();
            (0..v.len())
                .map(|i| {
                    let lo = i.saturating_sub(24);
                    let s = &v[lo..=i];
                    ((i + 1) as f64, s.iter().sum::<f64>() / s.len() as f64)
                })
                .collect()
        };
        let panels: [Panel<'_, DB>; 2] = [
            (
                &left,
                "Colour: PSNR (higher is better)",
                "PSNR (dB)",
                smooth(&|r| r.psnr),
                RGBColor(31, 119, 180),
            ),
            (
                &right,
                "Features: L1 error (lower is better)",
                "L1 (whitened units)",
                smooth(&|r| r.feature_l1),
                RGBColor(214, 39, 40),
            ),
        ];
        for (area, title, ylabel, pts, colour) in panels {
            let (lo, hi) = pts
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                    (a.min(p.1), b.max(p.1))
                });
            let pad = ((hi - lo) * 0.08).max(1e-3);
            let mut chart = ChartBuilder::on(area)
                .caption(title, ("sans-serif", 17))
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(56)
                .build_cartesian_2d(0.0..n, (lo - pad)..(hi + pad))
                .map_err(e)?;
            chart
                .configure_mesh()
                .x_desc("training step")
                .y_desc(ylabel)
                .axis_desc_style(("sans-serif", 14))
                .draw()
                .map_err(e)?;
            chart
                .draw_series(LineSeries::new(pts, colour.stroke_width(2)))
                .map_err(e)?
                .label("batch value, running mean of 25 steps")
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                });
            hrapr_io::figure::draw_legend(&mut chart, SeriesLabelPosition::LowerRight)?;
        }
        root.present().map_err(e)
    }
}
