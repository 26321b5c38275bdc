//! The transformer's training pass written by hand: the forward of [`Transformer`] on plain
//! `f32` buffers keeping what its backward needs ([`Tape`]), and the backward, which hands every
//! weight's gradient to burn's optimiser.
//!
//! burn's autodiff spends most of MS-Transformer's step outside the matrix products: a graph
//! node, an allocation and a dispatch per small op, the attention weights copied between views,
//! and the dropout mask stored. Here tokens stay `[B·L, d]` row-major, heads are strided views
//! into them, and each (item, head) of an attention runs whole on one thread. The arithmetic is
//! the burn modules' (same order of dropout draws from the seeded RNG, same masks), so the two
//! agree to rounding (tests).

use burn::module::{Param, ParamId};
use burn::nn::{LayerNorm, Linear};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};

use super::attention::{attention, attention_backward, AttentionShape};
use super::kernels::{
    add, add_assign, add_column_sums, add_repeats, gelu, gelu_backward, layer_norm,
    layer_norm_backward, linear, linear_backward, Mat, MatMut, NormCache,
};
use super::{DecoderLayer, EncoderLayer, MultiheadAttention, Transformer};
use crate::data::to_vec;
use crate::mstransformer::dropout::{Dropout, Mask};

/// `LayerNormConfig`'s default ε, which every layer norm of the transformer is built with.
const EPS: f32 = 1e-5;

/// A parameter's values and its gradient, accumulated by the backward.
struct Weight {
    id: ParamId,
    shape: Vec<usize>,
    value: Vec<f32>,
    grad: Vec<f32>,
}

impl Weight {
    fn of<const D: usize>(p: &Param<Tensor<D>>) -> Self {
        let t = p.val();
        let shape = t.dims().to_vec();
        let value = to_vec(t);
        Weight {
            id: p.id,
            shape,
            grad: vec![0.0; value.len()],
            value,
        }
    }

    fn register<const D: usize>(self, grads: &mut GradientsParams, device: &Device) {
        let t = Tensor::<D>::from_data(TensorData::new(self.grad, self.shape), device);
        grads.register(self.id, t);
    }
}

/// A burn `Linear`: weight `[in, out]`, bias `[out]`.
struct LinearW {
    w: Weight,
    b: Weight,
}

impl LinearW {
    fn of(l: &Linear) -> Self {
        LinearW {
            w: Weight::of(&l.weight),
            b: Weight::of(
                l.bias
                    .as_ref()
                    .expect("the transformer's linears have biases"),
            ),
        }
    }

    fn view(&self) -> Mat<'_> {
        Mat::rows(&self.w.value, self.w.shape[0], self.w.shape[1])
    }

    fn forward(&self, x: &[f32]) -> Vec<f32> {
        linear(
            x,
            x.len() / self.w.shape[0],
            self.view(),
            Some(&self.b.value),
        )
    }

    /// Accumulates the weight's gradients and returns `dx`.
    fn backward(&mut self, x: &[f32], dy: &[f32]) -> Vec<f32> {
        let (i, o) = (self.w.shape[0], self.w.shape[1]);
        let n = x.len() / i;
        let mut dx = vec![0f32; n * i];
        let w = Mat::rows(&self.w.value, i, o);
        linear_backward(
            x,
            dy,
            n,
            w,
            MatMut::rows(&mut self.w.grad, i, o),
            Some(&mut dx),
        );
        add_column_sums(dy, o, &mut self.b.grad);
        dx
    }

    fn register(self, grads: &mut GradientsParams, device: &Device) {
        self.w.register::<2>(grads, device);
        self.b.register::<1>(grads, device);
    }
}

struct NormW {
    gamma: Weight,
    beta: Weight,
}

impl NormW {
    fn of(n: &LayerNorm) -> Self {
        NormW {
            gamma: Weight::of(&n.gamma),
            beta: Weight::of(
                n.beta
                    .as_ref()
                    .expect("the transformer's norms have biases"),
            ),
        }
    }

    fn forward(&self, x: &[f32]) -> (Vec<f32>, NormCache) {
        layer_norm(
            x,
            self.gamma.value.len(),
            &self.gamma.value,
            &self.beta.value,
            EPS,
        )
    }

    fn backward(&mut self, dy: &[f32], cache: &NormCache) -> Vec<f32> {
        layer_norm_backward(
            dy,
            cache,
            &self.gamma.value,
            &mut self.gamma.grad,
            &mut self.beta.grad,
        )
    }

    fn register(self, grads: &mut GradientsParams, device: &Device) {
        self.gamma.register::<1>(grads, device);
        self.beta.register::<1>(grads, device);
    }
}

