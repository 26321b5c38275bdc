//! COLMAP sparse models, text (`cameras.txt`, `images.txt`, `points3D.txt`) and binary
//! (`cameras.bin`, `images.bin`, `points3D.bin`): each registered image's camera and
//! world-to-camera pose, and the 3D points with the images that saw them (what bounds the
//! scene when there is no depth). A model without a points file has no points.
//!
//! `images.txt` holds two lines per image, `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME` and
//! its 2D points (possibly an empty line); `points3D.txt` one line per point,
//! `POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)…`; `#` lines are comments.

use crate::camera_model::{camera_from_model, model_of, MODEL_IDS};
use crate::parse::{fmt_f64, pose_from_world_to_camera, read_text, world_to_camera_fields, Fields};
use crate::FormatError;
use hrapr_geometry::{Camera, Pose};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// One registered image of a model.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapImage {
    /// The image's name (its path under the image folder).
    pub name: String,
    /// The camera's id in [`ColmapModel::cameras`].
    pub camera_id: u32,
    /// Camera-to-world pose.
    pub pose: Pose,
    /// The image's id, as the points' tracks name it.
    pub id: u32,
}

/// One triangulated point of a model.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapPoint {
    /// World position.
    pub position: [f64; 3],
    /// The ids of the images that saw it, each once, ascending.
    pub images: Vec<u32>,
}

/// A sparse model's cameras and images.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapModel {
    /// Cameras by id.
    pub cameras: BTreeMap<u32, Camera>,
    /// Registered images in the file's order.
    pub images: Vec<ColmapImage>,
    /// The triangulated points (empty without `points3D.txt` / `points3D.bin`).
    pub points: Vec<ColmapPoint>,
}

impl ColmapModel {
    /// The camera of an image (its id is checked when the model is read).
    pub fn camera_of(&self, image: &ColmapImage) -> Camera {
        self.cameras[&image.camera_id]
    }
}

/// The folder of a dataset's sparse model: the first of `sparse/0`, `sparse`,
/// `colmap/sparse/0`, `colmap/sparse` and the folder itself that holds `cameras.txt` or
/// `cameras.bin`.
pub fn find_model(root: &Path) -> Option<PathBuf> {
    [
        "sparse/0",
        "sparse",
        "colmap/sparse/0",
        "colmap/sparse",
        ".",
    ]
    .iter()
    .map(|d| root.join(d))
    .find(|d| d.join("cameras.txt").is_file() || d.join("cameras.bin").is_file())
}

/// Reads a model folder, text when `cameras.txt` is there, else binary.
pub fn read_model(dir: &Path) -> Result<ColmapModel, FormatError> {
    let (cameras, images, points) = if dir.join("cameras.txt").is_file() {
        let cameras = parse_cameras_txt(&dir.join("cameras.txt"))?;
        let points = dir.join("points3D.txt");
        let points = match points.is_file() {
            true => parse_points_txt(&points)?,
            false => Vec::new(),
        };
        (cameras, parse_images_txt(&dir.join("images.txt"))?, points)
    } else {
        let cameras = read_cameras_bin(&dir.join("cameras.bin"))?;
        let points = dir.join("points3D.bin");
        let points = match points.is_file() {
            true => read_points_bin(&points)?,
            false => Vec::new(),
        };
        (cameras, read_images_bin(&dir.join("images.bin"))?, points)
    };
    let model = ColmapModel {
        cameras,
        images,
        points,
    };
    check_cameras(&model, dir)?;
    Ok(model)
}

fn comment_free(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim_start().starts_with('#'))
        .map(|(i, l)| (i + 1, l))
}

fn parse_cameras_txt(path: &Path) -> Result<BTreeMap<u32, Camera>, FormatError> {
    let text = read_text(path)?;
    let mut cameras = BTreeMap::new();
    for (line, l) in comment_free(&text) {
        let fields: Vec<&str> = l.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        let f = Fields { path, line, fields };
        f.expect(&["CAMERA_ID", "MODEL", "WIDTH", "HEIGHT", "PARAMS"], true)?;
        let id = integer(&f, 0, "CAMERA_ID")?;
        let (w, h) = (integer(&f, 2, "WIDTH")?, integer(&f, 3, "HEIGHT")?);
        let params = (4..f.fields.len())
            .map(|i| f.number(i, "PARAMS"))
            .collect::<Result<Vec<_>, _>>()?;
        let camera = camera_from_model(f.fields[1], w, h, &params).map_err(|m| f.error(m))?;
        if cameras.insert(id, camera).is_some() {
            return Err(f.error(format!("camera {id} is defined twice")));
        }
    }
    Ok(cameras)
}

