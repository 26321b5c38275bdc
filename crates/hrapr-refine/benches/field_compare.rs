//! Which field representation trains faster to equal quality on a CPU: the multiresolution
//! dense grids hrapr uses ([`FeatureField`]) or a NeRF-style positional-encoding MLP
//! ([`PeMlpField`], NeFeS's kind). Both are trained on the same rays of a generated room —
//! colour L1 + 0.2 × depth L1, Adam, each at its usual rate decayed ×0.1 over the budget,
//! 1024 rays × 48 stratified samples a step — for the same wall-clock time, and evaluated on
//! rays of the held-out test images (PSNR of colour, depth L1) at quarters of the budget. The
//! grids run twice: from a cold start, and from the depth warm start `hrapr field train` uses
//! (which only a grid can take: it writes density and colour straight into the voxels).
//!
//! The grids also run with half of each training ray's samples in a ±0.3 m band around its
//! depth (samples concentrated where density is), evaluated, as always, with uniform samples.
//!
//! `cargo bench --workspace --bench field_compare` (budget per representation:
//! `HRAPR_COMPARE_SECS`, default 120 s; `HRAPR_COMPARE_RUNS=band,warm` runs only the runs
//! whose name contains one of the words). Prints one table.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use hrapr_io::dataset::{load_depth, load_rgb, Dataset, DatasetFrame};
use hrapr_refine::field::{initial_levels, FeatureField, FieldConfig, RadianceField};
use hrapr_refine::fit::{warm_start, SurfacePoint};
use hrapr_refine::mlp::{PeMlpConfig, PeMlpField};
use hrapr_refine::render::{
    band_depths, grid_directions, render_rays, sample_depths, FeatureWeights, RenderConfig,
};
use hrapr_synth::generate::{generate, SynthConfig};
use hrapr_synth::scene::SceneKind;
use image::imageops::FilterType;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::time::Instant;

const H: usize = 15;
const W: usize = 20;
const SAMPLES: usize = 48;
const RAYS: usize = 1024;

/// Rays of a set of frames: origin, world direction, colour and depth targets.
struct Rays {
    o: Vec<[f32; 3]>,
    d: Vec<[f32; 3]>,
    rgb: Vec<[f32; 3]>,
    depth: Vec<f32>,
}

fn rays_of(frames: &[DatasetFrame], k: &hrapr_geometry::Intrinsics) -> Rays {
    let dirs = grid_directions(k, H, W);
    let mut r = Rays {
        o: Vec::new(),
        d: Vec::new(),
        rgb: Vec::new(),
        depth: Vec::new(),
    };
    for f in frames {
        let img = load_rgb(f).expect("generated image");
        let small = image::imageops::resize(&img, W as u32, H as u32, FilterType::Triangle);
        let depth = load_depth(f).expect("depth").expect("the room has depth");
        for (p, dc) in dirs.iter().enumerate() {
            let (gx, gy) = (p % W, p / W);
            let v = f.pose.rotation * nalgebra::Vector3::new(dc[0], dc[1], dc[2]);
            r.o.push(f.pose.centre.coords.map(|x| x as f32).into());
            r.d.push([v.x as f32, v.y as f32, v.z as f32]);
            r.rgb.push(
                small
                    .get_pixel(gx as u32, gy as u32)
                    .0
                    .map(|c| c as f32 / 255.0),
            );
            let (dw, dh) = (depth.width as usize, depth.height as usize);
            let (x, y) = ((gx * dw + dw / 2) / W, (gy * dh + dh / 2) / H);
            r.depth.push(depth.metres[y * dw + x]);
        }
    }
    r
}

/// Colour PSNR (dB) and depth L1 (m) of `field` on `rays`.
fn evaluate<F: RadianceField>(
    field: &F,
    rays: &Rays,
    render: &RenderConfig,
    dev: &Device,
) -> (f64, f64) {
    let (mut se, mut de, mut dn) = (0f64, 0f64, 0f64);
    let n = rays.o.len();
    for start in (0..n).step_by(2048) {
        let idx: Vec<usize> = (start..(start + 2048).min(n)).collect();
        let out = render_batch(field, rays, &idx, render, None, 0.0, dev);
        let rgb = hrapr_learn::data::to_vec(out.rgb);
        let depth = hrapr_learn::data::to_vec(out.depth);
        for (j, &i) in idx.iter().enumerate() {
            for c in 0..3 {
                se += ((rgb[3 * j + c] - rays.rgb[i][c]) as f64).powi(2);
            }
            if rays.depth[i] > 0.0 {
                de += (depth[j] - rays.depth[i]).abs() as f64;
                dn += 1.0;
            }
        }
    }
    (-10.0 * (se / (3 * n) as f64).log10(), de / dn.max(1.0))
}

