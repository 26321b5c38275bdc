//! G, the frozen dense feature extractor: the stem and first MBConv blocks of the pretrained
//! backbone (stride 4, 24 channels after block 3), reduced to D_f channels by a whitening PCA
//! fitted on the training images. The query's map and the field's training targets both come
//! from G at the render grid's size (the image is resized to 4× the grid first).

use burn::tensor::{Device, Tensor, TensorData};
use hrapr_learn::data::to_vec;
use hrapr_learn::efficientnet::EfficientNet;
use image::imageops::FilterType;
use image::RgbImage;
use nalgebra::{DMatrix, SymmetricEigen};
use serde::{Deserialize, Serialize};

/// MBConv blocks G keeps (block 3 ends at stride 4).
pub const G_BLOCKS: usize = 3;
/// Channels after [`G_BLOCKS`] blocks.
pub const G_CHANNELS: usize = 24;
/// Total stride of G.
pub const G_STRIDE: usize = 4;

const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The whitening PCA from G's 24 channels to D_f.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pca {
    /// Channel means `[24]`.
    pub mean: Vec<f32>,
    /// `[24, D_f]` row-major: principal directions divided by √eigenvalue.
    pub projection: Vec<f32>,
    /// D_f.
    pub dim: usize,
    /// Share of the variance the D_f components keep.
    pub explained: f64,
}

impl Pca {
    /// Fits to `[N, 24]` row-major samples.
    pub fn fit(samples: &[f32], dim: usize) -> Pca {
        let c = G_CHANNELS;
        let n = samples.len() / c;
        let mut mean = vec![0f64; c];
        for row in samples.chunks(c) {
            for k in 0..c {
                mean[k] += row[k] as f64 / n as f64;
            }
        }
        let mut cov = DMatrix::<f64>::zeros(c, c);
        for row in samples.chunks(c) {
            for i in 0..c {
                let a = row[i] as f64 - mean[i];
                for j in i..c {
                    cov[(i, j)] += a * (row[j] as f64 - mean[j]);
                }
            }
        }
        for i in 0..c {
            for j in i..c {
                cov[(i, j)] /= (n.max(2) - 1) as f64;
                cov[(j, i)] = cov[(i, j)];
            }
        }
        let eig = SymmetricEigen::new(cov);
        let mut order: Vec<usize> = (0..c).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let total: f64 = eig.eigenvalues.iter().map(|v| v.max(0.0)).sum();
        let mut projection = vec![0f32; c * dim];
        let mut kept = 0.0;
        for (d, &e) in order.iter().take(dim).enumerate() {
            let lambda = eig.eigenvalues[e].max(1e-12);
            kept += lambda;
            for k in 0..c {
                projection[k * dim + d] = (eig.eigenvectors[(k, e)] / lambda.sqrt()) as f32;
            }
        }
        Pca {
            mean: mean.iter().map(|v| *v as f32).collect(),
            projection,
            dim,
            explained: kept / total.max(1e-12),
        }
    }
}

/// G with its PCA.
#[derive(Debug)]
pub struct DenseExtractor {
    backbone: EfficientNet,
    /// The PCA (None until fitted).
    pub pca: Option<Pca>,
    device: Device,
}

impl DenseExtractor {
    /// G over a (pretrained) backbone.
    pub fn new(backbone: EfficientNet, device: &Device) -> Self {
        DenseExtractor {
            backbone,
            pca: None,
            device: device.clone(),
        }
    }

    /// The backbone, taking G apart.
    pub fn into_backbone(self) -> EfficientNet {
        self.backbone
    }

    /// The image as G's input for an `h × w` output grid.
    fn input(&self, img: &RgbImage, h: usize, w: usize) -> Tensor<4> {
        let (iw, ih) = ((w * G_STRIDE) as u32, (h * G_STRIDE) as u32);
        let resized = image::imageops::resize(img, iw, ih, FilterType::Triangle);
        let plane = (iw * ih) as usize;
        let mut v = vec![0f32; 3 * plane];
        for (i, p) in resized.pixels().enumerate() {
            for k in 0..3 {
                v[k * plane + i] = (p.0[k] as f32 / 255.0 - IMAGENET_MEAN[k]) / IMAGENET_STD[k];
            }
        }
        Tensor::from_data(
            TensorData::new(v, [1, 3, ih as usize, iw as usize]),
            &self.device,
        )
    }

    /// G's raw 24-channel map as `[h·w, 24]` (pixel-major).
    pub fn raw(&self, img: &RgbImage, h: usize, w: usize) -> Vec<f32> {
        let f = self
            .backbone
            .early_features(self.input(img, h, w), G_BLOCKS); // [1, 24, h, w]
        let [_, c, fh, fw] = f.dims();
        debug_assert_eq!((c, fh, fw), (G_CHANNELS, h, w));
        to_vec(f.reshape([c, fh * fw]).transpose())
    }

    /// The whitened `[h·w, D_f]` feature map of an image (pixel-major).
    ///
    /// # Panics
    /// When the PCA was not fitted ([`DenseExtractor::pca`] is None).
    pub fn features(&self, img: &RgbImage, h: usize, w: usize) -> Vec<f32> {
        let pca = self
            .pca
            .as_ref()
            .expect("G's PCA is fitted before features are taken");
        project(&self.raw(img, h, w), pca)
    }
}

/// Applies the PCA to `[N, 24]` rows.
#[allow(clippy::needless_range_loop)] // three arrays indexed together
pub fn project(raw: &[f32], pca: &Pca) -> Vec<f32> {
    let c = G_CHANNELS;
    let d = pca.dim;
    let mut out = vec![0f32; raw.len() / c * d];
    for (row, o) in raw.chunks(c).zip(out.chunks_mut(d)) {
        for k in 0..c {
            let a = row[k] - pca.mean[k];
            for j in 0..d {
                o[j] += a * pca.projection[k * d + j];
            }
        }
    }
    out
}
