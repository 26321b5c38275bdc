//! Dropout whose mask comes from a counter-based generator: one draw from burn's seeded RNG
//! gives the mask's key, and element `i` keeps or drops by a SplitMix64 hash of `(key, i)`.
//!
//! burn's `Dropout` samples one ChaCha Bernoulli per element and multiplies twice (mask, then
//! scale); on the attention weights (`B·h·L²` elements a layer) that was a fifth of
//! MS-Transformer's training step. The hash is a handful of integer operations, runs on both
//! cores and folds the `1/(1 − p)` scale into the mask, so one product remains. Seeded runs stay
//! reproducible: the key is the only thing taken from burn's RNG.

use burn::module::{Flag, Module, Param};
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use rayon::prelude::*;

/// Zeroes each element with probability `prob` while training and scales the rest by
/// `1 / (1 − prob)`; the identity in inference, on a device without autodiff, or at `prob = 0`
/// (the same rules as burn's `Dropout`).
#[derive(Module, Debug)]
pub(crate) struct Dropout {
    prob: f64,
    training: Param<Flag>,
}

impl Dropout {
    /// A dropout of probability `prob` in `[0, 1)`.
    pub(crate) fn new(prob: f64) -> Self {
        assert!(
            prob.is_finite() && (0.0..1.0).contains(&prob),
            "dropout probability {prob} outside [0, 1)"
        );
        Dropout {
            prob,
            training: Param::from_bool(true),
        }
    }

    pub(crate) fn forward<const D: usize>(&self, input: Tensor<D>) -> Tensor<D> {
        let device = input.device();
        let Some(mask) = self.mask(&device) else {
            return input;
        };
        let shape = input.shape();
        let values = mask.values(shape.num_elements());
        let mask = Tensor::<D>::from_data(TensorData::new(values, shape), &device);
        let dtype = input.dtype();
        input * mask.cast(dtype)
    }

    /// The mask of this call on `device`, drawing its key from burn's RNG; `None` where the
    /// dropout is the identity. The hand-written transformer pass draws its masks here, in
    /// the order the burn modules' forward would.
    pub(crate) fn mask(&self, device: &Device) -> Option<Mask> {
        if !self.training.is_enabled() || !device.is_autodiff() || self.prob == 0.0 {
            return None;
        }
        Some(Mask::new(draw_key(device), 1.0 - self.prob))
    }
}

/// One dropout mask over a tensor's elements in row-major order: element `i` is `1 / keep`
/// or 0 by a hash of `(key, i)`, so any part of it can be computed where it is needed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Mask {
    key: u64,
    threshold: u64,
    scale: f32,
}

impl Mask {
    /// The mask of `key` keeping a share `keep` in `(0, 1]`.
    pub(crate) fn new(key: u64, keep: f64) -> Self {
        Mask {
            key,
            // A draw below the threshold keeps the element (keep ≤ 1: it fits in 33 bits).
            threshold: (keep * 4_294_967_296.0).round() as u64,
            scale: (1.0 / keep) as f32,
        }
    }

    /// The value of element `i`.
    #[inline]
    pub(crate) fn at(&self, i: usize) -> f32 {
        let draw = splitmix64(self.key.wrapping_add((i as u64).wrapping_mul(GAMMA))) >> 32;
        if draw < self.threshold {
            self.scale
        } else {
            0.0
        }
    }

    /// Multiplies `x`, elements `offset..offset + x.len()` of the masked tensor, by the mask.
    #[inline]
    pub(crate) fn apply(&self, offset: usize, x: &mut [f32]) {
        for (j, v) in x.iter_mut().enumerate() {
            *v *= self.at(offset + j);
        }
    }

    /// The first `n` values, computed in parallel over fixed chunks.
    pub(crate) fn values(&self, n: usize) -> Vec<f32> {
        let mut out = vec![0f32; n];
        out.par_chunks_mut(CHUNK)
            .enumerate()
            .for_each(|(c, chunk)| {
                let base = c * CHUNK;
                for (j, v) in chunk.iter_mut().enumerate() {
                    *v = self.at(base + j);
                }
            });
        out
    }
}

/// 63 bits from burn's RNG, so that `Backend::seed` fixes every mask: three integer draws
/// below 2²¹, a range that f32 (through which burn samples) and i32 both hold exactly.
fn draw_key(device: &Device) -> u64 {
    let bound = (1u64 << 21) as f64;
    let draws = Tensor::<1, Int>::random([3], Distribution::Uniform(0.0, bound), device);
    let words = draws
        .into_data()
        .convert::<i64>()
        .try_into_vec::<i64>()
        .expect("integer draws read as i64");
    words.iter().fold(0u64, |key, &w| (key << 21) | w as u64)
}