fn integer(f: &Fields<'_>, i: usize, name: &str) -> Result<u32, FormatError> {
    f.fields[i].parse().map_err(|_| {
        f.error(format!(
            "field `{name}` is not a non-negative integer: `{}`",
            f.fields[i]
        ))
    })
}

fn parse_images_txt(path: &Path) -> Result<Vec<ColmapImage>, FormatError> {
    let text = read_text(path)?;
    let mut images = Vec::new();
    // Image lines and point lines alternate; a point line may be empty, so lines are paired
    // as they come, not by content.
    let mut rows = comment_free(&text).peekable();
    while let Some((line, l)) = rows.next() {
        let fields: Vec<&str> = l.split_whitespace().collect();
        if fields.is_empty() && rows.peek().is_none() {
            break;
        }
        let f = Fields { path, line, fields };
        f.expect(
            &[
                "IMAGE_ID",
                "QW",
                "QX",
                "QY",
                "QZ",
                "TX",
                "TY",
                "TZ",
                "CAMERA_ID",
                "NAME",
            ],
            true,
        )?;
        let id = integer(&f, 0, "IMAGE_ID")?;
        let pose = pose_from_world_to_camera(&f, 1)?;
        let camera_id = integer(&f, 8, "CAMERA_ID")?;
        // A name may hold spaces: everything after CAMERA_ID.
        let name = l.split_whitespace().skip(9).collect::<Vec<_>>().join(" ");
        images.push(ColmapImage {
            name,
            camera_id,
            pose,
            id,
        });
        rows.next(); // its POINTS2D line
    }
    Ok(images)
}

/// A little-endian reader over a binary file that names the file and byte offset on error.
struct Bytes<'a> {
    path: &'a Path,
    data: &'a [u8],
    at: usize,
}

