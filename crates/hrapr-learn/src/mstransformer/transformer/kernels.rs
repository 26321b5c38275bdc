//! Dense kernels of the hand-written transformer pass: strided matrix products on `gemm`, the
//! linear layer, layer norm and exact GELU, each with its backward.
//!
//! Every reduction over rows runs over fixed chunks summed in order, so the results never depend
//! on the number of threads (as `gemm`'s, which splits the output, not the sum).

use rayon::prelude::*;

/// A read-only strided matrix view: element `(i, j)` is `data[i·rs + j·cs]`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    /// A row-major `rows × cols` matrix.
    pub(super) fn rows(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self::strided(data, rows, cols, cols, 1)
    }

    /// Any strides; panics where the view would leave `data`.
    pub(super) fn strided(data: &'a [f32], rows: usize, cols: usize, rs: usize, cs: usize) -> Self {
        check_view(data.len(), rows, cols, rs, cs);
        Mat {
            data,
            rows,
            cols,
            rs,
            cs,
        }
    }

    /// The transpose (a view, no copy).
    pub(super) fn t(self) -> Self {
        Mat {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }
}

/// Panics where a view would reach past its buffer (what makes the products below safe).
fn check_view(len: usize, rows: usize, cols: usize, rs: usize, cs: usize) {
    assert!(
        rows == 0 || cols == 0 || (rows - 1) * rs + (cols - 1) * cs < len,
        "a {rows}×{cols} view with strides ({rs}, {cs}) leaves a buffer of {len}"
    );
}

/// A mutable strided matrix view.
#[derive(Debug)]
pub(super) struct MatMut<'a> {
    data: &'a mut [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> MatMut<'a> {
    /// A row-major `rows × cols` matrix.
    pub(super) fn rows(data: &'a mut [f32], rows: usize, cols: usize) -> Self {
        Self::strided(data, rows, cols, cols, 1)
    }

    /// Any strides; panics where the view would leave `data`.
    pub(super) fn strided(
        data: &'a mut [f32],
        rows: usize,
        cols: usize,
        rs: usize,
        cs: usize,
    ) -> Self {
        check_view(data.len(), rows, cols, rs, cs);
        MatMut {
            data,
            rows,
            cols,
            rs,
            cs,
        }
    }
}

/// Whether a product may use rayon's threads (large products) or runs on the calling thread
/// (products inside a parallel loop).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Threads {
    All,
    One,
}

/// `dst = a·b`, or `dst += a·b` with `accumulate`.
pub(super) fn matmul(dst: MatMut, a: Mat, b: Mat, accumulate: bool, threads: Threads) {
    assert_eq!(a.cols, b.rows, "inner dimensions");
    assert_eq!((dst.rows, dst.cols), (a.rows, b.cols), "output dimensions");
    let (m, n, k) = (a.rows, b.cols, a.cols);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                for j in 0..n {
                    dst.data[i * dst.rs + j * dst.cs] = 0.0;
                }
            }
        }
        return;
    }
    let parallelism = match threads {
        Threads::All => gemm::Parallelism::Rayon(rayon::current_num_threads()),
        Threads::One => gemm::Parallelism::None,
    };
    // SAFETY: the three views were checked to lie inside their buffers (constructors), the
    // dimensions agree (asserts above), and `dst` is borrowed mutably, so it aliases neither
    // input.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.data.as_mut_ptr(),
            dst.cs as isize,
            dst.rs as isize,
            accumulate,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// Rows per task of the row-wise kernels: fixed, so sums never depend on the thread count.
const ROWS: usize = 64;

/// `y = x·w + b` for `x [n, w.rows]`, `w` a `[in, out]` view, `b [out]`: `[n, out]`.
pub(super) fn linear(x: &[f32], n: usize, w: Mat, b: Option<&[f32]>) -> Vec<f32> {
    let out = w.cols;
    let mut y = vec![0f32; n * out];
    if let Some(b) = b {
        y.par_chunks_mut(out * ROWS).for_each(|rows| {
            for r in rows.chunks_mut(out) {
                r.copy_from_slice(b);
            }
        });
    }
    matmul(
        MatMut::rows(&mut y, n, out),
        Mat::rows(x, n, w.rows),
        w,
        b.is_some(),
        Threads::All,
    );
    y
}

