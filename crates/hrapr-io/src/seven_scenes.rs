//! Microsoft 7Scenes: `seq-XX/frame-XXXXXX.pose.txt` (a 4×4 camera-to-world matrix, four rows
//! of four numbers) and the split files `TrainSplit.txt`/`TestSplit.txt` (lines `sequenceN`).
//!
//! Frames are named as HR-APR's pose files name them: `seq-XX/frame-XXXXXX.color.png`.

use crate::atomic::write_atomically;
use crate::dataset::DepthMap;
use crate::parse::{fmt_f64, lines, read_text};
use crate::{FormatError, PoseList};
use hrapr_geometry::{Intrinsics, Pose};
use nalgebra::Matrix4;
use std::io::Write;
use std::path::{Path, PathBuf};

/// A 7Scenes split.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    /// `TrainSplit.txt`.
    Train,
    /// `TestSplit.txt`.
    Test,
}

impl Split {
    /// The split file's name.
    pub fn file_name(self) -> &'static str {
        match self {
            Split::Train => "TrainSplit.txt",
            Split::Test => "TestSplit.txt",
        }
    }
}

/// Parses a 4×4 camera-to-world pose file.
pub fn parse_frame_pose(text: &str, path: &Path) -> Result<Pose, FormatError> {
    let rows: Vec<_> = lines(text, path, 0).collect();
    if rows.len() != 4 {
        return Err(FormatError::file(
            path,
            format!(
                "expected a 4×4 matrix (4 rows), found {} non-empty rows",
                rows.len()
            ),
        ));
    }
    let mut m = Matrix4::zeros();
    for (r, f) in rows.iter().enumerate() {
        let names = [0, 1, 2, 3].map(|c| format!("m{r}{c}"));
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        f.expect(&names, false)?;
        for c in 0..4 {
            m[(r, c)] = f.number(c, names[c])?;
        }
    }
    Pose::from_camera_to_world_matrix(&m).map_err(|e| FormatError::file(path, e.to_string()))
}

/// Reads a 4×4 camera-to-world pose file.
pub fn read_frame_pose(path: &Path) -> Result<Pose, FormatError> {
    parse_frame_pose(&read_text(path)?, path)
}

/// Writes a 4×4 camera-to-world pose file (tab-separated, as 7Scenes' files are).
pub fn write_frame_pose(path: &Path, pose: &Pose) -> Result<(), FormatError> {
    let m = pose.to_camera_to_world_matrix();
    write_atomically(path, |w: &mut dyn Write| {
        for r in 0..4 {
            let row: Vec<String> = (0..4).map(|c| fmt_f64(m[(r, c)])).collect();
            writeln!(w, "{}", row.join("\t"))?;
        }
        Ok(())
    })
}

/// Parses a split file into sequence numbers (`sequence1` → 1).
pub fn parse_split_file(text: &str, path: &Path) -> Result<Vec<u32>, FormatError> {
    let mut seqs = Vec::new();
    for f in lines(text, path, 0) {
        f.expect(&["sequenceN"], false)?;
        let n = f.fields[0]
            .strip_prefix("sequence")
            .and_then(|n| n.parse::<u32>().ok())
            .ok_or_else(|| f.error(format!("expected `sequenceN`, found `{}`", f.fields[0])))?;
        if seqs.contains(&n) {
            return Err(f.error(format!("sequence {n} is listed twice")));
        }
        seqs.push(n);
    }
    if seqs.is_empty() {
        return Err(FormatError::file(path, "split file lists no sequence"));
    }
    Ok(seqs)
}

/// Writes a split file.
pub fn write_split_file(path: &Path, seqs: &[u32]) -> Result<(), FormatError> {
    write_atomically(path, |w: &mut dyn Write| {
        for s in seqs {
            writeln!(w, "sequence{s}")?;
        }
        Ok(())
    })
}

/// The folder of sequence `seq`: `seq-01`.
pub fn sequence_dir(seq: u32) -> String {
    format!("seq-{seq:02}")
}

/// A frame's image name relative to the scene: `seq-01/frame-000000.color.png`.
pub fn frame_name(seq: u32, frame: u32) -> String {
    format!("{}/frame-{frame:06}.color.png", sequence_dir(seq))
}

/// The colour camera's focal length in pixels at 640×480 (the depth camera's is 585).
pub const COLOUR_FOCAL_640: f64 = 525.0;

/// The Kinect's colour camera relative to its depth camera: the rig-to-sensor transform
/// (`qw qx qy qz`, `tx ty tz` in metres) that kapture's 7-Scenes conversion ships in
/// `rigs.txt`, the depth camera being the rig.
const COLOUR_FROM_DEPTH: ([f64; 4], [f64; 3]) = (
    [
        -0.9999829690719851,
        -0.004080640735846227,
        0.00394659107519435,
        0.0013543840101732576,
    ],
    [
        -0.025558943178152542,
        0.00010109636268061706,
        0.002031832172948704,
    ],
);

