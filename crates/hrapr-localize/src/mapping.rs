//! Building a map from a dataset's training images: keypoints and descriptors of each, and
//! each keypoint's 3D point from the image's depth where it has one, else triangulated
//! against the training views nearest it.

use crate::features::{decode, detect, Features, SiftSettings, DESCRIPTOR, DIM, SCALE};
use crate::matching::mutual_matches;
use crate::triangulate::{triangulate, TriangulationSettings};
use crate::LocalizeError;
use hrapr_geometry::{Intrinsics, Pose};
use hrapr_io::dataset::{
    load_depth, load_rgb, read_depth_png, Dataset, DatasetFrame, DepthMap, Layout,
};
use hrapr_io::map::{Map, MapHeader, MapImage, PointSource};
use hrapr_io::seven_scenes::{raw_depth_beside, register_depth};
use indicatif::ProgressBar;
use rayon::prelude::*;

/// How a map is built.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MapSettings {
    /// Keypoints of each training image.
    pub sift: SiftSettings,
    /// Read 3D points from the frames' depth where they have it.
    pub use_depth: bool,
    /// A keypoint is dropped where depth over its 3 × 3 pixels varies by more than this
    /// fraction of its depth (a depth edge: the point would float between two surfaces).
    pub depth_edge: f64,
    /// Frames without depth: triangulation against their nearest training views.
    pub triangulation: TriangulationSettings,
    /// Lowe's ratio for the triangulation's matches.
    pub ratio: f32,
}

impl Default for MapSettings {
    fn default() -> Self {
        MapSettings {
            sift: SiftSettings::default(),
            use_depth: true,
            depth_edge: 0.02,
            triangulation: TriangulationSettings::default(),
            ratio: 0.8,
        }
    }
}

impl MapSettings {
    /// Checks what no type rules out.
    pub fn validate(&self) -> Result<(), LocalizeError> {
        self.sift.validate()?;
        let t = &self.triangulation;
        if !(self.depth_edge > 0.0
            && self.depth_edge.is_finite()
            && self.ratio > 0.0
            && self.ratio <= 1.0
            && t.pairs >= 1
            && t.min_angle_deg >= 0.0
            && t.max_reprojection_px > 0.0)
        {
            return Err(LocalizeError::Settings(format!(
                "a map needs a positive depth-edge fraction, a ratio in (0, 1], ≥ 1 triangulation pair and a positive reprojection bound, got {self:?}"
            )));
        }
        Ok(())
    }
}

/// The header of a map of RootSIFT keypoints in camera `k`, its points from `source`.
pub fn header(k: Intrinsics, source: PointSource, settings: serde_json::Value) -> MapHeader {
    MapHeader {
        intrinsics: k,
        descriptor: DESCRIPTOR.into(),
        descriptor_scale: SCALE,
        source,
        settings,
    }
}

/// One training image's detections and, where known, each keypoint's 3D point.
struct Detected {
    features: Features,
    points: Vec<Option<[f64; 3]>>,
    has_depth: bool,
}

/// Builds the map of `ds`'s training images (every frame in `ds.intrinsics`).
pub fn build_map(ds: &Dataset, s: &MapSettings, pb: &ProgressBar) -> Result<Map, LocalizeError> {
    s.validate()?;
    let k = ds.intrinsics;
    let frames = &ds.train;
    if frames.is_empty() {
        return Err(LocalizeError::Settings(format!(
            "{}: no training image to build a map from",
            ds.root.display()
        )));
    }
    pb.set_length(frames.len() as u64 * 2);
    let mut detected = Vec::with_capacity(frames.len());
    for f in frames {
        detected.push(detect_frame(f, ds.layout, &k, s)?);
        pb.inc(1);
    }
    let missing: Vec<usize> = (0..frames.len())
        .filter(|&i| !detected[i].has_depth)
        .collect();
    let poses: Vec<Pose> = frames.iter().map(|f| f.pose).collect();
    let triangulated: Vec<(usize, Vec<Option<[f64; 3]>>)> = missing
        .par_iter()
        .map(|&i| {
            let pts = triangulate_frame(i, &detected, &poses, &k, s);
            pb.inc(1);
            (i, pts)
        })
        .collect();
    pb.inc((frames.len() - missing.len()) as u64);
    for (i, pts) in triangulated {
        detected[i].points = pts;
    }
    let source = match (missing.len(), frames.len()) {
        (0, _) => PointSource::Depth,
        (m, n) if m == n => PointSource::Triangulation,
        _ => PointSource::Mixed,
    };
    let header = header(
        k,
        source,
        serde_json::to_value(s).expect("settings serialise"),
    );
    let images = frames
        .iter()
        .zip(detected)
        .map(|(f, d)| map_image(&f.name, f.pose, &d.features, &d.points))
        .collect();
    Map::new(header, images, DIM).map_err(LocalizeError::Settings)
}

