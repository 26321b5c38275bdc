//! The visuallocalization.net submission format: `name qw qx qy qz tx ty tz`, the
//! **world-to-camera** rotation and translation (`x_cam = R x_world + t`).

use crate::atomic::write_atomically;
use crate::parse::{fmt_f64, lines, pose_from_world_to_camera, read_text, world_to_camera_fields};
use crate::{FormatError, PoseList};
use std::io::Write;
use std::path::Path;

/// Writes a submission file from camera-to-world poses.
pub fn write_submission(path: &Path, poses: &PoseList) -> Result<(), FormatError> {
    write_atomically(path, |w: &mut dyn Write| {
        for e in poses {
            write!(w, "{}", e.name)?;
            for v in world_to_camera_fields(&e.pose) {
                write!(w, " {}", fmt_f64(v))?;
            }
            writeln!(w)?;
        }
        Ok(())
    })
}

/// Reads a submission file back into camera-to-world poses.
pub fn read_submission(path: &Path) -> Result<PoseList, FormatError> {
    let text = read_text(path)?;
    let mut list = PoseList::new();
    for f in lines(&text, path, 0) {
        f.expect(&["name", "qw", "qx", "qy", "qz", "tx", "ty", "tz"], false)?;
        let pose = pose_from_world_to_camera(&f, 1)?;
        if list.push(f.fields[0].to_string(), pose).is_err() {
            return Err(f.error(format!("duplicate image name `{}`", f.fields[0])));
        }
    }
    Ok(list)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrapr_geometry::Pose;
    use nalgebra::{Point3, Quaternion, UnitQuaternion, Vector3};

    #[test]
    fn round_trip_and_convention() {
        let mut list = PoseList::new();
        let p = Pose::new(
            Point3::new(1.0, -2.0, 0.5),
            UnitQuaternion::from_euler_angles(0.3, 0.1, -0.7),
        );
        list.push("img1.jpg".into(), p).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub.txt");
        write_submission(&path, &list).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let v: Vec<f64> = text
            .split_whitespace()
            .skip(1)
            .map(|s| s.parse().unwrap())
            .collect();
        // t = −R_wc c: applying the written pose to the centre gives the camera origin.
        let r = UnitQuaternion::from_quaternion(Quaternion::new(v[0], v[1], v[2], v[3]));
        let origin = r * p.centre.coords + Vector3::new(v[4], v[5], v[6]);
        assert!(origin.norm() < 1e-12);
        let back = read_submission(&path).unwrap();
        assert!((back.entries()[0].pose.centre - p.centre).norm() < 1e-12);
    }
}
