//! Scaled dot-product attention over several heads, forward and backward, one task per (batch
//! item, head): the scores, softmax, dropout and both products of a pair stay in one thread's
//! cache, and the dropout mask is recomputed from its hash in the backward instead of stored.

use rayon::prelude::*;

use super::kernels::{dot8, matmul, softmax_rows, Mat, MatMut, Threads};
use crate::mstransformer::dropout::Mask;

/// The sizes of one attention call; tokens are rows of `[B·L, h·dh]` matrices.
#[derive(Debug, Clone, Copy)]
pub(super) struct AttentionShape {
    pub batch: usize,
    pub lq: usize,
    pub lk: usize,
    pub heads: usize,
    pub dh: usize,
}

impl AttentionShape {
    fn d(&self) -> usize {
        self.heads * self.dh
    }

    /// The `[L, dh]` view of head `hi` of batch item `bi` in a `[B·L, d]` matrix.
    fn head<'a>(&self, x: &'a [f32], len: usize, bi: usize, hi: usize) -> Mat<'a> {
        let d = self.d();
        Mat::strided(&x[bi * len * d + hi * self.dh..], len, self.dh, d, 1)
    }
}

/// `softmax(q·kᵀ)` with dropout `mask` on the weights (over `[B, h, Lq, Lk]`), times `v`:
/// returns the context `[B·Lq, d]` and the softmax weights before dropout (for the backward).
/// `q` is already scaled by `1/√dh`.
pub(super) fn attention(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    s: AttentionShape,
    mask: Option<Mask>,
) -> (Vec<f32>, Vec<f32>) {
    let (lq, lk, dh, h) = (s.lq, s.lk, s.dh, s.heads);
    let mut p = vec![0f32; s.batch * h * lq * lk];
    let mut heads = vec![0f32; s.batch * h * lq * dh];
    p.par_chunks_mut(lq * lk)
        .zip(heads.par_chunks_mut(lq * dh))
        .enumerate()
        .for_each(|(pair, (p, o))| {
            let (bi, hi) = (pair / h, pair % h);
            matmul(
                MatMut::rows(p, lq, lk),
                s.head(q, lq, bi, hi),
                s.head(k, lk, bi, hi).t(),
                false,
                Threads::One,
            );
            softmax_rows(p, lk);
            let dropped;
            let a: &[f32] = match mask {
                None => p,
                Some(m) => {
                    let base = pair * lq * lk;
                    dropped = p
                        .iter()
                        .enumerate()
                        .map(|(j, &x)| x * m.at(base + j))
                        .collect::<Vec<f32>>();
                    &dropped
                }
            };
            matmul(
                MatMut::rows(o, lq, dh),
                Mat::rows(a, lq, lk),
                s.head(v, lk, bi, hi),
                false,
                Threads::One,
            );
        });
    (merge_heads(&heads, s, lq), p)
}

/// The gradients of [`attention`]'s inputs `(dq, dk, dv)` given that of its context; `dq` is
/// the gradient of the scaled `q`.
pub(super) fn attention_backward(
    dctx: &[f32],
    (q, k, v): (&[f32], &[f32], &[f32]),
    p: &[f32],
    s: AttentionShape,
    mask: Option<Mask>,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (lq, lk, dh, h) = (s.lq, s.lk, s.dh, s.heads);
    let pairs = s.batch * h;
    let mut dq = vec![0f32; pairs * lq * dh];
    let mut dk = vec![0f32; pairs * lk * dh];
    let mut dv = vec![0f32; pairs * lk * dh];
    dq.par_chunks_mut(lq * dh)
        .zip(dk.par_chunks_mut(lk * dh))
        .zip(dv.par_chunks_mut(lk * dh))
        .zip(p.par_chunks(lq * lk))
        .enumerate()
        .for_each(|(pair, (((dq, dk), dv), p))| {
            let (bi, hi) = (pair / h, pair % h);
            let d_out = s.head(dctx, lq, bi, hi);
            // The mask once, for the dropped weights and for their gradient.
            let offset = pair * lq * lk;
            let values = mask.map(|m| (0..lq * lk).map(|j| m.at(offset + j)).collect::<Vec<f32>>());
            let dropped;
            let a: &[f32] = match &values {
                None => p,
                Some(m) => {
                    dropped = p.iter().zip(m).map(|(x, m)| x * m).collect::<Vec<f32>>();
                    &dropped
                }
            };
            // dv = aᵀ·dO
            matmul(
                MatMut::rows(dv, lk, dh),
                Mat::rows(a, lq, lk).t(),
                d_out,
                false,
                Threads::One,
            );
            // d(weights) = dO·vᵀ, through the mask, then softmax's Jacobian row by row.
            let mut ds = vec![0f32; lq * lk];
            matmul(
                MatMut::rows(&mut ds, lq, lk),
                d_out,
                s.head(v, lk, bi, hi).t(),
                false,
                Threads::One,
            );
            if let Some(m) = &values {
                ds.iter_mut().zip(m).for_each(|(g, m)| *g *= m);
            }
            for (g, p) in ds.chunks_mut(lk).zip(p.chunks(lk)) {
                let c = dot8(g, p);
                for (g, &p) in g.iter_mut().zip(p) {
                    *g = p * (*g - c);
                }
            }
            matmul(
                MatMut::rows(dq, lq, dh),
                Mat::rows(&ds, lq, lk),
                s.head(k, lk, bi, hi),
                false,
                Threads::One,
            );
            matmul(
                MatMut::rows(dk, lk, dh),
                Mat::rows(&ds, lq, lk).t(),
                s.head(q, lq, bi, hi),
                false,
                Threads::One,
            );
        });
    (
        merge_heads(&dq, s, lq),
        merge_heads(&dk, s, lk),
        merge_heads(&dv, s, lk),
    )
}

