//! COLMAP sparse models, text (`cameras.txt`, `images.txt`) and binary (`cameras.bin`,
//! `images.bin`): each registered image's camera and world-to-camera pose. The 3D points are
//! not read.
//!
//! `images.txt` holds two lines per image, `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME` and
//! its 2D points (possibly an empty line); `#` lines are comments.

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
}

/// A sparse model's cameras and images.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapModel {
    /// Cameras by id.
    pub cameras: BTreeMap<u32, Camera>,
    /// Registered images in the file's order.
    pub images: Vec<ColmapImage>,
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
    let (cameras, images) = if dir.join("cameras.txt").is_file() {
        let cameras = parse_cameras_txt(&dir.join("cameras.txt"))?;
        (cameras, parse_images_txt(&dir.join("images.txt"))?)
    } else {
        let cameras = read_cameras_bin(&dir.join("cameras.bin"))?;
        (cameras, read_images_bin(&dir.join("images.bin"))?)
    };
    let model = ColmapModel { cameras, images };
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
        integer(&f, 0, "IMAGE_ID")?;
        let pose = pose_from_world_to_camera(&f, 1)?;
        let camera_id = integer(&f, 8, "CAMERA_ID")?;
        // A name may hold spaces: everything after CAMERA_ID.
        let name = l.split_whitespace().skip(9).collect::<Vec<_>>().join(" ");
        images.push(ColmapImage {
            name,
            camera_id,
            pose,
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
        b.i32("image_id")?;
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
        });
    }
    Ok(images)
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

/// Writes a text model (`cameras.txt`, `images.txt` with empty point lines, an empty
/// `points3D.txt`) into `dir`.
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
    crate::atomic::write_atomically(&dir.join("images.txt"), |w: &mut dyn Write| {
        writeln!(w, "# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME")?;
        writeln!(w, "# POINTS2D[] as (X, Y, POINT3D_ID)")?;
        for (i, img) in model.images.iter().enumerate() {
            let v: Vec<String> = world_to_camera_fields(&img.pose)
                .into_iter()
                .map(fmt_f64)
                .collect();
            writeln!(
                w,
                "{} {} {} {}\n",
                i + 1,
                v.join(" "),
                img.camera_id,
                img.name
            )?;
        }
        Ok(())
    })?;
    crate::atomic::write_atomically(&dir.join("points3D.txt"), |_| Ok(()))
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
            })
            .collect();
        ColmapModel { cameras, images }
    }

    #[test]
    fn text_model_round_trips_with_spaces_and_empty_point_lines() {
        let dir = tempfile::tempdir().unwrap();
        let m = model();
        write_model_txt(dir.path(), &m).unwrap();
        let back = read_model(dir.path()).unwrap();
        assert_eq!(back.cameras, m.cameras);
        assert_eq!(back.images.len(), 3);
        for (a, b) in m.images.iter().zip(&back.images) {
            assert_eq!((&a.name, a.camera_id), (&b.name, b.camera_id));
            assert!((a.pose.centre - b.pose.centre).norm() < 1e-12);
        }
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
