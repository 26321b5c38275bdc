//! The refiner's maths and behaviour: the pose gradient from autodiff against finite
//! differences, and on a field fitted to a generated room, the loss being lowest at the true pose
//! and the refiner moving a perturbed pose towards it. Clear errors for a field of another scene.

use burn::tensor::Device;
use hrapr_geometry::{rotation_error_deg, translation_error_m, Intrinsics, Pose};
use hrapr_io::dataset::{load_rgb, Dataset};
use hrapr_learn::efficientnet::{EfficientNet, EfficientNetKind};
use hrapr_learn::weights::{cache_dir, fetch_lite0, load_backbone};
use hrapr_refine::dense::DenseExtractor;
use hrapr_refine::field::{FeatureField, FieldConfig};
use hrapr_refine::field_dir::{save_field, train_fingerprint, FieldMeta, LoadedField};
use hrapr_refine::fit::{fit_field, FieldTrainConfig};
use hrapr_refine::frozen::FrozenField;
use hrapr_refine::refine::{FieldRefiner, PoseModeConfig, PoseOptimizer, Query, Refiner};
use hrapr_refine::render::RenderConfig;
use hrapr_refine::twist::apply_twist;
use hrapr_synth::generate::{generate, SynthConfig};
use hrapr_synth::scene::SceneKind;
use indicatif::ProgressBar;
use nalgebra::{Point3, UnitQuaternion, Vector3};

/// A smooth field: sinusoids of position in every channel, a density blob in the middle.
fn smooth_field(cfg: &FieldConfig, device: &Device) -> FeatureField {
    let levels = cfg.resolutions.len() as f32;
    FeatureField::from_fn(cfg, device, |_, p, out| {
        let d2 = (p[0] - 0.5).powi(2) + (p[1] - 0.5).powi(2) + (p[2] - 0.6).powi(2);
        out[0] = 6.0 * (-d2 / 0.05).exp() - 1.0;
        for (k, v) in out.iter_mut().enumerate().skip(1) {
            *v = (3.0 * p[0] * k as f32 + 2.0 * p[1] - p[2] * (k as f32 * 0.7)).sin() / levels;
        }
    })
}

/// The small smooth field, a refiner over it, a pose looking into the blob and a target map.
fn small_problem() -> (FieldRefiner, FrozenField, Pose, Vec<f32>) {
    small_problem_in(FieldConfig {
        resolutions: vec![8, 16],
        feature_dim: 4,
        bounds_min: [-2.0, -2.0, -2.0],
        bounds_max: [2.0, 2.0, 2.0],
        isotropic: false,
        background: false,
    })
}

/// The same problem in the box and grids of `cfg`.
fn small_problem_in(cfg: FieldConfig) -> (FieldRefiner, FrozenField, Pose, Vec<f32>) {
    let device = Device::flex();
    let ad = device.clone().autodiff();
    let field = smooth_field(&cfg, &ad);
    problem_over(field, &device, &ad)
}

/// The small problem's camera and render grid.
fn problem_camera() -> (Intrinsics, RenderConfig) {
    let k = Intrinsics {
        width: 64,
        height: 48,
        fx: 50.0,
        fy: 50.0,
        cx: 32.0,
        cy: 24.0,
    };
    let render = RenderConfig {
        height: 6,
        width: 8,
        near: 0.2,
        far: 2.0,
        samples: 24,
    };
    (k, render)
}

/// The problem over `field`.
fn problem_over(
    field: FeatureField,
    device: &Device,
    ad: &Device,
) -> (FieldRefiner, FrozenField, Pose, Vec<f32>) {
    let (k, render) = problem_camera();
    let exact = FrozenField::new(&field, &k, render).with_cutoff(0.0);
    let g = DenseExtractor::new(EfficientNet::new(EfficientNetKind::Lite0, device), device);
    let refiner = FieldRefiner::new(field, g, &k, render, PoseModeConfig::indoor(), ad);
    // The camera looks along +z from z = −0.9 towards the blob; every sample stays in the box
    // (no density cut-off for finite differences to jump over).
    let pose = Pose::new(
        Point3::new(0.05, -0.03, -0.9),
        UnitQuaternion::from_euler_angles(0.05, -0.04, 0.02),
    );
    let target: Vec<f32> = (0..48 * 4)
        .map(|i| (i * 37 % 101) as f32 / 50.0 - 1.0)
        .collect();
    (refiner, exact, pose, target)
}

