//! The map-free relocalisation benchmark's submission (Arnold et al., ECCV 2022): a zip with one
//! `pose_SCENE.txt` per scene at its root, lines `frame_path qw qx qy qz tx ty tz confidence`,
//! the **world-to-camera** rotation and translation, separated by single spaces.
//!
//! The benchmark reads a frame's number from the five characters before a four-character
//! extension (`seq1/frame_00000.jpg`) and ignores, with a warning only, every line it cannot
//! parse; [`check_mapfree`] applies the same rules and fails on each of them instead, so that a
//! submission loses no frame silently. A line whose first field holds `#` is a comment, which
//! the benchmark skips too. In hrapr a frame is named `SCENE/frame_path`.
//!
//! ```
//! use hrapr_geometry::Pose;
//! use hrapr_io::{PoseList, SimilarityList};
//! let mut poses = PoseList::new();
//! poses.push("s00460/seq1/frame_00000.jpg".into(), Pose::identity()).unwrap();
//! let mut s = SimilarityList::new();
//! s.push("s00460/seq1/frame_00000.jpg".into(), 0.97).unwrap();
//! let dir = tempfile::tempdir().unwrap();
//! let zip = dir.path().join("submission.zip");
//! hrapr_io::mapfree::write_mapfree(&zip, &poses, &s, None).unwrap();
//! let check = hrapr_io::mapfree::check_mapfree(&zip).unwrap();
//! assert_eq!(check.frames["s00460"], 1);
//! let (back, confidence) = hrapr_io::mapfree::read_mapfree(&zip).unwrap();
//! assert_eq!(back.len(), 1);
//! assert_eq!(confidence.get("s00460/seq1/frame_00000.jpg"), Some(0.97));
//! ```

use crate::atomic::write_bytes_atomically;
use crate::parse::{fmt_f64, lines, pose_from_world_to_camera, world_to_camera_fields, Fields};
use crate::{FormatError, PoseList, SimilarityList};
use std::collections::{BTreeMap, HashMap};
use std::io::{Read, Write};
use std::path::Path;

/// What [`check_mapfree`] found in a valid submission.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MapFreeCheck {
    /// Frames per scene.
    pub frames: BTreeMap<String, usize>,
}

/// Writes a submission zip: each pose's confidence is its entry in `confidence` (S, say).
///
/// With `scene`, every pose goes to `pose_{scene}.txt` under its own name; without, a name's
/// first path component is its scene and the rest its frame path. Names the benchmark would
/// ignore, a missing, negative or non-finite confidence, or a zip that [`check_mapfree`] would
/// refuse (two frames with one number) are errors naming the image; nothing is written then.
pub fn write_mapfree(
    path: &Path,
    poses: &PoseList,
    confidence: &SimilarityList,
    scene: Option<&str>,
) -> Result<(), FormatError> {
    let mut scenes: BTreeMap<String, String> = BTreeMap::new();
    for e in poses {
        let (scene, frame) = match scene {
            Some(s) => (s, e.name.as_str()),
            None => e.name.split_once('/').ok_or_else(|| {
                FormatError::file(
                    path,
                    format!(
                        "image `{}`: no scene (name it SCENE/frame_path or give a scene)",
                        e.name
                    ),
                )
            })?,
        };
        frame_number(frame)
            .map_err(|m| FormatError::file(path, format!("image `{}`: {m}", e.name)))?;
        if scene.is_empty() || scene.contains(['/', ' ']) {
            return Err(FormatError::file(
                path,
                format!(
                    "image `{}`: scene `{scene}` is not a file-name part",
                    e.name
                ),
            ));
        }
        let c = confidence.get(&e.name).ok_or_else(|| {
            FormatError::file(
                path,
                format!("image `{}` has no confidence (score)", e.name),
            )
        })?;
        if !(c.is_finite() && c >= 0.0) {
            return Err(FormatError::file(
                path,
                format!(
                    "image `{}`: confidence {c} is not a finite non-negative number",
                    e.name
                ),
            ));
        }
        let text = scenes.entry(scene.to_string()).or_default();
        text.push_str(frame);
        for v in world_to_camera_fields(&e.pose) {
            text.push(' ');
            text.push_str(&fmt_f64(v));
        }
        text.push(' ');
        text.push_str(&fmt_f64(c));
        text.push('\n');
    }
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let options = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    let zip_err = |e: zip::result::ZipError| FormatError::file(path, format!("zip: {e}"));
    for (scene, text) in &scenes {
        zip.start_file(format!("pose_{scene}.txt"), options)
            .map_err(zip_err)?;
        zip.write_all(text.as_bytes())
            .map_err(|e| FormatError::file(path, format!("zip: {e}")))?;
    }
    let bytes = zip.finish().map_err(zip_err)?.into_inner();
    // Checked before it is written, so that a refused submission leaves no file.
    check_scene_files(path, scene_files_in(path, std::io::Cursor::new(&bytes))?)?;
    write_bytes_atomically(path, bytes)
}

