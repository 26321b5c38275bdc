//! The feature extractor E, which is also hrapr's built-in APR (the paper's PN): a PoseNet over an
//! EfficientNet backbone (§III-B).
//!
//! backbone → global average pool → FC 1280→1024 (**the embedding**, taken before the activation)
//! → GELU → dropout 0.1 → FC→3 position and FC→4 quaternion (no bias). The head is a module of
//! its own so that the frozen-backbone mode trains it on cached pooled activations.

use burn::module::{Module, Param};
use burn::nn::{Dropout, DropoutConfig, Linear, LinearConfig};
use burn::tensor::activation::gelu;
use burn::tensor::{Device, Tensor};

use crate::efficientnet::{EfficientNet, EfficientNetKind, HEAD_CHANNELS};

/// Dimension of the retrieval embedding.
pub const EMBED_DIM: usize = 1024;

/// What the head gives for a batch.
#[derive(Debug, Clone)]
pub struct HeadOutput {
    /// `[B, 1024]` embeddings (FC output before GELU).
    pub embedding: Tensor<2>,
    /// `[B, 3]` positions in the scene's normalised frame.
    pub position: Tensor<2>,
    /// `[B, 4]` quaternions (w, x, y, z), not normalised.
    pub quaternion: Tensor<2>,
}

/// The PoseNet head with the loss's learnable weights `sx`, `sq` (trained with it).
#[derive(Module, Debug)]
pub struct PoseHead {
    fc_embed: Linear,
    dropout: Dropout,
    fc_xyz: Linear,
    fc_wpqr: Linear,
    /// Log-variance weight of the position loss.
    pub sx: Param<Tensor<1>>,
    /// Log-variance weight of the rotation loss.
    pub sq: Param<Tensor<1>>,
}

impl PoseHead {
    /// A randomly initialised head; `sx`, `sq` start at the given values (0 and −3 in the paper's
    /// setting).
    pub fn new(sx: f32, sq: f32, device: &Device) -> Self {
        PoseHead {
            fc_embed: LinearConfig::new(HEAD_CHANNELS, EMBED_DIM).init(device),
            dropout: DropoutConfig::new(0.1).init(),
            fc_xyz: LinearConfig::new(EMBED_DIM, 3)
                .with_bias(false)
                .init(device),
            fc_wpqr: LinearConfig::new(EMBED_DIM, 4)
                .with_bias(false)
                .init(device),
            sx: Param::from_tensor(Tensor::from_floats([sx], device)),
            sq: Param::from_tensor(Tensor::from_floats([sq], device)),
        }
    }

    /// Runs the head on pooled backbone features `[B, 1280]`.
    pub fn forward(&self, pooled: Tensor<2>) -> HeadOutput {
        let embedding = self.fc_embed.forward(pooled);
        let h = self.dropout.forward(gelu(embedding.clone()));
        HeadOutput {
            position: self.fc_xyz.forward(h.clone()),
            quaternion: self.fc_wpqr.forward(h),
            embedding,
        }
    }
}

/// Backbone and head together (full fine-tuning and inference from images).
#[derive(Module, Debug)]
pub struct PoseNet {
    /// The EfficientNet backbone.
    pub backbone: EfficientNet,
    /// The pose head.
    pub head: PoseHead,
}

impl PoseNet {
    /// A randomly initialised network.
    ///
    /// ```
    /// use burn::tensor::{Device, Tensor};
    /// use hrapr_learn::efficientnet::EfficientNetKind;
    /// use hrapr_learn::posenet::PoseNet;
    /// let device = Device::flex();
    /// let net = PoseNet::new(EfficientNetKind::Lite0, &device);
    /// let out = net.forward(Tensor::zeros([2, 3, 64, 64], &device));
    /// assert_eq!(out.embedding.dims(), [2, 1024]);
    /// assert_eq!(out.quaternion.dims(), [2, 4]);
    /// ```
    pub fn new(kind: EfficientNetKind, device: &Device) -> Self {
        PoseNet {
            backbone: EfficientNet::new(kind, device),
            head: PoseHead::new(0.0, -3.0, device),
        }
    }

    /// Images `[B, 3, H, W]` (ImageNet-normalised) to embeddings and poses.
    pub fn forward(&self, images: Tensor<4>) -> HeadOutput {
        self.head.forward(self.backbone.pooled(images))
    }
}