impl Bytes<'_> {
    fn take(&mut self, n: usize, what: &str) -> Result<&[u8], FormatError> {
        let end = self.at.checked_add(n).filter(|e| *e <= self.data.len());
        let Some(end) = end else {
            return Err(FormatError::file(
                self.path,
                format!("truncated at byte {}: {what} needs {n} bytes", self.at),
            ));
        };
        let s = &self.data[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn u64(&mut self, what: &str) -> Result<u64, FormatError> {
        Ok(u64::from_le_bytes(self.take(8, what)?.try_into().unwrap()))
    }
    fn i32(&mut self, what: &str) -> Result<i32, FormatError> {
        Ok(i32::from_le_bytes(self.take(4, what)?.try_into().unwrap()))
    }
    fn f64(&mut self, what: &str) -> Result<f64, FormatError> {
        let v = f64::from_le_bytes(self.take(8, what)?.try_into().unwrap());
        if !v.is_finite() {
            return Err(self.error(format!("{what} is not finite: {v}")));
        }
        Ok(v)
    }
    fn error(&self, message: String) -> FormatError {
        FormatError::file(self.path, format!("at byte {}: {message}", self.at))
    }
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, FormatError> {
    std::fs::read(path).map_err(|e| FormatError::io(path, e))
}

fn read_cameras_bin(path: &Path) -> Result<BTreeMap<u32, Camera>, FormatError> {
    let data = read_bytes(path)?;
    let mut b = Bytes {
        path,
        data: &data,
        at: 0,
    };
    let n = b.u64("the camera count")?;
    let mut cameras = BTreeMap::new();
    for _ in 0..n {
        let id = b.i32("camera_id")?;
        let model = b.i32("model_id")?;
        let name = usize::try_from(model)
            .ok()
            .and_then(|m| MODEL_IDS.get(m))
            .ok_or_else(|| b.error(format!("camera {id}: unknown model id {model}")))?;
        let (w, h) = (b.u64("width")?, b.u64("height")?);
        let count = crate::camera_model::parameter_count(name)
            .map_err(|m| b.error(format!("camera {id}: {m}")))?;
        let params = (0..count)
            .map(|_| b.f64("a camera parameter"))
            .collect::<Result<Vec<_>, _>>()?;
        let size = |v: u64| u32::try_from(v).map_err(|_| b.error(format!("image size {v}")));
        let camera = camera_from_model(name, size(w)?, size(h)?, &params)
            .map_err(|m| b.error(format!("camera {id}: {m}")))?;
        if cameras.insert(id as u32, camera).is_some() {
            return Err(b.error(format!("camera {id} is defined twice")));
        }
    }
    Ok(cameras)
}

fn read_images_bin(path: &Path) -> Result<Vec<ColmapImage>, FormatError> {
    let data = read_bytes(path)?;
    let mut b = Bytes {
        path,
        data: &data,
        at: 0,
    };
    let n = b.u64("the image count")?;
    let mut images = Vec::new();
    for _ in 0..n {
        let id = b.i32("image_id")? as u32;
        let mut q = [0.0; 4];
        for v in &mut q {
            *v = b.f64("qvec")?;
        }
        let mut t = [0.0; 3];
        for v in &mut t {
            *v = b.f64("tvec")?;
        }
        let camera_id = b.i32("camera_id")? as u32;
        let rest = &b.data[b.at..];
        let len = rest
            .iter()
            .position(|c| *c == 0)
            .ok_or_else(|| b.error("an image name has no terminating NUL".into()))?;
        let name = std::str::from_utf8(&rest[..len])
            .map_err(|_| b.error("an image name is not UTF-8".into()))?
            .to_string();
        b.at += len + 1;
        let points = b.u64("the 2D point count")?;
        let skip = usize::try_from(points)
            .ok()
            .and_then(|p| p.checked_mul(24))
            .ok_or_else(|| b.error(format!("image `{name}`: {points} 2D points")))?;
        b.take(skip, "the 2D points")?;
        let qn = nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]);
        if qn.norm() < 1e-12 {
            return Err(b.error(format!("image `{name}`: quaternion has zero norm")));
        }
        let pose = Pose::from_world_to_camera(
            nalgebra::UnitQuaternion::from_quaternion(qn),
            nalgebra::Vector3::from(t),
        );
        images.push(ColmapImage {
            name,
            camera_id,
            pose,
            id,
        });
    }
    Ok(images)
}

fn parse_points_txt(path: &Path) -> Result<Vec<ColmapPoint>, FormatError> {
    let text = read_text(path)?;
    let mut points = Vec::new();
    for (line, l) in comment_free(&text) {
        let fields: Vec<&str> = l.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        let f = Fields { path, line, fields };
        f.expect(&["POINT3D_ID", "X", "Y", "Z", "R", "G", "B", "ERROR"], true)?;
        let position = f.numbers(1, ["X", "Y", "Z"])?;
        let track = &f.fields[8..];
        if !track.len().is_multiple_of(2) {
            return Err(
                f.error("the track has an odd number of fields (IMAGE_ID POINT2D_IDX pairs)")
            );
        }
        let mut images = (0..track.len() / 2)
            .map(|k| integer(&f, 8 + 2 * k, "IMAGE_ID"))
            .collect::<Result<Vec<_>, _>>()?;
        images.sort_unstable();
        images.dedup();
        points.push(ColmapPoint { position, images });
    }
    Ok(points)
}

fn read_points_bin(path: &Path) -> Result<Vec<ColmapPoint>, FormatError> {
    let data = read_bytes(path)?;
    let mut b = Bytes {
        path,
        data: &data,
        at: 0,
    };
    let n = b.u64("the point count")?;
    let mut points = Vec::new();
    for _ in 0..n {
        b.u64("point3D_id")?;
        let mut position = [0.0; 3];
        for v in &mut position {
            *v = b.f64("xyz")?;
        }
        b.take(3, "rgb")?;
        b.take(8, "error")?;
        let len = b.u64("the track length")?;
        // Each track element is 8 bytes: a count the file cannot hold is an error, not an
        // allocation.
        let len = usize::try_from(len)
            .ok()
            .filter(|l| l.checked_mul(8).is_some_and(|s| s <= b.data.len() - b.at))
            .ok_or_else(|| b.error(format!("a track of {len} elements overruns the file")))?;
        let mut images = Vec::with_capacity(len);
        for _ in 0..len {
            images.push(b.i32("a track's image_id")? as u32);
            b.i32("a track's point2D_idx")?;
        }
        images.sort_unstable();
        images.dedup();
        points.push(ColmapPoint { position, images });
    }
    Ok(points)
}

