//! DFNet: parity with the authors' PyTorch module and loading of their checkpoint layout.
//!
//! `scripts/dfnet_reference.py` builds the authors' `DFNet` (VGG-16) with every tensor set by
//! a formula of its name and index, runs two images and stores the `state_dict`'s names and
//! shapes with the poses and a sample of the feature maps. This test writes the same tensors
//! under the same names into a `.safetensors` file, loads it through [`DfNet::load`] (which
//! must use every tensor and miss none) and compares the outputs.

mod common;

use burn::tensor::{Device, Tensor};
use common::{fixed_images, max_diff, write_checkpoint, Key};
use hrapr_learn::data::to_vec;
use hrapr_learn::dfnet::{DfBackbone, DfNet, DfNetConfig};
use hrapr_learn::WeightsError;

#[derive(serde::Deserialize)]
struct Reference {
    image_size: usize,
    feature_size: (usize, usize),
    keys: Vec<Key>,
    pose: Vec<Vec<f32>>,
    maps: Vec<MapSample>,
}

#[derive(serde::Deserialize)]
struct MapSample {
    /// Every pixel of a few channels, `[B, H, W]` flattened.
    channels: std::collections::BTreeMap<usize, Vec<f32>>,
    /// Every channel's mean over the pixels, `[B, C]` flattened.
    channel_means: Vec<f32>,
}

fn reference() -> Reference {
    serde_json::from_str(include_str!("data/dfnet_reference.json")).unwrap()
}

/// The script's input (`fixed_images · 0.5 + 0.5`, in [0, 1]) normalised as the authors'
/// forward does, so that hrapr's network takes it as it takes `data::load_batch`'s images.
fn normalised_images(reference: &Reference, device: &Device) -> Tensor<4> {
    let x = fixed_images(2, reference.image_size, device) * 0.5 + 0.5;
    let mean = Tensor::<1>::from_floats([0.485, 0.456, 0.406], device).reshape([1, 3, 1, 1]);
    let std = Tensor::<1>::from_floats([0.229, 0.224, 0.225], device).reshape([1, 3, 1, 1]);
    (x - mean) / std
}

fn vgg_config(reference: &Reference) -> DfNetConfig {
    DfNetConfig {
        feature_size: reference.feature_size,
        ..DfNetConfig::new(DfBackbone::Vgg16)
    }
}

#[test]
fn vgg16_dfnet_matches_the_authors_pytorch_module() {
    let reference = reference();
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let path = dir.path().join("dfnet.safetensors");
    write_checkpoint(&reference.keys, &path);
    let mut net = vgg_config(&reference).init(&device);
    net.load(&path).unwrap();
    let out = net.forward(normalised_images(&reference, &device), true);
    let d_pose = max_diff(&to_vec(out.pose), &reference.pose);
    let features = out.features.unwrap();
    assert_eq!(features.len(), reference.maps.len());
    let mut d_maps: f32 = 0.0;
    for (f, want) in features.into_iter().zip(&reference.maps) {
        let [b, c, h, w] = f.dims();
        assert_eq!((h, w), reference.feature_size);
        let means = to_vec(f.clone().mean_dim(3).mean_dim(2).reshape([b, c]));
        d_maps = d_maps.max(max_diff(&means, std::slice::from_ref(&want.channel_means)));
        for (&ch, values) in &want.channels {
            let got = to_vec(f.clone().slice([0..b, ch..ch + 1]).reshape([b, h * w]));
            d_maps = d_maps.max(max_diff(&got, std::slice::from_ref(values)));
        }
    }
    eprintln!("pose {d_pose:.1e}, feature maps {d_maps:.1e}");
    assert!(d_pose < 1e-4, "pose differs by {d_pose}");
    assert!(d_maps < 1e-4, "feature maps differ by {d_maps}");
}

#[test]
fn a_dfnet_checkpoint_that_does_not_fit_is_refused_by_name() {
    let reference = reference();
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();

    // The error of loading `keys` into the authors' network.
    let refusal = |keys: &[Key], file: &str| {
        let path = dir.path().join(file);
        write_checkpoint(keys, &path);
        vgg_config(&reference)
            .init(&device)
            .load(&path)
            .unwrap_err()
            .to_string()
    };

    let mut missing = reference.keys.clone();
    missing.retain(|k| k.name != "adaptation_layers.adapt_layer_1.3.running_var");
    let err = refusal(&missing, "missing.safetensors");
    assert!(err.contains("missing"), "{err}");
    assert!(err.contains("adapt_layer.1.norm.running_var"), "{err}");

    let mut extra = reference.keys.clone();
    extra.push(Key {
        name: "encoder.30.weight".into(),
        shape: vec![512, 512, 3, 3],
        dtype: "float32".into(),
    });
    let err = refusal(&extra, "extra.safetensors");
    assert!(err.contains("no place for"), "{err}");
    assert!(err.contains("encoder.30.weight"), "{err}");

    // The authors' checkpoint into hrapr's Lite0 variant: nothing fits.
    let path = dir.path().join("dfnet.safetensors");
    write_checkpoint(&reference.keys, &path);
    let err = DfNetConfig::new(DfBackbone::Lite0)
        .init(&device)
        .load(&path)
        .unwrap_err();
    assert!(matches!(err, WeightsError::Mismatch { .. }), "{err}");

    let err = vgg_config(&reference)
        .init(&device)
        .load(&dir.path().join("absent.pth"))
        .unwrap_err();
    assert!(matches!(err, WeightsError::Missing { .. }), "{err}");
}

#[test]
fn the_lite0_dfnet_taps_strides_2_4_16() {
    let device = Device::flex();
    let cfg = DfNetConfig {
        feature_size: (6, 10),
        ..DfNetConfig::new(DfBackbone::Lite0)
    };
    let net: DfNet = cfg.init(&device);
    let (taps, pooled) = net.encode(Tensor::ones([1, 3, 96, 160], &device));
    let dims = taps.map(|t| t.dims());
    assert_eq!(dims, [[1, 16, 48, 80], [1, 24, 24, 40], [1, 112, 6, 10]]);
    for (d, s) in dims.iter().zip(DfBackbone::Lite0.tap_strides()) {
        assert_eq!((d[2] * s, d[3] * s), (96, 160));
    }
    assert_eq!(pooled.dims(), [1, 1280]);
    let out = net.forward(Tensor::ones([1, 3, 96, 160], &device), true);
    assert_eq!(out.pose.dims(), [1, 12]);
    let f = out.features.unwrap();
    assert_eq!(f.len(), 3);
    for m in &f {
        assert_eq!(m.dims(), [1, 128, 6, 10]);
    }
    assert!(net
        .forward(Tensor::ones([1, 3, 96, 160], &device), false)
        .features
        .is_none());
}
