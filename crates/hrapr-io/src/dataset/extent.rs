//! The part of space a capture saw, from what the dataset holds without decoding an image:
//! the box a feature field covers, the depth range its rays sample, and whether the scene
//! reaches beyond that box (an unbounded capture, whose far content a direction-only
//! background shows).
//!
//! Depth maps, when a dataset has them, bound the scene better still; the field training
//! measures them itself (it reads them at its render grid), so this module covers the
//! layouts without depth: a COLMAP model's sparse points, else the cameras.

use super::{Dataset, DatasetFrame};
use serde::{Deserialize, Serialize};

/// Where a [`SceneExtent`] comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExtentSource {
    /// The sparse points at least two training images saw (robust percentiles).
    Points,
    /// The training cameras alone: their box widened by their span on every side.
    Cameras,
}

/// The box, depth range and boundedness of a capture, in the dataset's units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneExtent {
    /// Lower corner of the box.
    pub min: [f64; 3],
    /// Upper corner.
    pub max: [f64; 3],
    /// Nearest sample depth along a ray.
    pub near: f64,
    /// Farthest sample depth.
    pub far: f64,
    /// What the box was measured from.
    pub source: ExtentSource,
    /// Points used (0 for [`ExtentSource::Cameras`]).
    pub points: usize,
    /// Whether the scene reaches beyond the box, so that a field needs a direction-only
    /// background for what lies outside: true for a box from sparse points, which hugs what
    /// was triangulated (the sky, far buildings and anything untextured have no points);
    /// false for the cameras' box, which is widened by their span to hold what they see.
    pub unbounded: bool,
    /// The box's longest side over its shortest: a long scene (a street) gets near-cubic
    /// voxels when this exceeds [`ELONGATED`].
    pub elongation: f64,
    /// Length of the mean of the training cameras' unit viewing directions: near 1 when every
    /// camera looks the same way (forward-facing), near 0 around an object or through a room.
    pub forward_alignment: f64,
}

/// Fewer points than this bound the scene by the cameras instead.
pub const MIN_POINTS: usize = 50;

/// Longest over shortest side above which a box counts as long.
pub const ELONGATED: f64 = 2.5;

/// Share of points outside the box on each side, per axis (robust to stray triangulations).
const TAIL: f64 = 0.01;

impl Dataset {
    /// The training split's [`SceneExtent`]: from [`Dataset::points`] when there are at least
    /// [`MIN_POINTS`], else from the training cameras. `None` without training frames.
    pub fn extent(&self) -> Option<SceneExtent> {
        extent_of(&self.train, &self.points)
    }
}

/// [`Dataset::extent`] of any frames and points.
pub fn extent_of(frames: &[DatasetFrame], points: &[[f64; 3]]) -> Option<SceneExtent> {
    if frames.is_empty() {
        return None;
    }
    let centres: Vec<[f64; 3]> = frames.iter().map(|f| f.pose.centre.into()).collect();
    let mut e = if points.len() >= MIN_POINTS {
        from_points(frames, &centres, points)
    } else {
        from_cameras(&centres)
    };
    let sides: Vec<f64> = (0..3).map(|k| e.max[k] - e.min[k]).collect();
    let longest = sides.iter().cloned().fold(0.0, f64::max);
    let shortest = sides.iter().cloned().fold(f64::INFINITY, f64::min);
    e.elongation = if shortest > 0.0 {
        longest / shortest
    } else {
        f64::INFINITY
    };
    let mean = frames.iter().fold(nalgebra::Vector3::zeros(), |acc, f| {
        acc + f.pose.rotation * nalgebra::Vector3::z()
    }) / frames.len() as f64;
    e.forward_alignment = mean.norm();
    Some(e)
}

/// Today's box for captures without points: the camera box (0.2–99.8 %) ± the cameras' span
/// (at least one unit) on every side, far at twice the span.
fn from_cameras(centres: &[[f64; 3]]) -> SceneExtent {
    let axis = |k: usize| -> Vec<f64> { centres.iter().map(|c| c[k]).collect() };
    let span = (0..3)
        .map(|k| {
            let v = axis(k);
            percentile(&v, 1.0) - percentile(&v, 0.0)
        })
        .fold(0.0, f64::max)
        .max(1.0);
    let far = span * 2.0;
    SceneExtent {
        min: std::array::from_fn(|k| percentile(&axis(k), 0.002) - span),
        max: std::array::from_fn(|k| percentile(&axis(k), 0.998) + span),
        near: (far * 0.01).max(0.05),
        far,
        source: ExtentSource::Cameras,
        points: 0,
        unbounded: false,
        elongation: 0.0,
        forward_alignment: 0.0,
    }
}

/// The points' 1–99 % box joined with the cameras', widened by 5 % of its size; the depth
/// range from the points' depths in the training cameras (half the 1st percentile, 1.2 × the
/// 99th).
fn from_points(frames: &[DatasetFrame], centres: &[[f64; 3]], points: &[[f64; 3]]) -> SceneExtent {
    let mut min = [0.0; 3];
    let mut max = [0.0; 3];
    for k in 0..3 {
        let v: Vec<f64> = points.iter().map(|p| p[k]).collect();
        let c = centres.iter().map(|c| c[k]);
        min[k] = c.clone().fold(percentile(&v, TAIL), f64::min);
        max[k] = c.fold(percentile(&v, 1.0 - TAIL), f64::max);
        let pad = 0.05 * (max[k] - min[k]);
        (min[k], max[k]) = (min[k] - pad, max[k] + pad);
    }
    // Depths along each camera's optical axis, from a bounded sample of the points.
    let stride = (points.len() * frames.len() / 200_000).max(1);
    let mut depths = Vec::new();
    for f in frames {
        let axis = f.pose.rotation * nalgebra::Vector3::z();
        for p in points.iter().step_by(stride) {
            let z = (nalgebra::Point3::from(*p) - f.pose.centre).dot(&axis);
            if z > 0.0 {
                depths.push(z);
            }
        }
    }
    let (near, far) = if depths.is_empty() {
        let d = (0..3).map(|k| max[k] - min[k]).fold(0.0, f64::max);
        (d * 0.01, d)
    } else {
        (
            0.5 * percentile(&depths, 0.01),
            1.2 * percentile(&depths, 0.99),
        )
    };
    SceneExtent {
        min,
        max,
        near,
        far,
        source: ExtentSource::Points,
        points: points.len(),
        unbounded: true,
        elongation: 0.0,
        forward_alignment: 0.0,
    }
}

/// The `q`-quantile of `v` (nearest rank).
fn percentile(v: &[f64], q: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}
