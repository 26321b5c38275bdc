//! From dataset frames to network inputs and targets: resizing, cropping, colour jitter and
//! ImageNet normalisation of images, and the per-scene normalisation of poses.

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use hrapr_geometry::Pose;
use hrapr_io::dataset::{load_rgb, DatasetFrame};
use hrapr_io::FormatError;
use image::imageops::FilterType;
use image::RgbImage;
use nalgebra::{Point3, Quaternion, UnitQuaternion};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::loss::hemisphere;

const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// How an image becomes a network input.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImageTransform {
    /// The shorter side is resized to this many pixels (256 in the paper's setting).
    pub resize_short: u32,
    /// Side of the square crop fed to the network (224): random in training, centred otherwise.
    pub crop: u32,
    /// Colour jitter strength: brightness, contrast and saturation factors drawn from
    /// `[1 − j, 1 + j]` in training (0 turns it off).
    pub jitter: f32,
}

impl Default for ImageTransform {
    fn default() -> Self {
        ImageTransform {
            resize_short: 256,
            crop: 224,
            jitter: 0.3,
        }
    }
}

impl ImageTransform {
    /// The input as `3 × crop × crop` floats (CHW, ImageNet-normalised). With `rng` the crop is
    /// random and colours are jittered (training); without, the crop is centred.
    ///
    /// ```
    /// use hrapr_learn::data::ImageTransform;
    /// let img = image::RgbImage::from_pixel(80, 60, image::Rgb([124, 116, 104]));
    /// let t = ImageTransform { resize_short: 48, crop: 32, jitter: 0.0 };
    /// let x = t.apply(&img, None);
    /// assert_eq!(x.len(), 3 * 32 * 32);
    /// assert!(x.iter().all(|v| v.abs() < 0.01)); // that colour is ImageNet's mean
    /// ```
    pub fn apply(&self, img: &RgbImage, rng: Option<&mut StdRng>) -> Vec<f32> {
        let (w, h) = img.dimensions();
        let scale = self.resize_short as f64 / w.min(h) as f64;
        let (rw, rh) = (
            ((w as f64 * scale).round() as u32).max(self.crop),
            ((h as f64 * scale).round() as u32).max(self.crop),
        );
        let resized = if (rw, rh) == (w, h) {
            img.clone()
        } else {
            image::imageops::resize(img, rw, rh, FilterType::Triangle)
        };
        let c = self.crop as usize;
        let (mut x0, mut y0) = ((rw - self.crop) / 2, (rh - self.crop) / 2);
        let (mut brightness, mut contrast, mut saturation) = (1.0f32, 1.0f32, 1.0f32);
        if let Some(rng) = rng {
            x0 = rng.random_range(0..=rw - self.crop);
            y0 = rng.random_range(0..=rh - self.crop);
            if self.jitter > 0.0 {
                let j = self.jitter;
                brightness = rng.random_range(1.0 - j..=1.0 + j);
                contrast = rng.random_range(1.0 - j..=1.0 + j);
                saturation = rng.random_range(1.0 - j..=1.0 + j);
            }
        }
        let mut rgb = vec![0f32; 3 * c * c];
        let mut grey_sum = 0.0f64;
        for y in 0..c {
            for x in 0..c {
                let p = resized.get_pixel(x0 + x as u32, y0 + y as u32).0;
                for k in 0..3 {
                    rgb[k * c * c + y * c + x] = p[k] as f32 / 255.0 * brightness;
                }
                grey_sum += grey(&rgb, c * c, y * c + x) as f64;
            }
        }
        let grey_mean = (grey_sum / (c * c) as f64) as f32;
        for i in 0..c * c {
            let g = grey(&rgb, c * c, i);
            for k in 0..3 {
                let v = &mut rgb[k * c * c + i];
                // Saturation mixes with the pixel's grey, contrast with the image's mean grey.
                let s = g + (*v - g) * saturation;
                let t = grey_mean + (s - grey_mean) * contrast;
                *v = (t.clamp(0.0, 1.0) - IMAGENET_MEAN[k]) / IMAGENET_STD[k];
            }
        }
        rgb
    }
}

fn grey(rgb: &[f32], plane: usize, i: usize) -> f32 {
    0.299 * rgb[i] + 0.587 * rgb[plane + i] + 0.114 * rgb[2 * plane + i]
}

