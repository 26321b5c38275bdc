//! DFNet (Chen et al., ECCV 2022) as a burn module: a pose regressor whose encoder also gives
//! dense feature maps, so that a rendering of the scene at the predicted pose can be matched to
//! the image ("direct feature matching").
//!
//! The layout mirrors the authors' `DFNet` (`script/feature/dfnet.py` of
//! ActiveVisionLab/DFNet): the VGG-16 convolutional encoder (`encoder.{0,2,5,…,28}`), side
//! branches at conv1_2, conv3_3 and conv5_3 (the convolutions' outputs, before their ReLU),
//! each through an adaptation layer (`adaptation_layers.adapt_layer_i`: 1×1 conv to 64 →
//! ReLU → 5×5 conv to 128 → BatchNorm) and upsampled bilinearly (corners aligned) to one size,
//! and a pose head on the encoder's last map (pool5 → global average pool → `fc_pose`,
//! 512 → 12, a 3×4 `[R | t]` row by row). [`DfNet::load`] reads their checkpoints by name.
//!
//! VGG-16's ImageNet weights ship in no registry package, so hrapr's own DFNets run on the
//! pretrained EfficientNet-Lite0 ([`DfBackbone::Lite0`]): taps at the ends of stages 1, 2 and
//! 5 (strides 2, 4 and 16 — VGG's are 1, 4 and 16 — with 16, 24 and 112 channels; a block's
//! output is linear, like VGG's pre-ReLU taps) and the pose head on its pooled 1280 features.
//!
//! Images come in normalised with ImageNet's mean and deviation, as [`crate::data`] gives them
//! (the authors' forward does the same normalisation itself).
//!
//! [`train`] trains hrapr's DFNet with the authors' ingredients against hrapr's scene model;
//! [`pose`] converts its 3×4 output to and from poses.

pub mod pose;
pub mod train;

use std::path::Path;

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::MaxPool2dConfig;
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::store::KeyRemapper;
use burn::tensor::activation::relu;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::efficientnet::{EfficientNet, EfficientNetKind, HEAD_CHANNELS};
use crate::WeightsError;

/// The encoder under DFNet's pose head and feature branches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DfBackbone {
    /// VGG-16's convolutional layers: the authors' network (their checkpoints load into it).
    Vgg16,
    /// EfficientNet-Lite0: hrapr's default, whose ImageNet weights a PyPI package ships.
    Lite0,
}

impl DfBackbone {
    /// Channels of the three tapped maps.
    pub fn tap_channels(self) -> [usize; 3] {
        match self {
            DfBackbone::Vgg16 => [64, 256, 512],
            DfBackbone::Lite0 => [16, 24, 112],
        }
    }

    /// Strides of the three tapped maps.
    pub fn tap_strides(self) -> [usize; 3] {
        match self {
            DfBackbone::Vgg16 => [1, 4, 16],
            DfBackbone::Lite0 => [2, 4, 16],
        }
    }

    fn pose_channels(self) -> usize {
        match self {
            DfBackbone::Vgg16 => 512,
            DfBackbone::Lite0 => HEAD_CHANNELS,
        }
    }
}

/// The sizes of a DFNet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct DfNetConfig {
    /// The encoder.
    pub backbone: DfBackbone,
    /// Channels of each dense feature map (the authors' 128).
    pub feature_dim: usize,
    /// `(H, W)` every feature map is upsampled to (the authors' default 240 × 427).
    pub feature_size: (usize, usize),
}

impl DfNetConfig {
    /// The authors' sizes on `backbone`: 128-channel features upsampled to 240 × 427.
    pub fn new(backbone: DfBackbone) -> Self {
        DfNetConfig {
            backbone,
            feature_dim: 128,
            feature_size: (240, 427),
        }
    }

    /// A randomly initialised network (PyTorch's default initialisation of each layer).
    ///
    /// ```
    /// use burn::tensor::{Device, Tensor};
    /// use hrapr_learn::dfnet::{DfBackbone, DfNetConfig};
    /// let device = Device::flex();
    /// let cfg = DfNetConfig { feature_size: (8, 12), ..DfNetConfig::new(DfBackbone::Lite0) };
    /// let net = cfg.init(&device);
    /// let out = net.forward(Tensor::zeros([2, 3, 64, 96], &device), true);
    /// assert_eq!(out.pose.dims(), [2, 12]);
    /// assert_eq!(out.features.unwrap()[2].dims(), [2, 128, 8, 12]);
    /// ```
    pub fn init(&self, device: &Device) -> DfNet {
        let (encoder, backbone) = match self.backbone {
            DfBackbone::Vgg16 => (Some(Vgg16::new(device)), None),
            DfBackbone::Lite0 => (
                None,
                Some(EfficientNet::new(EfficientNetKind::Lite0, device)),
            ),
        };
        DfNet {
            encoder,
            backbone,
            adaptation_layers: AdaptLayers {
                adapt_layer: self
                    .backbone
                    .tap_channels()
                    .iter()
                    .map(|&c| AdaptLayer::new(c, self.feature_dim, device))
                    .collect(),
            },
            fc_pose: LinearConfig::new(self.backbone.pose_channels(), 12).init(device),
            feature_size: [self.feature_size.0, self.feature_size.1],
        }
    }
}

