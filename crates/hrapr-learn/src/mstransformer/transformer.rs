//! The DETR-style transformer of MS-Transformer: pre-norm encoder and decoder layers with
//! PyTorch's packed multi-head attention, named as the authors' `state_dict`
//! (`encoder.layers.N.self_attn.in_proj_weight`, `decoder.layers.N.multihead_attn…`, `norm1`…).
//!
//! Tensors are batch-first here (`[B, L, d]`); PyTorch's `[L, B, d]` is only a layout, the
//! arithmetic is the same.

use burn::module::{Module, Param};
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::{gelu, softmax};
use burn::tensor::{Device, Distribution, Tensor};

use super::dropout::Dropout;

mod attention;
mod backprop;
mod kernels;

pub(crate) use backprop::Tape;

/// `nn.MultiheadAttention`: one packed `[3d, d]` input projection (query, key, value rows in
/// that order), dropout on the attention weights, an output projection.
#[derive(Module, Debug)]
pub struct MultiheadAttention {
    in_proj_weight: Param<Tensor<2>>,
    in_proj_bias: Param<Tensor<1>>,
    out_proj: Linear,
    dropout: Dropout,
    nhead: usize,
}

impl MultiheadAttention {
    fn new(d: usize, nhead: usize, dropout: f64, device: &Device) -> Self {
        // Xavier-uniform as the authors' `_reset_parameters`; biases start at zero as PyTorch's.
        let bound = (6.0 / (4 * d) as f64).sqrt();
        MultiheadAttention {
            in_proj_weight: Param::from_tensor(Tensor::random(
                [3 * d, d],
                Distribution::Uniform(-bound, bound),
                device,
            )),
            in_proj_bias: Param::from_tensor(Tensor::zeros([3 * d], device)),
            out_proj: xavier_linear(d, d, device),
            dropout: Dropout::new(dropout),
            nhead,
        }
    }

    /// `query [B, Lq, d]`, `key`/`value [B, Lk, d]` → `[B, Lq, d]`.
    fn forward(&self, query: Tensor<3>, key: Tensor<3>, value: Tensor<3>) -> Tensor<3> {
        let [b, lq, d] = query.dims();
        let lk = key.dims()[1];
        let (h, dh) = (self.nhead, d / self.nhead);
        let w = self.in_proj_weight.val();
        let bias = self.in_proj_bias.val();
        let project = |x: Tensor<3>, i: usize, len: usize| {
            let wi = w.clone().narrow(0, i * d, d).transpose().unsqueeze::<3>();
            let bi = bias.clone().narrow(0, i * d, d).reshape([1, 1, d]);
            (x.matmul(wi) + bi).reshape([b, len, h, dh]).swap_dims(1, 2)
        };
        // PyTorch scales the query before the product; so does this, for the same rounding.
        let q = project(query, 0, lq) * (1.0 / (dh as f64).sqrt());
        let k = project(key, 1, lk);
        let v = project(value, 2, lk);
        let weights = self
            .dropout
            .forward(softmax(q.matmul(k.swap_dims(2, 3)), 3));
        let context = weights.matmul(v).swap_dims(1, 2).reshape([b, lq, d]);
        self.out_proj.forward(context)
    }
}

/// A linear layer initialised as the authors' `_reset_parameters` does (Xavier-uniform weights).
pub(crate) fn xavier_linear(d_in: usize, d_out: usize, device: &Device) -> Linear {
    LinearConfig::new(d_in, d_out)
        .with_initializer(Initializer::XavierUniform { gain: 1.0 })
        .init(device)
}

fn layer_norm(d: usize, device: &Device) -> LayerNorm {
    LayerNormConfig::new(d).init(device)
}

/// The feed-forward part: `linear1 → GELU → dropout → linear2`.
fn feed_forward(linear1: &Linear, dropout: &Dropout, linear2: &Linear, x: Tensor<3>) -> Tensor<3> {
    linear2.forward(dropout.forward(gelu(linear1.forward(x))))
}

/// A pre-norm encoder layer (`normalize_before`, GELU).
#[derive(Module, Debug)]
pub struct EncoderLayer {
    self_attn: MultiheadAttention,
    linear1: Linear,
    dropout: Dropout,
    linear2: Linear,
    norm1: LayerNorm,
    norm2: LayerNorm,
    dropout1: Dropout,
    dropout2: Dropout,
}

impl EncoderLayer {
    fn new(d: usize, nhead: usize, ff: usize, dropout: f64, device: &Device) -> Self {
        EncoderLayer {
            self_attn: MultiheadAttention::new(d, nhead, dropout, device),
            linear1: xavier_linear(d, ff, device),
            dropout: Dropout::new(dropout),
            linear2: xavier_linear(ff, d, device),
            norm1: layer_norm(d, device),
            norm2: layer_norm(d, device),
            dropout1: Dropout::new(dropout),
            dropout2: Dropout::new(dropout),
        }
    }

