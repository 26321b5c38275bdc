//! Extraction throughput: the pooled-feature pass of EfficientNet-B0 and -Lite0 at 224×224,
//! batch 1 and 16, on burn's flex CPU backend (what `hrapr extract`, `hrapr db build --model`
//! and frozen-backbone training spend their time in). `scripts/bench_pytorch_extraction.py`
//! times PyTorch on the same inputs for the README's comparison.
//!
//! `cargo bench -p hrapr-learn --bench extraction`

use burn::tensor::{Device, Distribution, Tensor};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use hrapr_learn::data::to_vec;
use hrapr_learn::efficientnet::{EfficientNet, EfficientNetKind};
use std::time::Duration;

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
                [batch, 3, 224, 224],
                Distribution::Normal(0.0, 1.0),
                &device,
            );
            g.throughput(Throughput::Elements(batch as u64));
            g.bench_with_input(BenchmarkId::new(kind.name(), batch), &batch, |b, _| {
                b.iter(|| to_vec(net.pooled(x.clone())))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, extraction);
criterion_main!(benches);