/// Poses and confidences renamed into the benchmark's `SCENE/frame_NNNNN.jpg`, with the names
/// they had.
#[derive(Debug, Clone, PartialEq)]
pub struct RenamedFrames {
    /// The poses under their new names.
    pub poses: PoseList,
    /// The confidences under the new names.
    pub confidence: SimilarityList,
    /// `(new name, original name)` in the poses' order.
    pub names: Vec<(String, String)>,
}

/// Renames frames so that the benchmark can read their numbers: within each scene (`scene` for
/// every pose, else a name's first folder) the frames are numbered 0, 1, … in name order, so
/// that the same names (a ground truth's, say) always get the same numbers. The benchmark's
/// five digits hold at most 100 000 frames a scene.
pub fn rename_frames(
    path: &Path,
    poses: &PoseList,
    confidence: &SimilarityList,
    scene: Option<&str>,
) -> Result<RenamedFrames, FormatError> {
    let mut by_scene: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for e in poses {
        let s = match scene {
            Some(s) => s,
            None => e.name.split_once('/').map(|(s, _)| s).ok_or_else(|| {
                FormatError::file(
                    path,
                    format!("image `{}`: no scene folder (give a scene)", e.name),
                )
            })?,
        };
        by_scene.entry(s).or_default().push(&e.name);
    }
    let mut new_name: HashMap<&str, String> = HashMap::new();
    for (s, mut names) in by_scene {
        if names.len() > 100_000 {
            return Err(FormatError::file(
                path,
                format!(
                    "scene `{s}` has {} frames: the benchmark's five digits number 100 000",
                    names.len()
                ),
            ));
        }
        names.sort_unstable();
        for (i, n) in names.into_iter().enumerate() {
            let frame = format!("frame_{i:05}.jpg");
            let name = match scene {
                Some(_) => frame,
                None => format!("{s}/{frame}"),
            };
            new_name.insert(n, name);
        }
    }
    let mut out = RenamedFrames {
        poses: PoseList::new(),
        confidence: SimilarityList::new(),
        names: Vec::with_capacity(poses.len()),
    };
    for e in poses {
        let name = new_name[e.name.as_str()].clone();
        // Unique: distinct names of a scene get distinct numbers.
        let _ = out.poses.push(name.clone(), e.pose);
        if let Some(c) = confidence.get(&e.name) {
            let _ = out.confidence.push(name.clone(), c);
        }
        out.names.push((name, e.name.clone()));
    }
    Ok(out)
}

/// Writes the renaming as `new_name original_name` lines under a `#` header.
pub fn write_frame_names(path: &Path, names: &[(String, String)]) -> Result<(), FormatError> {
    if let Some((_, n)) = names.iter().find(|(_, n)| n.contains(char::is_whitespace)) {
        return Err(FormatError::file(
            path,
            format!("image `{n}`: a name with white space cannot be listed"),
        ));
    }
    crate::atomic::write_atomically(path, |w| {
        writeln!(w, "# map-free frame name, original name")?;
        for (new, old) in names {
            writeln!(w, "{new} {old}")?;
        }
        Ok(())
    })
}

/// Reads a submission zip into camera-to-world poses named `SCENE/frame_path` and their
/// confidences. Numbers are checked as in [`check_mapfree`]; names are taken as they are.
pub fn read_mapfree(path: &Path) -> Result<(PoseList, SimilarityList), FormatError> {
    let mut poses = PoseList::new();
    let mut confidence = SimilarityList::new();
    for (scene, text) in scene_files(path)? {
        let member = path.join(format!("pose_{scene}.txt"));
        for f in lines(&text, &member, 0).filter(|f| !is_comment(f)) {
            let (pose, c) = parse_line(&f)?;
            let name = format!("{scene}/{}", f.fields[0]);
            if poses.push(name.clone(), pose).is_err() {
                return Err(f.error(format!("duplicate frame `{}`", f.fields[0])));
            }
            let _ = confidence.push(name, c);
        }
    }
    Ok((poses, confidence))
}