/// The depth camera's focal length in pixels at 640×480.
pub const DEPTH_FOCAL_640: f64 = 585.0;

/// The rig transform `x_colour = T · x_depth`.
pub fn depth_to_colour() -> nalgebra::Isometry3<f64> {
    use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
    let ([w, x, y, z], t) = COLOUR_FROM_DEPTH;
    Isometry3::from_parts(
        Translation3::from(Vector3::from(t)),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    )
}

/// The raw depth camera of a `width × height` depth image (f 585 at 640×480, centred).
pub fn depth_camera(width: u32, height: u32) -> Intrinsics {
    let f = DEPTH_FOCAL_640 * width as f64 / 640.0;
    Intrinsics::from_size_and_params(
        width,
        height,
        [f, f, width as f64 / 2.0, height as f64 / 2.0],
    )
}

/// Raw 7Scenes depth registered into the colour camera `colour`: each valid depth pixel
/// back-projected through the depth camera, moved by the rig's depth-to-colour transform,
/// projected into the colour image and written to the pixel it lands in, the nearest surface
/// kept where several land (a z-buffer). Pixels nothing lands in stay 0 (invalid).
pub fn register_depth(raw: &DepthMap, colour: &Intrinsics) -> DepthMap {
    let k = depth_camera(raw.width, raw.height);
    let t = depth_to_colour();
    let (w, h) = (colour.width as usize, colour.height as usize);
    let mut metres = vec![f32::INFINITY; w * h];
    for (i, &z) in raw.metres.iter().enumerate() {
        if z <= 0.0 {
            continue;
        }
        let (u, v) = (
            (i % raw.width as usize) as f64 + 0.5,
            (i / raw.width as usize) as f64 + 0.5,
        );
        let p = t * nalgebra::Point3::from(k.ray(u, v) * z as f64);
        let Some((x, y)) = colour.project(&p) else {
            continue;
        };
        if x < 0.0 || y < 0.0 || x >= w as f64 || y >= h as f64 {
            continue;
        }
        let j = y as usize * w + x as usize;
        metres[j] = metres[j].min(p.z as f32);
    }
    for m in &mut metres {
        if !m.is_finite() {
            *m = 0.0;
        }
    }
    DepthMap {
        width: colour.width,
        height: colour.height,
        metres,
    }
}

/// The raw depth image beside a 7Scenes colour image (`frame-000000.color.png` →
/// `frame-000000.depth.png`), when the folder has it.
pub fn raw_depth_beside(colour: &Path) -> Option<PathBuf> {
    let name = colour.file_name()?.to_str()?;
    let (stem, _) = name.split_once(".color.")?;
    Some(colour.with_file_name(format!("{stem}.depth.png"))).filter(|p| p.is_file())
}

/// The colour camera's pose from a 7Scenes `.pose.txt` pose (the depth camera's):
/// world-to-colour = depth-to-colour ∘ world-to-depth.
pub fn colour_camera_pose(depth_pose: &Pose) -> Pose {
    use nalgebra::{Isometry3, Translation3};
    let depth_to_colour = depth_to_colour();
    let (r, t) = depth_pose.to_world_to_camera();
    let world_to_colour = depth_to_colour * Isometry3::from_parts(Translation3::from(t), r);
    Pose::from_world_to_camera(world_to_colour.rotation, world_to_colour.translation.vector)
}

/// One frame of a 7Scenes scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Sequence number.
    pub seq: u32,
    /// Frame number within the sequence.
    pub frame: u32,
    /// Name as in HR-APR's files (`seq-01/frame-000000.color.png`).
    pub name: String,
    /// Path of the colour image.
    pub color: PathBuf,
    /// Path of the depth image (`.depth.png`, uint16 millimetres).
    pub depth: PathBuf,
    /// Camera-to-world pose.
    pub pose: Pose,
}

/// The frames of a split, in sequence then frame order, with their poses.
pub fn read_split_frames(scene_dir: &Path, split: Split) -> Result<Vec<Frame>, FormatError> {
    let split_path = scene_dir.join(split.file_name());
    let seqs = parse_split_file(&read_text(&split_path)?, &split_path)?;
    let mut frames = Vec::new();
    for seq in seqs {
        let dir = scene_dir.join(sequence_dir(seq));
        let listing = std::fs::read_dir(&dir).map_err(|e| FormatError::io(&dir, e))?;
        let mut numbers = Vec::new();
        for entry in listing {
            let entry = entry.map_err(|e| FormatError::io(&dir, e))?;
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if let Some(n) = name
                .strip_prefix("frame-")
                .and_then(|r| r.strip_suffix(".pose.txt"))
            {
                let n = n.parse::<u32>().map_err(|_| {
                    FormatError::file(&entry.path(), "frame number is not an integer")
                })?;
                numbers.push(n);
            }
        }
        if numbers.is_empty() {
            return Err(FormatError::file(
                &dir,
                "sequence folder holds no frame-XXXXXX.pose.txt",
            ));
        }
        numbers.sort_unstable();
        for n in numbers {
            let stem = dir.join(format!("frame-{n:06}"));
            let pose = read_frame_pose(&stem.with_extension("pose.txt"))?;
            // The dataset ships PNGs; re-encoded copies (kapture's samples) are JPEGs.
            let png = stem.with_extension("color.png");
            let jpg = stem.with_extension("color.jpg");
            frames.push(Frame {
                seq,
                frame: n,
                name: frame_name(seq, n),
                color: if !png.exists() && jpg.exists() {
                    jpg
                } else {
                    png
                },
                depth: stem.with_extension("depth.png"),
                pose,
            });
        }
    }
    Ok(frames)
}