/// The backward of [`linear`] given `dy [n, out]`: adds `dyᵀ·x`'s transpose to the weight's
/// gradient `dw` (a view with `w`'s strides into the gradient buffer) and returns `dx` (added
/// to `dx_into` when given, for an input that feeds several layers).
pub(super) fn linear_backward(
    x: &[f32],
    dy: &[f32],
    n: usize,
    w: Mat,
    dw: MatMut,
    dx_into: Option<&mut [f32]>,
) {
    let (inp, out) = (w.rows, w.cols);
    // dw [in, out] += xᵀ [in, n] · dy [n, out]
    matmul(
        dw,
        Mat::rows(x, n, inp).t(),
        Mat::rows(dy, n, out),
        true,
        Threads::All,
    );
    if let Some(dx) = dx_into {
        matmul(
            MatMut::rows(dx, n, inp),
            Mat::rows(dy, n, out),
            w.t(),
            true,
            Threads::All,
        );
    }
}

/// Adds the column sums of `dy [n, cols]` to `db` (a bias's gradient).
pub(super) fn add_column_sums(dy: &[f32], cols: usize, db: &mut [f32]) {
    let partial: Vec<Vec<f32>> = dy
        .par_chunks(cols * ROWS)
        .map(|rows| {
            let mut s = vec![0f32; cols];
            for r in rows.chunks(cols) {
                for (a, &v) in s.iter_mut().zip(r) {
                    *a += v;
                }
            }
            s
        })
        .collect();
    for p in partial {
        for (a, v) in db.iter_mut().zip(p) {
            *a += v;
        }
    }
}

/// `a += b`, element-wise.
pub(super) fn add_assign(a: &mut [f32], b: &[f32]) {
    assert_eq!(a.len(), b.len());
    a.par_chunks_mut(1 << 14)
        .zip(b.par_chunks(1 << 14))
        .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(x, y)| *x += y));
}

/// `a + b`, element-wise; `b` is repeated when shorter (a position embedding over a batch).
pub(super) fn add(a: &[f32], b: &[f32]) -> Vec<f32> {
    assert!(!b.is_empty() && a.len().is_multiple_of(b.len()));
    let mut out = a.to_vec();
    out.par_chunks_mut(b.len())
        .for_each(|o| o.iter_mut().zip(b).for_each(|(x, y)| *x += y));
    out
}

/// Adds `g` summed over its repeats of `acc.len()` elements to `acc` (the backward of [`add`]'s
/// repetition).
pub(super) fn add_repeats(g: &[f32], acc: &mut [f32]) {
    for chunk in g.chunks(acc.len()) {
        for (a, &v) in acc.iter_mut().zip(chunk) {
            *a += v;
        }
    }
}

/// What layer norm's backward needs: the normalised input and each row's `1/σ`.
#[derive(Debug)]
pub(super) struct NormCache {
    xhat: Vec<f32>,
    rstd: Vec<f32>,
}

/// Layer norm over rows of `d` (biased variance, `eps` inside the root, as PyTorch and burn).
pub(super) fn layer_norm(
    x: &[f32],
    d: usize,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
) -> (Vec<f32>, NormCache) {
    let n = x.len() / d;
    let mut y = vec![0f32; x.len()];
    let mut xhat = vec![0f32; x.len()];
    let mut rstd = vec![0f32; n];
    y.par_chunks_mut(d * ROWS)
        .zip(xhat.par_chunks_mut(d * ROWS))
        .zip(rstd.par_chunks_mut(ROWS))
        .zip(x.par_chunks(d * ROWS))
        .for_each(|(((y, xh), rs), x)| {
            for (((y, xh), r), x) in y
                .chunks_mut(d)
                .zip(xh.chunks_mut(d))
                .zip(rs.iter_mut())
                .zip(x.chunks(d))
            {
                let mean = x.iter().sum::<f32>() / d as f32;
                let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
                *r = 1.0 / (var + eps).sqrt();
                for j in 0..d {
                    xh[j] = (x[j] - mean) * *r;
                    y[j] = xh[j] * gamma[j] + beta[j];
                }
            }
        });
    (y, NormCache { xhat, rstd })
}

