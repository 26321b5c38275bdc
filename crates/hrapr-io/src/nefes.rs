//! The 3 × 4 pose matrices of NeFeS and DFNet: `name m00 m01 m02 m03 m10 … m23`, the
//! camera-to-world `[R | c]` row-major, in the **OpenGL** camera axes of NeRF code (x right,
//! y up, z backwards), where hrapr and 7Scenes use OpenCV's (x right, y down, z forwards).
//!
//! The two differ by a half-turn about the camera's x axis: `R_gl = R_cv · diag(1, −1, −1)`;
//! the centre is the same. The world frame is whatever the file's is (DFNet's loaders may have
//! recentred and rescaled it; the file does not say, so nothing is undone here).
//!
//! ```
//! use hrapr_geometry::Pose;
//! use hrapr_io::PoseList;
//! let mut poses = PoseList::new();
//! poses.push("seq-01/frame-000000.color.png".into(), Pose::identity()).unwrap();
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("poses.txt");
//! hrapr_io::nefes::write_nefes(&path, &poses).unwrap();
//! // An OpenCV camera at rest looks down +z: in OpenGL axes its y and z columns flip.
//! let text = std::fs::read_to_string(&path).unwrap();
//! assert_eq!(text, "seq-01/frame-000000.color.png 1 0 0 0 0 -1 0 0 0 0 -1 0\n");
//! assert_eq!(hrapr_io::nefes::read_nefes(&path).unwrap().len(), 1);
//! ```

use crate::atomic::write_atomically;
use crate::parse::{fmt_f64, lines, read_text};
use crate::{FormatError, PoseList};
use hrapr_geometry::Pose;
use nalgebra::Matrix4;
use std::io::Write;
use std::path::Path;

const FIELDS: [&str; 13] = [
    "name", "m00", "m01", "m02", "m03", "m10", "m11", "m12", "m13", "m20", "m21", "m22", "m23",
];

/// Swaps between OpenCV and OpenGL camera axes (its own inverse): negates columns 1 and 2.
fn flip_axes(m: &mut Matrix4<f64>) {
    for r in 0..3 {
        m[(r, 1)] = -m[(r, 1)];
        m[(r, 2)] = -m[(r, 2)];
    }
}

/// Writes camera-to-world poses as OpenGL-axes 3 × 4 matrices.
pub fn write_nefes(path: &Path, poses: &PoseList) -> Result<(), FormatError> {
    write_atomically(path, |w: &mut dyn Write| {
        for e in poses {
            let mut m = e.pose.to_camera_to_world_matrix();
            flip_axes(&mut m);
            write!(w, "{}", e.name)?;
            for r in 0..3 {
                for c in 0..4 {
                    // −0 prints as `-0`; keep files clean.
                    let v = if m[(r, c)] == 0.0 { 0.0 } else { m[(r, c)] };
                    write!(w, " {}", fmt_f64(v))?;
                }
            }
            writeln!(w)?;
        }
        Ok(())
    })
}

/// Reads OpenGL-axes 3 × 4 matrices into camera-to-world poses (OpenCV axes).
pub fn read_nefes(path: &Path) -> Result<PoseList, FormatError> {
    let text = read_text(path)?;
    let mut list = PoseList::new();
    for f in lines(&text, path, 0) {
        f.expect(&FIELDS, false)?;
        let mut m = Matrix4::identity();
        for r in 0..3 {
            for c in 0..4 {
                m[(r, c)] = f.number(1 + 4 * r + c, FIELDS[1 + 4 * r + c])?;
            }
        }
        flip_axes(&mut m);
        let pose =
            Pose::from_camera_to_world_matrix(&m).map_err(|e| f.error(format!("matrix: {e}")))?;
        if list.push(f.fields[0].to_string(), pose).is_err() {
            return Err(f.error(format!("duplicate image name `{}`", f.fields[0])));
        }
    }
    Ok(list)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, UnitQuaternion, Vector3};

    #[test]
    fn round_trip_and_axes() {
        let p = Pose::new(
            Point3::new(0.3, -1.0, 2.0),
            UnitQuaternion::from_euler_angles(0.2, -0.4, 1.1),
        );
        let mut list = PoseList::new();
        list.push("a.png".into(), p).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.txt");
        write_nefes(&path, &list).unwrap();
        let v: Vec<f64> = std::fs::read_to_string(&path)
            .unwrap()
            .split_whitespace()
            .skip(1)
            .map(|s| s.parse().unwrap())
            .collect();
        // The OpenGL camera looks down its −z: the matrix's third column is minus the
        // direction in which the OpenCV camera looks.
        let forward = p.rotation * Vector3::z();
        let minus_z = Vector3::new(v[2], v[6], v[10]);
        assert!((minus_z + forward).norm() < 1e-12);
        assert_eq!([v[3], v[7], v[11]], [0.3, -1.0, 2.0]);
        let back = read_nefes(&path).unwrap();
        let b = back.get("a.png").unwrap();
        assert!(b.rotation.angle_to(&p.rotation) < 1e-9);
        assert!((b.centre - p.centre).norm() < 1e-12);
    }

    #[test]
    fn bad_matrix_names_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.txt");
        std::fs::write(
            &path,
            "a 1 0 0 0 0 1 0 0 0 0 1 0\nb 2 0 0 0 0 1 0 0 0 0 1 0\n",
        )
        .unwrap();
        let e = read_nefes(&path).unwrap_err().to_string();
        assert!(e.contains("p.txt:2: matrix"), "{e}");
    }
}