/// The poses of a split as a [`PoseList`] named as HR-APR names them.
pub fn read_split_poses(scene_dir: &Path, split: Split) -> Result<PoseList, FormatError> {
    let frames = read_split_frames(scene_dir, split)?;
    let mut list = PoseList::new();
    for f in frames {
        // Names are unique by construction (sequence numbers are checked, frames listed once).
        let _ = list.push(f.name, f.pose);
    }
    Ok(list)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, UnitQuaternion};

    #[test]
    fn real_pose_file_parses() {
        // A pose file as 7Scenes ships it: tabs, trailing spaces, 7 significant digits.
        let text = "9.9935108e-001\t-1.3752260e-002\t-3.3352729e-002\t8.3219267e-003\t\n\
                    1.1913321e-002\t9.9858475e-001\t-5.1879678e-002\t-2.1472052e-002\t\n\
                    3.4019258e-002\t5.1455598e-002\t9.9808115e-001\t1.6035315e-002\t\n\
                    0.0000000e+000\t0.0000000e+000\t0.0000000e+000\t1.0000000e+000\t\n";
        let p = parse_frame_pose(text, Path::new("frame-000000.pose.txt")).unwrap();
        assert!((p.centre - Point3::new(8.3219267e-3, -2.1472052e-2, 1.6035315e-2)).norm() < 1e-12);
    }

    #[test]
    fn bad_pose_files() {
        let e = |t: &str| {
            parse_frame_pose(t, Path::new("f.pose.txt"))
                .unwrap_err()
                .to_string()
        };
        assert_eq!(
            e("1 0 0 0\n0 1 0 0\n0 0 1 0\n"),
            "f.pose.txt: expected a 4×4 matrix (4 rows), found 3 non-empty rows"
        );
        assert_eq!(
            e("1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n"),
            "f.pose.txt:2: expected 4 fields `m10 m11 m12 m13`, found 3"
        );
        assert_eq!(
            e("1 0 0 0\n0 1 0 0\n0 0 x 0\n0 0 0 1\n"),
            "f.pose.txt:3: field `m22` is not a number: `x`"
        );
        assert!(e("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n").contains("not rigid"));
    }

    #[test]
    fn scene_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let mut expected = Vec::new();
        for seq in [1u32, 2] {
            for f in 0..3u32 {
                let p = Pose::new(
                    Point3::new(seq as f64, f as f64 * 0.1, -0.5),
                    UnitQuaternion::from_euler_angles(0.1 * f as f64, 0.2, -0.3 * seq as f64),
                );
                let stem = dir
                    .path()
                    .join(sequence_dir(seq))
                    .join(format!("frame-{f:06}"));
                write_frame_pose(&stem.with_extension("pose.txt"), &p).unwrap();
                if seq == 2 {
                    expected.push((frame_name(seq, f), p));
                }
            }
        }
        write_split_file(&dir.path().join("TestSplit.txt"), &[2]).unwrap();
        let got = read_split_poses(dir.path(), Split::Test).unwrap();
        assert_eq!(got.len(), 3);
        for ((n, p), e) in expected.iter().zip(got.iter()) {
            assert_eq!(n, &e.name);
            assert!((p.centre - e.pose.centre).norm() < 1e-12);
            assert!(p.rotation.angle_to(&e.pose.rotation) < 1e-9);
        }
        // Missing split file: a clear I/O error naming it.
        let err = read_split_poses(dir.path(), Split::Train)
            .unwrap_err()
            .to_string();
        assert!(err.contains("TrainSplit.txt"), "{err}");
    }

    #[test]
    fn split_file_errors() {
        let e = |t: &str| {
            parse_split_file(t, Path::new("TrainSplit.txt"))
                .unwrap_err()
                .to_string()
        };
        assert_eq!(
            e("sequence1\nseq2\n"),
            "TrainSplit.txt:2: expected `sequenceN`, found `seq2`"
        );
        assert_eq!(
            e("sequence1\nsequence1\n"),
            "TrainSplit.txt:2: sequence 1 is listed twice"
        );
        assert_eq!(e("\n"), "TrainSplit.txt: split file lists no sequence");
        assert_eq!(
            parse_split_file("sequence1\nsequence3\n", Path::new("t")).unwrap(),
            vec![1, 3]
        );
    }
}