/// Largest |central difference − gradient| / |gradient| over the six twist coordinates.
fn finite_difference_gap(loss: impl Fn(&Pose) -> f64, pose: &Pose, grad: &[f64; 6]) -> f64 {
    let eps = 1e-3;
    let norm = grad.iter().map(|g| g * g).sum::<f64>().sqrt();
    assert!(
        norm > 1e-4,
        "a zero gradient would pass any comparison: {grad:?}"
    );
    let mut worst: f64 = 0.0;
    for i in 0..6 {
        let mut d = [0.0; 6];
        d[i] = eps;
        let plus = apply_twist(pose, [d[0], d[1], d[2]], [d[3], d[4], d[5]]);
        d[i] = -eps;
        let minus = apply_twist(pose, [d[0], d[1], d[2]], [d[3], d[4], d[5]]);
        let fd = (loss(&plus) - loss(&minus)) / (2.0 * eps);
        worst = worst.max((fd - grad[i]).abs() / norm);
    }
    worst
}

#[test]
fn autodiff_pose_gradient_matches_finite_differences() {
    let (refiner, _, pose, target) = small_problem();
    let (l0, grad) = refiner.loss_and_gradient_autodiff(&target, &pose, true);
    assert!(l0.is_finite() && l0 > 0.0);
    let grad = grad.unwrap();
    let worst = finite_difference_gap(
        |p| refiner.loss_and_gradient_autodiff(&target, p, false).0,
        &pose,
        &grad,
    );
    assert!(
        worst < 0.05,
        "largest |finite difference − autodiff| / |gradient| = {worst:.4} (gradient {grad:?})"
    );
}

#[test]
fn hand_written_gradient_equals_autodiff_and_finite_differences() {
    hand_gradient_equals_autodiff(small_problem());
}

/// Grids whose sides have different voxel counts (near-cubic voxels in a flat box): the hand
/// kernel indexes and scales each axis as burn's trilinear interpolation does.
#[test]
fn isotropic_grids_give_the_same_gradient_by_hand_and_by_autodiff() {
    let cfg = FieldConfig {
        resolutions: vec![8, 16],
        feature_dim: 4,
        bounds_min: [-2.0, -1.2, -2.0],
        bounds_max: [2.0, 1.2, 2.0],
        isotropic: true,
        background: false,
    };
    let shapes = cfg.shapes();
    assert_eq!(
        shapes.iter().map(|s| s.0).collect::<Vec<_>>(),
        [[8, 6, 8], [16, 10, 16]]
    );
    hand_gradient_equals_autodiff(small_problem_in(cfg));
}

/// A background behind the box: rays leave it (the box ends before the farthest samples, and
/// its density away from the blob is ~0), so that what they see is mostly the background's
/// direction grid; the hand kernel's background term (through every sample's density and the
/// ray's direction) equals autodiff's and finite differences.
#[test]
fn a_background_gives_the_same_gradient_by_hand_and_by_autodiff() {
    let cfg = FieldConfig {
        resolutions: vec![8, 16],
        feature_dim: 4,
        bounds_min: [-2.0, -2.0, -2.0],
        bounds_max: [2.0, 2.0, 0.9],
        isotropic: false,
        background: true,
    };
    let device = Device::flex();
    let ad = device.clone().autodiff();
    let levels = cfg.resolutions.len() as f32;
    let mut field = FeatureField::from_fn(&cfg, &ad, |_, p, out| {
        let d2 = (p[0] - 0.5).powi(2) + (p[1] - 0.5).powi(2) + (p[2] - 0.45).powi(2);
        out[0] = (14.0 * (-d2 / 0.01).exp() - 8.0) / levels;
        for (k, v) in out.iter_mut().enumerate().skip(1) {
            *v = (3.0 * p[0] * k as f32 + 2.0 * p[1] - p[2] * (k as f32 * 0.7)).sin() / levels;
        }
    });
    // The background varies with direction in every channel.
    let (n, cb) = (8 * 8 * 8, cfg.background_channels());
    let bg: Vec<f32> = (0..n * cb)
        .map(|i| {
            let (v, ch) = (i / cb, i % cb);
            let (x, y, z) = ((v % 8) as f32, ((v / 8) % 8) as f32, (v / 64) as f32);
            (0.9 * x - 0.6 * y * (ch as f32 + 1.0) + 0.4 * z).sin()
        })
        .collect();
    field.background = Some(burn::module::Param::from_tensor(
        burn::tensor::Tensor::from_data(burn::tensor::TensorData::new(bg, [n, cb]), &ad),
    ));
    let mut bare = field.clone();
    bare.background = None;
    let problem = problem_over(field, &device, &ad);
    // The background shows: the rendering differs from the same field's without it.
    let (k, render) = problem_camera();
    let without = FrozenField::new(&bare, &k, render)
        .with_cutoff(0.0)
        .render(&problem.2, false);
    let with = problem.1.render(&problem.2, false);
    let gap: f32 = with
        .features
        .iter()
        .zip(&without.features)
        .map(|(a, b)| (a - b).abs())
        .sum::<f32>()
        / with.features.len() as f32;
    assert!(gap > 0.1, "mean |Δ| {gap}: the background hardly shows");
    hand_gradient_equals_autodiff(problem);
}

