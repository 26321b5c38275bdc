//! MS-Transformer's cost on the CPU: inference of one image through the whole network at
//! 224 × 224 on burn flex and on tract, and a training step (forward, backward, Adam) of the
//! transformers and heads on cached backbone maps, batch 8, for 224 and 128 pixel inputs (the
//! orientation encoder attends over 784 and 256 tokens), both as burn's autodiff runs it and as
//! training runs it (`tape`: the transformers' forward and backward by hand). These figures size MS-Transformer's training here.
//!
//! `cargo bench --workspace --bench mstransformer`

use std::time::Duration;

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use hrapr_learn::data::to_vec;
use hrapr_learn::data::ImageTransform;
use hrapr_learn::loss::pose_loss;
use hrapr_learn::mstransformer::tract::TractMsTransformer;
use hrapr_learn::mstransformer::train::{MsStep, MsTrainConfig};
use hrapr_learn::mstransformer::{MsTransformer, MsTransformerConfig};

const SCENES: usize = 4;
const BATCH: usize = 8;

fn inference(c: &mut Criterion) {
    let device = Device::flex();
    let config = MsTransformerConfig::new(SCENES);
    let net = config.init(&device);
    let x: Tensor<4> = Tensor::random([1, 3, 224, 224], Distribution::Normal(0.0, 1.0), &device);
    let mut g = c.benchmark_group("mstransformer_inference");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(10));
    g.throughput(Throughput::Elements(1));
    g.bench_function("burn/224/1", |b| {
        b.iter(|| to_vec(net.forward(x.clone(), None).unwrap().pose))
    });
    // The same network as an ONNX graph on tract (the CPU's default engine), one image over
    // both cores as `hrapr predict` runs a lone image.
    let transform = ImageTransform {
        resize_short: 224,
        crop: 224,
        jitter: 0.0,
    };
    let tract = TractMsTransformer::new(&net, &config, transform).unwrap();
    let image = to_vec(x.clone());
    g.bench_function("tract/224/1", |b| {
        b.iter(|| hrapr_onnx::multithreaded(|| tract.forward(&image).unwrap().pose))
    });
    g.finish();
}

/// One optimisation step of the learnable-weight pose loss plus the scene's NLL.
fn step(
    net: MsTransformer,
    optim: &mut ModuleOptimizer,
    (r3, r4): (&Tensor<4>, &Tensor<4>),
    scenes: &[usize],
) -> MsTransformer {
    let device = r3.device();
    let out = net
        .forward_maps(r3.clone(), r4.clone(), Some(scenes))
        .unwrap();
    let b = scenes.len();
    let position = out.pose.clone().narrow(1, 0, 3);
    let quaternion = out.pose.narrow(1, 3, 4);
    let target_x = Tensor::<2>::zeros([b, 3], &device);
    let target_q = Tensor::<2>::from_data(
        TensorData::new([1.0f32, 0.0, 0.0, 0.0].repeat(b), [b, 4]),
        &device,
    );
    let zero = Tensor::<1>::zeros([1], &device);
    let pose = pose_loss(
        position,
        quaternion,
        target_x,
        target_q,
        zero.clone(),
        zero - 3.0,
    );
    let idx = Tensor::<2, Int>::from_data(
        TensorData::new(scenes.iter().map(|&s| s as i64).collect(), [b, 1]),
        &device,
    );
    let nll = out.scene_log_probs.gather(1, idx).mean().neg();
    let loss = pose.total + nll;
    let grads = GradientsParams::from_grads(loss.backward(), &net);
    optim.step(1e-4, net, grads)
}

fn training(c: &mut Criterion) {
    let ad = Device::flex().autodiff();
    let mut g = c.benchmark_group("mstransformer_train_step");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(3))
        .measurement_time(Duration::from_secs(20));
    for size in [224usize, 128] {
        let mut net = Some(MsTransformerConfig::new(SCENES).init(&ad));
        let mut optim: ModuleOptimizer = AdamConfig::new().init();
        let r3: Tensor<4> = Tensor::random(
            [BATCH, 40, size / 8, size / 8],
            Distribution::Normal(0.0, 1.0),
            &ad,
        );
        let r4: Tensor<4> = Tensor::random(
            [BATCH, 112, size / 16, size / 16],
            Distribution::Normal(0.0, 1.0),
            &ad,
        );
        let scenes: Vec<usize> = (0..BATCH).map(|i| i % SCENES).collect();
        g.throughput(Throughput::Elements(BATCH as u64));
        g.bench_with_input(BenchmarkId::new("burn/cached-maps", size), &size, |b, _| {
            b.iter(|| {
                let n = net.take().unwrap();
                net = Some(step(n, &mut optim, (&r3, &r4), &scenes));
            })
        });
        // Training's own step: the transformers' pass by hand, the rest in burn.
        let mut hand = MsStep::new(
            MsTransformerConfig::new(SCENES).init(&ad),
            &MsTrainConfig::default(),
            &ad,
        );
        let targets = vec![[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]; BATCH];
        g.bench_with_input(BenchmarkId::new("tape/cached-maps", size), &size, |b, _| {
            b.iter(|| {
                hand.step((r3.clone(), r4.clone()), &scenes, &targets, 1e-4)
                    .unwrap()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, inference, training);
criterion_main!(benches);
