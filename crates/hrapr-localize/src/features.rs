//! SIFT keypoints and RootSIFT descriptors of an image, by OpenCV's SIFT.

use crate::LocalizeError;
use image::RgbImage;
use opencv::core::{KeyPoint, Mat, Vector};
use opencv::prelude::*;

/// Bytes of one descriptor.
pub const DIM: usize = 128;
/// The stored descriptor's name in a map's header.
pub const DESCRIPTOR: &str = "rootsift-u8";
/// RootSIFT values (≤ 0.5 in practice) times this, rounded and saturated to a byte.
pub const SCALE: f64 = 512.0;

/// How keypoints are detected (OpenCV's `SIFT_create` parameters).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SiftSettings {
    /// The strongest this many keypoints are kept (0: all).
    pub max_features: usize,
    /// Layers per octave.
    pub octave_layers: i32,
    /// Contrast threshold: lower finds more keypoints in low-contrast texture.
    pub contrast_threshold: f64,
    /// Edge threshold.
    pub edge_threshold: f64,
    /// σ of the first octave's Gaussian.
    pub sigma: f64,
}

impl Default for SiftSettings {
    fn default() -> Self {
        // Lowe's values but a lower contrast threshold: rendered and indoor textures are faint.
        SiftSettings {
            max_features: 2000,
            octave_layers: 3,
            contrast_threshold: 0.01,
            edge_threshold: 10.0,
            sigma: 1.6,
        }
    }
}

impl SiftSettings {
    /// Checks what no type rules out.
    pub fn validate(&self) -> Result<(), LocalizeError> {
        if !(self.octave_layers >= 1
            && self.contrast_threshold.is_finite()
            && self.contrast_threshold > 0.0
            && self.edge_threshold.is_finite()
            && self.edge_threshold > 0.0
            && self.sigma.is_finite()
            && self.sigma > 0.0)
        {
            return Err(LocalizeError::Settings(format!(
                "SIFT needs ≥ 1 octave layer and positive thresholds and σ, got {self:?}"
            )));
        }
        Ok(())
    }
}

/// An image's keypoints and descriptors.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Features {
    /// Keypoints in pixels, hrapr's convention (pixel centres at half-integers).
    pub keypoints: Vec<[f32; 2]>,
    /// RootSIFT descriptors, [`DIM`] bytes each ([`SCALE`] × the value).
    pub descriptors: Vec<u8>,
}

impl Features {
    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// Whether there is none.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
}

/// An RGB image's luminance as OpenCV's `cvtColor(RGB2GRAY)` computes it (fixed point, 14 bits).
pub fn grey(image: &RgbImage) -> Vec<u8> {
    image
        .pixels()
        .map(|p| {
            let [r, g, b] = p.0.map(u32::from);
            ((r * 4899 + g * 9617 + b * 1868 + (1 << 13)) >> 14) as u8
        })
        .collect()
}

/// Detects SIFT keypoints in `image` and describes them with RootSIFT.
pub fn detect(image: &RgbImage, s: &SiftSettings) -> Result<Features, LocalizeError> {
    s.validate()?;
    let (w, h) = image.dimensions();
    let grey = grey(image);
    let mat = Mat::new_rows_cols_with_data(h as i32, w as i32, &grey)?;
    let mut sift = opencv::features2d::SIFT::create(
        s.max_features as i32,
        s.octave_layers,
        s.contrast_threshold,
        s.edge_threshold,
        s.sigma,
    )?;
    let mut keypoints = Vector::<KeyPoint>::new();
    let mut desc = Mat::default();
    sift.detect_and_compute(&mat, &Mat::default(), &mut keypoints, &mut desc, false)?;
    let n = keypoints.len();
    let mut out = Features {
        keypoints: Vec::with_capacity(n),
        descriptors: Vec::with_capacity(n * DIM),
    };
    if n == 0 {
        return Ok(out);
    }
    let values: &[f32] = desc.data_typed()?;
    for (kp, d) in keypoints.iter().zip(values.chunks_exact(DIM)) {
        let p = kp.pt();
        // OpenCV puts pixel centres at integers; hrapr at half-integers.
        out.keypoints.push([p.x + 0.5, p.y + 0.5]);
        root_sift(d, &mut out.descriptors);
    }
    Ok(out)
}

/// RootSIFT (Arandjelović & Zisserman 2012): L1-normalise, square root; quantised.
fn root_sift(d: &[f32], out: &mut Vec<u8>) {
    let l1: f32 = d.iter().map(|v| v.abs()).sum::<f32>().max(1e-12);
    out.extend(
        d.iter()
            .map(|v| ((v.abs() / l1).sqrt() as f64 * SCALE).round().min(255.0) as u8),
    );
}

/// Stored descriptors back to unit-length vectors, `n × DIM` floats.
pub fn decode(bytes: &[u8]) -> Vec<f32> {
    let mut out: Vec<f32> = bytes.iter().map(|&b| b as f32).collect();
    for d in out.chunks_exact_mut(DIM) {
        let norm = d.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
        d.iter_mut().for_each(|v| *v /= norm);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grey_is_opencvs_weighting() {
        let img = RgbImage::from_raw(3, 1, vec![255, 0, 0, 0, 255, 0, 10, 20, 30]).unwrap();
        // 0.299 × 255 = 76.2, 0.587 × 255 = 149.7, 0.299·10 + 0.587·20 + 0.114·30 = 18.1.
        assert_eq!(grey(&img), vec![76, 150, 18]);
    }

    #[test]
    fn root_sift_is_unit_length_after_decoding() {
        let d: Vec<f32> = (0..DIM).map(|i| (i % 7) as f32 * 3.0).collect();
        let mut bytes = Vec::new();
        root_sift(&d, &mut bytes);
        let v = decode(&bytes);
        let norm: f32 = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5);
        // RootSIFT: the square roots of the L1-normalised values, so ratios are √ of the input's.
        let ratio = v[6] / v[3];
        // Within the bytes' rounding (values of ~50 here: ±1 is 2 %).
        assert!((ratio - (18.0f32 / 9.0).sqrt()).abs() < 0.04, "{ratio}");
    }

    #[test]
    fn a_textured_image_gives_keypoints_inside_it() {
        let img = RgbImage::from_fn(160, 120, |x, y| {
            let v = (((x / 8) ^ (y / 8)) * 37 % 256) as u8;
            image::Rgb([v, v.wrapping_mul(3), 255 - v])
        });
        let f = detect(&img, &SiftSettings::default()).unwrap();
        assert!(f.len() > 50, "{} keypoints", f.len());
        assert_eq!(f.descriptors.len(), f.len() * DIM);
        assert!(f
            .keypoints
            .iter()
            .all(|k| k[0] > 0.0 && k[0] < 160.0 && k[1] > 0.0 && k[1] < 120.0));
        let flat = RgbImage::from_pixel(64, 48, image::Rgb([90, 90, 90]));
        assert!(detect(&flat, &SiftSettings::default()).unwrap().is_empty());
    }
}