/// The colour [`FrozenField::render_colour`] composites is burn's `render_view` colour, with
/// and without a background.
#[test]
fn colour_rendering_equals_burns_render_view() {
    use burn::tensor::{Tensor, TensorData};
    use hrapr_refine::render::{directions_tensor, render_view};
    let device = Device::flex();
    for background in [false, true] {
        let cfg = FieldConfig {
            resolutions: vec![8, 16],
            feature_dim: 4,
            bounds_min: [-2.0, -2.0, -2.0],
            bounds_max: [2.0, 2.0, 0.9],
            isotropic: false,
            background,
        };
        let mut field = smooth_field(&cfg, &device);
        if background {
            let (n, cb) = (8 * 8 * 8, cfg.background_channels());
            let bg: Vec<f32> = (0..n * cb)
                .map(|i| ((i % 7) as f32 * 0.8 - (i / cb % 5) as f32 * 0.6).sin())
                .collect();
            field.background = Some(burn::module::Param::from_tensor(Tensor::from_data(
                TensorData::new(bg, [n, cb]),
                &device,
            )));
        }
        let (k, render) = problem_camera();
        let pose = Pose::new(
            Point3::new(0.05, -0.03, -0.9),
            UnitQuaternion::from_euler_angles(0.05, -0.04, 0.02),
        );
        let hand = FrozenField::new(&field, &k, render)
            .with_cutoff(0.0)
            .render_colour(&pose);
        let m = pose.rotation.to_rotation_matrix();
        let r: Vec<f32> = (0..9).map(|i| m[(i / 3, i % 3)] as f32).collect();
        let r = Tensor::<2>::from_data(TensorData::new(r, [3, 3]), &device);
        let t = Tensor::<1>::from_data(
            TensorData::new(
                vec![
                    pose.centre.x as f32,
                    pose.centre.y as f32,
                    pose.centre.z as f32,
                ],
                [3],
            ),
            &device,
        );
        let dirs = directions_tensor(&k, &render, &device);
        let burn_rgb = hrapr_learn::data::to_vec(render_view(&field, r, t, &dirs, &render).rgb);
        assert_eq!(hand.len(), burn_rgb.len());
        let worst = hand
            .iter()
            .zip(&burn_rgb)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        let spread = burn_rgb.iter().fold(0f32, |m, v| m.max(*v))
            - burn_rgb.iter().fold(1f32, |m, v| m.min(*v));
        assert!(spread > 0.05, "a flat image tests nothing");
        assert!(worst < 1e-5, "background {background}: off by {worst}");
    }
}

fn hand_gradient_equals_autodiff(
    (refiner, exact, pose, target): (FieldRefiner, FrozenField, Pose, Vec<f32>),
) {
    let (la, ga) = refiner.loss_and_gradient_autodiff(&target, &pose, true);
    let ga = ga.unwrap();
    let out = exact.loss_and_gradient(&target, &pose, true);
    assert!(
        (out.loss - la).abs() < 1e-5,
        "loss {} by hand, {la} by autodiff",
        out.loss
    );
    let norm = ga.iter().map(|g| g * g).sum::<f64>().sqrt();
    for q in 0..6 {
        assert!(
            (out.gradient[q] - ga[q]).abs() < 2e-3 * norm,
            "gradient by hand {:?} vs autodiff {ga:?}",
            out.gradient
        );
    }
    let worst = finite_difference_gap(
        |p| exact.loss_and_gradient(&target, p, false).loss,
        &pose,
        &out.gradient,
    );
    assert!(worst < 0.05, "finite differences off by {worst:.4}");
    // The loss alone is the same number as with the gradient.
    assert_eq!(
        exact.loss_and_gradient(&target, &pose, false).loss,
        out.loss
    );
    // The refiner's default early termination changes the loss by little here.
    let (lr, _) = refiner.loss_and_gradient(&target, &pose, false);
    assert!((lr - out.loss).abs() < 1e-3, "{lr} vs {}", out.loss);
}