/// Layer norm's backward: adds to `dgamma`, `dbeta` and returns `dx`.
pub(super) fn layer_norm_backward(
    dy: &[f32],
    cache: &NormCache,
    gamma: &[f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) -> Vec<f32> {
    let d = gamma.len();
    let mut dx = vec![0f32; dy.len()];
    let partial: Vec<(Vec<f32>, Vec<f32>)> = dx
        .par_chunks_mut(d * ROWS)
        .zip(dy.par_chunks(d * ROWS))
        .zip(cache.xhat.par_chunks(d * ROWS))
        .zip(cache.rstd.par_chunks(ROWS))
        .map(|(((dx, dy), xh), rs)| {
            let (mut dg, mut db) = (vec![0f32; d], vec![0f32; d]);
            for (((dx, dy), xh), &r) in dx.chunks_mut(d).zip(dy.chunks(d)).zip(xh.chunks(d)).zip(rs)
            {
                let (mut m1, mut m2) = (0f32, 0f32);
                for j in 0..d {
                    let g = dy[j] * gamma[j];
                    m1 += g;
                    m2 += g * xh[j];
                    dg[j] += dy[j] * xh[j];
                    db[j] += dy[j];
                }
                let (m1, m2) = (m1 / d as f32, m2 / d as f32);
                for j in 0..d {
                    dx[j] = r * (dy[j] * gamma[j] - m1 - xh[j] * m2);
                }
            }
            (dg, db)
        })
        .collect();
    for (dg, db) in partial {
        add_into(dgamma, &dg);
        add_into(dbeta, &db);
    }
    dx
}

fn add_into(a: &mut [f32], b: &[f32]) {
    a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
}

/// `eˣ` to within 2 ulp (Cody–Waite reduction, degree-7 polynomial), written so that the
/// compiler vectorises loops over it (glibc's `expf` does not): softmax and GELU call it for
/// every attention weight and hidden unit. Saturates below −87.3 and above 88.7.
#[inline(always)]
pub(super) fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // 1.5·2²³: adding and subtracting it rounds to the nearest integer.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.336_54, 88.722_83);
    let n = (x * LOG2E + ROUND) - ROUND;
    let f = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0
        + f * (1.0
            + f * (0.5
                + f * (1.0 / 6.0
                    + f * (1.0 / 24.0
                        + f * (1.0 / 120.0 + f * (1.0 / 720.0 + f * (1.0 / 5040.0)))))));
    // 2ⁿ from its exponent bits (n ≥ −126 after the clamp: a normal number).
    p * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// The error function (Abramowitz and Stegun 7.1.26 on [`exp`]: within 6e-7, a few ulp of
/// GELU's `1 + erf`), vectorisable as [`exp`].
#[inline(always)]
fn erf(x: f32) -> f32 {
    let a = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let poly = t
        * (0.254_829_6
            + t * (-0.284_496_74 + t * (1.421_413_7 + t * (-1.453_152_1 + t * 1.061_405_4))));
    let y = 1.0 - poly * exp(-a * a);
    y.copysign(x)
}

/// `Σ a·b` over eight lanes (a fixed order, so the same inputs give the same sum anywhere).
#[inline]
pub(super) fn dot8(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f32>() + tail
}

/// Row-wise softmax in place (the maximum subtracted first).
pub(super) fn softmax_rows(x: &mut [f32], len: usize) {
    for row in x.chunks_mut(len) {
        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut acc = [0f32; 8];
        let mut chunks = row.chunks_exact_mut(8);
        for c in &mut chunks {
            for l in 0..8 {
                c[l] = exp(c[l] - max);
                acc[l] += c[l];
            }
        }
        let mut sum: f32 = acc.iter().sum();
        for v in chunks.into_remainder() {
            *v = exp(*v - max);
            sum += *v;
        }
        let inv = 1.0 / sum;
        row.iter_mut().for_each(|v| *v *= inv);
    }
}

/// Exact GELU, `x·Φ(x)`, in place; returns the input (the backward needs it).
pub(super) fn gelu(x: &mut [f32]) -> Vec<f32> {
    let input = x.to_vec();
    x.par_chunks_mut(1 << 14).for_each(|c| {
        for v in c {
            *v = 0.5 * *v * (1.0 + erf(*v / std::f32::consts::SQRT_2));
        }
    });
    input
}

/// GELU's backward in place: `dy ← dy·(Φ(x) + x·φ(x))`.
pub(super) fn gelu_backward(x: &[f32], dy: &mut [f32]) {
    let inv_sqrt_2pi = 1.0 / (2.0 * std::f32::consts::PI).sqrt();
    dy.par_chunks_mut(1 << 14)
        .zip(x.par_chunks(1 << 14))
        .for_each(|(g, x)| {
            for (g, &x) in g.iter_mut().zip(x) {
                let cdf = 0.5 * (1.0 + erf(x / std::f32::consts::SQRT_2));
                let pdf = inv_sqrt_2pi * exp(-0.5 * x * x);
                *g *= cdf + x * pdf;
            }
        });
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    /// A deterministic pseudo-random vector in `[-1, 1)`.
    pub(crate) fn noise(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
            })
            .collect()
    }

    fn naive(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut c = vec![0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|l| a[i * k + l] * b[l * n + j]).sum();
            }
        }
        c
    }

    #[test]
    fn strided_products_equal_the_naive_loop() {
        let (m, k, n) = (7, 5, 3);
        let a = noise(m * k, 1);
        let b = noise(k * n, 2);
        let expected = naive(&a, &b, m, k, n);
        for threads in [Threads::All, Threads::One] {
            let mut c = vec![0f32; m * n];
            matmul(
                MatMut::rows(&mut c, m, n),
                Mat::rows(&a, m, k),
                Mat::rows(&b, k, n),
                false,
                threads,
            );
            for (x, y) in c.iter().zip(&expected) {
                assert!((x - y).abs() < 1e-5);
            }
        }
        // bᵀ stored, read through a transposed view; the result written column-major.
        let bt: Vec<f32> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
        let mut c = vec![1f32; m * n];
        matmul(
            MatMut::strided(&mut c, m, n, 1, m),
            Mat::rows(&a, m, k),
            Mat::rows(&bt, n, k).t(),
            true,
            Threads::All,
        );
        for i in 0..m {
            for j in 0..n {
                assert!((c[j * m + i] - 1.0 - expected[i * n + j]).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn exp_and_erf_are_within_their_stated_error() {
        let mut worst = (0f64, 0f64);
        for i in 0..200_001 {
            let x = (-87.0 + 175.0 * i as f64 / 200_000.0) as f32;
            let (e, x) = (exp(x) as f64, x as f64);
            worst.0 = worst.0.max((e - x.exp()).abs() / x.exp());
        }
        for i in 0..20_001 {
            let x = (-6.0 + 12.0 * i as f64 / 20_000.0) as f32;
            worst.1 = worst.1.max((erf(x) as f64 - libm::erf(x as f64)).abs());
        }
        // 2 ulp of f32 (2⁻²³ each) relative; 6e-7 absolute for erf.
        assert!(worst.0 < 2.4e-7, "exp: {}", worst.0);
        assert!(worst.1 < 6e-7, "erf: {}", worst.1);
        assert_eq!(exp(-1000.0), exp(-87.336_54));
        assert_eq!(exp(0.0), 1.0);
    }

    #[test]
    fn softmax_rows_sum_to_one_in_order() {
        let mut x = noise(3 * 37, 21);
        x.iter_mut().for_each(|v| *v *= 30.0);
        let orig = x.clone();
        softmax_rows(&mut x, 37);
        for (r, o) in x.chunks(37).zip(orig.chunks(37)) {
            let max = o.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
            let z: f64 = o.iter().map(|&v| (v as f64 - max).exp()).sum();
            for (p, &v) in r.iter().zip(o) {
                assert!((*p as f64 - (v as f64 - max).exp() / z).abs() < 1e-6);
            }
        }
        assert!((dot8(&x[..37], &[1.0; 37]) - 1.0).abs() < 1e-6);
    }

    #[test]
    #[should_panic(expected = "leaves a buffer")]
    fn a_view_outside_its_buffer_is_refused() {
        let v = vec![0f32; 10];
        Mat::rows(&v, 3, 4);
    }

    /// Central differences of `f` at `x` in direction `e`.
    pub(crate) fn directional(f: &dyn Fn(&[f32]) -> f64, x: &[f32], e: &[f32]) -> f64 {
        let h = 1e-3f32;
        let shift = |s: f32| -> Vec<f32> { x.iter().zip(e).map(|(a, b)| a + s * b).collect() };
        (f(&shift(h)) - f(&shift(-h))) / (2.0 * h as f64)
    }

    pub(crate) fn dot(a: &[f32], b: &[f32]) -> f64 {
        a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum()
    }

    #[test]
    fn layer_norm_and_gelu_gradients_match_finite_differences() {
        let (n, d) = (130, 16);
        let x = noise(n * d, 3);
        let gamma: Vec<f32> = noise(d, 4).iter().map(|v| 1.0 + v).collect();
        let beta = noise(d, 5);
        let w = noise(n * d, 6);
        // L(x) = Σ w ⊙ gelu(layer_norm(x))
        let loss = |x: &[f32], gamma: &[f32], beta: &[f32]| {
            let (mut y, _) = layer_norm(x, d, gamma, beta, 1e-5);
            gelu(&mut y);
            dot(&y, &w)
        };
        let (mut y, cache) = layer_norm(&x, d, &gamma, &beta, 1e-5);
        let pre = gelu(&mut y);
        let mut dy = w.clone();
        gelu_backward(&pre, &mut dy);
        let (mut dg, mut db) = (vec![0f32; d], vec![0f32; d]);
        let dx = layer_norm_backward(&dy, &cache, &gamma, &mut dg, &mut db);
        let e = noise(n * d, 7);
        let fd = directional(&|x| loss(x, &gamma, &beta), &x, &e);
        assert!((fd - dot(&dx, &e)).abs() < 2e-3 * fd.abs().max(1.0), "{fd}");
        let eg = noise(d, 8);
        let fd = directional(&|g| loss(&x, g, &beta), &gamma, &eg);
        assert!(
            (fd - dot(&dg, &eg)).abs() < 2e-3 * fd.abs().max(1.0),
            "{fd}"
        );
        let fd = directional(&|b| loss(&x, &gamma, b), &beta, &eg);
        assert!(
            (fd - dot(&db, &eg)).abs() < 2e-3 * fd.abs().max(1.0),
            "{fd}"
        );
    }

    #[test]
    fn linear_gradients_match_finite_differences() {
        let (n, i, o) = (70, 6, 5);
        let x = noise(n * i, 9);
        let w = noise(i * o, 10);
        let b = noise(o, 11);
        let r = noise(n * o, 12);
        let loss =
            |x: &[f32], w: &[f32], b: &[f32]| dot(&linear(x, n, Mat::rows(w, i, o), Some(b)), &r);
        let mut dw = vec![0f32; i * o];
        let mut dx = vec![0f32; n * i];
        let mut db = vec![0f32; o];
        linear_backward(
            &x,
            &r,
            n,
            Mat::rows(&w, i, o),
            MatMut::rows(&mut dw, i, o),
            Some(&mut dx),
        );
        add_column_sums(&r, o, &mut db);
        let fd = directional(&|x| loss(x, &w, &b), &x, &noise(n * i, 13));
        assert!((fd - dot(&dx, &noise(n * i, 13))).abs() < 1e-3 * fd.abs().max(1.0));
        let fd = directional(&|w| loss(&x, w, &b), &w, &noise(i * o, 14));
        assert!((fd - dot(&dw, &noise(i * o, 14))).abs() < 1e-3 * fd.abs().max(1.0));
        let fd = directional(&|b| loss(&x, &w, b), &b, &noise(o, 15));
        assert!((fd - dot(&db, &noise(o, 15))).abs() < 1e-3 * fd.abs().max(1.0));
    }
}
