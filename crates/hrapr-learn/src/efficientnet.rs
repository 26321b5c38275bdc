//! EfficientNet-B0 and EfficientNet-Lite0 as burn modules.
//!
//! Field names follow the PyTorch checkpoints of `efficientnet_pytorch` / `efficientnet_lite_pytorch`
//! (`_conv_stem`, `_bn0`, `_blocks.N._expand_conv`, `_depthwise_conv`, `_se_reduce`, …), so
//! burn-store's `PytorchStore` loads those `.pth` files without a key map. Convolutions use
//! TensorFlow's "SAME" padding (asymmetric for stride 2), as the ported weights expect, and batch
//! norms use ε = 1e-3.
//!
//! Lite0 differs from B0 in three ways: ReLU6 instead of swish, no squeeze-and-excitation, and a
//! stem and head that are not scaled (irrelevant at width 1.0).

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

/// Which EfficientNet variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EfficientNetKind {
    /// EfficientNet-B0 (swish, squeeze-and-excitation): the paper's backbone.
    B0,
    /// EfficientNet-Lite0 (ReLU6, no SE): pretrained ImageNet weights ship on PyPI.
    Lite0,
}

impl EfficientNetKind {
    /// The name used in configs and on the command line (`b0`, `lite0`).
    pub fn name(self) -> &'static str {
        match self {
            EfficientNetKind::B0 => "b0",
            EfficientNetKind::Lite0 => "lite0",
        }
    }

    /// Parses `b0` or `lite0`.
    pub fn parse(s: &str) -> Option<Self> {
        match s.to_ascii_lowercase().as_str() {
            "b0" | "efficientnet-b0" => Some(EfficientNetKind::B0),
            "lite0" | "efficientnet-lite0" => Some(EfficientNetKind::Lite0),
            _ => None,
        }
    }
}

/// Channels of the backbone's last feature map (before pooling).
pub const HEAD_CHANNELS: usize = 1280;

/// One stage of MBConv blocks: (repeats, kernel, stride, expand ratio, in, out).
pub(crate) const STAGES: [(usize, usize, usize, usize, usize, usize); 7] = [
    (1, 3, 1, 1, 32, 16),
    (2, 3, 2, 6, 16, 24),
    (2, 5, 2, 6, 24, 40),
    (3, 3, 2, 6, 40, 80),
    (3, 5, 1, 6, 80, 112),
    (4, 5, 2, 6, 112, 192),
    (1, 3, 1, 6, 192, 320),
];

pub(crate) const BN_EPS: f64 = 1e-3;

/// Blocks up to `reduction_3` (stages 1–3) and up to `reduction_4` (stages 1–5).
pub(crate) const REDUCTION_3_BLOCKS: usize = 5;
pub(crate) const REDUCTION_4_BLOCKS: usize = 11;

fn conv(
    c_in: usize,
    c_out: usize,
    k: usize,
    stride: usize,
    groups: usize,
    bias: bool,
    device: &Device,
) -> Conv2d {
    Conv2dConfig::new([c_in, c_out], [k, k])
        .with_stride([stride, stride])
        .with_groups(groups)
        .with_padding(PaddingConfig2d::Same)
        .with_bias(bias)
        .init(device)
}

fn bn(c: usize, device: &Device) -> BatchNorm {
    BatchNormConfig::new(c)
        .with_epsilon(BN_EPS)
        .with_momentum(0.01)
        .init(device)
}

/// The block's non-linearity: swish for B0, ReLU6 for Lite0.
fn act(x: Tensor<4>, relu6: bool) -> Tensor<4> {
    if relu6 {
        relu(x).clamp_max(6.0)
    } else {
        x.clone() * sigmoid(x)
    }
}

/// A mobile inverted bottleneck block (MBConv).
#[derive(Module, Debug)]
pub struct MbConv {
    _expand_conv: Option<Conv2d>,
    _bn0: Option<BatchNorm>,
    _depthwise_conv: Conv2d,
    _bn1: BatchNorm,
    _se_reduce: Option<Conv2d>,
    _se_expand: Option<Conv2d>,
    _project_conv: Conv2d,
    _bn2: BatchNorm,
    skip: bool,
    relu6: bool,
}