#[test]
fn smoothed_gradient_matches_finite_differences_of_the_smoothed_loss() {
    let (_, exact, pose, target) = small_problem();
    let sigma = 1.5;
    let out = exact.loss_and_gradient_smoothed(&target, &pose, true, sigma);
    let sharp = exact.loss_and_gradient(&target, &pose, true);
    // Blurring changes the function: neither the loss nor the gradient is the sharp one's.
    assert!(
        (out.loss - sharp.loss).abs() > 1e-3,
        "{} vs {}",
        out.loss,
        sharp.loss
    );
    let worst = finite_difference_gap(
        |p| {
            exact
                .loss_and_gradient_smoothed(&target, p, false, sigma)
                .loss
        },
        &pose,
        &out.gradient,
    );
    assert!(worst < 0.05, "finite differences off by {worst:.4}");
    // σ = 0 is the sharp loss exactly.
    assert_eq!(
        exact.loss_and_gradient_smoothed(&target, &pose, true, 0.0),
        sharp
    );
}

#[test]
fn gauss_newton_matrix_equals_finite_difference_residual_jacobian() {
    let (_, exact, pose, target) = small_problem();
    let d = exact.feature_dim();
    let n = target.len() / d;
    for sigma in [0.0, 1.2] {
        let maps = exact.render(&pose, true);
        let gn = exact.gauss_newton(&maps, &target, sigma);
        // Independent: residuals f̂_c of blurred renderings at twisted poses, central
        // differences, then (1/D) Σ_c J_rᵀ J_r.
        let unit = |p: &Pose| -> Vec<f64> {
            let mut f = exact.render(p, false).features;
            hrapr_refine::frozen::gaussian_blur(&mut f, 6, 8, d, sigma);
            let mut out = vec![0.0; n * d];
            for c in 0..d {
                let norm = (0..n)
                    .map(|i| (f[i * d + c] as f64).powi(2))
                    .sum::<f64>()
                    .sqrt();
                for i in 0..n {
                    out[c * n + i] = f[i * d + c] as f64 / norm;
                }
            }
            out
        };
        let eps = 1e-3;
        let cols: Vec<Vec<f64>> = (0..6)
            .map(|q| {
                let mut dv = [0.0; 6];
                dv[q] = eps;
                let plus = unit(&apply_twist(
                    &pose,
                    [dv[0], dv[1], dv[2]],
                    [dv[3], dv[4], dv[5]],
                ));
                dv[q] = -eps;
                let minus = unit(&apply_twist(
                    &pose,
                    [dv[0], dv[1], dv[2]],
                    [dv[3], dv[4], dv[5]],
                ));
                plus.iter()
                    .zip(&minus)
                    .map(|(a, b)| (a - b) / (2.0 * eps))
                    .collect()
            })
            .collect();
        let mut worst: f64 = 0.0;
        let scale = (0..6).map(|a| gn.normal[a][a]).fold(0.0, f64::max);
        assert!(scale > 1e-6, "a zero matrix would pass: {:?}", gn.normal);
        for a in 0..6 {
            for b in 0..6 {
                let fd: f64 = cols[a]
                    .iter()
                    .zip(&cols[b])
                    .map(|(x, y)| x * y)
                    .sum::<f64>()
                    / d as f64;
                worst = worst.max((fd - gn.normal[a][b]).abs() / scale);
            }
        }
        assert!(
            worst < 0.02,
            "σ = {sigma}: JᵀJ off by {worst:.4} of its largest diagonal"
        );
        // Its gradient is the smoothed loss's.
        assert_eq!(
            gn.value,
            exact.loss_and_gradient_smoothed(&target, &pose, true, sigma)
        );
    }
}