/// Checks that every image's camera exists (the error names the file and the image).
fn check_cameras(model: &ColmapModel, dir: &Path) -> Result<(), FormatError> {
    for img in &model.images {
        if !model.cameras.contains_key(&img.camera_id) {
            return Err(FormatError::file(
                dir,
                format!(
                    "image `{}` uses camera {}, which the model does not define",
                    img.name, img.camera_id
                ),
            ));
        }
    }
    Ok(())
}

/// Writes a text model into `dir`: `cameras.txt`, `images.txt` and `points3D.txt`. Each
/// image's 2D points are its points' projections through its camera, so that tracks and 2D
/// points agree as in a model COLMAP writes.
pub fn write_model_txt(dir: &Path, model: &ColmapModel) -> Result<(), FormatError> {
    std::fs::create_dir_all(dir).map_err(|e| FormatError::io(dir, e))?;
    crate::atomic::write_atomically(&dir.join("cameras.txt"), |w: &mut dyn Write| {
        writeln!(w, "# Camera list with one line of data per camera:")?;
        writeln!(w, "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]")?;
        for (id, cam) in &model.cameras {
            let (m, p) = model_of(cam);
            let k = &cam.intrinsics;
            let p: Vec<String> = p.into_iter().map(fmt_f64).collect();
            writeln!(w, "{id} {m} {} {} {}", k.width, k.height, p.join(" "))?;
        }
        Ok(())
    })?;
    // Per image, (point index, track position): the 2D point's index is its place in the line.
    let mut seen: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    for (p, point) in model.points.iter().enumerate() {
        for id in &point.images {
            seen.entry(*id).or_default().push(p);
        }
    }
    let index_in = |image: u32, point: usize| -> usize {
        seen[&image].iter().position(|q| *q == point).unwrap_or(0)
    };
    crate::atomic::write_atomically(&dir.join("images.txt"), |w: &mut dyn Write| {
        writeln!(w, "# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME")?;
        writeln!(w, "# POINTS2D[] as (X, Y, POINT3D_ID)")?;
        for img in &model.images {
            let v: Vec<String> = world_to_camera_fields(&img.pose)
                .into_iter()
                .map(fmt_f64)
                .collect();
            writeln!(
                w,
                "{} {} {} {}",
                img.id,
                v.join(" "),
                img.camera_id,
                img.name
            )?;
            let camera = model.camera_of(img);
            let points2d: Vec<String> = seen
                .get(&img.id)
                .into_iter()
                .flatten()
                .map(|&p| {
                    let [x, y] = project(&camera, &img.pose, model.points[p].position);
                    format!("{} {} {}", fmt_f64(x), fmt_f64(y), p + 1)
                })
                .collect();
            writeln!(w, "{}", points2d.join(" "))?;
        }
        Ok(())
    })?;
    crate::atomic::write_atomically(&dir.join("points3D.txt"), |w: &mut dyn Write| {
        writeln!(
            w,
            "# POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"
        )?;
        for (p, point) in model.points.iter().enumerate() {
            let [x, y, z] = point.position.map(fmt_f64);
            let track: Vec<String> = point
                .images
                .iter()
                .map(|id| format!("{id} {}", index_in(*id, p)))
                .collect();
            writeln!(w, "{} {x} {y} {z} 128 128 128 0 {}", p + 1, track.join(" "))?;
        }
        Ok(())
    })
}

