//! A graph's output rows to camera-to-world poses.

use crate::RotationFormat;
use hrapr_geometry::Pose;
use nalgebra::{Matrix3, Point3, Quaternion, Rotation3, UnitQuaternion};

/// The pose of one image from its position row and rotation row (`same`: they are one output).
pub(crate) fn pose(
    position: &[f32],
    rotation: &[f32],
    same: bool,
    format: RotationFormat,
) -> Result<Pose, String> {
    let f = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
    let (p, r) = (f(position), f(rotation));
    if let Some(i) = p.iter().chain(&r).position(|v| !v.is_finite()) {
        return Err(format!("value {i} of the pose is not finite"));
    }
    match format {
        RotationFormat::Quaternion => {
            let (centre, q) = match (same, p.len(), r.len()) {
                (true, 7, _) => ([p[0], p[1], p[2]], &p[3..7]),
                (false, 3, 4) => ([p[0], p[1], p[2]], &r[..]),
                _ => {
                    return Err(format!(
                        "quaternion poses need a position of 3 and a rotation of 4 values (or one \
                         output of 7), got {} and {}",
                        p.len(),
                        r.len()
                    ))
                }
            };
            let q = Quaternion::new(q[0], q[1], q[2], q[3]);
            if q.norm() < 1e-12 {
                return Err("the quaternion is zero".into());
            }
            Ok(Pose::new(
                Point3::from(centre),
                UnitQuaternion::from_quaternion(q),
            ))
        }
        RotationFormat::Matrix | RotationFormat::MatrixOpengl => {
            if r.len() != 12 || !(same || p.len() == 3) {
                return Err(format!(
                    "matrix poses need a rotation of 12 values and a position of 3 (or the \
                     matrix's own column), got {} and {}",
                    r.len(),
                    p.len()
                ));
            }
            let mut m = Matrix3::from_fn(|i, j| r[4 * i + j]);
            if format == RotationFormat::MatrixOpengl {
                // OpenGL → OpenCV camera axes: a half-turn about the camera's x axis.
                for i in 0..3 {
                    m[(i, 1)] = -m[(i, 1)];
                    m[(i, 2)] = -m[(i, 2)];
                }
            }
            let centre = if same {
                [r[3], r[7], r[11]]
            } else {
                [p[0], p[1], p[2]]
            };
            Ok(Pose::new(Point3::from(centre), nearest_rotation(&m)?))
        }
    }
}

/// The rotation nearest to `m` in the Frobenius norm (`U Vᵀ` of its SVD, reflection removed):
/// a regressor's 3 × 3 block is not orthonormal.
fn nearest_rotation(m: &Matrix3<f64>) -> Result<UnitQuaternion<f64>, String> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u.ok_or("SVD failed")?, svd.v_t.ok_or("SVD failed")?);
    if svd.singular_values.min() < 1e-9 * svd.singular_values.max().max(1e-300) {
        return Err("the 3 × 3 block is singular".into());
    }
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = Rotation3::from_matrix_unchecked(u * d * v_t);
    Ok(UnitQuaternion::from_rotation_matrix(&r))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scaled_noisy_rotation_projects_back() {
        let q = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0);
        let m = q.to_rotation_matrix().into_inner() * 1.7;
        // Row-major [R | c], R scaled and perturbed as a regressor's output is.
        let mut row = Vec::new();
        for i in 0..3 {
            for j in 0..3 {
                row.push((m[(i, j)] + if i == j { 1e-4 } else { 0.0 }) as f32);
            }
            row.push(i as f32);
        }
        let p = pose(&[], &row, true, RotationFormat::Matrix).unwrap();
        assert!(p.rotation.angle_to(&q) < 1e-3);
        assert_eq!(p.centre, Point3::new(0.0, 1.0, 2.0));
        let gl = pose(&[], &row, true, RotationFormat::MatrixOpengl).unwrap();
        // The OpenCV camera's forward axis is the OpenGL camera's backward one.
        let fwd = gl.rotation * nalgebra::Vector3::z();
        assert!((fwd + q * nalgebra::Vector3::z()).norm() < 1e-3);
    }

    #[test]
    fn posenet_style_seven_values() {
        let p = pose(
            &[1.0, 2.0, 3.0, 2.0, 0.0, 0.0, 0.0],
            &[],
            true,
            RotationFormat::Quaternion,
        )
        .unwrap();
        assert_eq!(p.centre, Point3::new(1.0, 2.0, 3.0));
        assert!(p.rotation.angle() < 1e-12);
        let e = pose(
            &[1.0, 2.0, 3.0],
            &[0.0; 4],
            false,
            RotationFormat::Quaternion,
        )
        .unwrap_err();
        assert!(e.contains("zero"), "{e}");
        let e = pose(&[1.0, 2.0], &[1.0; 4], false, RotationFormat::Quaternion).unwrap_err();
        assert!(e.contains("got 2 and 4"), "{e}");
    }
}
