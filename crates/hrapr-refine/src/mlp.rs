//! A NeRF-style field — positional encoding of the position and an MLP — with the same outputs
//! as [`crate::field::FeatureField`] (density, colour, D features). NeFeS uses this kind (10
//! frequencies, 8 × 128, coarse and fine networks); hrapr trains the grids instead because they
//! reach a given quality much sooner on a CPU: `cargo bench --workspace --bench field_compare`
//! trains both on the same rays for the same time and prints the held-out PSNR (figures in the
//! README). The type stays so that the comparison can be rerun and extended.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor};

use crate::field::{inside_box, softplus, FieldSample, RadianceField};

/// Size of a [`PeMlpField`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PeMlpConfig {
    /// Frequencies of the positional encoding (NeFeS: 10).
    pub frequencies: usize,
    /// Hidden width (NeFeS: 128).
    pub width: usize,
    /// Hidden layers (NeFeS: 8).
    pub depth: usize,
    /// Feature channels D.
    pub feature_dim: usize,
}

/// Positional encoding + ReLU MLP → `[density, r, g, b, f_1 … f_D]`, activated as the grids'.
#[derive(Module, Debug)]
pub struct PeMlpField {
    hidden: Vec<Linear>,
    out: Linear,
    frequencies: usize,
    lo: [f32; 3],
    hi: [f32; 3],
}

impl PeMlpField {
    /// A freshly initialised field over the box `lo`–`hi`.
    ///
    /// ```
    /// use burn::tensor::{Device, Tensor};
    /// use hrapr_refine::{field::RadianceField, mlp::{PeMlpConfig, PeMlpField}};
    /// let cfg = PeMlpConfig { frequencies: 4, width: 16, depth: 2, feature_dim: 3 };
    /// let f = PeMlpField::new(&cfg, [0.0; 3], [1.0; 3], &Device::flex());
    /// let s = f.query(Tensor::from_floats([[0.5, 0.5, 0.5]], &Device::flex()));
    /// assert_eq!(s.features.dims(), [1, 3]);
    /// ```
    pub fn new(cfg: &PeMlpConfig, lo: [f32; 3], hi: [f32; 3], device: &Device) -> Self {
        let input = 3 + 6 * cfg.frequencies;
        let hidden = (0..cfg.depth)
            .map(|i| {
                LinearConfig::new(if i == 0 { input } else { cfg.width }, cfg.width).init(device)
            })
            .collect();
        PeMlpField {
            hidden,
            out: LinearConfig::new(cfg.width, 4 + cfg.feature_dim).init(device),
            frequencies: cfg.frequencies,
            lo,
            hi,
        }
    }

    /// `[x, sin(2ᵏπx), cos(2ᵏπx)]` of the box-normalised position in [−1, 1]³.
    fn encode(&self, points: Tensor<2>) -> Tensor<2> {
        let [m, _] = points.dims();
        let device = points.device();
        let lo = Tensor::<1>::from_floats(self.lo, &device).reshape([1, 3]);
        let span = Tensor::<1>::from_floats([0, 1, 2].map(|a| self.hi[a] - self.lo[a]), &device)
            .reshape([1, 3]);
        let x = ((points - lo) / span).mul_scalar(2.0).sub_scalar(1.0);
        let l = self.frequencies;
        let freqs: Vec<f32> = (0..l)
            .map(|k| std::f32::consts::PI * (1u64 << k) as f32)
            .collect();
        let f = Tensor::<1>::from_floats(freqs.as_slice(), &device).reshape([1, 1, l]);
        let arg = x.clone().unsqueeze_dim::<3>(2) * f; // [M, 3, L]
        let sin = arg.clone().sin().reshape([m, 3 * l]);
        let cos = arg.cos().reshape([m, 3 * l]);
        Tensor::cat(vec![x, sin, cos], 1)
    }
}

impl RadianceField for PeMlpField {
    fn query(&self, points: Tensor<2>) -> FieldSample {
        let inside = inside_box(points.clone(), self.lo, self.hi);
        let mut h = self.encode(points);
        for layer in &self.hidden {
            h = relu(layer.forward(h));
        }
        let raw = self.out.forward(h);
        let [m, c] = raw.dims();
        FieldSample {
            density: softplus(raw.clone().slice([0..m, 0..1]).reshape([m])) * inside,
            rgb: sigmoid(raw.clone().slice([0..m, 1..4])),
            features: raw.slice([0..m, 4..c]),
        }
    }
}