/// A world point's pixel in an image (pinhole and distortion), wherever it falls.
fn project(camera: &Camera, pose: &Pose, p: [f64; 3]) -> [f64; 2] {
    let c = pose.rotation.inverse() * (nalgebra::Point3::from(p) - pose.centre);
    let (x, y) = camera.project_normalised(c.x / c.z, c.y / c.z);
    [x, y]
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrapr_geometry::{Distortion, Intrinsics};
    use nalgebra::{Point3, UnitQuaternion};

    fn model() -> ColmapModel {
        let k = Intrinsics {
            width: 640,
            height: 480,
            fx: 500.0,
            fy: 505.0,
            cx: 321.0,
            cy: 239.0,
        };
        let mut cameras = BTreeMap::new();
        cameras.insert(1, Camera::pinhole(k));
        cameras.insert(
            3,
            Camera {
                intrinsics: k,
                distortion: Distortion {
                    k1: 0.1,
                    k2: -0.02,
                    p1: 0.001,
                    p2: -0.002,
                    k3: 0.0,
                },
            },
        );
        let images = (0..3)
            .map(|i| ColmapImage {
                name: format!("sub dir/img{i}.jpg"),
                camera_id: if i == 1 { 3 } else { 1 },
                pose: Pose::new(
                    Point3::new(i as f64, -0.5, 2.0),
                    UnitQuaternion::from_euler_angles(0.1 * i as f64, 0.7, -0.3),
                ),
                id: 10 + i,
            })
            .collect();
        let points = vec![
            ColmapPoint {
                position: [0.5, 0.0, 4.0],
                images: vec![10, 12],
            },
            ColmapPoint {
                position: [1.0, -0.5, 5.0],
                images: vec![11],
            },
        ];
        ColmapModel {
            cameras,
            images,
            points,
        }
    }

    #[test]
    fn text_model_round_trips_with_spaces_points_and_empty_point_lines() {
        let dir = tempfile::tempdir().unwrap();
        let m = model();
        write_model_txt(dir.path(), &m).unwrap();
        let back = read_model(dir.path()).unwrap();
        assert_eq!(back.cameras, m.cameras);
        assert_eq!(back.images.len(), 3);
        for (a, b) in m.images.iter().zip(&back.images) {
            assert_eq!((&a.name, a.camera_id, a.id), (&b.name, b.camera_id, b.id));
            assert!((a.pose.centre - b.pose.centre).norm() < 1e-12);
        }
        assert_eq!(back.points, m.points);
        // Image 12 sees point 1 alone; its 2D point is the projection, by hand: the
        // camera frame's point through fx, cx (no distortion on camera 1).
        let text = std::fs::read_to_string(dir.path().join("images.txt")).unwrap();
        let line = text
            .lines()
            .skip_while(|l| !l.starts_with("12 "))
            .nth(1)
            .unwrap();
        let f: Vec<f64> = line.split(' ').map(|v| v.parse().unwrap()).collect();
        let img = &m.images[2];
        let c = img.pose.rotation.inverse() * (Point3::new(0.5, 0.0, 4.0) - img.pose.centre);
        assert!((f[0] - (500.0 * c.x / c.z + 321.0)).abs() < 1e-9, "{line}");
        assert!((f[1] - (505.0 * c.y / c.z + 239.0)).abs() < 1e-9, "{line}");
        assert_eq!((f.len(), f[2]), (3, 1.0));
        // Image 11 (the second point's only view) and its track index agree.
        let points = std::fs::read_to_string(dir.path().join("points3D.txt")).unwrap();
        assert!(points
            .lines()
            .any(|l| l.starts_with("2 1 -0.5 5 ") && l.ends_with(" 11 0")));
    }

    #[test]
    fn points_bin_and_bad_points_lines() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("points3D.bin");
        // Two points; the second seen twice by image 4 (counted once) and by image 2.
        let mut b = 2u64.to_le_bytes().to_vec();
        for (id, xyz, track) in [
            (1u64, [1.0, 2.0, 3.0], vec![(3i32, 0i32), (5, 1)]),
            (7, [-1.0, 0.5, 9.0], vec![(4, 2), (2, 0), (4, 3)]),
        ] {
            b.extend_from_slice(&id.to_le_bytes());
            push_f64s(&mut b, &xyz);
            b.extend_from_slice(&[10, 20, 30]);
            push_f64s(&mut b, &[0.5]);
            b.extend_from_slice(&(track.len() as u64).to_le_bytes());
            for (i, k) in track {
                b.extend_from_slice(&i.to_le_bytes());
                b.extend_from_slice(&k.to_le_bytes());
            }
        }
        std::fs::write(&p, &b).unwrap();
        let points = read_points_bin(&p).unwrap();
        assert_eq!(points[0].images, [3, 5]);
        assert_eq!(
            (points[1].position, &points[1].images[..]),
            ([-1.0, 0.5, 9.0], &[2, 4][..])
        );
        // A track length the file cannot hold is an error, not an allocation.
        let mut huge = b[..8 + 8 + 24 + 3 + 8].to_vec();
        huge.extend_from_slice(&u64::MAX.to_le_bytes());
        std::fs::write(&p, &huge).unwrap();
        let e = read_points_bin(&p).unwrap_err().to_string();
        assert!(
            e.contains("points3D.bin") && e.contains("overruns the file"),
            "{e}"
        );
        let t = dir.path().join("points3D.txt");
        std::fs::write(&t, "# x\n1 0 0 1 0 0 0 0.1 3 0 4\n").unwrap();
        let e = parse_points_txt(&t).unwrap_err().to_string();
        assert!(e.ends_with("points3D.txt:2: the track has an odd number of fields (IMAGE_ID POINT2D_IDX pairs)"), "{e}");
    }

    fn push_f64s(out: &mut Vec<u8>, v: &[f64]) {
        for x in v {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }

    #[test]
    fn binary_model_as_colmap_writes_it() {
        let dir = tempfile::tempdir().unwrap();
        // cameras.bin: one PINHOLE (model id 1) camera.
        let mut c = 1u64.to_le_bytes().to_vec();
        c.extend_from_slice(&7i32.to_le_bytes());
        c.extend_from_slice(&1i32.to_le_bytes());
        c.extend_from_slice(&640u64.to_le_bytes());
        c.extend_from_slice(&480u64.to_le_bytes());
        push_f64s(&mut c, &[500.0, 505.0, 320.0, 240.0]);
        std::fs::write(dir.path().join("cameras.bin"), c).unwrap();
        // images.bin: one image with two 2D points; world-to-camera = Rx(90°), t = (1, 2, 3).
        let mut i = 1u64.to_le_bytes().to_vec();
        i.extend_from_slice(&5i32.to_le_bytes());
        let h = std::f64::consts::FRAC_1_SQRT_2;
        push_f64s(&mut i, &[h, h, 0.0, 0.0, 1.0, 2.0, 3.0]);
        i.extend_from_slice(&7i32.to_le_bytes());
        i.extend_from_slice(b"a/b.png\0");
        i.extend_from_slice(&2u64.to_le_bytes());
        for _ in 0..2 {
            push_f64s(&mut i, &[1.0, 2.0]);
            i.extend_from_slice(&(-1i64).to_le_bytes());
        }
        std::fs::write(dir.path().join("images.bin"), &i).unwrap();
        let m = read_model(dir.path()).unwrap();
        assert_eq!(m.cameras[&7].intrinsics.fy, 505.0);
        assert_eq!(m.images[0].name, "a/b.png");
        // Centre = -Rᵀ t with R = Rx(90°): Rᵀ (1, 2, 3) = (1, 3, -2).
        let c = m.images[0].pose.centre;
        assert!((c - Point3::new(-1.0, -3.0, 2.0)).norm() < 1e-12, "{c}");
        // Truncated: the error names the file and the byte.
        std::fs::write(dir.path().join("images.bin"), &i[..40]).unwrap();
        let e = read_model(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("images.bin") && e.contains("truncated at byte"),
            "{e}"
        );
    }

    #[test]
    fn bad_text_lines_name_line_and_field() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path();
        std::fs::write(
            p.join("cameras.txt"),
            "# c\n1 PINHOLE 640 480 500 500 320\n",
        )
        .unwrap();
        std::fs::write(p.join("images.txt"), "").unwrap();
        let e = read_model(p).unwrap_err().to_string();
        assert!(
            e.ends_with(
                "cameras.txt:2: camera model PINHOLE takes 4 parameters `fx fy cx cy`, found 3"
            ),
            "{e}"
        );
        std::fs::write(p.join("cameras.txt"), "1 PINHOLE 640 480 500 500 320 240\n").unwrap();
        std::fs::write(p.join("images.txt"), "1 1 0 0 0 0 0 x 1 a.png\n\n").unwrap();
        let e = read_model(p).unwrap_err().to_string();
        assert!(
            e.ends_with("images.txt:1: field `tz` is not a number: `x`"),
            "{e}"
        );
    }
}