/// A frame's keypoints, lifted by its depth where it has one.
fn detect_frame(
    f: &DatasetFrame,
    layout: Layout,
    k: &Intrinsics,
    s: &MapSettings,
) -> Result<Detected, LocalizeError> {
    let img = load_rgb(f)?;
    if img.dimensions() != (k.width, k.height) {
        return Err(LocalizeError::ImageSize {
            name: f.name.clone(),
            got: img.dimensions(),
            want: (k.width, k.height),
        });
    }
    let features = detect(&img, &s.sift)?;
    let depth = if s.use_depth {
        frame_depth(f, layout, k)?
    } else {
        None
    };
    let (points, has_depth) = match depth {
        Some(d) if (d.width, d.height) == (k.width, k.height) => {
            (lift_all(&features, &d, k, &f.pose, s.depth_edge), true)
        }
        _ => (vec![None; features.len()], false),
    };
    Ok(Detected {
        features,
        points,
        has_depth,
    })
}

/// A frame's depth in its colour camera: the dataset's (registered) depth, or real 7Scenes'
/// raw depth registered into the colour camera through the Kinect's rig.
fn frame_depth(
    f: &DatasetFrame,
    layout: Layout,
    k: &Intrinsics,
) -> Result<Option<DepthMap>, LocalizeError> {
    if let Some(d) = load_depth(f)? {
        return Ok(Some(d));
    }
    match raw_depth_beside(&f.image) {
        Some(p) if layout == Layout::SevenScenes => {
            Ok(Some(register_depth(&read_depth_png(&p)?, k)))
        }
        _ => Ok(None),
    }
}

/// Every keypoint of `features` lifted by `d` (see [`lift`]).
pub fn lift_all(
    features: &Features,
    d: &DepthMap,
    k: &Intrinsics,
    pose: &Pose,
    edge: f64,
) -> Vec<Option<[f64; 3]>> {
    features
        .keypoints
        .iter()
        .map(|kp| lift(d, k, pose, *kp, edge))
        .collect()
}

/// The world point at keypoint `kp` from depth `d` (bilinear between pixel centres), or `None`
/// on missing depth or a depth edge.
pub fn lift(
    d: &DepthMap,
    k: &Intrinsics,
    pose: &Pose,
    kp: [f32; 2],
    edge: f64,
) -> Option<[f64; 3]> {
    let (u, v) = (kp[0] as f64, kp[1] as f64);
    let (w, h) = (d.width as i64, d.height as i64);
    let at = |x: i64, y: i64| -> Option<f64> {
        (x >= 0 && y >= 0 && x < w && y < h)
            .then(|| d.metres[(y * w + x) as usize] as f64)
            .filter(|z| *z > 0.0)
    };
    let (cx, cy) = (u.floor() as i64, v.floor() as i64);
    let mut lo = f64::INFINITY;
    let mut hi = 0f64;
    for y in cy - 1..=cy + 1 {
        for x in cx - 1..=cx + 1 {
            let z = at(x, y)?;
            (lo, hi) = (lo.min(z), hi.max(z));
        }
    }
    if hi - lo > edge * lo {
        return None;
    }
    // Bilinear between the four pixel centres around (u, v).
    let (fx, fy) = (u - 0.5, v - 0.5);
    let (x0, y0) = (fx.floor() as i64, fy.floor() as i64);
    let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
    let z = (1.0 - ay) * ((1.0 - ax) * at(x0, y0)? + ax * at(x0 + 1, y0)?)
        + ay * ((1.0 - ax) * at(x0, y0 + 1)? + ax * at(x0 + 1, y0 + 1)?);
    let p = pose.rotation * (k.ray(u, v) * z) + pose.centre.coords;
    Some([p.x, p.y, p.z])
}

/// The training views image `i` is triangulated against: the nearest by position among those
/// facing within `max_angle_deg` of it (itself, and any at its very position, excluded).
pub fn neighbours(poses: &[Pose], i: usize, count: usize, max_angle_deg: f64) -> Vec<usize> {
    let mut near = neighbours_of(poses, &poses[i], count + 1, max_angle_deg);
    near.retain(|&j| j != i && (poses[j].centre - poses[i].centre).norm() > 0.0);
    near.truncate(count);
    near
}