/// `[B, h, L, dh]` → `[B·L, h·dh]`.
fn merge_heads(heads: &[f32], s: AttentionShape, len: usize) -> Vec<f32> {
    let (h, dh, d) = (s.heads, s.dh, s.d());
    let mut out = vec![0f32; s.batch * len * d];
    out.par_chunks_mut(len * d)
        .zip(heads.par_chunks(h * len * dh))
        .for_each(|(o, x)| {
            for hi in 0..h {
                for i in 0..len {
                    let src = &x[(hi * len + i) * dh..][..dh];
                    o[i * d + hi * dh..][..dh].copy_from_slice(src);
                }
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::super::kernels::tests::{directional, dot, noise};
    use super::*;

    #[test]
    fn gradients_match_finite_differences_with_and_without_dropout() {
        let s = AttentionShape {
            batch: 2,
            lq: 5,
            lk: 7,
            heads: 3,
            dh: 4,
        };
        let d = s.d();
        let q = noise(s.batch * s.lq * d, 1);
        let k = noise(s.batch * s.lk * d, 2);
        let v = noise(s.batch * s.lk * d, 3);
        let w = noise(s.batch * s.lq * d, 4);
        for mask in [None, Some(Mask::new(99, 0.7))] {
            let loss = |q: &[f32], k: &[f32], v: &[f32]| dot(&attention(q, k, v, s, mask).0, &w);
            let (_, p) = attention(&q, &k, &v, s, mask);
            let (dq, dk, dv) = attention_backward(&w, (&q, &k, &v), &p, s, mask);
            for (x, g, which) in [(&q, &dq, 0), (&k, &dk, 1), (&v, &dv, 2)] {
                let e = noise(x.len(), 10 + which);
                let f = |y: &[f32]| match which {
                    0 => loss(y, &k, &v),
                    1 => loss(&q, y, &v),
                    _ => loss(&q, &k, y),
                };
                let fd = directional(&f, x, &e);
                let an = dot(g, &e);
                assert!(
                    (fd - an).abs() < 2e-3 * fd.abs().max(1.0),
                    "input {which}, mask {mask:?}: {fd} vs {an}"
                );
            }
        }
    }

    #[test]
    fn equals_a_per_head_reference() {
        let s = AttentionShape {
            batch: 1,
            lq: 3,
            lk: 4,
            heads: 2,
            dh: 2,
        };
        let d = s.d();
        let q = noise(s.lq * d, 5);
        let k = noise(s.lk * d, 6);
        let v = noise(s.lk * d, 7);
        let (ctx, _) = attention(&q, &k, &v, s, None);
        for hi in 0..s.heads {
            for i in 0..s.lq {
                let scores: Vec<f64> = (0..s.lk)
                    .map(|j| {
                        (0..s.dh)
                            .map(|c| (q[i * d + hi * 2 + c] * k[j * d + hi * 2 + c]) as f64)
                            .sum()
                    })
                    .collect();
                let z: f64 = scores.iter().map(|x| x.exp()).sum();
                for c in 0..s.dh {
                    let want: f64 = (0..s.lk)
                        .map(|j| scores[j].exp() / z * v[j * d + hi * 2 + c] as f64)
                        .sum();
                    assert!((ctx[i * d + hi * 2 + c] as f64 - want).abs() < 1e-5);
                }
            }
        }
    }
}