fn render_batch<F: RadianceField>(
    field: &F,
    rays: &Rays,
    idx: &[usize],
    render: &RenderConfig,
    jitter: Option<&[f32]>,
    band: f64,
    dev: &Device,
) -> hrapr_refine::render::Rendered {
    let b = idx.len();
    let flat = |v: &[[f32; 3]]| -> Tensor<2> {
        let data: Vec<f32> = idx.iter().flat_map(|&i| v[i]).collect();
        Tensor::from_data(TensorData::new(data, [b, 3]), dev)
    };
    let z = match jitter {
        Some(j) if band > 0.0 => {
            let surfaces: Vec<f32> = idx.iter().map(|&i| rays.depth[i]).collect();
            let z = band_depths(render, &surfaces, band, j);
            Tensor::from_data(TensorData::new(z, [b, render.samples]), dev)
        }
        _ => sample_depths(b, render, jitter, dev),
    };
    render_rays(
        field,
        flat(&rays.o),
        flat(&rays.d),
        z,
        FeatureWeights::Detached,
    )
}

/// One evaluation: seconds of training, steps, held-out PSNR (dB), depth L1 (m).
type Eval = (f64, usize, f64, f64);

/// A representation's name and its training run.
type Run<'a> = (&'a str, Box<dyn Fn() -> Vec<Eval> + 'a>);

/// Trains `field` for `secs` seconds (with `band` > 0, half of each ray's samples within
/// ± band of its depth); returns the evaluations at each quarter.
#[allow(clippy::too_many_arguments)]
fn train<F: RadianceField + Module>(
    mut field: F,
    lr0: f64,
    band: f64,
    secs: f64,
    train: &Rays,
    test: &Rays,
    render: &RenderConfig,
    dev: &Device,
) -> Vec<Eval> {
    let mut optim: ModuleOptimizer = AdamConfig::new().with_epsilon(1e-8).init();
    let mut rng = StdRng::seed_from_u64(7);
    let mut spent = 0.0;
    let mut step = 0;
    let mut evals = Vec::new();
    let mut next = 0.25;
    let plain = Device::flex();
    while spent < secs {
        let t = Instant::now();
        let idx: Vec<usize> = (0..RAYS)
            .map(|_| rng.random_range(0..train.o.len()))
            .collect();
        let jitter: Vec<f32> = (0..RAYS * SAMPLES).map(|_| rng.random::<f32>()).collect();
        let out = render_batch(&field, train, &idx, render, Some(&jitter), band, dev);
        let trgb: Vec<f32> = idx.iter().flat_map(|&i| train.rgb[i]).collect();
        let tdep: Vec<f32> = idx.iter().map(|&i| train.depth[i]).collect();
        let mask: Vec<f32> = tdep
            .iter()
            .map(|&z| if z > 0.0 { 1.0 } else { 0.0 })
            .collect();
        let count = mask.iter().sum::<f32>().max(1.0);
        let l_rgb = (out.rgb - Tensor::<2>::from_data(TensorData::new(trgb, [RAYS, 3]), dev))
            .abs()
            .mean();
        let l_depth = ((out.depth - Tensor::<1>::from_data(TensorData::new(tdep, [RAYS]), dev))
            .abs()
            * Tensor::<1>::from_data(TensorData::new(mask, [RAYS]), dev))
        .sum()
        .div_scalar(count);
        let loss = l_rgb + l_depth.mul_scalar(0.2);
        let lr = lr0 * 0.1f64.powf(spent / secs);
        let grads = GradientsParams::from_grads(loss.backward(), &field);
        field = optim.step(lr, field, grads);
        step += 1;
        spent += t.elapsed().as_secs_f64();
        if spent >= next * secs {
            // Evaluation is outside the budget, without autodiff.
            let (psnr, dl1) = evaluate(&field.valid(), test, render, &plain);
            evals.push((spent, step, psnr, dl1));
            next += 0.25;
        }
    }
    evals
}