/// Multiplies `x` by `mask` (elements from 0), in parallel.
fn drop_out(mask: Option<Mask>, x: &mut [f32]) {
    use rayon::prelude::*;
    if let Some(m) = mask {
        x.par_chunks_mut(1 << 14)
            .enumerate()
            .for_each(|(c, chunk)| m.apply(c << 14, chunk));
    }
}

/// `nn.MultiheadAttention`'s weights: packed `[3d, d]` input projection (PyTorch's layout),
/// output projection.
struct AttnW {
    in_w: Weight,
    in_b: Weight,
    out: LinearW,
    prob: Dropout,
    heads: usize,
}

/// What an attention's backward needs.
struct AttnCache {
    inputs: [Vec<f32>; 3],
    qkv: [Vec<f32>; 3],
    weights: Vec<f32>,
    context: Vec<f32>,
    shape: AttentionShape,
    mask: Option<Mask>,
}

impl AttnW {
    fn of(a: &MultiheadAttention) -> Self {
        AttnW {
            in_w: Weight::of(&a.in_proj_weight),
            in_b: Weight::of(&a.in_proj_bias),
            out: LinearW::of(&a.out_proj),
            prob: a.dropout.clone(),
            heads: a.nhead,
        }
    }

    fn d(&self) -> usize {
        self.in_w.shape[1]
    }

    /// Projection `i` (query, key, value) as a `[d, d]` (in, out) view of the packed weight.
    fn projection(&self, i: usize) -> Mat<'_> {
        let d = self.d();
        Mat::strided(&self.in_w.value[i * d * d..], d, d, 1, d)
    }

    /// `query [B·Lq, d]`, `key`, `value [B·Lk, d]` → `[B·Lq, d]`.
    fn forward(
        &self,
        [query, key, value]: [Vec<f32>; 3],
        batch: usize,
        device: &Device,
    ) -> (Vec<f32>, AttnCache) {
        let d = self.d();
        let shape = AttentionShape {
            batch,
            lq: query.len() / d / batch,
            lk: key.len() / d / batch,
            heads: self.heads,
            dh: d / self.heads,
        };
        let project = |x: &[f32], i: usize| {
            linear(
                x,
                x.len() / d,
                self.projection(i),
                Some(&self.in_b.value[i * d..(i + 1) * d]),
            )
        };
        // PyTorch scales the projected query (bias included), as the burn module does.
        let scale = 1.0 / (shape.dh as f32).sqrt();
        let mut q = project(&query, 0);
        q.iter_mut().for_each(|v| *v *= scale);
        let k = project(&key, 1);
        let v = project(&value, 2);
        let mask = self.prob.mask(device);
        let (context, weights) = attention(&q, &k, &v, shape, mask);
        let out = self.out.forward(&context);
        let cache = AttnCache {
            inputs: [query, key, value],
            qkv: [q, k, v],
            weights,
            context,
            shape,
            mask,
        };
        (out, cache)
    }

    /// The gradients of the three inputs.
    fn backward(&mut self, dy: &[f32], c: &AttnCache) -> [Vec<f32>; 3] {
        let d = self.d();
        let dctx = self.out.backward(&c.context, dy);
        let [q, k, v] = &c.qkv;
        let (mut dq, dk, dv) = attention_backward(&dctx, (q, k, v), &c.weights, c.shape, c.mask);
        let scale = 1.0 / (c.shape.dh as f32).sqrt();
        dq.iter_mut().for_each(|g| *g *= scale);
        let mut out: [Vec<f32>; 3] = Default::default();
        for (i, dy) in [dq, dk, dv].into_iter().enumerate() {
            let x = &c.inputs[i];
            let n = x.len() / d;
            let mut dx = vec![0f32; x.len()];
            let w = Mat::strided(&self.in_w.value[i * d * d..], d, d, 1, d);
            let dw = MatMut::strided(&mut self.in_w.grad[i * d * d..], d, d, 1, d);
            linear_backward(x, &dy, n, w, dw, Some(&mut dx));
            add_column_sums(&dy, d, &mut self.in_b.grad[i * d..(i + 1) * d]);
            out[i] = dx;
        }
        out
    }

    fn register(self, grads: &mut GradientsParams, device: &Device) {
        self.in_w.register::<2>(grads, device);
        self.in_b.register::<1>(grads, device);
        self.out.register(grads, device);
    }
}

/// `linear1 → GELU → dropout → linear2 → dropout` of a layer.
struct FeedForwardW {
    linear1: LinearW,
    dropout: Dropout,
    linear2: LinearW,
}

