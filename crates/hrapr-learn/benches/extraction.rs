//! Extraction throughput: EfficientNet-B0 and -Lite0 at 224×224, batch 1 and 16, on burn's flex
//! CPU backend (the pooled-feature pass that training's caches and `TrainedModel::infer` run) and
//! on tract (the whole PoseNet of [`hrapr_learn::tract::TractPoseNet`], one image per core, which
//! `hrapr extract` and `hrapr predict` run). `scripts/bench_pytorch_extraction.py` times PyTorch on
//! the same inputs for the README's comparison.
//!
//! `cargo bench -p hrapr-learn --bench extraction`

use burn::tensor::{Device, Distribution, Tensor};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use hrapr_learn::data::{to_vec, ImageTransform, PoseNormalizer};
use hrapr_learn::efficientnet::{EfficientNet, EfficientNetKind};
use hrapr_learn::model::{save_module, ModelConfig, ModelDir};
use hrapr_learn::posenet::PoseHead;
use hrapr_learn::tract::TractPoseNet;
use rayon::prelude::*;
use std::path::Path;
use std::time::Duration;

const SIZE: usize = 224;

fn extraction(c: &mut Criterion) {
    let device = Device::flex();
    let mut g = c.benchmark_group("extraction_224");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(15));
    for kind in [EfficientNetKind::B0, EfficientNetKind::Lite0] {
        let net = EfficientNet::new(kind, &device);
        for batch in [1usize, 16] {
            let x: Tensor<4> = Tensor::random(
                [batch, 3, SIZE, SIZE],
                Distribution::Normal(0.0, 1.0),
                &device,
            );
            g.throughput(Throughput::Elements(batch as u64));
            g.bench_with_input(
                BenchmarkId::new(format!("burn/{}", kind.name()), batch),
                &batch,
                |b, _| b.iter(|| to_vec(net.pooled(x.clone()))),
            );
        }
        let tmp = tempfile::tempdir().unwrap();
        write_model(&net, kind, tmp.path());
        let tract = TractPoseNet::load(tmp.path()).unwrap();
        for batch in [1usize, 16] {
            let images: Vec<Vec<f32>> = (0..batch)
                .map(|i| {
                    (0..3 * SIZE * SIZE)
                        .map(|k| ((k * 31 + i * 7) % 97) as f32 / 48.0 - 1.0)
                        .collect()
                })
                .collect();
            g.throughput(Throughput::Elements(batch as u64));
            g.bench_with_input(
                BenchmarkId::new(format!("tract/{}", kind.name()), batch),
                &batch,
                |b, _| {
                    // As `TractPoseNet::infer` runs them: one image over both cores, several
                    // side by side.
                    b.iter(|| match images.as_slice() {
                        [x] => hrapr_onnx::multithreaded(|| tract.forward(x).unwrap().embedding[0]),
                        _ => images
                            .par_iter()
                            .map(|x| tract.forward(x).unwrap().embedding[0])
                            .sum::<f32>(),
                    })
                },
            );
        }
    }
    g.finish();
}

/// A model folder holding `backbone` under a random head.
fn write_model(backbone: &EfficientNet, kind: EfficientNetKind, dir: &Path) {
    let paths = ModelDir(dir.to_path_buf());
    save_module(backbone, &paths.backbone()).unwrap();
    save_module(&PoseHead::new(0.0, -3.0, &Device::flex()), &paths.head()).unwrap();
    let config = ModelConfig::imported(
        kind,
        ImageTransform {
            resize_short: SIZE as u32,
            crop: SIZE as u32,
            jitter: 0.0,
        },
        PoseNormalizer {
            mean: [0.0; 3],
            scale: 1.0,
        },
        "bench",
    );
    std::fs::write(paths.config(), serde_json::to_string(&config).unwrap()).unwrap();
}

criterion_group!(benches, extraction);
criterion_main!(benches);