/// Checks a submission zip against the benchmark's rules: scene files at the zip's root, UTF-8,
/// nine single-space-separated fields a line, a frame number where the benchmark reads it (and
/// unique within a scene: the benchmark keys frames by it), finite values, a non-zero
/// quaternion and a non-negative confidence. The first violation is the error, naming the scene
/// file and line.
pub fn check_mapfree(path: &Path) -> Result<MapFreeCheck, FormatError> {
    check_scene_files(path, scene_files(path)?)
}

fn check_scene_files(
    path: &Path,
    files: Vec<(String, String)>,
) -> Result<MapFreeCheck, FormatError> {
    let mut frames = BTreeMap::new();
    for (scene, text) in files {
        let member = path.join(format!("pose_{scene}.txt"));
        let mut seen: HashMap<u32, usize> = HashMap::new();
        let mut count = 0;
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() {
                continue;
            }
            let f = Fields {
                path: &member,
                line: i + 1,
                fields: line.split(' ').collect(),
            };
            if is_comment(&f) {
                continue;
            }
            let n = frame_number(f.fields[0]).map_err(|m| f.error(m))?;
            parse_line(&f)?;
            if let Some(first) = seen.insert(n, i + 1) {
                return Err(f.error(format!(
                    "frame number {n} already on line {first}: the benchmark keeps only one"
                )));
            }
            count += 1;
        }
        frames.insert(scene, count);
    }
    if frames.is_empty() {
        return Err(FormatError::file(
            path,
            "no pose_SCENE.txt at the zip's root",
        ));
    }
    Ok(MapFreeCheck { frames })
}

/// A comment line, as the benchmark's reader skips it: `#` in the first field.
fn is_comment(f: &Fields<'_>) -> bool {
    f.fields[0].contains('#')
}

/// The frame number the benchmark reads: the 5 characters before a 4-character extension.
fn frame_number(frame: &str) -> Result<u32, String> {
    let digits = frame
        .len()
        .checked_sub(9)
        .and_then(|start| frame.get(start..frame.len() - 4));
    match digits {
        Some(d) if d.bytes().all(|b| b.is_ascii_digit()) && !frame.contains([' ', '#']) => {
            Ok(d.parse().expect("five ASCII digits"))
        }
        _ => Err(format!(
            "frame path `{frame}`: the benchmark reads a frame number from the 5 characters \
             before a 4-character extension (`seq1/frame_00000.jpg`) and allows no space or `#` \
             (`hrapr convert --rename-frames` renames any frames so)"
        )),
    }
}

/// `frame_path qw qx qy qz tx ty tz confidence` → pose and confidence.
fn parse_line(f: &Fields<'_>) -> Result<(hrapr_geometry::Pose, f64), FormatError> {
    f.expect(
        &[
            "frame_path",
            "qw",
            "qx",
            "qy",
            "qz",
            "tx",
            "ty",
            "tz",
            "confidence",
        ],
        false,
    )?;
    let pose = pose_from_world_to_camera(f, 1)?;
    let c = f.number(8, "confidence")?;
    if c < 0.0 {
        return Err(f.error(format!("field `confidence` is negative: {c}")));
    }
    Ok((pose, c))
}

/// The zip's `pose_SCENE.txt` members as (scene, UTF-8 text); a scene file below the root is
/// an error (the benchmark would not find it).
fn scene_files(path: &Path) -> Result<Vec<(String, String)>, FormatError> {
    let file = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
    scene_files_in(path, file)
}

