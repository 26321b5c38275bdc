//! The 7Scenes SfM pseudo ground truth of Brachmann et al. (ICCV 2021):
//! `rgb_file qw qx qy qz tx ty tz f`.
//!
//! The pose is **world-to-camera** in COLMAP's convention, `x_cam = R(q) x_world + t`, so the
//! camera centre is `−R(q)ᵀ t`; `f` is the focal length in pixels.

use crate::atomic::write_atomically;
use crate::parse::{fmt_f64, lines, read_text};
use crate::{FormatError, PoseList};
use hrapr_geometry::Pose;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::io::Write;
use std::path::Path;

/// Poses with their per-image focal lengths.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PseudoGroundTruth {
    /// Camera-to-world poses by image name.
    pub poses: PoseList,
    /// Focal length in pixels, aligned with `poses`.
    pub focals: Vec<f64>,
}

/// Parses a pseudo ground truth file.
pub fn parse_sfm_pgt(text: &str, path: &Path) -> Result<PseudoGroundTruth, FormatError> {
    let mut out = PseudoGroundTruth::default();
    let mut line_of = Vec::new();
    for f in lines(text, path, 0) {
        f.expect(
            &["rgb_file", "qw", "qx", "qy", "qz", "tx", "ty", "tz", "f"],
            false,
        )?;
        let q = f.numbers(1, ["qw", "qx", "qy", "qz"])?;
        let t = f.numbers(5, ["tx", "ty", "tz"])?;
        let focal = f.number(8, "f")?;
        if focal <= 0.0 {
            return Err(f.error(format!("field `f` must be positive, found {focal}")));
        }
        let r_wc =
            unit(q).ok_or_else(|| f.error("field `qw qx qy qz`: quaternion has zero norm"))?;
        let pose = Pose::from_world_to_camera(r_wc, Vector3::from(t));
        if let Err(first) = out.poses.push(f.fields[0].to_string(), pose) {
            return Err(f.error(format!(
                "duplicate image name `{}` (first on line {})",
                f.fields[0], line_of[first]
            )));
        }
        line_of.push(f.line);
        out.focals.push(focal);
    }
    Ok(out)
}

fn unit(q: [f64; 4]) -> Option<UnitQuaternion<f64>> {
    let q = Quaternion::new(q[0], q[1], q[2], q[3]);
    (q.norm() > 1e-12).then(|| UnitQuaternion::from_quaternion(q))
}

/// Reads a pseudo ground truth file.
pub fn read_sfm_pgt(path: &Path) -> Result<PseudoGroundTruth, FormatError> {
    parse_sfm_pgt(&read_text(path)?, path)
}

/// Writes a pseudo ground truth file.
pub fn write_sfm_pgt(path: &Path, pgt: &PseudoGroundTruth) -> Result<(), FormatError> {
    if pgt.focals.len() != pgt.poses.len() {
        return Err(FormatError::file(
            path,
            "one focal length per pose is required",
        ));
    }
    write_atomically(path, |w: &mut dyn Write| {
        for (e, f) in pgt.poses.iter().zip(&pgt.focals) {
            let (r, t) = e.pose.to_world_to_camera();
            let q = Pose::new(e.pose.centre, r).wxyz();
            writeln!(
                w,
                "{} {} {} {} {} {} {} {} {}",
                e.name,
                fmt_f64(q[0]),
                fmt_f64(q[1]),
                fmt_f64(q[2]),
                fmt_f64(q[3]),
                fmt_f64(t.x),
                fmt_f64(t.y),
                fmt_f64(t.z),
                fmt_f64(*f)
            )?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn centre_is_minus_rt_t() {
        // R = 180° about z, t = (1, 2, 3) → centre = −Rᵀt = (1, 2, −3).
        let l = parse_sfm_pgt(
            "seq-01/frame-000000.color.png 0 0 0 1 1 2 3 525.5\n",
            Path::new("p"),
        )
        .unwrap();
        let p = l.poses.get("seq-01/frame-000000.color.png").unwrap();
        assert!((p.centre - Point3::new(1.0, 2.0, -3.0)).norm() < 1e-12);
        assert_eq!(l.focals, vec![525.5]);
    }

    #[test]
    fn round_trip_and_errors() {
        let text = "a 0.9 0.1 -0.3 0.2 0.5 -1 2 520\nb 0.1 0.9 0.3 -0.2 -0.5 1 0.2 530\n";
        let l = parse_sfm_pgt(text, Path::new("p")).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pgt.txt");
        write_sfm_pgt(&path, &l).unwrap();
        let back = read_sfm_pgt(&path).unwrap();
        for (a, b) in l.poses.iter().zip(back.poses.iter()) {
            assert!((a.pose.centre - b.pose.centre).norm() < 1e-12);
            assert!(a.pose.rotation.angle_to(&b.pose.rotation) < 1e-9);
        }
        assert_eq!(back.focals, l.focals);
        let e = |t: &str| parse_sfm_pgt(t, Path::new("p")).unwrap_err().to_string();
        assert_eq!(
            e("a 1 0 0 0 0 0 0 -5\n"),
            "p:1: field `f` must be positive, found -5"
        );
        assert_eq!(
            e("a 0 0 0 0 0 0 0 5\n"),
            "p:1: field `qw qx qy qz`: quaternion has zero norm"
        );
        assert_eq!(
            e("a 1 0 0 0 0 0 0\n"),
            "p:1: expected 9 fields `rgb_file qw qx qy qz tx ty tz f`, found 8"
        );
    }
}
