//! Images to the graph's float32 NCHW batch.

use crate::Normalize;
use image::RgbImage;

const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Appends `img` (resized to `width × height`, bilinear, when it is not that size) to `out` as
/// 3 planes of `height × width` normalised values.
///
/// ```
/// let img = image::RgbImage::from_pixel(2, 1, image::Rgb([255, 0, 51]));
/// let mut out = Vec::new();
/// hrapr_onnx::to_nchw(&img, 2, 1, hrapr_onnx::Normalize::Unit, &mut out);
/// assert_eq!(out, vec![1.0, 1.0, 0.0, 0.0, 0.2, 0.2]);
/// ```
pub fn to_nchw(img: &RgbImage, width: u32, height: u32, normalize: Normalize, out: &mut Vec<f32>) {
    let resized;
    let img = if img.dimensions() == (width, height) {
        img
    } else {
        resized =
            image::imageops::resize(img, width, height, image::imageops::FilterType::Triangle);
        &resized
    };
    let (mean, std) = match normalize {
        Normalize::Imagenet => (IMAGENET_MEAN, IMAGENET_STD),
        Normalize::Unit => ([0.0; 3], [1.0; 3]),
    };
    for c in 0..3 {
        out.extend(
            img.pixels()
                .map(|p| (p[c] as f32 / 255.0 - mean[c]) / std[c]),
        );
    }
}