fn pretrained_backbone(device: &Device) -> EfficientNet {
    let pth = fetch_lite0(&cache_dir())
        .unwrap_or_else(|e| panic!("the Lite0 weights are needed and could not be fetched: {e}"));
    let mut net = EfficientNet::new(EfficientNetKind::Lite0, device);
    load_backbone(&mut net, &pth, "lite0").unwrap();
    net
}

#[test]
fn on_a_fitted_room_the_loss_is_lowest_at_the_truth_and_refinement_moves_towards_it() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("room");
    let mut synth = SynthConfig::new(SceneKind::Room, 160, 12, 11);
    synth.width = 160;
    synth.height = 120;
    generate(&synth, &data, &|| {}).unwrap();
    let ds = Dataset::open(&data).unwrap();
    let device = Device::flex();
    let mut g = DenseExtractor::new(pretrained_backbone(&device), &device);
    let cfg = FieldTrainConfig {
        height: 15,
        width: 20,
        samples: 32,
        resolutions: vec![16, 32, 48],
        steps: 250,
        rays_per_step: 768,
        colour_steps: 30,
        ..Default::default()
    };
    let fitted = fit_field(&ds, &mut g, &cfg, &device, &ProgressBar::hidden()).unwrap();
    let last: f64 = fitted.history[fitted.history.len() - 20..]
        .iter()
        .map(|r| r.psnr)
        .sum::<f64>()
        / 20.0;
    assert!(
        last > 18.0,
        "the field did not fit the colours: PSNR {last:.1} dB"
    );

    // Saved and loaded, it refines: a training view perturbed by 12 cm and 4°.
    let dir = tmp.path().join("field");
    let meta = FieldMeta {
        format: FieldMeta::FORMAT,
        dataset: data.display().to_string(),
        train_fingerprint: train_fingerprint(&ds),
        intrinsics: ds.intrinsics,
        field: fitted.field_config.clone(),
        render: fitted.render,
        pca: fitted.pca.clone(),
        backbone: EfficientNetKind::Lite0,
        train: cfg,
        train_secs: 0.0,
        final_psnr: last,
        final_feature_l1: 0.0,
        extent: fitted.extent.clone(),
        units: ds.units,
    };
    save_field(
        &dir,
        &meta,
        &fitted.field,
        &g.into_backbone(),
        &fitted.history,
    )
    .unwrap();
    let loaded = LoadedField::load(&dir, &device).unwrap();
    loaded.check_dataset(&ds).unwrap();
    // NeFeS's Adam, and Levenberg–Marquardt with the coarse-to-fine blur.
    let mut lm = PoseModeConfig::indoor();
    lm.optimizer = PoseOptimizer::LevenbergMarquardt {
        max_rotation: 0.1,
        max_translation: 0.25,
    };
    (lm.blur_sigma, lm.blur_steps) = (2.0, 10);
    // The same, stopping once the pose is still for 3 steps.
    let mut lm_stop = lm;
    (
        lm_stop.stop_patience,
        lm_stop.stop_translation,
        lm_stop.stop_rotation,
    ) = (3, 0.005, 0.1);
    let mut stopped = 0;
    for mode in [PoseModeConfig::indoor(), lm, lm_stop] {
        let refiner = LoadedField::load(&dir, &device).unwrap().refiner(mode);
        eprintln!("{mode:?}");
        let mut improved = 0;
        let frames = [10usize, 50, 90, 130];
        for &i in &frames {
            let f = &ds.train[i];
            let img = load_rgb(f).unwrap();
            let axis = Vector3::new(0.3, 1.0, -0.2).normalize();
            let rot = UnitQuaternion::from_axis_angle(
                &nalgebra::Unit::new_normalize(axis),
                4f64.to_radians(),
            ) * f.pose.rotation;
            let start = Pose::new(f.pose.centre + Vector3::new(0.08, -0.05, 0.07), rot);
            let target = refiner.query_features(&img);
            let at_truth = refiner.loss_and_gradient(&target, &f.pose, false).0;
            let at_start = refiner.loss_and_gradient(&target, &start, false).0;
            assert!(
                at_truth < at_start,
                "frame {i}: loss at the true pose {at_truth:.4} ≥ at the perturbed one {at_start:.4}"
            );
            let out = refiner
                .refine(
                    &Query {
                        image: &img,
                        initial: start,
                    },
                    40,
                )
                .unwrap();
            let n = out.steps();
            if mode.stop_patience > 0 {
                // A stop leaves the pose still over the last `patience` steps.
                assert!(
                    n <= 40 && (n == 40 || mode.is_still(&out.poses)),
                    "{n} steps"
                );
                stopped += usize::from(n < 40);
            } else {
                assert_eq!(n, 40);
            }
            let end = out.pose_after(40, false);
            let (t0, r0) = (
                translation_error_m(&start, &f.pose),
                rotation_error_deg(&start, &f.pose),
            );
            let (t1, r1) = (
                translation_error_m(&end, &f.pose),
                rotation_error_deg(&end, &f.pose),
            );
            assert!(
                out.losses[n] < out.losses[0],
                "frame {i}: loss rose {:.4} → {:.4}",
                out.losses[0],
                out.losses[n]
            );
            if t1 < t0 && r1 < r0 {
                improved += 1;
            }
            eprintln!(
                "frame {i}: {t0:.3} m {r0:.2}° → {t1:.3} m {r1:.2}° in {n} steps, loss {:.4} → {:.4}",
                out.losses[0], out.losses[n]
            );
        }
        assert!(
            improved >= 3,
            "only {improved} of {} perturbed poses moved towards the truth",
            frames.len()
        );
    }
    assert!(
        stopped > 0,
        "no query came to rest within 40 Levenberg–Marquardt steps"
    );
    let refiner = loaded.refiner(PoseModeConfig::indoor());

    // A prediction outside the field's box: a clear error naming the position, no refinement.
    let f = &ds.train[0];
    let img = load_rgb(f).unwrap();
    let far_away = Pose::new(
        f.pose.centre + Vector3::new(50.0, 0.0, 0.0),
        f.pose.rotation,
    );
    let err = refiner
        .refine(
            &Query {
                image: &img,
                initial: far_away,
            },
            5,
        )
        .unwrap_err();
    assert!(
        matches!(err, hrapr_refine::RefineError::OutsideBounds { .. }),
        "{err}"
    );
    assert!(
        err.to_string().contains("outside the field's bounds"),
        "{err}"
    );

    // Another scene: a different seed gives other training poses.
    let other = tmp.path().join("other");
    let mut synth2 = SynthConfig::new(SceneKind::Room, 20, 4, 12);
    synth2.width = 64;
    synth2.height = 48;
    generate(&synth2, &other, &|| {}).unwrap();
    let loaded = LoadedField::load(&dir, &device).unwrap();
    let err = loaded
        .check_dataset(&Dataset::open(&other).unwrap())
        .unwrap_err()
        .to_string();
    assert!(err.contains("another scene"), "{err}");
}

