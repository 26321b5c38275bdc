//! One field-training step at the demo's size (1024 rays × 48 samples, grids 16³/32³/64³ with
//! 16 features, exposure and depth on): the gradient by hand ([`GridStep`], the CPU default of
//! `hrapr field train`) against the same step through burn's autodiff and Adam ([`BurnStep`]).
//!
//! `cargo bench --workspace --bench field_step`
//!
//! The field starts as a slab across the box (rays stop about where they stop in a fitted
//! room); the rays start at one side and look across it.

mod common;
use burn::tensor::Device;
use criterion::{criterion_group, criterion_main, Criterion};
use hrapr_refine::field::initial_levels;
use hrapr_refine::fit::step::{BurnStep, GridStep, LossWeights, RayBatch};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::time::Duration;

fn batch(b: usize, k: usize, d: usize) -> RayBatch {
    let mut rng = StdRng::seed_from_u64(1);
    let mut batch = RayBatch::default();
    for _ in 0..b {
        batch
            .origins
            .extend([rng.random_range(-2.0..2.0), 1.3, -2.8]);
        batch.dirs.extend([
            rng.random_range(-0.6..0.6),
            rng.random_range(-0.4..0.4),
            1.0,
        ]);
        let step = 5.9 / k as f32;
        batch
            .z
            .extend((0..k).map(|j| 0.1 + (j as f32 + rng.random::<f32>()) * step));
        batch.histograms.extend([0.1f32; 10]);
        batch.rgb.extend((0..3).map(|_| rng.random::<f32>()));
        batch
            .features
            .extend((0..d).map(|_| rng.random::<f32>() - 0.5));
        batch.depth.push(rng.random_range(2.0..5.0));
    }
    batch
}

fn field_step(c: &mut Criterion) {
    let cfg = common::room_field_config();
    let mut levels = initial_levels(&cfg);
    let ch = cfg.channels();
    let r = 64;
    for (i, v) in levels[2].chunks_mut(ch).enumerate() {
        let z = i / (r * r);
        v[0] = if (z as f32 / (r - 1) as f32 - 0.7).abs() < 0.05 {
            4.0
        } else {
            -6.0
        };
    }
    let batch = batch(1024, 48, cfg.feature_dim);
    let w = LossWeights {
        feature: 1.0,
        depth: Some(0.2),
        exposure: true,
    };
    let mut group = c.benchmark_group("field_step_1024x48");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(8));
    let mut hand = GridStep::new(&cfg, levels.clone());
    group.bench_function("by hand", |b| b.iter(|| hand.step(&batch, &w, 0.01)));
    let mut burn = BurnStep::new(&cfg, levels, &Device::flex());
    group.bench_function("burn autodiff", |b| b.iter(|| burn.step(&batch, &w, 0.01)));
    group.finish();
}

criterion_group!(benches, field_step);
criterion_main!(benches);