impl MbConv {
    #[allow(clippy::too_many_arguments)]
    fn new(
        kind: EfficientNetKind,
        k: usize,
        stride: usize,
        expand: usize,
        c_in: usize,
        c_out: usize,
        device: &Device,
    ) -> Self {
        let mid = c_in * expand;
        let (expand_conv, bn0) = if expand != 1 {
            (
                Some(conv(c_in, mid, 1, 1, 1, false, device)),
                Some(bn(mid, device)),
            )
        } else {
            (None, None)
        };
        let (se_reduce, se_expand) = match kind {
            EfficientNetKind::B0 => {
                let squeezed = (c_in / 4).max(1);
                (
                    Some(conv(mid, squeezed, 1, 1, 1, true, device)),
                    Some(conv(squeezed, mid, 1, 1, 1, true, device)),
                )
            }
            EfficientNetKind::Lite0 => (None, None),
        };
        MbConv {
            _expand_conv: expand_conv,
            _bn0: bn0,
            _depthwise_conv: conv(mid, mid, k, stride, mid, false, device),
            _bn1: bn(mid, device),
            _se_reduce: se_reduce,
            _se_expand: se_expand,
            _project_conv: conv(mid, c_out, 1, 1, 1, false, device),
            _bn2: bn(c_out, device),
            skip: stride == 1 && c_in == c_out,
            relu6: kind == EfficientNetKind::Lite0,
        }
    }

    fn forward(&self, input: Tensor<4>) -> Tensor<4> {
        let mut x = input.clone();
        if let (Some(conv), Some(bn)) = (&self._expand_conv, &self._bn0) {
            x = act(bn.forward(conv.forward(x)), self.relu6);
        }
        x = act(
            self._bn1.forward(self._depthwise_conv.forward(x)),
            self.relu6,
        );
        if let (Some(reduce), Some(expand)) = (&self._se_reduce, &self._se_expand) {
            let squeezed = x.clone().mean_dim(3).mean_dim(2);
            let squeezed = expand.forward(act(reduce.forward(squeezed), self.relu6));
            x = x * sigmoid(squeezed);
        }
        x = self._bn2.forward(self._project_conv.forward(x));
        // Drop-connect (stochastic depth) is left out: it only acts in full fine-tuning and the
        // frozen-backbone mode, the default, never sees it.
        if self.skip {
            x = x + input;
        }
        x
    }
}

/// An EfficientNet backbone with its ImageNet classifier (`_fc`, used by the parity test and
/// otherwise ignored).
#[derive(Module, Debug)]
pub struct EfficientNet {
    _conv_stem: Conv2d,
    _bn0: BatchNorm,
    _blocks: Vec<MbConv>,
    _conv_head: Conv2d,
    _bn1: BatchNorm,
    _fc: Linear,
    relu6: bool,
}

impl EfficientNet {
    /// A randomly initialised network of the given kind.
    ///
    /// ```
    /// use burn::tensor::{Device, Tensor};
    /// use hrapr_learn::efficientnet::{EfficientNet, EfficientNetKind};
    /// let device = Device::flex();
    /// let net = EfficientNet::new(EfficientNetKind::Lite0, &device);
    /// let pooled = net.pooled(Tensor::zeros([1, 3, 64, 64], &device));
    /// assert_eq!(pooled.dims(), [1, 1280]);
    /// ```
    pub fn new(kind: EfficientNetKind, device: &Device) -> Self {
        let mut blocks = Vec::new();
        for &(repeats, k, stride, expand, c_in, c_out) in &STAGES {
            for r in 0..repeats {
                let (s, i) = if r == 0 { (stride, c_in) } else { (1, c_out) };
                blocks.push(MbConv::new(kind, k, s, expand, i, c_out, device));
            }
        }
        EfficientNet {
            _conv_stem: conv(3, 32, 3, 2, 1, false, device),
            _bn0: bn(32, device),
            _blocks: blocks,
            _conv_head: conv(320, HEAD_CHANNELS, 1, 1, 1, false, device),
            _bn1: bn(HEAD_CHANNELS, device),
            _fc: LinearConfig::new(HEAD_CHANNELS, 1000).init(device),
            relu6: kind == EfficientNetKind::Lite0,
        }
    }

    /// Which variant it is.
    pub fn kind(&self) -> EfficientNetKind {
        if self.relu6 {
            EfficientNetKind::Lite0
        } else {
            EfficientNetKind::B0
        }
    }

    /// The stem and the first `blocks` MBConv blocks: a dense feature map (block 3 ends at stride
    /// 4 with 24 channels, block 5 at stride 8 with 40).
    pub fn early_features(&self, x: Tensor<4>, blocks: usize) -> Tensor<4> {
        let mut x = act(self._bn0.forward(self._conv_stem.forward(x)), self.relu6);
        for block in self._blocks.iter().take(blocks) {
            x = block.forward(x);
        }
        x
    }

