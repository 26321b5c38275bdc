//! Translation and rotation errors between an estimated and a ground-truth pose.

use crate::Pose;

/// A pose error: translation in metres and rotation in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseError {
    /// Euclidean distance between the camera centres, metres.
    pub translation_m: f64,
    /// Angle of `R_estᵀ R_gt`, degrees.
    pub rotation_deg: f64,
}

impl PoseError {
    /// The error of `est` against `gt`.
    pub fn between(est: &Pose, gt: &Pose) -> Self {
        Self {
            translation_m: translation_error_m(est, gt),
            rotation_deg: rotation_error_deg(est, gt),
        }
    }

    /// Whether the error is within both thresholds (inclusive, as the upstream evaluation).
    pub fn within(&self, max_t_m: f64, max_r_deg: f64) -> bool {
        self.translation_m <= max_t_m && self.rotation_deg <= max_r_deg
    }
}

/// Euclidean distance between the camera centres, metres.
pub fn translation_error_m(est: &Pose, gt: &Pose) -> f64 {
    (est.centre - gt.centre).norm()
}

/// Rotation error in degrees: the angle of `R_estᵀ R_gt`.
///
/// Computed as `2·atan2(|v|, |w|)` of the relative quaternion, which is exact for nearly
/// identical rotations (where `arccos` of the trace loses half its digits) and never NaN.
/// It equals the upstream formula ([`rotation_error_deg_upstream`]) wherever that is finite.
pub fn rotation_error_deg(est: &Pose, gt: &Pose) -> f64 {
    let rel = est.rotation.inverse() * gt.rotation;
    let q = rel.quaternion();
    let v = (q.i * q.i + q.j * q.j + q.k * q.k).sqrt();
    (2.0 * v.atan2(q.w.abs())).to_degrees()
}

/// The upstream HR-APR/DFNet formula, `degrees(arccos((trace(R_estᵀ R_gt) − 1) / 2))`, with
/// the cosine clipped to `[−1, 1]` so that it cannot return NaN. Kept to cross-check
/// [`rotation_error_deg`] against the authors' evaluation.
pub fn rotation_error_deg_upstream(est: &Pose, gt: &Pose) -> f64 {
    let r = est.rotation.to_rotation_matrix().matrix().transpose()
        * gt.rotation.to_rotation_matrix().matrix();
    let c = ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

/// Quantile `q ∈ [0, 1]` of sorted values with linear interpolation between order statistics
/// (numpy's default, so medians of even-sized sets average the two middle values).
///
/// # Panics
/// On an empty slice.
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    assert!(!sorted.is_empty(), "quantile of an empty set");
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let frac = pos - lo as f64;
    sorted[lo] + (sorted[hi] - sorted[lo]) * frac
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, UnitQuaternion, Vector3};
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn agrees_with_upstream_formula(
            q1 in prop::array::uniform4(-1.0f64..1.0),
            q2 in prop::array::uniform4(-1.0f64..1.0),
        ) {
            prop_assume!(q1.iter().map(|v| v * v).sum::<f64>() > 1e-3);
            prop_assume!(q2.iter().map(|v| v * v).sum::<f64>() > 1e-3);
            let a = Pose::from_centre_wxyz([0.0; 3], q1).unwrap();
            let b = Pose::from_centre_wxyz([0.0; 3], q2).unwrap();
            let ours = rotation_error_deg(&a, &b);
            let up = rotation_error_deg_upstream(&a, &b);
            // arccos loses precision near 0° and 180°; elsewhere they agree tightly.
            prop_assert!((ours - up).abs() < 1e-4, "{ours} vs {up}");
            prop_assert!((0.0..=180.0).contains(&ours));
            // Symmetric, and invariant to the quaternions' signs.
            prop_assert!((rotation_error_deg(&b, &a) - ours).abs() < 1e-9);
        }

        #[test]
        fn known_angle(axis in prop::array::uniform3(-1.0f64..1.0), deg in 0.0f64..179.0) {
            let axis = Vector3::from(axis);
            prop_assume!(axis.norm() > 1e-2);
            let r = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians());
            let base = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
            let a = Pose::new(Point3::origin(), base);
            let b = Pose::new(Point3::origin(), base * r);
            prop_assert!((rotation_error_deg(&a, &b) - deg).abs() < 1e-8);
        }
    }

    #[test]
    fn identical_rotations_give_zero_not_nan() {
        let q = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        let a = Pose::new(Point3::origin(), q);
        let e = rotation_error_deg(&a, &a);
        assert!(e.is_finite() && e < 1e-6, "{e}");
        // A quaternion a rounding error away: upstream's unclipped arccos would be NaN
        // whenever the cosine rounds above 1; ours stays tiny and finite.
        let b = Pose::from_centre_wxyz([0.0; 3], [1.0, 1e-9, 0.0, 0.0]).unwrap();
        let c = Pose::from_centre_wxyz([0.0; 3], [1.0, 0.0, 0.0, 0.0]).unwrap();
        let e = rotation_error_deg(&b, &c);
        assert!(e.is_finite() && (e - (2e-9f64).to_degrees()).abs() < 1e-15);
    }

    #[test]
    fn within_is_inclusive() {
        let e = PoseError {
            translation_m: 0.25,
            rotation_deg: 2.0,
        };
        assert!(e.within(0.25, 2.0));
        assert!(!e.within(0.2499, 2.0));
    }
    proptest! {
        #[test]
        fn quantiles_are_ordered_and_match_definition(mut v in prop::collection::vec(0.0f64..100.0, 1..200)) {
            v.sort_by(f64::total_cmp);
            let (q1, q2, q3) = (quantile_sorted(&v, 0.25), quantile_sorted(&v, 0.5), quantile_sorted(&v, 0.75));
            prop_assert!(v[0] <= q1 && q1 <= q2 && q2 <= q3 && q3 <= v[v.len() - 1]);
            // The median by its textbook definition.
            let n = v.len();
            let m = if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 };
            prop_assert!((q2 - m).abs() < 1e-12);
        }
    }

    #[test]
    fn numpy_percentiles() {
        // np.percentile([1, 2, 3, 4, 10], [25, 75]) == [2.0, 4.0]; with 4 values [1.75, 3.25].
        assert_eq!(quantile_sorted(&[1.0, 2.0, 3.0, 4.0, 10.0], 0.25), 2.0);
        assert_eq!(quantile_sorted(&[1.0, 2.0, 3.0, 4.0], 0.25), 1.75);
        assert_eq!(quantile_sorted(&[1.0, 2.0, 3.0, 4.0], 0.75), 3.25);
    }
}
