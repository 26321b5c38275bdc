//! DFNet's pose output — a 3×4 `[R | t]` row by row, `R` camera-to-world and `t` the camera
//! centre in the normaliser's frame — to and from [`Pose`], and the chain rule that turns a
//! loss gradient with respect to the pose (a twist) into one with respect to the twelve
//! numbers the network regresses.
//!
//! The network's 3×3 block is not a rotation; its pose is the nearest rotation (the polar
//! factor `U D Vᵀ` of `M = U Σ Vᵀ`, `D` flipping the last axis when `det(U Vᵀ) < 0`, as the
//! authors' `svd_reg`), so the gradient goes through the polar factor's derivative.

use hrapr_geometry::Pose;
use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

use crate::data::PoseNormalizer;

/// The twelve training targets of `pose`: its camera-to-world rotation and its normalised
/// centre, `[R | t]` row by row.
///
/// ```
/// use hrapr_geometry::Pose;
/// use hrapr_learn::data::PoseNormalizer;
/// use hrapr_learn::dfnet::pose::{pose_of_matrix, target_matrix};
/// let n = PoseNormalizer { mean: [1.0, 0.0, 0.0], scale: 2.0 };
/// let p = Pose::from_centre_wxyz([3.0, 1.0, -1.0], [0.9, 0.1, -0.3, 0.2]).unwrap();
/// let m = target_matrix(&p, &n);
/// assert_eq!(m[3], 1.0); // (3 − 1) / 2
/// let back = pose_of_matrix(&m, &n);
/// assert!((back.centre - p.centre).norm() < 1e-6 && back.rotation.angle_to(&p.rotation) < 1e-6);
/// ```
pub fn target_matrix(pose: &Pose, norm: &PoseNormalizer) -> [f32; 12] {
    let r = pose.rotation.to_rotation_matrix();
    let (t, _) = norm.target(pose);
    let mut m = [0f32; 12];
    for i in 0..3 {
        for j in 0..3 {
            m[4 * i + j] = r[(i, j)] as f32;
        }
        m[4 * i + 3] = t[i];
    }
    m
}

/// The 3×3 block of an output, in `f64`.
fn block(m: &[f32; 12]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[4 * i + j] as f64)
}

/// The polar decomposition's parts of `m`: `U' = U D`, the signed singular values `D Σ` and `V`,
/// so that the nearest rotation is `U' Vᵀ`. `None` when `m` has no finite SVD.
fn polar(m: &Matrix3<f64>) -> Option<(Matrix3<f64>, Vector3<f64>, Matrix3<f64>)> {
    if !m.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = m.svd(true, true);
    let (mut u, v_t, mut s) = (svd.u?, svd.v_t?, svd.singular_values);
    // nalgebra does not sort singular values: flip the axis of the smallest.
    let k = s.imin();
    if (u * v_t).determinant() < 0.0 {
        u.column_mut(k).neg_mut();
        s[k] = -s[k];
    }
    Some((u, s, v_t.transpose()))
}

/// The pose of a network output: the rotation nearest its 3×3 block and the de-normalised
/// centre (identity rotation when the block is not finite).
pub fn pose_of_matrix(m: &[f32; 12], norm: &PoseNormalizer) -> Pose {
    let rotation = match polar(&block(m)) {
        Some((u, _, v)) => UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            u * v.transpose(),
        )),
        None => UnitQuaternion::identity(),
    };
    let centre = Point3::from(std::array::from_fn(|i| {
        norm.mean[i] + m[4 * i + 3] as f64 * norm.scale
    }));
    Pose::new(centre, rotation)
}