#[test]
fn exposure_compensation_fits_images_whose_brightness_varies() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("room");
    let mut synth = SynthConfig::new(SceneKind::Room, 120, 4, 21);
    synth.width = 96;
    synth.height = 72;
    generate(&synth, &data, &|| {}).unwrap();
    let ds = Dataset::open(&data).unwrap();
    // Auto-exposure: each training image scaled by its own gain in 0.55 … 1.35.
    for (i, f) in ds.train.iter().enumerate() {
        let gain = 0.55 + 0.8 * ((i * 7919) % 97) as f32 / 96.0;
        let mut img = load_rgb(f).unwrap();
        for p in img.pixels_mut() {
            p.0 = p.0.map(|v| (v as f32 * gain).min(255.0) as u8);
        }
        img.save(&f.image).unwrap();
    }
    let device = Device::flex();
    let fit = |exposure: bool| {
        let mut g =
            DenseExtractor::new(EfficientNet::new(EfficientNetKind::Lite0, &device), &device);
        let cfg = FieldTrainConfig {
            height: 9,
            width: 12,
            samples: 24,
            resolutions: vec![8, 16, 32],
            feature_dim: 4,
            steps: 300,
            rays_per_step: 512,
            colour_steps: 300,
            exposure,
            ..Default::default()
        };
        let fitted = fit_field(&ds, &mut g, &cfg, &device, &ProgressBar::hidden()).unwrap();
        let tail = &fitted.history[fitted.history.len() - 50..];
        tail.iter().map(|r| r.psnr).sum::<f64>() / tail.len() as f64
    };
    let (with, without) = (fit(true), fit(false));
    eprintln!("PSNR with exposure compensation {with:.2} dB, without {without:.2} dB");
    assert!(
        with > without + 1.0,
        "exposure compensation did not help: {with:.2} dB with, {without:.2} dB without"
    );
}
