//! The feature field as DFNet's scene model: renderings at any pose (its synthetic views) and
//! the direct feature-matching loss of an image at a pose with its twist gradient — the
//! refiner's loss (`1 − cos` between the field's rendered features and G's map of the image),
//! so DFNet's training and refinement pull towards the same optimum.

use hrapr_geometry::Pose;
use hrapr_learn::dfnet::train::FeatureMatcher;
use image::RgbImage;
use rayon::prelude::*;

use crate::frozen::FrozenField;
use crate::refine::FieldRefiner;

/// G's maps of a set of images and the frozen field to match them against.
#[derive(Debug, Clone)]
pub struct FieldMatcher {
    frozen: FrozenField,
    targets: Vec<Vec<f32>>,
}

impl FieldMatcher {
    /// The matcher of `refiner`'s field and G over `images` (their G maps at its render grid,
    /// computed once).
    pub fn new(refiner: &FieldRefiner, images: &[RgbImage]) -> Self {
        let targets = images
            .par_iter()
            .map(|img| refiner.query_features(img))
            .collect();
        FieldMatcher {
            frozen: refiner.frozen().clone(),
            targets,
        }
    }
}

impl FeatureMatcher for FieldMatcher {
    fn len(&self) -> usize {
        self.targets.len()
    }

    /// A pose that renders nothing of the field (outside its box, looking away) has no
    /// usable gradient: the loss is then 1 (no match) and the gradient 0.
    fn loss_and_gradient(&self, item: usize, pose: &Pose, sigma: f64) -> (f64, [f64; 6]) {
        let out = self
            .frozen
            .loss_and_gradient_smoothed(&self.targets[item], pose, true, sigma);
        if out.loss.is_finite() && out.gradient.iter().all(|g| g.is_finite()) {
            (out.loss, out.gradient)
        } else {
            (1.0, [0.0; 6])
        }
    }
}

/// `frozen`'s colour rendering at `pose` as an 8-bit image of its render grid's size.
pub fn render_image(frozen: &FrozenField, pose: &Pose) -> RgbImage {
    let r = frozen.render_config();
    let rgb = frozen.render_colour(pose);
    let bytes = rgb
        .iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect();
    RgbImage::from_raw(r.width as u32, r.height as u32, bytes)
        .expect("render_colour gives H·W·3 values")
}
