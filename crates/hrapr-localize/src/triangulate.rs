//! A 3D point from two views with known poses: the midpoint of the two rays' closest
//! approach, kept when it lies in front of both cameras, reprojects within a bound in both and
//! the rays meet at a wide enough angle.

use crate::pnp::project;
use hrapr_geometry::{Intrinsics, Pose};
use nalgebra::Vector3;

/// When a triangulated point is kept.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TriangulationSettings {
    /// Training views each image is matched with (the nearest by position, facing within 45°).
    pub pairs: usize,
    /// The smallest angle between the two rays (degrees): narrower ones put depth badly.
    pub min_angle_deg: f64,
    /// The largest reprojection error in either view (pixels).
    pub max_reprojection_px: f64,
}

impl Default for TriangulationSettings {
    fn default() -> Self {
        TriangulationSettings {
            pairs: 4,
            min_angle_deg: 2.0,
            max_reprojection_px: 2.0,
        }
    }
}

/// A triangulated point and the angle its rays met at (degrees).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangulated {
    /// The point (world).
    pub point: [f64; 3],
    /// The angle between the rays.
    pub angle_deg: f64,
}

/// The point seen at `a` by camera `pa` and at `b` by `pb` (both with intrinsics `k`), or
/// `None` when it fails `s`'s tests.
pub fn triangulate(
    k: &Intrinsics,
    (pa, a): (&Pose, [f64; 2]),
    (pb, b): (&Pose, [f64; 2]),
    s: &TriangulationSettings,
) -> Option<Triangulated> {
    let da = (pa.rotation * k.ray(a[0], a[1])).normalize();
    let db = (pb.rotation * k.ray(b[0], b[1])).normalize();
    let angle_deg = da.dot(&db).clamp(-1.0, 1.0).acos().to_degrees();
    if angle_deg < s.min_angle_deg {
        return None;
    }
    // Closest approach of ca + s·da and cb + t·db.
    let w = pa.centre - pb.centre;
    let (dd, e, f) = (da.dot(&db), da.dot(&w), db.dot(&w));
    let denom = 1.0 - dd * dd;
    if denom < 1e-12 {
        return None;
    }
    let (sa, tb) = ((dd * f - e) / denom, (f - dd * e) / denom);
    if sa <= 0.0 || tb <= 0.0 {
        return None;
    }
    let p: Vector3<f64> = ((pa.centre.coords + da * sa) + (pb.centre.coords + db * tb)) / 2.0;
    let point = [p.x, p.y, p.z];
    let within = |pose: &Pose, px: [f64; 2]| {
        project(k, pose, &point).is_some_and(|q| {
            ((q[0] - px[0]).powi(2) + (q[1] - px[1]).powi(2)).sqrt() <= s.max_reprojection_px
        })
    };
    (within(pa, a) && within(pb, b)).then_some(Triangulated { point, angle_deg })
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrapr_geometry::look_at;
    use nalgebra::Point3;

    #[test]
    fn a_point_seen_twice_is_recovered() {
        let k = Intrinsics::seven_scenes_like(320, 240);
        let x = Point3::new(0.4, 1.1, 3.0);
        let pa = look_at(Point3::new(0.0, 1.0, 0.0), x, 0.0);
        let pb = look_at(Point3::new(0.8, 1.2, 0.2), Point3::new(0.5, 1.0, 3.0), 0.05);
        let a = project(&k, &pa, &[x.x, x.y, x.z]).unwrap();
        let b = project(&k, &pb, &[x.x, x.y, x.z]).unwrap();
        let s = TriangulationSettings::default();
        let t = triangulate(&k, (&pa, a), (&pb, b), &s).unwrap();
        assert!((Point3::from(t.point) - x).norm() < 1e-9);
        assert!(t.angle_deg > 10.0);
        // A wrong match reprojects far off; a too-narrow pair is refused.
        assert!(triangulate(&k, (&pa, a), (&pb, [b[0], b[1] + 20.0]), &s).is_none());
        let pc = look_at(Point3::new(0.01, 1.0, 0.0), x, 0.0);
        let c = project(&k, &pc, &[x.x, x.y, x.z]).unwrap();
        assert!(triangulate(&k, (&pa, a), (&pc, c), &s).is_none());
    }
}
