//! The visuallocalization.net submission format: `name qw qx qy qz tx ty tz`, the
//! **world-to-camera** rotation and translation (`x_cam = R x_world + t`).

use crate::atomic::write_atomically;
use crate::parse::{fmt_f64, lines, read_text};
use crate::{FormatError, PoseList};
use hrapr_geometry::Pose;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::io::Write;
use std::path::Path;

/// Writes a submission file from camera-to-world poses.
pub fn write_submission(path: &Path, poses: &PoseList) -> Result<(), FormatError> {
    write_atomically(path, |w: &mut dyn Write| {
        for e in poses {
            let (r, t) = e.pose.to_world_to_camera();
            let q = Pose::new(e.pose.centre, r).wxyz();
            writeln!(
                w,
                "{} {} {} {} {} {} {} {}",
                e.name,
                fmt_f64(q[0]),
                fmt_f64(q[1]),
                fmt_f64(q[2]),
                fmt_f64(q[3]),
                fmt_f64(t.x),
                fmt_f64(t.y),
                fmt_f64(t.z)
            )?;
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
        let q = f.numbers(1, ["qw", "qx", "qy", "qz"])?;
        let t = f.numbers(5, ["tx", "ty", "tz"])?;
        let q = Quaternion::new(q[0], q[1], q[2], q[3]);
        if q.norm() < 1e-12 {
            return Err(f.error("field `qw qx qy qz`: quaternion has zero norm"));
        }
        let pose = Pose::from_world_to_camera(UnitQuaternion::from_quaternion(q), Vector3::from(t));
        if list.push(f.fields[0].to_string(), pose).is_err() {
            return Err(f.error(format!("duplicate image name `{}`", f.fields[0])));
        }
    }
    Ok(list)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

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