fn main() {
    let secs: f64 = std::env::var("HRAPR_COMPARE_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(120.0);
    let tmp = tempfile::tempdir().expect("temp dir");
    let mut synth = SynthConfig::new(SceneKind::Room, 300, 40, 3);
    synth.width = 160;
    synth.height = 120;
    generate(&synth, tmp.path(), &|| {}).expect("room");
    let ds = Dataset::open(tmp.path()).expect("dataset");
    let train_rays = rays_of(&ds.train, &ds.intrinsics);
    let test_rays = rays_of(&ds.test, &ds.intrinsics);
    // Bounds from the training depths, as `hrapr field train` takes them.
    let mut lo = [f32::MAX; 3];
    let mut hi = [f32::MIN; 3];
    let mut far: f32 = 0.0;
    for i in 0..train_rays.o.len() {
        let z = train_rays.depth[i];
        if z <= 0.0 {
            continue;
        }
        far = far.max(z);
        for a in 0..3 {
            let p = train_rays.o[i][a] + z * train_rays.d[i][a];
            lo[a] = lo[a].min(p - 0.3);
            hi[a] = hi[a].max(p + 0.3);
        }
    }
    let render = RenderConfig {
        height: H,
        width: W,
        near: 0.05,
        far: (far * 1.15) as f64,
        samples: SAMPLES,
    };
    let dev = Device::flex().autodiff();
    let grid_cfg = FieldConfig {
        resolutions: vec![16, 32, 64],
        feature_dim: 16,
        bounds_min: lo.map(|v| v as f64),
        bounds_max: hi.map(|v| v as f64),
        isotropic: false,
        background: false,
    };
    let mlp_cfg = PeMlpConfig {
        frequencies: 10,
        width: 128,
        depth: 4,
        feature_dim: 16,
    };
    println!(
        "room: {} training rays, {} held-out rays; {secs:.0} s per representation, {RAYS} rays × {SAMPLES} samples a step",
        train_rays.o.len(),
        test_rays.o.len()
    );
    println!("| representation | time (s) | steps | held-out PSNR (dB) | depth L1 (m) |");
    println!("|---|---|---|---|---|");
    let warm = || {
        let mut levels = initial_levels(&grid_cfg);
        let t0 = Instant::now();
        let surface = (0..train_rays.o.len())
            .filter(|&i| train_rays.depth[i] > 0.0)
            .map(|i| SurfacePoint {
                point: [0, 1, 2].map(|a| {
                    (train_rays.o[i][a] + train_rays.depth[i] * train_rays.d[i][a]) as f64
                }),
                rgb: &train_rays.rgb[i],
                features: &[],
            });
        warm_start(&mut levels, &grid_cfg, surface);
        eprintln!("warm start: {:.2} s", t0.elapsed().as_secs_f64());
        FeatureField::from_levels(&grid_cfg, levels, &dev)
    };
    // Grids at their rate, with and without the depth band.
    let grids = |field: FeatureField, band: f64| {
        train(
            field,
            0.02,
            band,
            secs,
            &train_rays,
            &test_rays,
            &render,
            &dev,
        )
    };
    let cold = || FeatureField::new(&grid_cfg, &dev);
    let runs: Vec<Run<'_>> = vec![
        (
            "grids, depth warm start (lr 0.02)",
            Box::new(|| grids(warm(), 0.0)),
        ),
        (
            "grids, depth warm start, depth band ±0.3 m",
            Box::new(|| grids(warm(), 0.3)),
        ),
        (
            "grids, cold start, depth band ±0.3 m",
            Box::new(|| grids(cold(), 0.3)),
        ),
        (
            "grids 16³/32³/64³, cold start (lr 0.02)",
            Box::new(|| grids(cold(), 0.0)),
        ),
        (
            "PE-MLP 10 freq, 4 × 128 (lr 5e-4)",
            Box::new(|| {
                train(
                    PeMlpField::new(&mlp_cfg, lo, hi, &dev),
                    5e-4,
                    0.0,
                    secs,
                    &train_rays,
                    &test_rays,
                    &render,
                    &dev,
                )
            }),
        ),
    ];
    // HRAPR_COMPARE_RUNS=word,word: only the runs whose name contains one of the words.
    let only: Vec<String> = std::env::var("HRAPR_COMPARE_RUNS")
        .map(|s| s.split(',').map(str::to_string).collect())
        .unwrap_or_default();
    for (name, run) in runs {
        if !only.is_empty() && !only.iter().any(|w| name.contains(w.as_str())) {
            continue;
        }
        for (t, step, psnr, dl1) in run() {
            println!("| {name} | {t:.0} | {step} | {psnr:.2} | {dl1:.3} |");
        }
    }
}