/// `∂L/∂m` for a loss `L` of the pose [`pose_of_matrix`] gives, from `∂L/∂(r, τ)` at that
/// pose — `r` a rotation vector left-multiplying the camera-to-world rotation
/// (`R ← exp([r]×) R`), `τ` a shift of the centre in metres (the refiner's twist).
///
/// ```
/// use hrapr_learn::data::PoseNormalizer;
/// use hrapr_learn::dfnet::pose::matrix_gradient;
/// let n = PoseNormalizer { mean: [0.0; 3], scale: 2.0 };
/// let m = [1.0, 0.0, 0.0, 0.5, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
/// let g = matrix_gradient(&m, &[0.0, 0.0, 0.0, 1.0, 0.0, 0.0], &n);
/// assert_eq!(g[3], 2.0); // a metre of centre per normalised unit is 2 m
/// ```
pub fn matrix_gradient(
    m: &[f32; 12],
    twist_gradient: &[f64; 6],
    norm: &PoseNormalizer,
) -> [f32; 12] {
    let mut out = [0f32; 12];
    for i in 0..3 {
        out[4 * i + 3] = (twist_gradient[3 + i] * norm.scale) as f32;
    }
    let Some((u, s, v)) = polar(&block(m)) else {
        return out;
    };
    let r = u * v.transpose();
    let g = Vector3::new(twist_gradient[0], twist_gradient[1], twist_gradient[2]);
    // δR = [δr]× R gives δL = ⟨G_R, δR⟩ with G_R = ½ [g]× R (⟨[a]×, ½[g]×⟩ = a·g).
    let g_r = 0.5 * g.cross_matrix() * r;
    // Polar factor's derivative: with X = U'ᵀ δM V, U'ᵀ δR V = Ω, Ω_ij = (X_ij − X_ji) /
    // (s_i + s_j); so ∂L/∂M = U' K Vᵀ with K_ij = (H_ij − H_ji) / (s_i + s_j), H = U'ᵀ G_R V.
    let h = u.transpose() * g_r * v;
    let k = Matrix3::from_fn(|i, j| {
        let den = s[i] + s[j];
        if i == j || den.abs() < 1e-12 {
            0.0
        } else {
            (h[(i, j)] - h[(j, i)]) / den
        }
    });
    let dm = u * k * v.transpose();
    for i in 0..3 {
        for j in 0..3 {
            out[4 * i + j] = dm[(i, j)] as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth loss of a pose with no symmetry: distances of the centre and of three
    /// rotated axes to fixed targets.
    fn loss(p: &Pose) -> f64 {
        let r = p.rotation.to_rotation_matrix();
        let targets = [
            Vector3::new(0.3, 0.9, -0.2),
            Vector3::new(-0.5, 0.1, 0.8),
            Vector3::new(0.7, -0.6, 0.4),
        ];
        let axes = [Vector3::x(), Vector3::y(), Vector3::z()];
        let rot: f64 = axes
            .iter()
            .zip(&targets)
            .map(|(a, t)| (r * a - t).norm_squared())
            .sum();
        rot + (p.centre.coords - Vector3::new(1.0, -2.0, 0.5)).norm_squared() * 0.3
    }

    /// ∂L/∂(r, τ) by central differences of the twist.
    fn twist_gradient(p: &Pose) -> [f64; 6] {
        let h = 1e-6;
        std::array::from_fn(|k| {
            let moved = |sign: f64| {
                let mut v = [0.0; 6];
                v[k] = sign * h;
                let dr = UnitQuaternion::from_scaled_axis(Vector3::new(v[0], v[1], v[2]));
                Pose::new(p.centre + Vector3::new(v[3], v[4], v[5]), dr * p.rotation)
            };
            (loss(&moved(1.0)) - loss(&moved(-1.0))) / (2.0 * h)
        })
    }

    fn check(m: [f32; 12]) {
        let norm = PoseNormalizer {
            mean: [0.2, -0.1, 1.0],
            scale: 1.7,
        };
        let pose = pose_of_matrix(&m, &norm);
        let chain = matrix_gradient(&m, &twist_gradient(&pose), &norm);
        // Finite differences of L(pose_of_matrix(m)) in f64 around m.
        let l = |mm: &[f64; 12]| {
            let r = Matrix3::from_fn(|i, j| mm[4 * i + j]);
            let (u, _, v) = polar(&r).unwrap();
            let centre = Point3::from(std::array::from_fn(|i| {
                norm.mean[i] + mm[4 * i + 3] * norm.scale
            }));
            let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
                u * v.transpose(),
            ));
            loss(&Pose::new(centre, rot))
        };
        let base: [f64; 12] = m.map(|v| v as f64);
        for k in 0..12 {
            let h = 1e-6;
            let (mut a, mut b) = (base, base);
            a[k] += h;
            b[k] -= h;
            let fd = (l(&a) - l(&b)) / (2.0 * h);
            assert!(
                (fd - chain[k] as f64).abs() < 1e-4 * (1.0 + fd.abs()),
                "entry {k}: chain rule {} against finite differences {fd}",
                chain[k]
            );
        }
    }

    #[test]
    fn the_chain_rule_matches_finite_differences() {
        // A rotation, a scaled and sheared block, and one with a negative determinant.
        let r = UnitQuaternion::from_euler_angles(0.4, -0.7, 1.1).to_rotation_matrix();
        let mut m = [0f32; 12];
        for i in 0..3 {
            for j in 0..3 {
                m[4 * i + j] = r[(i, j)] as f32;
            }
            m[4 * i + 3] = [0.5, -1.2, 0.3][i];
        }
        check(m);
        let mut sheared = m;
        for (k, d) in [(0, 0.3), (1, -0.2), (5, 0.4), (6, 0.1), (10, -0.5)] {
            sheared[k] += d;
        }
        check(sheared);
        let mut flipped = m;
        for j in 0..3 {
            flipped[8 + j] = -flipped[8 + j] * 0.8;
        }
        check(flipped);
    }

    #[test]
    fn a_non_finite_output_decodes_to_the_identity() {
        let norm = PoseNormalizer {
            mean: [0.0; 3],
            scale: 1.0,
        };
        let mut m = [0f32; 12];
        m[0] = f32::NAN;
        assert_eq!(
            pose_of_matrix(&m, &norm).rotation,
            UnitQuaternion::identity()
        );
        let g = matrix_gradient(&m, &[1.0; 6], &norm);
        assert!(g.iter().all(|v| v.is_finite()));
    }
}
