//! The camera pose type and its conversions between conventions.

use nalgebra::{Matrix3, Matrix4, Point3, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// Why a set of numbers is not a valid pose.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// A quaternion whose norm is zero (or not finite) cannot be normalised.
    #[error("quaternion has zero or non-finite norm ({norm})")]
    DegenerateQuaternion {
        /// The norm that was found.
        norm: f64,
    },
    /// A value is NaN or infinite.
    #[error("non-finite value in pose")]
    NonFinite,
    /// The upper-left 3×3 block of a matrix is not a rotation.
    #[error("matrix is not rigid: {0}")]
    NotRigid(String),
}

/// A camera pose: camera centre in world coordinates and camera-to-world rotation.
///
/// `world_point = rotation * camera_point + centre`. This is the convention of HR-APR's pose
/// files (`name x y z qw qx qy qz`) and of 7Scenes' 4×4 camera-to-world matrices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Camera centre in world coordinates (metres).
    pub centre: Point3<f64>,
    /// Camera-to-world rotation.
    pub rotation: UnitQuaternion<f64>,
}

impl Pose {
    /// A pose from its centre and camera-to-world rotation.
    pub fn new(centre: Point3<f64>, rotation: UnitQuaternion<f64>) -> Self {
        Self { centre, rotation }
    }

    /// The camera at the world origin, axes aligned with the world's.
    pub fn identity() -> Self {
        Self::new(Point3::origin(), UnitQuaternion::identity())
    }

    /// A pose from a centre and raw quaternion components `(w, x, y, z)` of the
    /// camera-to-world rotation; the quaternion is normalised (files are not always exact).
    pub fn from_centre_wxyz(centre: [f64; 3], wxyz: [f64; 4]) -> Result<Self, GeometryError> {
        if centre.iter().chain(wxyz.iter()).any(|v| !v.is_finite()) {
            return Err(GeometryError::NonFinite);
        }
        let rotation = unit_quaternion_wxyz(wxyz)?;
        Ok(Self::new(Point3::from(centre), rotation))
    }

    /// A pose from the world-to-camera convention `x_cam = R_wc * x_world + t_wc`
    /// (COLMAP, visuallocalization.net). The centre is `-R_wcᵀ t_wc` and the
    /// camera-to-world rotation is `R_wcᵀ`.
    pub fn from_world_to_camera(r_wc: UnitQuaternion<f64>, t_wc: Vector3<f64>) -> Self {
        let rotation = r_wc.inverse();
        let centre = Point3::from(-(rotation * t_wc));
        Self::new(centre, rotation)
    }

    /// The world-to-camera rotation and translation `(R_wc, t_wc)` with
    /// `x_cam = R_wc * x_world + t_wc`.
    pub fn to_world_to_camera(&self) -> (UnitQuaternion<f64>, Vector3<f64>) {
        let r_wc = self.rotation.inverse();
        let t_wc = -(r_wc * self.centre.coords);
        (r_wc, t_wc)
    }

    /// A pose from a 4×4 camera-to-world matrix `[R | c; 0 0 0 1]`.
    ///
    /// The rotation block must be orthonormal with determinant +1 to within `1e-3`
    /// (7Scenes' matrices are stored with 6–7 significant digits); it is re-orthonormalised.
    pub fn from_camera_to_world_matrix(m: &Matrix4<f64>) -> Result<Self, GeometryError> {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(GeometryError::NonFinite);
        }
        let bottom = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
        if (bottom[0].abs() + bottom[1].abs() + bottom[2].abs()) > 1e-6
            || (bottom[3] - 1.0).abs() > 1e-6
        {
            return Err(GeometryError::NotRigid(format!(
                "last row is {bottom:?}, expected [0, 0, 0, 1]"
            )));
        }
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let ortho = (r.transpose() * r - Matrix3::identity()).abs().max();
        let det = r.determinant();
        if ortho > 1e-3 || (det - 1.0).abs() > 1e-3 {
            return Err(GeometryError::NotRigid(format!(
                "rotation block has |RᵀR − I| = {ortho:.2e} and det = {det:.6}"
            )));
        }
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
        let centre = Point3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
        Ok(Self::new(centre, rotation))
    }

    /// The 4×4 camera-to-world matrix `[R | c; 0 0 0 1]`.
    pub fn to_camera_to_world_matrix(&self) -> Matrix4<f64> {
        let mut m = self.rotation.to_homogeneous();
        m.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&self.centre.coords);
        m
    }

    /// The quaternion as `[w, x, y, z]` with `w ≥ 0` (q and −q are the same rotation; the
    /// canonical hemisphere makes written files deterministic).
    pub fn wxyz(&self) -> [f64; 4] {
        let q = self.rotation.quaternion();
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        [s * q.w, s * q.i, s * q.j, s * q.k]
    }

    /// Maps a point from camera to world coordinates.
    pub fn camera_to_world(&self, p_cam: &Point3<f64>) -> Point3<f64> {
        self.rotation * p_cam + self.centre.coords
    }

    /// Maps a point from world to camera coordinates.
    pub fn world_to_camera(&self, p_world: &Point3<f64>) -> Point3<f64> {
        self.rotation.inverse() * (p_world - self.centre.coords)
    }
}