/// Decodes and transforms frames in parallel into a `[B, 3, crop, crop]` tensor. With `seed`,
/// frame `i` is augmented with its own generator seeded by `seed + i` (reproducible whatever the
/// thread count).
pub fn load_batch(
    frames: &[&DatasetFrame],
    transform: &ImageTransform,
    seed: Option<u64>,
    device: &Device,
) -> Result<Tensor<4>, FormatError> {
    let c = transform.crop as usize;
    let planes: Vec<Vec<f32>> = frames
        .par_iter()
        .enumerate()
        .map(|(i, f)| {
            let img = load_rgb(f)?;
            let mut rng = seed.map(|s| StdRng::seed_from_u64(s.wrapping_add(i as u64)));
            Ok(transform.apply(&img, rng.as_mut()))
        })
        .collect::<Result<_, FormatError>>()?;
    let data: Vec<f32> = planes.concat();
    Ok(Tensor::from_data(
        TensorData::new(data, [frames.len(), 3, c, c]),
        device,
    ))
}

/// Maps positions to a normalised frame for training (`(x − mean) / scale`) and back.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseNormalizer {
    /// Mean training position.
    pub mean: [f64; 3],
    /// Largest standard deviation of the training positions over the three axes.
    pub scale: f64,
}

impl PoseNormalizer {
    /// Fits the normaliser to training poses.
    pub fn fit(poses: &[Pose]) -> Self {
        let n = poses.len().max(1) as f64;
        let mut mean = [0.0; 3];
        for p in poses {
            for (k, m) in mean.iter_mut().enumerate() {
                *m += p.centre[k] / n;
            }
        }
        let mut scale: f64 = 0.0;
        for (k, m) in mean.iter().enumerate() {
            let var = poses.iter().map(|p| (p.centre[k] - m).powi(2)).sum::<f64>() / n;
            scale = scale.max(var.sqrt());
        }
        PoseNormalizer {
            mean,
            scale: if scale > 1e-9 { scale } else { 1.0 },
        }
    }

    /// The training target of a pose: normalised position and the camera-to-world quaternion
    /// (w, x, y, z) on the `w ≥ 0` hemisphere.
    pub fn target(&self, pose: &Pose) -> ([f32; 3], [f32; 4]) {
        let x = [0, 1, 2].map(|k| ((pose.centre[k] - self.mean[k]) / self.scale) as f32);
        let q = pose.wxyz().map(|v| v as f32);
        (x, hemisphere(q))
    }

    /// The pose of a network output (position in the normalised frame, any quaternion).
    ///
    /// ```
    /// use hrapr_geometry::Pose;
    /// use hrapr_learn::data::PoseNormalizer;
    /// let poses = [Pose::from_centre_wxyz([1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0]).unwrap(),
    ///              Pose::from_centre_wxyz([3.0, 2.0, 3.0], [0.0, 1.0, 0.0, 0.0]).unwrap()];
    /// let n = PoseNormalizer::fit(&poses);
    /// let (x, q) = n.target(&poses[1]);
    /// let back = n.pose(x, q);
    /// assert!((back.centre - poses[1].centre).norm() < 1e-6);
    /// ```
    pub fn pose(&self, x: [f32; 3], q: [f32; 4]) -> Pose {
        let centre = Point3::new(
            self.mean[0] + x[0] as f64 * self.scale,
            self.mean[1] + x[1] as f64 * self.scale,
            self.mean[2] + x[2] as f64 * self.scale,
        );
        let q = Quaternion::new(q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64);
        let rotation = if q.norm() > 1e-12 {
            UnitQuaternion::from_quaternion(q)
        } else {
            UnitQuaternion::identity()
        };
        Pose::new(centre, rotation)
    }
}

/// `[B, 3]` and `[B, 4]` target tensors for a batch of poses.
pub fn targets(poses: &[Pose], norm: &PoseNormalizer, device: &Device) -> (Tensor<2>, Tensor<2>) {
    let mut xs = Vec::with_capacity(poses.len() * 3);
    let mut qs = Vec::with_capacity(poses.len() * 4);
    for p in poses {
        let (x, q) = norm.target(p);
        xs.extend_from_slice(&x);
        qs.extend_from_slice(&q);
    }
    (
        Tensor::from_data(TensorData::new(xs, [poses.len(), 3]), device),
        Tensor::from_data(TensorData::new(qs, [poses.len(), 4]), device),
    )
}

/// A tensor's values as a flat `Vec<f32>`.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 data after convert")
}

/// Whether a path looks like a file this crate can decode as an image.
pub fn is_image(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
}