    fn forward(&self, src: Tensor<3>, pos: Tensor<3>) -> Tensor<3> {
        let src2 = self.norm1.forward(src.clone());
        let qk = src2.clone() + pos;
        let src = src
            + self
                .dropout1
                .forward(self.self_attn.forward(qk.clone(), qk, src2));
        let src2 = self.norm2.forward(src.clone());
        src + self.dropout2.forward(feed_forward(
            &self.linear1,
            &self.dropout,
            &self.linear2,
            src2,
        ))
    }
}

/// A pre-norm decoder layer: self-attention among the scene queries, cross-attention into the
/// encoder's memory, feed-forward.
#[derive(Module, Debug)]
pub struct DecoderLayer {
    self_attn: MultiheadAttention,
    multihead_attn: MultiheadAttention,
    linear1: Linear,
    dropout: Dropout,
    linear2: Linear,
    norm1: LayerNorm,
    norm2: LayerNorm,
    norm3: LayerNorm,
    dropout1: Dropout,
    dropout2: Dropout,
    dropout3: Dropout,
}

impl DecoderLayer {
    fn new(d: usize, nhead: usize, ff: usize, dropout: f64, device: &Device) -> Self {
        DecoderLayer {
            self_attn: MultiheadAttention::new(d, nhead, dropout, device),
            multihead_attn: MultiheadAttention::new(d, nhead, dropout, device),
            linear1: xavier_linear(d, ff, device),
            dropout: Dropout::new(dropout),
            linear2: xavier_linear(ff, d, device),
            norm1: layer_norm(d, device),
            norm2: layer_norm(d, device),
            norm3: layer_norm(d, device),
            dropout1: Dropout::new(dropout),
            dropout2: Dropout::new(dropout),
            dropout3: Dropout::new(dropout),
        }
    }

    fn forward(
        &self,
        tgt: Tensor<3>,
        memory: Tensor<3>,
        pos: Tensor<3>,
        query_pos: Tensor<3>,
    ) -> Tensor<3> {
        let tgt2 = self.norm1.forward(tgt.clone());
        let qk = tgt2.clone() + query_pos.clone();
        let tgt = tgt
            + self
                .dropout1
                .forward(self.self_attn.forward(qk.clone(), qk, tgt2));
        let tgt2 = self.norm2.forward(tgt.clone());
        let attended = self
            .multihead_attn
            .forward(tgt2 + query_pos, memory.clone() + pos, memory);
        let tgt = tgt + self.dropout2.forward(attended);
        let tgt2 = self.norm3.forward(tgt.clone());
        tgt + self.dropout3.forward(feed_forward(
            &self.linear1,
            &self.dropout,
            &self.linear2,
            tgt2,
        ))
    }
}

/// The encoder: its layers and a final LayerNorm (kept, unlike DETR's pre-norm encoder).
#[derive(Module, Debug)]
pub struct Encoder {
    layers: Vec<EncoderLayer>,
    norm: LayerNorm,
}

/// The decoder: its layers and a final LayerNorm.
#[derive(Module, Debug)]
pub struct Decoder {
    layers: Vec<DecoderLayer>,
    norm: LayerNorm,
}

/// Encoder and decoder of one branch (position or orientation).
#[derive(Module, Debug)]
pub struct Transformer {
    encoder: Encoder,
    decoder: Decoder,
}

/// The sizes of one branch's transformer.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TransformerSize {
    pub d: usize,
    pub nhead: usize,
    pub ff: usize,
    pub dropout: f64,
    pub encoder_layers: usize,
    pub decoder_layers: usize,
}

impl Transformer {
    pub(crate) fn new(size: TransformerSize, device: &Device) -> Self {
        let TransformerSize {
            d,
            nhead,
            ff,
            dropout,
            ..
        } = size;
        Transformer {
            encoder: Encoder {
                layers: (0..size.encoder_layers)
                    .map(|_| EncoderLayer::new(d, nhead, ff, dropout, device))
                    .collect(),
                norm: layer_norm(d, device),
            },
            decoder: Decoder {
                layers: (0..size.decoder_layers)
                    .map(|_| DecoderLayer::new(d, nhead, ff, dropout, device))
                    .collect(),
                norm: layer_norm(d, device),
            },
        }
    }

    /// `src`, `pos`: `[B, L, d]` tokens of the activation map and their position embeddings;
    /// `queries`: `[S, d]`, one learned query per scene. Returns the decoder's output
    /// `[B, S, d]` (the memory is not needed downstream).
    pub(crate) fn forward(&self, src: Tensor<3>, pos: Tensor<3>, queries: Tensor<2>) -> Tensor<3> {
        let b = src.dims()[0];
        let [s, d] = queries.dims();
        let mut memory = src;
        for layer in &self.encoder.layers {
            memory = layer.forward(memory, pos.clone());
        }
        let memory = self.encoder.norm.forward(memory);
        let query_pos = queries.unsqueeze::<3>().expand([b, s, d]);
        let mut tgt = Tensor::zeros([b, s, d], &memory.device());
        for layer in &self.decoder.layers {
            tgt = layer.forward(tgt, memory.clone(), pos.clone(), query_pos.clone());
        }
        self.decoder.norm.forward(tgt)
    }
}