struct FeedForwardCache {
    input: Vec<f32>,
    pre_gelu: Vec<f32>,
    hidden: Vec<f32>,
    mask: Option<Mask>,
}

impl FeedForwardW {
    fn forward(&self, x: Vec<f32>, device: &Device) -> (Vec<f32>, FeedForwardCache) {
        let mut h = self.linear1.forward(&x);
        let pre_gelu = gelu(&mut h);
        let mask = self.dropout.mask(device);
        drop_out(mask, &mut h);
        let y = self.linear2.forward(&h);
        let cache = FeedForwardCache {
            input: x,
            pre_gelu,
            hidden: h,
            mask,
        };
        (y, cache)
    }

    fn backward(&mut self, dy: &[f32], c: &FeedForwardCache) -> Vec<f32> {
        let mut dh = self.linear2.backward(&c.hidden, dy);
        drop_out(c.mask, &mut dh);
        gelu_backward(&c.pre_gelu, &mut dh);
        self.linear1.backward(&c.input, &dh)
    }

    fn register(self, grads: &mut GradientsParams, device: &Device) {
        self.linear1.register(grads, device);
        self.linear2.register(grads, device);
    }
}

/// `x + dropout(f)`: the residual and its mask.
fn residual(
    x: &[f32],
    mut f: Vec<f32>,
    dropout: &Dropout,
    device: &Device,
) -> (Vec<f32>, Option<Mask>) {
    let mask = dropout.mask(device);
    drop_out(mask, &mut f);
    add_assign(&mut f, x);
    (f, mask)
}

/// The gradient of a residual's branch, `dy ⊙ mask`.
fn branch_grad(dy: &[f32], mask: Option<Mask>) -> Vec<f32> {
    let mut g = dy.to_vec();
    drop_out(mask, &mut g);
    g
}

struct EncoderW {
    attn: AttnW,
    ff: FeedForwardW,
    norm1: NormW,
    norm2: NormW,
    dropout1: Dropout,
    dropout2: Dropout,
}

struct EncoderCache {
    norm1: NormCache,
    attn: AttnCache,
    mask1: Option<Mask>,
    norm2: NormCache,
    ff: FeedForwardCache,
    mask2: Option<Mask>,
}

impl EncoderW {
    fn of(l: &EncoderLayer) -> Self {
        EncoderW {
            attn: AttnW::of(&l.self_attn),
            ff: FeedForwardW {
                linear1: LinearW::of(&l.linear1),
                dropout: l.dropout.clone(),
                linear2: LinearW::of(&l.linear2),
            },
            norm1: NormW::of(&l.norm1),
            norm2: NormW::of(&l.norm2),
            dropout1: l.dropout1.clone(),
            dropout2: l.dropout2.clone(),
        }
    }

    /// `src [B·L, d]`, `pos [L·d]` (the same for every item).
    fn forward(
        &self,
        src: &[f32],
        pos: &[f32],
        batch: usize,
        device: &Device,
    ) -> (Vec<f32>, EncoderCache) {
        let (n1, norm1) = self.norm1.forward(src);
        let qk = add(&n1, pos);
        let (a, attn) = self.attn.forward([qk.clone(), qk, n1], batch, device);
        let (x1, mask1) = residual(src, a, &self.dropout1, device);
        let (n2, norm2) = self.norm2.forward(&x1);
        let (f, ff) = self.ff.forward(n2, device);
        let (x2, mask2) = residual(&x1, f, &self.dropout2, device);
        let cache = EncoderCache {
            norm1,
            attn,
            mask1,
            norm2,
            ff,
            mask2,
        };
        (x2, cache)
    }

    /// `dsrc` from `dy`; adds the position embedding's gradient to `dpos`.
    fn backward(&mut self, dy: Vec<f32>, c: &EncoderCache, dpos: &mut [f32]) -> Vec<f32> {
        let mut dx1 = dy;
        let df = branch_grad(&dx1, c.mask2);
        let dn2 = self.ff.backward(&df, &c.ff);
        add_assign(&mut dx1, &self.norm2.backward(&dn2, &c.norm2));
        let da = branch_grad(&dx1, c.mask1);
        let [dq, dk, dv] = self.attn.backward(&da, &c.attn);
        let mut dqk = dq;
        add_assign(&mut dqk, &dk);
        add_repeats(&dqk, dpos);
        let mut dn1 = dqk;
        add_assign(&mut dn1, &dv);
        let mut dx = dx1;
        add_assign(&mut dx, &self.norm1.backward(&dn1, &c.norm1));
        dx
    }