fn conv(c_in: usize, c_out: usize, k: usize, device: &Device) -> Conv2d {
    let p = k / 2;
    Conv2dConfig::new([c_in, c_out], [k, k])
        .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
        .init(device)
}

/// VGG-16's thirteen 3×3 convolutions, named as in the VGG paper (conv1_1 … conv5_3).
#[derive(Module, Debug)]
pub struct Vgg16 {
    conv1_1: Conv2d,
    conv1_2: Conv2d,
    conv2_1: Conv2d,
    conv2_2: Conv2d,
    conv3_1: Conv2d,
    conv3_2: Conv2d,
    conv3_3: Conv2d,
    conv4_1: Conv2d,
    conv4_2: Conv2d,
    conv4_3: Conv2d,
    conv5_1: Conv2d,
    conv5_2: Conv2d,
    conv5_3: Conv2d,
}

/// The index of each convolution in torchvision's `vgg16().features` (the authors'
/// `encoder`), in the order of [`Vgg16`]'s fields.
const VGG16_INDICES: [(usize, &str); 13] = [
    (0, "conv1_1"),
    (2, "conv1_2"),
    (5, "conv2_1"),
    (7, "conv2_2"),
    (10, "conv3_1"),
    (12, "conv3_2"),
    (14, "conv3_3"),
    (17, "conv4_1"),
    (19, "conv4_2"),
    (21, "conv4_3"),
    (24, "conv5_1"),
    (26, "conv5_2"),
    (28, "conv5_3"),
];

fn max_pool(x: Tensor<4>) -> Tensor<4> {
    MaxPool2dConfig::new([2, 2]).init().forward(x)
}

impl Vgg16 {
    fn new(device: &Device) -> Self {
        Vgg16 {
            conv1_1: conv(3, 64, 3, device),
            conv1_2: conv(64, 64, 3, device),
            conv2_1: conv(64, 128, 3, device),
            conv2_2: conv(128, 128, 3, device),
            conv3_1: conv(128, 256, 3, device),
            conv3_2: conv(256, 256, 3, device),
            conv3_3: conv(256, 256, 3, device),
            conv4_1: conv(256, 512, 3, device),
            conv4_2: conv(512, 512, 3, device),
            conv4_3: conv(512, 512, 3, device),
            conv5_1: conv(512, 512, 3, device),
            conv5_2: conv(512, 512, 3, device),
            conv5_3: conv(512, 512, 3, device),
        }
    }

    /// conv1_2, conv3_3 and conv5_3 before their ReLU, and pool5's output.
    fn forward(&self, x: Tensor<4>) -> ([Tensor<4>; 3], Tensor<4>) {
        let x = relu(self.conv1_1.forward(x));
        let t1 = self.conv1_2.forward(x);
        let x = max_pool(relu(t1.clone()));
        let x = relu(self.conv2_1.forward(x));
        let x = max_pool(relu(self.conv2_2.forward(x)));
        let x = relu(self.conv3_1.forward(x));
        let x = relu(self.conv3_2.forward(x));
        let t3 = self.conv3_3.forward(x);
        let x = max_pool(relu(t3.clone()));
        let x = relu(self.conv4_1.forward(x));
        let x = relu(self.conv4_2.forward(x));
        let x = max_pool(relu(self.conv4_3.forward(x)));
        let x = relu(self.conv5_1.forward(x));
        let x = relu(self.conv5_2.forward(x));
        let t5 = self.conv5_3.forward(x);
        let x = max_pool(relu(t5.clone()));
        ([t1, t3, t5], x)
    }
}

/// One adaptation layer: 1×1 conv to 64 channels → ReLU → 5×5 conv → BatchNorm (the authors'
/// `nn.Sequential` indices 0, 2 and 3).
#[derive(Module, Debug)]
pub struct AdaptLayer {
    reduce: Conv2d,
    conv: Conv2d,
    norm: BatchNorm,
}

