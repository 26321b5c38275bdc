//! Pinhole intrinsics and the OpenCV camera frame (x right, y down, z forward).

use crate::Pose;
use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Focal length along x.
    pub fx: f64,
    /// Focal length along y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
}

impl Intrinsics {
    /// The intrinsics of a `width × height` image from `[fx, fy, cx, cy]`.
    pub fn from_size_and_params(width: u32, height: u32, [fx, fy, cx, cy]: [f64; 4]) -> Self {
        Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
        }
    }

    /// 7Scenes' Kinect intrinsics (f = 585 px at 640×480) scaled to `width × height`, with the
    /// principal point at the centre.
    pub fn seven_scenes_like(width: u32, height: u32) -> Self {
        let f = 585.0 * width as f64 / 640.0;
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
        }
    }

    /// Cambridge-like intrinsics: f ≈ 0.87 × width (≈ 1670 px at 1920), centred.
    pub fn cambridge_like(width: u32, height: u32) -> Self {
        let f = 0.87 * width as f64;
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
        }
    }

    /// The camera-frame direction (not normalised, z = 1) through pixel coordinates `(u, v)`
    /// (pixel centres at half-integers).
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// Projects a camera-frame point; `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        (p.z > 1e-9).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }
}

/// A camera-to-world pose at `eye` looking at `target`, world up = +y, rolled by `roll` radians
/// about the optical axis.
pub fn look_at(eye: Point3<f64>, target: Point3<f64>, roll: f64) -> Pose {
    let f = (target - eye).normalize();
    let r = f.cross(&Vector3::y()).normalize();
    let d = f.cross(&r);
    let m = Matrix3::from_columns(&[r, d, f]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    let roll = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll);
    Pose::new(eye, rot * roll)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_points_the_optical_axis_at_the_target() {
        let p = look_at(Point3::new(1.0, 1.5, 0.0), Point3::new(3.0, 1.0, 2.0), 0.2);
        let k = Intrinsics::seven_scenes_like(320, 240);
        let t = p.world_to_camera(&Point3::new(3.0, 1.0, 2.0));
        let (u, v) = k.project(&t).unwrap();
        assert!((u - 160.0).abs() < 1e-9 && (v - 120.0).abs() < 1e-9);
        // Without roll, world up projects upwards (towards smaller v).
        let p = look_at(Point3::new(0.0, 1.0, 0.0), Point3::new(0.0, 1.0, 5.0), 0.0);
        let above = p.world_to_camera(&Point3::new(0.0, 2.0, 5.0));
        assert!(k.project(&above).unwrap().1 < 120.0);
    }
}