/// Normalises a raw `(w, x, y, z)` quaternion.
pub(crate) fn unit_quaternion_wxyz(wxyz: [f64; 4]) -> Result<UnitQuaternion<f64>, GeometryError> {
    let q = Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
    let norm = q.norm();
    if !norm.is_finite() || norm < 1e-12 {
        return Err(GeometryError::DegenerateQuaternion { norm });
    }
    Ok(UnitQuaternion::from_quaternion(q))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn arb_pose() -> impl Strategy<Value = Pose> {
        (
            prop::array::uniform3(-50.0f64..50.0),
            prop::array::uniform4(-1.0f64..1.0),
        )
            .prop_filter_map("non-degenerate quaternion", |(c, q)| {
                Pose::from_centre_wxyz(c, q)
                    .ok()
                    .filter(|_| q.iter().map(|v| v * v).sum::<f64>() > 1e-3)
            })
    }

    proptest! {
        #[test]
        fn matrix_round_trip(p in arb_pose()) {
            let back = Pose::from_camera_to_world_matrix(&p.to_camera_to_world_matrix()).unwrap();
            prop_assert!((back.centre - p.centre).norm() < 1e-9);
            prop_assert!(back.rotation.angle_to(&p.rotation) < 1e-9);
        }

        #[test]
        fn world_to_camera_round_trip(p in arb_pose()) {
            let (r, t) = p.to_world_to_camera();
            let back = Pose::from_world_to_camera(r, t);
            prop_assert!((back.centre - p.centre).norm() < 1e-9);
            prop_assert!(back.rotation.angle_to(&p.rotation) < 1e-9);
            // The centre maps to the camera origin.
            let origin = r * p.centre.coords + t;
            prop_assert!(origin.norm() < 1e-9);
        }

        #[test]
        fn point_maps_are_inverse(p in arb_pose(), x in prop::array::uniform3(-10.0f64..10.0)) {
            let x = Point3::from(x);
            let y = p.world_to_camera(&p.camera_to_world(&x));
            prop_assert!((y - x).norm() < 1e-9);
            // The matrix form agrees with the point map.
            let h = p.to_camera_to_world_matrix() * x.to_homogeneous();
            prop_assert!((Point3::from_homogeneous(h).unwrap() - p.camera_to_world(&x)).norm() < 1e-9);
        }

        #[test]
        fn sign_of_quaternion_is_irrelevant(c in prop::array::uniform3(-5.0f64..5.0), q in prop::array::uniform4(0.1f64..1.0)) {
            let a = Pose::from_centre_wxyz(c, q).unwrap();
            let b = Pose::from_centre_wxyz(c, [-q[0], -q[1], -q[2], -q[3]]).unwrap();
            prop_assert!(a.rotation.angle_to(&b.rotation) < 1e-9);
            prop_assert_eq!(a.wxyz(), b.wxyz());
        }
    }

    #[test]
    fn degenerate_inputs_are_rejected() {
        assert!(matches!(
            Pose::from_centre_wxyz([0.0; 3], [0.0; 4]),
            Err(GeometryError::DegenerateQuaternion { .. })
        ));
        assert_eq!(
            Pose::from_centre_wxyz([f64::NAN, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]),
            Err(GeometryError::NonFinite)
        );
        let mut m = Matrix4::identity();
        m[(0, 0)] = 2.0;
        assert!(matches!(
            Pose::from_camera_to_world_matrix(&m),
            Err(GeometryError::NotRigid(_))
        ));
        let mut m = Matrix4::identity();
        m[(0, 0)] = -1.0; // a reflection
        assert!(matches!(
            Pose::from_camera_to_world_matrix(&m),
            Err(GeometryError::NotRigid(_))
        ));
    }

    #[test]
    fn colmap_convention_centre() {
        // A camera at (1, 2, 3) looking along world +x: R_wc maps world x to camera z.
        let r_c2w = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&Matrix3::new(
            0.0, 0.0, 1.0, //
            -1.0, 0.0, 0.0, //
            0.0, -1.0, 0.0,
        )));
        let p = Pose::new(Point3::new(1.0, 2.0, 3.0), r_c2w);
        let (r_wc, t_wc) = p.to_world_to_camera();
        let ahead = r_wc * Vector3::new(2.0, 2.0, 3.0) + t_wc;
        assert!((ahead - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-12);
    }
}