    fn register(self, grads: &mut GradientsParams, device: &Device) {
        self.attn.register(grads, device);
        self.ff.register(grads, device);
        self.norm1.register(grads, device);
        self.norm2.register(grads, device);
    }
}

struct DecoderW {
    self_attn: AttnW,
    cross_attn: AttnW,
    ff: FeedForwardW,
    norms: [NormW; 3],
    dropouts: [Dropout; 3],
}

struct DecoderCache {
    norms: [NormCache; 3],
    self_attn: AttnCache,
    cross_attn: AttnCache,
    ff: FeedForwardCache,
    masks: [Option<Mask>; 3],
}

/// What every decoder layer reads of the encoder: its memory, memory plus position embedding.
struct Memory<'a> {
    memory: &'a [f32],
    keys: &'a [f32],
}

impl DecoderW {
    fn of(l: &DecoderLayer) -> Self {
        DecoderW {
            self_attn: AttnW::of(&l.self_attn),
            cross_attn: AttnW::of(&l.multihead_attn),
            ff: FeedForwardW {
                linear1: LinearW::of(&l.linear1),
                dropout: l.dropout.clone(),
                linear2: LinearW::of(&l.linear2),
            },
            norms: [
                NormW::of(&l.norm1),
                NormW::of(&l.norm2),
                NormW::of(&l.norm3),
            ],
            dropouts: [l.dropout1.clone(), l.dropout2.clone(), l.dropout3.clone()],
        }
    }

    /// `tgt [B·S, d]`, `query_pos [S·d]`.
    fn forward(
        &self,
        tgt: &[f32],
        mem: &Memory,
        query_pos: &[f32],
        batch: usize,
        device: &Device,
    ) -> (Vec<f32>, DecoderCache) {
        let (n1, c1) = self.norms[0].forward(tgt);
        let qk = add(&n1, query_pos);
        let (a1, self_attn) = self.self_attn.forward([qk.clone(), qk, n1], batch, device);
        let (t1, m1) = residual(tgt, a1, &self.dropouts[0], device);
        let (n2, c2) = self.norms[1].forward(&t1);
        let inputs = [add(&n2, query_pos), mem.keys.to_vec(), mem.memory.to_vec()];
        let (a2, cross_attn) = self.cross_attn.forward(inputs, batch, device);
        let (t2, m2) = residual(&t1, a2, &self.dropouts[1], device);
        let (n3, c3) = self.norms[2].forward(&t2);
        let (f, ff) = self.ff.forward(n3, device);
        let (t3, m3) = residual(&t2, f, &self.dropouts[2], device);
        let cache = DecoderCache {
            norms: [c1, c2, c3],
            self_attn,
            cross_attn,
            ff,
            masks: [m1, m2, m3],
        };
        (t3, cache)
    }

    /// `dtgt` from `dy`; adds to the gradients of the memory, of memory + position embedding
    /// (the keys) and of the query embedding.
    fn backward(
        &mut self,
        dy: Vec<f32>,
        c: &DecoderCache,
        (dmemory, dkeys, dquery_pos): (&mut [f32], &mut [f32], &mut [f32]),
    ) -> Vec<f32> {
        let mut dt2 = dy;
        let df = branch_grad(&dt2, c.masks[2]);
        let dn3 = self.ff.backward(&df, &c.ff);
        add_assign(&mut dt2, &self.norms[2].backward(&dn3, &c.norms[2]));
        let mut dt1 = dt2;
        let da2 = branch_grad(&dt1, c.masks[1]);
        let [dq2, dk2, dv2] = self.cross_attn.backward(&da2, &c.cross_attn);
        add_assign(dkeys, &dk2);
        add_assign(dmemory, &dv2);
        add_repeats(&dq2, dquery_pos);
        add_assign(&mut dt1, &self.norms[1].backward(&dq2, &c.norms[1]));
        let mut dt = dt1;
        let da1 = branch_grad(&dt, c.masks[0]);
        let [dq1, dk1, dv1] = self.self_attn.backward(&da1, &c.self_attn);
        let mut dqk = dq1;
        add_assign(&mut dqk, &dk1);
        add_repeats(&dqk, dquery_pos);
        let mut dn1 = dqk;
        add_assign(&mut dn1, &dv1);
        add_assign(&mut dt, &self.norms[0].backward(&dn1, &c.norms[0]));
        dt
    }

    fn register(self, grads: &mut GradientsParams, device: &Device) {
        self.self_attn.register(grads, device);
        self.cross_attn.register(grads, device);
        self.ff.register(grads, device);
        for n in self.norms {
            n.register(grads, device);
        }
    }
}