/// [`scene_files`] of a zip held in `reader`; errors name `path`.
fn scene_files_in(
    path: &Path,
    reader: impl Read + std::io::Seek,
) -> Result<Vec<(String, String)>, FormatError> {
    let mut zip = zip::ZipArchive::new(reader)
        .map_err(|e| FormatError::file(path, format!("not a zip archive: {e}")))?;
    let mut out = Vec::new();
    for i in 0..zip.len() {
        let mut member = zip
            .by_index(i)
            .map_err(|e| FormatError::file(path, format!("zip member {i}: {e}")))?;
        let name = member
            .name()
            .map_err(|e| FormatError::file(path, format!("zip member {i}: {e}")))?
            .to_string();
        let base = name.rsplit('/').next().unwrap_or(&name);
        let Some(scene) = base
            .strip_prefix("pose_")
            .and_then(|s| s.strip_suffix(".txt"))
        else {
            continue;
        };
        if base != name {
            return Err(FormatError::file(
                path,
                format!("`{name}`: scene files must be at the zip's root"),
            ));
        }
        let mut bytes = Vec::new();
        member
            .read_to_end(&mut bytes)
            .map_err(|e| FormatError::file(path, format!("`{name}`: {e}")))?;
        let text = String::from_utf8(bytes)
            .map_err(|_| FormatError::file(path, format!("`{name}` is not UTF-8")))?;
        out.push((scene.to_string(), text));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrapr_geometry::Pose;
    use nalgebra::{Point3, UnitQuaternion};

    fn sample() -> (PoseList, SimilarityList) {
        let mut poses = PoseList::new();
        let mut s = SimilarityList::new();
        for (k, scene) in ["s00460", "s00461"].iter().enumerate() {
            for i in 0..3 {
                let name = format!("{scene}/seq1/frame_{:05}.jpg", 5 * i);
                let p = Pose::new(
                    Point3::new(k as f64, -0.5 * i as f64, 1.5),
                    UnitQuaternion::from_euler_angles(0.1 * i as f64, -0.3, 0.7 * k as f64),
                );
                poses.push(name.clone(), p).unwrap();
                s.push(name, 0.9 + 0.01 * i as f64).unwrap();
            }
        }
        (poses, s)
    }

    fn zip_of(members: &[(&str, &str)]) -> tempfile::TempPath {
        let file = tempfile::NamedTempFile::new().unwrap();
        let mut zip = zip::ZipWriter::new(file.reopen().unwrap());
        for (name, text) in members {
            zip.start_file(*name, zip::write::SimpleFileOptions::default())
                .unwrap();
            zip.write_all(text.as_bytes()).unwrap();
        }
        zip.finish().unwrap();
        file.into_temp_path()
    }

    #[test]
    fn round_trip_and_confidence_is_the_score() {
        let (poses, s) = sample();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub.zip");
        write_mapfree(&path, &poses, &s, None).unwrap();
        let check = check_mapfree(&path).unwrap();
        assert_eq!(check.frames.len(), 2);
        assert_eq!(check.frames["s00461"], 3);
        let (back, c) = read_mapfree(&path).unwrap();
        assert_eq!(back.len(), poses.len());
        for e in &poses {
            let b = back.get(&e.name).unwrap();
            assert!((b.centre - e.pose.centre).norm() < 1e-12);
            assert!(b.rotation.angle_to(&e.pose.rotation) < 1e-9);
            assert_eq!(c.get(&e.name), s.get(&e.name));
        }
    }

    #[test]
    fn one_scene_for_all() {
        let mut poses = PoseList::new();
        poses
            .push("seq1/frame_00010.jpg".into(), Pose::identity())
            .unwrap();
        let mut s = SimilarityList::new();
        s.push("seq1/frame_00010.jpg".into(), 0.0).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub.zip");
        write_mapfree(&path, &poses, &s, Some("s00001")).unwrap();
        let (back, _) = read_mapfree(&path).unwrap();
        assert!(back.get("s00001/seq1/frame_00010.jpg").is_some());
    }

    #[test]
    fn writer_refuses_what_the_benchmark_would_drop() {
        let (poses, mut s) = sample();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub.zip");
        let mut bad = PoseList::new();
        bad.push("s1/seq-01/frame-000000.color.png".into(), Pose::identity())
            .unwrap();
        let mut bs = SimilarityList::new();
        bs.push("s1/seq-01/frame-000000.color.png".into(), 1.0)
            .unwrap();
        let e = write_mapfree(&path, &bad, &bs, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("frame number"), "{e}");
        let mut neg = SimilarityList::new();
        for (n, v) in s.entries() {
            neg.push(n.clone(), -v).unwrap();
        }
        let e = write_mapfree(&path, &poses, &neg, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("non-negative"), "{e}");
        s = SimilarityList::new();
        let e = write_mapfree(&path, &poses, &s, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no confidence"), "{e}");
        assert!(!path.exists());
    }

    #[test]
    fn a_refused_write_leaves_no_file() {
        // Two frames of one scene with one number: the benchmark would keep only one.
        let mut poses = PoseList::new();
        let mut s = SimilarityList::new();
        for n in ["s1/seq1/frame_00007.jpg", "s1/seq2/frame_00007.jpg"] {
            poses.push(n.into(), Pose::identity()).unwrap();
            s.push(n.into(), 0.5).unwrap();
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub.zip");
        let e = write_mapfree(&path, &poses, &s, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("already on line 1"), "{e}");
        assert!(!path.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn comment_lines_are_skipped_as_the_benchmark_skips_them() {
        let text = "# frame qw qx qy qz tx ty tz confidence\n\
                    #seq1/frame_00001.jpg 1 0 0 0 0 0 0 1\n\
                    seq1/frame_00000.jpg 1 0 0 0 0 0 0 0.5\n";
        let zip = zip_of(&[("pose_s1.txt", text)]);
        assert_eq!(check_mapfree(&zip).unwrap().frames["s1"], 1);
        let (poses, _) = read_mapfree(&zip).unwrap();
        assert_eq!(poses.len(), 1);
        assert!(poses.get("s1/seq1/frame_00000.jpg").is_some());
    }

    #[test]
    fn renamed_frames_are_numbered_in_name_order_per_scene() {
        let mut poses = PoseList::new();
        let mut s = SimilarityList::new();
        let names = [
            "chess/seq-02/frame-000010.color.png",
            "chess/seq-01/frame-000000.color.png",
            "fire/seq-03/frame-000005.color.png",
        ];
        for (i, n) in names.iter().enumerate() {
            let p = Pose::from_centre_wxyz([i as f64, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]).unwrap();
            poses.push(n.to_string(), p).unwrap();
            s.push(n.to_string(), i as f64).unwrap();
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub.zip");
        let r = rename_frames(&path, &poses, &s, None).unwrap();
        let new: Vec<&str> = r.names.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            new,
            [
                "chess/frame_00001.jpg",
                "chess/frame_00000.jpg",
                "fire/frame_00000.jpg"
            ]
        );
        assert_eq!(r.poses.get("chess/frame_00001.jpg"), poses.get(names[0]));
        assert_eq!(r.confidence.get("fire/frame_00000.jpg"), Some(2.0));
        write_mapfree(&path, &r.poses, &r.confidence, None).unwrap();
        assert_eq!(check_mapfree(&path).unwrap().frames["chess"], 2);
        let one = rename_frames(&path, &poses, &s, Some("all")).unwrap();
        assert_eq!(one.names[2].0, "frame_00002.jpg");
        let map = dir.path().join("frames.txt");
        write_frame_names(&map, &r.names).unwrap();
        let text = std::fs::read_to_string(&map).unwrap();
        assert!(text.contains("\nchess/frame_00001.jpg chess/seq-02/frame-000010.color.png\n"));
    }

    #[test]
    fn checker_names_each_rule() {
        let ok = "seq1/frame_00000.jpg 1 0 0 0 0 0 0 0.5\n";
        assert!(check_mapfree(&zip_of(&[("pose_s1.txt", ok)])).is_ok());
        let cases = [
            (("sub/pose_s1.txt", ok), "zip's root"),
            (
                ("pose_s1.txt", "seq1/frame_00000.jpg 1 0 0 0 0 0 0 -0.5\n"),
                "negative",
            ),
            (
                ("pose_s1.txt", "seq1/frame_00000.jpg 1 0 0 0 nan 0 0 0.5\n"),
                "not finite",
            ),
            (
                ("pose_s1.txt", "seq1/frame_00000.jpg 0 0 0 0 0 0 0 0.5\n"),
                "zero norm",
            ),
            (
                ("pose_s1.txt", "seq1/frame_00000.jpg 1 0 0 0 0 0 0\n"),
                "expected 9",
            ),
            (
                ("pose_s1.txt", "seq1/frame_00000.jpg 1 0 0 0  0 0 0 1\n"),
                "expected 9",
            ),
            (
                ("pose_s1.txt", "seq1/frame.jpg 1 0 0 0 0 0 0 1\n"),
                "frame number",
            ),
            (
                (
                    "pose_s1.txt",
                    &format!("{ok}seq0/frame_00000.jpg 1 0 0 0 0 0 0 1\n"),
                ),
                "already on line 1",
            ),
            (("other.txt", ok), "no pose_SCENE.txt"),
        ];
        for ((name, text), want) in cases {
            let e = check_mapfree(&zip_of(&[(name, text)]))
                .unwrap_err()
                .to_string();
            assert!(e.contains(want), "{name}: {e} (wanted {want})");
        }
        let e = check_mapfree(Path::new("Cargo.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a zip"), "{e}");
    }
}
