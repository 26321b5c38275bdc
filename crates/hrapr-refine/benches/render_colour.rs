//! One synthetic view for DFNet's training at the demo's size (120 × 160 rays, 48 samples,
//! grids 16³/32³/64³ with 16 features): [`FrozenField::render_colour`] (density and colour
//! only, early termination) against burn's `render_view` of the same field (every channel,
//! every sample), its independent peer.
//!
//! `cargo bench --workspace --bench render_colour`

mod common;
use burn::tensor::{Device, Tensor, TensorData};
use criterion::{criterion_group, criterion_main, Criterion};
use hrapr_geometry::{Intrinsics, Pose};
use hrapr_refine::field::FeatureField;
use hrapr_refine::frozen::FrozenField;
use hrapr_refine::render::{directions_tensor, render_view, RenderConfig};
use std::time::Duration;

fn render_colour(c: &mut Criterion) {
    let cfg = common::room_field_config();
    let device = Device::flex();
    // A slab across the box, where rays stop about where they stop in a fitted room.
    let field = FeatureField::from_fn(&cfg, &device, |_, p, out| {
        out[0] = if (p[2] - 1.2).abs() < 0.2 { 4.0 } else { -6.0 };
        for (k, v) in out.iter_mut().enumerate().skip(1) {
            *v = (p[0] * k as f32 + p[1]).sin();
        }
    });
    let k = Intrinsics::seven_scenes_like(320, 240);
    let render = RenderConfig {
        height: 120,
        width: 160,
        near: 0.1,
        far: 6.0,
        samples: 48,
    };
    let pose = Pose::from_centre_wxyz([0.2, 1.3, -2.5], [1.0, 0.0, 0.0, 0.0]).unwrap();
    let frozen = FrozenField::new(&field, &k, render);
    let dirs = directions_tensor(&k, &render, &device);
    let r = Tensor::<2>::from_data(
        TensorData::new(vec![1f32, 0., 0., 0., 1., 0., 0., 0., 1.], [3, 3]),
        &device,
    );
    let t = Tensor::<1>::from_data(TensorData::new(vec![0.2f32, 1.3, -2.5], [3]), &device);
    let mut group = c.benchmark_group("synthetic_view_120x160x48");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(8));
    group.bench_function("render_colour", |b| b.iter(|| frozen.render_colour(&pose)));
    group.bench_function("burn render_view", |b| {
        b.iter(|| {
            let out = render_view(&field, r.clone(), t.clone(), &dirs, &render);
            hrapr_learn::data::to_vec(out.rgb)
        })
    });
    group.finish();
}

criterion_group!(benches, render_colour);
criterion_main!(benches);
