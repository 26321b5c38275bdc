//! The map-free relocalisation benchmark's submission (Arnold et al., ECCV 2022): a zip with one
//! `pose_SCENE.txt` per scene at its root, lines `frame_path qw qx qy qz tx ty tz confidence`,
//! the **world-to-camera** rotation and translation, separated by single spaces.
//!
//! The benchmark reads a frame's number from the five characters before a four-character
//! extension (`seq1/frame_00000.jpg`) and ignores, with a warning only, every line it cannot
//! parse; [`check_mapfree`] applies the same rules and fails on each of them instead, so that a
//! submission loses no frame silently. In hrapr a frame is named `SCENE/frame_path`.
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
/// ignore, a missing, negative or non-finite confidence are errors naming the image; nothing is
/// written then.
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
    write_bytes_atomically(path, bytes)
}

/// Reads a submission zip into camera-to-world poses named `SCENE/frame_path` and their
/// confidences. Numbers are checked as in [`check_mapfree`]; names are taken as they are.
pub fn read_mapfree(path: &Path) -> Result<(PoseList, SimilarityList), FormatError> {
    let mut poses = PoseList::new();
    let mut confidence = SimilarityList::new();
    for (scene, text) in scene_files(path)? {
        let member = path.join(format!("pose_{scene}.txt"));
        for f in lines(&text, &member, 0) {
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
    let mut frames = BTreeMap::new();
    for (scene, text) in scene_files(path)? {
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
             before a 4-character extension (`seq1/frame_00000.jpg`) and allows no space or `#`"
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
    let mut zip = zip::ZipArchive::new(file)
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