/// The `count` poses nearest `pose` by position among those whose optical axis lies within
/// `max_angle_deg` of its own (ties by index).
pub fn neighbours_of(poses: &[Pose], pose: &Pose, count: usize, max_angle_deg: f64) -> Vec<usize> {
    let axis = |p: &Pose| p.rotation * nalgebra::Vector3::z();
    let a = axis(pose);
    let cos_max = max_angle_deg.to_radians().cos();
    let mut cands: Vec<(f64, usize)> = poses
        .iter()
        .enumerate()
        .filter(|(_, p)| max_angle_deg >= 180.0 || axis(p).dot(&a) >= cos_max)
        .map(|(j, p)| ((p.centre - pose.centre).norm(), j))
        .collect();
    cands.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
    cands.into_iter().take(count).map(|(_, j)| j).collect()
}

/// Image `i`'s keypoints triangulated against its neighbours: for each, the point of the
/// widest angle among the pairs that pass.
fn triangulate_frame(
    i: usize,
    detected: &[Detected],
    poses: &[Pose],
    k: &Intrinsics,
    s: &MapSettings,
) -> Vec<Option<[f64; 3]>> {
    let me = &detected[i].features;
    let mine = decode(&me.descriptors);
    let mut best: Vec<Option<(f64, [f64; 3])>> = vec![None; me.len()];
    for j in neighbours(poses, i, s.triangulation.pairs, 45.0) {
        let other = &detected[j].features;
        for m in mutual_matches(&mine, &decode(&other.descriptors), s.ratio) {
            let (a, b) = (me.keypoints[m.query], other.keypoints[m.reference]);
            let a = [a[0] as f64, a[1] as f64];
            let b = [b[0] as f64, b[1] as f64];
            if let Some(t) = triangulate(k, (&poses[i], a), (&poses[j], b), &s.triangulation) {
                if best[m.query].is_none_or(|(angle, _)| t.angle_deg > angle) {
                    best[m.query] = Some((t.angle_deg, t.point));
                }
            }
        }
    }
    best.into_iter().map(|b| b.map(|(_, p)| p)).collect()
}

/// A map image of the keypoints of `features` that have a 3D point in `points`.
pub fn map_image(
    name: &str,
    pose: Pose,
    features: &Features,
    points: &[Option<[f64; 3]>],
) -> MapImage {
    let mut im = MapImage {
        name: name.to_string(),
        pose,
        keypoints: Vec::new(),
        points: Vec::new(),
        descriptors: Vec::new(),
    };
    for (i, p) in points.iter().enumerate() {
        if let Some(p) = p {
            im.keypoints.push(features.keypoints[i]);
            im.points.push(*p);
            im.descriptors
                .extend_from_slice(&features.descriptors[i * DIM..(i + 1) * DIM]);
        }
    }
    im
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrapr_geometry::look_at;
    use nalgebra::Point3;

    #[test]
    fn depth_lifts_to_the_plane_and_edges_are_dropped() {
        let k = Intrinsics::seven_scenes_like(40, 30);
        let pose = look_at(Point3::new(0.0, 0.0, 0.0), Point3::new(0.0, 0.0, 5.0), 0.0);
        // A fronto-parallel wall at z = 2, the left quarter at z = 1.
        let metres = (0..30 * 40)
            .map(|i| if i % 40 < 10 { 1.0 } else { 2.0 })
            .collect();
        let d = DepthMap {
            width: 40,
            height: 30,
            metres,
        };
        let p = lift(&d, &k, &pose, [25.3, 12.7], 0.02).unwrap();
        // The camera looks down +z (look_at: world up +y, image y down).
        assert!((p[2] - 2.0).abs() < 1e-6, "{p:?}");
        let back = crate::pnp::project(&k, &pose, &p).unwrap();
        assert!(
            (back[0] - 25.3).abs() < 1e-4 && (back[1] - 12.7).abs() < 1e-4,
            "{back:?}"
        );
        assert!(
            lift(&d, &k, &pose, [10.2, 12.0], 0.02).is_none(),
            "the step at x = 10"
        );
        assert!(
            lift(&d, &k, &pose, [0.4, 12.0], 0.02).is_none(),
            "the border"
        );
    }

    #[test]
    fn neighbours_face_the_same_way() {
        let poses: Vec<Pose> = (0..6)
            .map(|i| {
                let back = if i == 1 { -1.0 } else { 1.0 };
                look_at(
                    Point3::new(i as f64 * 0.1, 0.0, 0.0),
                    Point3::new(i as f64 * 0.1, 0.0, back * 5.0),
                    0.0,
                )
            })
            .collect();
        assert_eq!(neighbours(&poses, 0, 3, 45.0), vec![2, 3, 4]);
    }
}