    /// MBConv blocks `range` on the output of the blocks before `range.start`.
    pub fn blocks(&self, x: Tensor<4>, range: std::ops::Range<usize>) -> Tensor<4> {
        let mut x = x;
        for block in &self._blocks[range] {
            x = block.forward(x);
        }
        x
    }

    /// The activation maps that `efficientnet_pytorch`'s `extract_endpoints` calls
    /// `reduction_3` (`[B, 40, H/8, W/8]`, the output of block 4) and `reduction_4`
    /// (`[B, 112, H/16, W/16]`, block 10): MS-Transformer's orientation and position inputs.
    ///
    /// ```
    /// use burn::tensor::{Device, Tensor};
    /// use hrapr_learn::efficientnet::{EfficientNet, EfficientNetKind};
    /// let device = Device::flex();
    /// let net = EfficientNet::new(EfficientNetKind::B0, &device);
    /// let (r3, r4) = net.reductions_3_4(Tensor::zeros([1, 3, 64, 96], &device));
    /// assert_eq!(r3.dims(), [1, 40, 8, 12]);
    /// assert_eq!(r4.dims(), [1, 112, 4, 6]);
    /// ```
    pub fn reductions_3_4(&self, x: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let r3 = self.early_features(x, REDUCTION_3_BLOCKS);
        let r4 = self.blocks(r3.clone(), REDUCTION_3_BLOCKS..REDUCTION_4_BLOCKS);
        (r3, r4)
    }

    /// The last feature map, `[B, 1280, H/32, W/32]`.
    pub fn features(&self, x: Tensor<4>) -> Tensor<4> {
        self.head_conv(self.early_features(x, self._blocks.len()))
    }

    /// The 1×1 head convolution with its BatchNorm and activation.
    fn head_conv(&self, x: Tensor<4>) -> Tensor<4> {
        act(self._bn1.forward(self._conv_head.forward(x)), self.relu6)
    }

    /// Globally average-pooled features, `[B, 1280]`.
    pub fn pooled(&self, x: Tensor<4>) -> Tensor<2> {
        let x = act(self._bn0.forward(self._conv_stem.forward(x)), self.relu6);
        self.pooled_from(x, 0)
    }

    /// ImageNet logits, `[B, 1000]` (no dropout: inference).
    pub fn logits(&self, x: Tensor<4>) -> Tensor<2> {
        self._fc.forward(self.pooled(x))
    }

    /// Number of MBConv blocks (16).
    pub fn num_blocks(&self) -> usize {
        self._blocks.len()
    }

    /// The rest of the network after [`Self::early_features`]`(x, from_block)`: blocks
    /// `from_block..`, the head convolution and the global average pool, `[B, 1280]`.
    ///
    /// ```
    /// use burn::tensor::{Device, Tensor};
    /// use hrapr_learn::efficientnet::{EfficientNet, EfficientNetKind};
    /// let device = Device::flex();
    /// let net = EfficientNet::new(EfficientNetKind::Lite0, &device);
    /// let x = Tensor::<4>::ones([1, 3, 64, 64], &device);
    /// let split = net.pooled_from(net.early_features(x.clone(), 11), 11);
    /// let whole = net.pooled(x);
    /// assert!(split.sub(whole).abs().max().into_scalar::<f32>() < 1e-6);
    /// ```
    pub fn pooled_from(&self, x: Tensor<4>, from_block: usize) -> Tensor<2> {
        let mut x = x;
        for block in self._blocks.iter().skip(from_block) {
            x = block.forward(x);
        }
        let f = self.head_conv(x);
        let [b, c, _, _] = f.dims();
        f.mean_dim(3).mean_dim(2).reshape([b, c])
    }
}

/// Number of MBConv stages (1..=7); "stage 8" is the 1×1 head convolution alone.
pub const NUM_STAGES: usize = STAGES.len();

/// The first MBConv block of `stage` (1-based: stage 1 is block 0; stage 8, the head
/// convolution, is block 16 = past the last block). `None` outside 1..=8.
///
/// ```
/// use hrapr_learn::efficientnet::stage_start;
/// assert_eq!(stage_start(1), Some(0));
/// assert_eq!(stage_start(6), Some(11)); // 112 → 192 channels, stride 32
/// assert_eq!(stage_start(7), Some(15));
/// assert_eq!(stage_start(8), Some(16));
/// assert_eq!(stage_start(9), None);
/// ```
pub fn stage_start(stage: usize) -> Option<usize> {
    if !(1..=NUM_STAGES + 1).contains(&stage) {
        return None;
    }
    Some(STAGES[..stage - 1].iter().map(|s| s.0).sum())
}
