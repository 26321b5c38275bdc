//! The per-frame pose files of DSAC* and ACE (Brachmann et al.): a dataset split's `poses/`
//! folder with one `<frame>.pose.txt` per image, a 4 × 4 camera-to-world matrix (OpenCV axes),
//! and ACE's estimates file `frame qw qx qy qz tx ty tz rot_err_deg trans_err_m inliers`
//! (world-to-camera; input only: its error columns need the ground truth).
//!
//! DSAC*'s setup scripts flatten 7Scenes' `seq-01/frame-000000.color.png` to
//! `seq-01-frame-000000.color.png` in `rgb/` beside `poses/seq-01-frame-000000.pose.txt`:
//! [`frame_stem`] is that mapping, and the poses read from a folder are named by stem.
//!
//! ```
//! use hrapr_geometry::Pose;
//! use hrapr_io::PoseList;
//! let mut poses = PoseList::new();
//! poses.push("seq-01/frame-000000.color.png".into(), Pose::identity()).unwrap();
//! let dir = tempfile::tempdir().unwrap();
//! let folder = dir.path().join("test/poses");
//! hrapr_io::dsac::write_pose_folder(&folder, &poses).unwrap();
//! assert!(folder.join("seq-01-frame-000000.pose.txt").exists());
//! let back = hrapr_io::dsac::read_pose_folder(&folder).unwrap();
//! assert!(back.get("seq-01-frame-000000").is_some());
//! ```

use crate::atomic::write_dir_atomically;
use crate::parse::{lines, pose_from_world_to_camera, read_text};
use crate::seven_scenes::{read_frame_pose, write_frame_pose};
use crate::{FormatError, PoseList, SimilarityList};
use std::path::Path;

/// The file stem DSAC* gives an image: folders joined by `-`, the image extension (and
/// 7Scenes' `.color`) dropped.
///
/// ```
/// assert_eq!(hrapr_io::dsac::frame_stem("seq-01/frame-000000.color.png"), "seq-01-frame-000000");
/// assert_eq!(hrapr_io::dsac::frame_stem("KingsCollege/seq1/frame00001.png"), "KingsCollege-seq1-frame00001");
/// ```
pub fn frame_stem(name: &str) -> String {
    let flat = name.replace(['/', '\\'], "-");
    let stem = match flat.rsplit_once('.') {
        Some((s, ext)) if !ext.is_empty() && !ext.contains('-') => s,
        _ => flat.as_str(),
    };
    stem.strip_suffix(".color").unwrap_or(stem).to_string()
}

/// Writes one `<stem>.pose.txt` per pose into the folder `dir` (replacing it as a whole).
pub fn write_pose_folder(dir: &Path, poses: &PoseList) -> Result<(), FormatError> {
    let mut stems = std::collections::HashMap::new();
    for e in poses {
        if let Some(other) = stems.insert(frame_stem(&e.name), &e.name) {
            return Err(FormatError::file(
                dir,
                format!(
                    "images `{other}` and `{}` map to the same pose file",
                    e.name
                ),
            ));
        }
    }
    write_dir_atomically(dir, |tmp| {
        for e in poses {
            write_frame_pose(
                &tmp.join(format!("{}.pose.txt", frame_stem(&e.name))),
                &e.pose,
            )?;
        }
        Ok(())
    })
}

/// Reads a `poses/` folder: every `*.pose.txt` (or, where there is none, `*.txt`), named by
/// stem, in file-name order.
pub fn read_pose_folder(dir: &Path) -> Result<PoseList, FormatError> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .map_err(|e| FormatError::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "txt"))
        .collect();
    files.sort();
    let any_pose = files
        .iter()
        .any(|p| p.to_string_lossy().ends_with(".pose.txt"));
    let mut list = PoseList::new();
    for p in &files {
        let file = p.file_name().unwrap_or_default().to_string_lossy();
        let stem = match (any_pose, file.strip_suffix(".pose.txt")) {
            (true, Some(s)) => s.to_string(),
            (true, None) => continue,
            (false, _) => file.trim_end_matches(".txt").to_string(),
        };
        let _ = list.push(stem, read_frame_pose(p)?);
    }
    if list.is_empty() {
        return Err(FormatError::file(
            dir,
            "no pose files (*.pose.txt) in the folder",
        ));
    }
    Ok(list)
}

/// Reads ACE's estimates file into camera-to-world poses and their inlier counts (ACE's
/// confidence).
pub fn read_ace_poses(path: &Path) -> Result<(PoseList, SimilarityList), FormatError> {
    let text = read_text(path)?;
    let mut poses = PoseList::new();
    let mut inliers = SimilarityList::new();
    for f in lines(&text, path, 0) {
        f.expect(
            &[
                "frame",
                "qw",
                "qx",
                "qy",
                "qz",
                "tx",
                "ty",
                "tz",
                "rot_err",
                "trans_err",
                "inliers",
            ],
            false,
        )?;
        let pose = pose_from_world_to_camera(&f, 1)?;
        let n = f.number(10, "inliers")?;
        let name = f.fields[0].to_string();
        if poses.push(name.clone(), pose).is_err() {
            return Err(f.error(format!("duplicate frame `{name}`")));
        }
        let _ = inliers.push(name, n);
    }
    Ok((poses, inliers))
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrapr_geometry::Pose;
    use nalgebra::{Point3, UnitQuaternion};

    #[test]
    fn folder_round_trip() {
        let mut list = PoseList::new();
        for i in 0..3 {
            let p = Pose::new(
                Point3::new(i as f64, 0.5, -1.0),
                UnitQuaternion::from_euler_angles(0.1, 0.2 * i as f64, -0.3),
            );
            list.push(format!("seq-02/frame-{i:06}.color.png"), p)
                .unwrap();
        }
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("poses");
        write_pose_folder(&folder, &list).unwrap();
        let back = read_pose_folder(&folder).unwrap();
        assert_eq!(back.len(), 3);
        for e in &list {
            let b = back.get(&frame_stem(&e.name)).unwrap();
            assert!((b.centre - e.pose.centre).norm() < 1e-12);
            assert!(b.rotation.angle_to(&e.pose.rotation) < 1e-9);
        }
        let mut clash = list.clone();
        clash
            .push("seq-02-frame-000001.png".into(), Pose::identity())
            .unwrap();
        let e = write_pose_folder(&folder, &clash).unwrap_err().to_string();
        assert!(e.contains("same pose file"), "{e}");
        assert_eq!(read_pose_folder(&folder).unwrap().len(), 3);
    }

    #[test]
    fn ace_estimates() {
        // A camera at centre c with rotation R is written as R⁻¹ and t = −R⁻¹ c.
        let p = Pose::new(
            Point3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5),
        );
        let (r, t) = p.to_world_to_camera();
        let q = r.quaternion();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("poses_chess_.txt");
        let line = format!(
            "seq-03-frame-000000.color.png {} {} {} {} {} {} {} 1.5 0.04 1234\n",
            q.w, q.i, q.j, q.k, t.x, t.y, t.z
        );
        std::fs::write(&path, &line).unwrap();
        let (poses, inliers) = read_ace_poses(&path).unwrap();
        let b = poses.get("seq-03-frame-000000.color.png").unwrap();
        assert!((b.centre - p.centre).norm() < 1e-12);
        assert_eq!(inliers.get("seq-03-frame-000000.color.png"), Some(1234.0));
        std::fs::write(&path, "a 1 0 0 0 0 0 0 1 1\n").unwrap();
        let e = read_ace_poses(&path).unwrap_err().to_string();
        assert!(e.contains(":1: expected 11 fields"), "{e}");
    }
}
