//! One pose-mode refinement step at the default render grid (30×40 rays, 48 samples, grids
//! 16³/32³/64³ with 16 features): the loss and its twist gradient by hand ([`FrozenField`], with
//! and without early ray termination) against the same through burn's autodiff, and a
//! Levenberg–Marquardt step's terms (sharp and blurred); then the same by hand at NeFeS's own
//! grid, 60×80 rays with 64 samples.
//!
//! `cargo bench --workspace --bench refine_step`
//!
//! The field is synthetic — a room-sized box with a dense slab across the view — so that rays
//! terminate about where they do in a fitted room; the cost of a step does not depend on the
//! values otherwise.

mod common;
use burn::tensor::Device;
use criterion::{criterion_group, criterion_main, Criterion};
use hrapr_geometry::{Intrinsics, Pose};
use hrapr_learn::efficientnet::{EfficientNet, EfficientNetKind};
use hrapr_refine::dense::DenseExtractor;
use hrapr_refine::field::{FeatureField, FieldConfig};
use hrapr_refine::frozen::FrozenField;
use hrapr_refine::refine::{FieldRefiner, PoseModeConfig};
use hrapr_refine::render::RenderConfig;
use nalgebra::{Point3, UnitQuaternion};
use std::time::Duration;

fn slab_field(cfg: &FieldConfig, device: &Device) -> FeatureField {
    FeatureField::from_fn(cfg, device, |_, p, out| {
        // A slab of high density across z ≈ 0.7 of the box.
        out[0] = if (p[2] - 0.7).abs() < 0.05 { 4.0 } else { -6.0 };
        for (k, v) in out.iter_mut().enumerate().skip(1) {
            *v = (3.0 * p[0] * k as f32 + 2.0 * p[1]).sin() / 3.0;
        }
    })
}

fn refine_step(c: &mut Criterion) {
    let device = Device::flex();
    let ad = device.clone().autodiff();
    let cfg = common::room_field_config();
    let field = slab_field(&cfg, &ad);
    let k = Intrinsics {
        width: 320,
        height: 240,
        fx: 260.0,
        fy: 260.0,
        cx: 160.0,
        cy: 120.0,
    };
    let render = RenderConfig {
        height: 30,
        width: 40,
        near: 0.1,
        far: 6.0,
        samples: 48,
    };
    let frozen = FrozenField::new(&field, &k, render);
    let exact = frozen.clone().with_cutoff(0.0);
    let g = DenseExtractor::new(EfficientNet::new(EfficientNetKind::Lite0, &device), &device);
    let refiner = FieldRefiner::new(field, g, &k, render, PoseModeConfig::indoor(), &ad);
    let pose = Pose::new(
        Point3::new(0.1, 1.2, -2.0),
        UnitQuaternion::from_euler_angles(0.05, -0.1, 0.02),
    );
    let target: Vec<f32> = (0..1200 * 16)
        .map(|i| (i * 37 % 101) as f32 / 50.0 - 1.0)
        .collect();

    let mut grp = c.benchmark_group("refine_step_30x40x48");
    grp.sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(8));
    grp.bench_function("by_hand", |b| {
        b.iter(|| frozen.loss_and_gradient(&target, &pose, true))
    });
    grp.bench_function("by_hand_every_sample", |b| {
        b.iter(|| exact.loss_and_gradient(&target, &pose, true))
    });
    // A Levenberg–Marquardt step: the rendering with Jacobians plus the Gauss–Newton matrix
    // (and, in the coarse-to-fine phase, blurring maps and Jacobians at σ = 4 px).
    grp.bench_function("lm_step", |b| {
        b.iter(|| {
            let maps = frozen.render(&pose, true);
            frozen.gauss_newton(&maps, &target, 0.0)
        })
    });
    grp.bench_function("lm_step_blurred_sigma4", |b| {
        b.iter(|| {
            let maps = frozen.render(&pose, true);
            frozen.gauss_newton(&maps, &target, 4.0)
        })
    });
    grp.bench_function("burn_autodiff", |b| {
        b.iter(|| refiner.loss_and_gradient_autodiff(&target, &pose, true))
    });
    grp.finish();

    // NeFeS renders 60×80 feature maps.
    let nefes = RenderConfig {
        height: 60,
        width: 80,
        samples: 64,
        ..render
    };
    let frozen = FrozenField::new(&slab_field(&cfg, &ad), &k, nefes);
    let target: Vec<f32> = (0..60 * 80 * 16)
        .map(|i| (i * 37 % 101) as f32 / 50.0 - 1.0)
        .collect();
    let mut grp = c.benchmark_group("refine_step_60x80x64");
    grp.sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(8));
    grp.bench_function("by_hand", |b| {
        b.iter(|| frozen.loss_and_gradient(&target, &pose, true))
    });
    grp.bench_function("lm_step", |b| {
        b.iter(|| {
            let maps = frozen.render(&pose, true);
            frozen.gauss_newton(&maps, &target, 0.0)
        })
    });
    grp.finish();
}

criterion_group!(benches, refine_step);
criterion_main!(benches);