impl AdaptLayer {
    fn new(c_in: usize, c_out: usize, device: &Device) -> Self {
        AdaptLayer {
            reduce: conv(c_in, 64, 1, device),
            conv: conv(64, c_out, 5, device),
            // PyTorch's BatchNorm2d defaults.
            norm: BatchNormConfig::new(c_out)
                .with_epsilon(1e-5)
                .with_momentum(0.1)
                .init(device),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.norm
            .forward(self.conv.forward(relu(self.reduce.forward(x))))
    }
}

/// The adaptation layers, one per tapped map.
#[derive(Module, Debug)]
pub struct AdaptLayers {
    adapt_layer: Vec<AdaptLayer>,
}

/// What [`DfNet::forward`] returns.
#[derive(Debug, Clone)]
pub struct DfOutput {
    /// `[B, 12]`: the 3×4 pose `[R | t]` row by row, as the network regresses it.
    pub pose: Tensor<2>,
    /// With features asked for: the three adapted maps, each `[B, feature_dim, H, W]` at the
    /// configured feature size (the authors stack them as `[3, B, C, H, W]`).
    pub features: Option<Vec<Tensor<4>>>,
}

/// A DFNet: pose regression and dense features from one encoder.
#[derive(Module, Debug)]
pub struct DfNet {
    /// VGG-16 (the authors' network).
    encoder: Option<Vgg16>,
    /// Lite0 (hrapr's default).
    backbone: Option<EfficientNet>,
    adaptation_layers: AdaptLayers,
    fc_pose: Linear,
    feature_size: [usize; 2],
}

/// Lite0's blocks that end stages 1, 2 and 5 (the feature taps), counted from its first.
const LITE0_TAP_BLOCKS: [usize; 3] = [1, 3, 11];

impl DfNet {
    /// The encoder.
    pub fn backbone_kind(&self) -> DfBackbone {
        if self.encoder.is_some() {
            DfBackbone::Vgg16
        } else {
            DfBackbone::Lite0
        }
    }

    /// The encoder's three tapped maps (before the adaptation layers, at the backbone's
    /// [`DfBackbone::tap_strides`]) and its pooled last map, the pose head's input.
    pub fn encode(&self, images: Tensor<4>) -> ([Tensor<4>; 3], Tensor<2>) {
        match (&self.encoder, &self.backbone) {
            (Some(vgg), _) => {
                let (taps, x) = vgg.forward(images);
                let [b, c, _, _] = x.dims();
                (taps, x.mean_dim(3).mean_dim(2).reshape([b, c]))
            }
            (None, Some(net)) => {
                let t1 = net.early_features(images, LITE0_TAP_BLOCKS[0]);
                let t2 = net.blocks(t1.clone(), LITE0_TAP_BLOCKS[0]..LITE0_TAP_BLOCKS[1]);
                let t5 = net.blocks(t2.clone(), LITE0_TAP_BLOCKS[1]..LITE0_TAP_BLOCKS[2]);
                let pooled = net.pooled_from(t5.clone(), LITE0_TAP_BLOCKS[2]);
                ([t1, t2, t5], pooled)
            }
            (None, None) => unreachable!("DfNetConfig::init sets one encoder"),
        }
    }

    /// The pose of every image and, with `features`, the dense feature maps.
    pub fn forward(&self, images: Tensor<4>, features: bool) -> DfOutput {
        let (taps, pooled) = self.encode(images);
        let pose = self.fc_pose.forward(pooled);
        let features = features.then(|| {
            let size = InterpolateOptions::new(InterpolateMode::Bilinear)
                .with_align_corners(true)
                .with_output_size(self.feature_size);
            taps.into_iter()
                .zip(&self.adaptation_layers.adapt_layer)
                .map(|(t, layer)| interpolate(layer.forward(t), size.clone()))
                .collect()
        });
        DfOutput { pose, features }
    }

    /// Loads a checkpoint in the authors' layout (a `.pth` `state_dict` of their `DFNet`, or
    /// a `.safetensors` with the same names) into a [`DfBackbone::Vgg16`] network. Every
    /// tensor must be in the file with its shape and every tensor of the file must be used
    /// (`num_batches_tracked` aside); otherwise the error names them.
    pub fn load(&mut self, path: &Path) -> Result<(), WeightsError> {
        let mut remap = KeyRemapper::new();
        for (i, name) in VGG16_INDICES {
            remap = remap
                .add_pattern(format!(r"^encoder\.{i}\."), format!("encoder.{name}."))
                .expect("the patterns are valid");
        }
        for (k, field) in [(0, "reduce"), (2, "conv"), (3, "norm")] {
            remap = remap
                .add_pattern(
                    format!(r"^adaptation_layers\.adapt_layer_(\d+)\.{k}\."),
                    format!("adaptation_layers.adapt_layer.${{1}}.{field}."),
                )
                .expect("the patterns are valid");
        }
        crate::weights::load_by_name(
            self,
            path,
            "DFNet",
            remap,
            "give the authors' .pth state_dict or a .safetensors with their names",
        )
    }
}
