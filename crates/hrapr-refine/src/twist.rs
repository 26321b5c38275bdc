//! The pose update of NeFeS's pose mode as differentiable tensors: a twist (axis-angle `r`,
//! translation `τ`) applied to an initial camera-to-world pose as `R = exp(r)·R₀` (left
//! multiplication) and `t = τ + t₀`.

use burn::tensor::{Device, Tensor, TensorData};
use hrapr_geometry::Pose;
use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

/// The skew-symmetric generators: `skew(r) = Σ rᵢ Gᵢ`, as a `[3, 9]` matrix (row i = Gᵢ flattened).
fn generators(device: &Device) -> Tensor<2> {
    #[rustfmt::skip]
    let g = vec![
        0.0, 0.0, 0.0,  0.0, 0.0, -1.0,  0.0, 1.0, 0.0,
        0.0, 0.0, 1.0,  0.0, 0.0, 0.0,  -1.0, 0.0, 0.0,
        0.0, -1.0, 0.0,  1.0, 0.0, 0.0,  0.0, 0.0, 0.0f32,
    ];
    Tensor::from_data(TensorData::new(g, [3, 9]), device)
}

/// `exp(r)` for an axis-angle `r` `[3]` by Rodrigues' formula with the series of `sin θ/θ` and
/// `(1 − cos θ)/θ²` to θ⁴ (exact to 3e-6 for θ ≤ 0.5 rad, and smooth through θ = 0, where the
/// optimisation starts).
///
/// ```
/// use burn::tensor::{Device, Tensor};
/// let d = Device::flex();
/// let r = Tensor::<1>::from_floats([0.0, 0.0, 0.1], &d);
/// let m = hrapr_learn::data::to_vec(hrapr_refine::twist::so3_exp(r));
/// assert!((m[0] - 0.1f32.cos()).abs() < 1e-6 && (m[3] - 0.1f32.sin()).abs() < 1e-6);
/// ```
pub fn so3_exp(r: Tensor<1>) -> Tensor<2> {
    let device = r.device();
    let k = r
        .clone()
        .reshape([1, 3])
        .matmul(generators(&device))
        .reshape([3, 3]);
    let theta2 = r.powi_scalar(2).sum().reshape([1, 1]);
    let theta4 = theta2.clone().powi_scalar(2);
    let a = theta2.clone().mul_scalar(-1.0 / 6.0).add_scalar(1.0)
        + theta4.clone().mul_scalar(1.0 / 120.0);
    let b = theta2.mul_scalar(-1.0 / 24.0).add_scalar(0.5) + theta4.mul_scalar(1.0 / 720.0);
    let eye = Tensor::<2>::eye(3, &device);
    eye + k.clone() * a + k.clone().matmul(k) * b
}

/// A pose's rotation matrix and centre as constant tensors (`[3, 3]`, `[3]`).
pub fn pose_tensors(pose: &Pose, device: &Device) -> (Tensor<2>, Tensor<1>) {
    let m = pose.rotation.to_rotation_matrix();
    let m = m.matrix();
    let r: Vec<f32> = (0..3)
        .flat_map(|i| (0..3).map(move |j| m[(i, j)] as f32))
        .collect();
    let t: Vec<f32> = pose.centre.coords.iter().map(|v| *v as f32).collect();
    (
        Tensor::from_data(TensorData::new(r, [3, 3]), device),
        Tensor::from_data(TensorData::new(t, [3]), device),
    )
}

/// The pose after applying the twist `(r, τ)` to `pose`, in f64.
///
/// ```
/// use hrapr_geometry::Pose;
/// let p = Pose::from_centre_wxyz([1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0]).unwrap();
/// let q = hrapr_refine::twist::apply_twist(&p, [0.0; 3], [0.5, 0.0, 0.0]);
/// assert!((q.centre.x - 1.5).abs() < 1e-12);
/// ```
pub fn apply_twist(pose: &Pose, r: [f64; 3], tau: [f64; 3]) -> Pose {
    let dr = Rotation3::new(Vector3::new(r[0], r[1], r[2]));
    let rot = UnitQuaternion::from_rotation_matrix(&dr) * pose.rotation;
    let centre = Point3::from(pose.centre.coords + Vector3::new(tau[0], tau[1], tau[2]));
    Pose::new(centre, rot)
}

/// A `[3, 3]` tensor as an f64 matrix.
pub fn matrix3(t: Tensor<2>) -> Matrix3<f64> {
    let v = hrapr_learn::data::to_vec(t);
    Matrix3::from_row_slice(&v.iter().map(|x| *x as f64).collect::<Vec<_>>())
}