/// Elements per parallel task: large enough that rayon's overhead is noise.
const CHUNK: usize = 1 << 15;

/// `n` mask values, `1 / keep` with probability `keep` and 0 otherwise; element `i` depends only
/// on `(key, i)`, so the split across threads never changes the mask.
#[cfg(test)]
fn mask(key: u64, n: usize, keep: f64) -> Vec<f32> {
    Mask::new(key, keep).values(n)
}

/// SplitMix64's increment (2⁶⁴ / φ, odd).
const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output function (Steele, Lea and Flood 2014), a bijective 64-bit mix: applied
/// to `key + i·γ` it is SplitMix64's `i`-th output from state `key`.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(GAMMA);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_matches_the_reference_sequence() {
        // SplitMix64 from state 1234567: the first outputs of the reference C implementation
        // (Vigna's splitmix64.c), which advances the state by γ before mixing.
        let expected = [
            6_457_827_717_110_365_317u64,
            3_203_168_211_198_807_973,
            9_817_491_932_198_370_423,
        ];
        for (i, e) in expected.iter().enumerate() {
            assert_eq!(
                splitmix64(1_234_567u64.wrapping_add((i as u64).wrapping_mul(GAMMA))),
                *e
            );
        }
    }

    #[test]
    fn mask_keeps_the_asked_share_scaled() {
        let keep = 0.9;
        let n = 1_000_000;
        let m = mask(42, n, keep);
        let kept = m.iter().filter(|&&v| v != 0.0).count();
        // Binomial(n, 0.9): standard deviation 300, so 5σ = 1 500.
        assert!((kept as f64 - keep * n as f64).abs() < 1_500.0, "{kept}");
        assert!(m.iter().all(|&v| v == 0.0 || (v - 1.0 / 0.9).abs() < 1e-6));
        // The mean of the masked ones is 1: dropout leaves expectations unchanged.
        let mean = m.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
        assert!((mean - 1.0).abs() < 2e-3, "{mean}");
    }

    #[test]
    fn mask_depends_on_key_only_and_neighbours_are_independent() {
        let n = 3 * CHUNK + 17;
        assert_eq!(mask(7, n, 0.9), mask(7, n, 0.9));
        let (a, b) = (mask(7, n, 0.5), mask(8, n, 0.5));
        let same = a.iter().zip(&b).filter(|(x, y)| x == y).count();
        // Two independent fair masks agree on half the elements (σ ≈ 160 here).
        assert!((same as f64 - n as f64 / 2.0).abs() < 1_000.0, "{same}");
        // Pairs of neighbours: all four combinations a quarter each.
        let mut counts = [0usize; 4];
        for w in a.windows(2) {
            counts[(w[0] != 0.0) as usize * 2 + (w[1] != 0.0) as usize] += 1;
        }
        for c in counts {
            assert!(
                (c as f64 / (n - 1) as f64 - 0.25).abs() < 0.01,
                "{counts:?}"
            );
        }
        // A prefix of a longer mask is the shorter mask: the split across tasks is invisible.
        assert_eq!(&mask(9, n + CHUNK, 0.9)[..n], &mask(9, n, 0.9)[..]);
    }

    #[test]
    fn identity_without_autodiff_and_seeded_while_training() {
        let plain = Device::flex();
        let x = Tensor::<2>::ones([64, 64], &plain);
        let d = Dropout::new(0.1);
        let same = d
            .forward(x.clone())
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        assert!(same.iter().all(|&v| v == 1.0));

        let ad = plain.autodiff();
        let x = Tensor::<2>::ones([64, 64], &ad).require_grad();
        ad.seed(5);
        let first = d.forward(x.clone());
        ad.seed(5);
        let again = d.forward(x.clone());
        let (f, g) = (
            first.clone().into_data().try_into_vec::<f32>().unwrap(),
            again.into_data().try_into_vec::<f32>().unwrap(),
        );
        assert_eq!(f, g, "one seed, one mask");
        let dropped = f.iter().filter(|&&v| v == 0.0).count();
        assert!(
            (200..620).contains(&dropped),
            "{dropped} of 4096 dropped at p = 0.1"
        );
        // The gradient is the mask: d(sum(mask ⊙ x))/dx = mask.
        let grads = first.sum().backward();
        let gx = x
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        assert_eq!(gx, f);
    }
}
