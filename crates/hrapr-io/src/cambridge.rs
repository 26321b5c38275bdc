//! Cambridge Landmarks `dataset_train.txt`/`dataset_test.txt`: three header lines, then
//! `ImageFile X Y Z W P Q R`.
//!
//! `X Y Z` is the camera centre in world coordinates; `W P Q R` is the **world-to-camera**
//! rotation as `w x y z` (the dataset's convention, from its VisualSFM reconstruction). We store
//! camera-to-world rotations, so the quaternion is inverted on reading and on writing.

use crate::atomic::write_atomically;
use crate::parse::{fmt_f64, lines, read_text};
use crate::{FormatError, PoseList};
use hrapr_geometry::Pose;
use std::io::Write;
use std::path::Path;

const HEADER: &str = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z], Camera Orientation [W P Q R]\n\n";

/// Parses a Cambridge split file.
pub fn parse_cambridge_split(text: &str, path: &Path) -> Result<PoseList, FormatError> {
    let mut list = PoseList::new();
    let mut line_of = Vec::new();
    for f in lines(text, path, 3) {
        f.expect(&["ImageFile", "X", "Y", "Z", "W", "P", "Q", "R"], false)?;
        let c = f.numbers(1, ["X", "Y", "Z"])?;
        let q = f.numbers(4, ["W", "P", "Q", "R"])?;
        // W P Q R rotates world into camera: the camera-to-world rotation is its inverse.
        let w2c =
            Pose::from_centre_wxyz(c, q).map_err(|e| f.error(format!("field `W P Q R`: {e}")))?;
        let pose = Pose::new(w2c.centre, w2c.rotation.inverse());
        if let Err(first) = list.push(f.fields[0].to_string(), pose) {
            return Err(f.error(format!(
                "duplicate image name `{}` (first on line {})",
                f.fields[0], line_of[first]
            )));
        }
        line_of.push(f.line);
    }
    Ok(list)
}

/// Reads a Cambridge split file.
pub fn read_cambridge_split(path: &Path) -> Result<PoseList, FormatError> {
    parse_cambridge_split(&read_text(path)?, path)
}

/// Writes a Cambridge split file with its three header lines.
pub fn write_cambridge_split(path: &Path, poses: &PoseList) -> Result<(), FormatError> {
    write_atomically(path, |w: &mut dyn Write| {
        w.write_all(HEADER.as_bytes())?;
        for e in poses {
            let q = Pose::new(e.pose.centre, e.pose.rotation.inverse()).wxyz();
            let c = e.pose.centre;
            writeln!(
                w,
                "{} {} {} {} {} {} {} {}",
                e.name,
                fmt_f64(c.x),
                fmt_f64(c.y),
                fmt_f64(c.z),
                fmt_f64(q[0]),
                fmt_f64(q[1]),
                fmt_f64(q[2]),
                fmt_f64(q[3])
            )?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, UnitQuaternion, Vector3};

    #[test]
    fn convention_and_round_trip() {
        let text = format!(
            "{HEADER}seq1/frame00001.png 1 2 3 0.7071067811865476 0 0.7071067811865476 0\n"
        );
        let l = parse_cambridge_split(&text, Path::new("dataset_train.txt")).unwrap();
        let p = l.get("seq1/frame00001.png").unwrap();
        assert_eq!(p.centre, Point3::new(1.0, 2.0, 3.0));
        // World-to-camera is +90° about y, so camera-to-world is −90° about y: the camera's
        // optical axis (+z) points along world −x: R_c2w · z = (−1, 0, 0).
        let axis = p.rotation * Vector3::z();
        assert!(
            (axis - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12,
            "{axis}"
        );

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dataset_test.txt");
        let mut list = PoseList::new();
        list.push(
            "seq2/frame00007.png".into(),
            Pose::new(
                Point3::new(-4.0, 5.5, 0.25),
                UnitQuaternion::from_euler_angles(0.4, -1.0, 2.0),
            ),
        )
        .unwrap();
        write_cambridge_split(&path, &list).unwrap();
        let back = read_cambridge_split(&path).unwrap();
        let (a, b) = (&list.entries()[0], &back.entries()[0]);
        assert_eq!(a.name, b.name);
        assert!((a.pose.centre - b.pose.centre).norm() < 1e-12);
        assert!(a.pose.rotation.angle_to(&b.pose.rotation) < 1e-9);
    }

    #[test]
    fn header_is_skipped_and_errors_count_real_lines() {
        let text = format!("{HEADER}a.png 1 2 3 1 0 0 0\nb.png 1 2 3 1 0 0\n");
        let e = parse_cambridge_split(&text, Path::new("d.txt"))
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "d.txt:5: expected 8 fields `ImageFile X Y Z W P Q R`, found 7"
        );
    }
}