/// A transformer's forward pass kept for its backward: the weights as read before it and every
/// layer's intermediate values.
pub(crate) struct Tape {
    encoder: Vec<(EncoderW, EncoderCache)>,
    encoder_norm: (NormW, NormCache),
    memory: Vec<f32>,
    keys: Vec<f32>,
    decoder: Vec<(DecoderW, DecoderCache)>,
    decoder_norm: (NormW, NormCache),
    sizes: [usize; 3],
}

/// The gradients a transformer's backward gives back to the layers before it.
pub(crate) struct InputGrads {
    /// Of the source tokens, `[B·L, d]`.
    pub src: Vec<f32>,
    /// Of the position embedding, `[L, d]` (summed over the batch).
    pub pos: Vec<f32>,
    /// Of the scene queries, `[S, d]` (summed over the batch).
    pub queries: Vec<f32>,
}

impl Transformer {
    /// [`Transformer::forward`] by hand for training on `device` (autodiff: its dropouts draw
    /// their masks from its RNG): `src [B·L, d]`, `pos [L·d]`, `queries [S·d]` → the decoder's
    /// output `[B·S, d]` and the tape its backward reads.
    pub(crate) fn forward_tape(
        &self,
        src: &[f32],
        pos: &[f32],
        queries: &[f32],
        batch: usize,
        device: &Device,
    ) -> (Vec<f32>, Tape) {
        let d = self.encoder.norm.gamma.dims()[0];
        let mut x = src.to_vec();
        let mut encoder = Vec::with_capacity(self.encoder.layers.len());
        for layer in &self.encoder.layers {
            let w = EncoderW::of(layer);
            let (y, cache) = w.forward(&x, pos, batch, device);
            encoder.push((w, cache));
            x = y;
        }
        let norm = NormW::of(&self.encoder.norm);
        let (memory, norm_cache) = norm.forward(&x);
        let keys = add(&memory, pos);
        let mut t = vec![0f32; batch * queries.len()];
        let mut decoder = Vec::with_capacity(self.decoder.layers.len());
        {
            let mem = Memory {
                memory: &memory,
                keys: &keys,
            };
            for layer in &self.decoder.layers {
                let w = DecoderW::of(layer);
                let (y, cache) = w.forward(&t, &mem, queries, batch, device);
                decoder.push((w, cache));
                t = y;
            }
        }
        let dnorm = NormW::of(&self.decoder.norm);
        let (out, dnorm_cache) = dnorm.forward(&t);
        let tape = Tape {
            encoder,
            encoder_norm: (norm, norm_cache),
            memory,
            keys,
            decoder,
            decoder_norm: (dnorm, dnorm_cache),
            sizes: [src.len(), pos.len(), queries.len()],
        };
        debug_assert_eq!(d * batch * (queries.len() / d), out.len());
        (out, tape)
    }
}

impl Tape {
    /// Back from the gradient of the output `[B·S, d]`: registers every weight's gradient in
    /// `grads` (tensors on `device`, without autodiff) and returns the inputs'.
    pub(crate) fn backward(
        self,
        dout: &[f32],
        grads: &mut GradientsParams,
        device: &Device,
    ) -> InputGrads {
        let Tape {
            mut encoder,
            encoder_norm: (mut norm, norm_cache),
            memory,
            keys,
            mut decoder,
            decoder_norm: (mut dnorm, dnorm_cache),
            sizes: [n_src, n_pos, n_queries],
        } = self;
        let (mut dpos, mut dqueries) = (vec![0f32; n_pos], vec![0f32; n_queries]);
        let mut dmemory = vec![0f32; memory.len()];
        let mut dkeys = vec![0f32; keys.len()];
        let mut dt = dnorm.backward(dout, &dnorm_cache);
        for (w, cache) in decoder.iter_mut().rev() {
            dt = w.backward(dt, cache, (&mut dmemory, &mut dkeys, &mut dqueries));
        }
        // The first layer's target is constant zero: its gradient goes nowhere.
        add_repeats(&dkeys, &mut dpos);
        add_assign(&mut dmemory, &dkeys);
        let mut dx = norm.backward(&dmemory, &norm_cache);
        for (w, cache) in encoder.iter_mut().rev() {
            dx = w.backward(dx, cache, &mut dpos);
        }
        debug_assert_eq!(dx.len(), n_src);
        for (w, _) in encoder {
            w.register(grads, device);
        }
        norm.register(grads, device);
        for (w, _) in decoder {
            w.register(grads, device);
        }
        dnorm.register(grads, device);
        InputGrads {
            src: dx,
            pos: dpos,
            queries: dqueries,
        }
    }
}
