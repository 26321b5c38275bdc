//! NeRF `transforms.json` files as instant-ngp's `colmap2nerf.py`, nerfstudio's
//! `ns-process-data` and the Blender scenes write them: a camera (`fl_x fl_y cx cy w h`,
//! `k1 k2 k3 p1 p2`, or only `camera_angle_x`) at the top level or per frame, and per frame a
//! `file_path` and a camera-to-world `transform_matrix` in OpenGL axes (x right, y up,
//! z backwards), turned here into OpenCV axes (x right, y down, z forwards).
//!
//! Errors name the file and the field as a JSON path (`frames[3].transform_matrix`).

use crate::parse::read_text;
use crate::FormatError;
use hrapr_geometry::{Camera, Distortion, Intrinsics, Pose};
use nalgebra::Matrix4;
use serde_json::{Map, Value};
use std::path::{Path, PathBuf};

/// One frame of a transforms file.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformsFrame {
    /// `file_path` as written, without a leading `./`.
    pub name: String,
    /// The image file (relative to the JSON's folder, the extension found on disk where
    /// `file_path` has none, as in the Blender scenes); `None` when no file matches.
    pub image: Option<PathBuf>,
    /// Its camera.
    pub camera: Camera,
    /// Camera-to-world pose (OpenCV axes).
    pub pose: Pose,
}

/// A transforms file's frames and, when it has them, nerfstudio's split lists.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformsFile {
    /// Frames in the file's order.
    pub frames: Vec<TransformsFrame>,
    /// `train_filenames` (with `val_filenames`), when given.
    pub train_filenames: Option<Vec<String>>,
    /// `test_filenames`, when given.
    pub test_filenames: Option<Vec<String>>,
}

/// Image extensions tried for a `file_path` without one.
const EXTENSIONS: [&str; 4] = ["png", "jpg", "jpeg", "JPG"];

/// Reads a transforms file.
pub fn read_transforms(path: &Path) -> Result<TransformsFile, FormatError> {
    let text = read_text(path)?;
    let root: Value = serde_json::from_str(&text)
        .map_err(|e| FormatError::line(path, e.line(), format!("invalid JSON: {e}")))?;
    let top = root
        .as_object()
        .ok_or_else(|| FormatError::file(path, "expected a JSON object"))?;
    let err = |field: &str, msg: &str| FormatError::file(path, format!("field `{field}`: {msg}"));
    if let Some(m) = top.get("camera_model").and_then(Value::as_str) {
        if m != "OPENCV" && m != "PINHOLE" {
            return Err(err(
                "camera_model",
                &format!("{m} is not supported (hrapr reads OPENCV and PINHOLE cameras)"),
            ));
        }
    }
    let frames = top
        .get("frames")
        .and_then(Value::as_array)
        .ok_or_else(|| err("frames", "missing or not a list"))?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut out = Vec::with_capacity(frames.len());
    for (i, f) in frames.iter().enumerate() {
        let at = format!("frames[{i}]");
        let f = f
            .as_object()
            .ok_or_else(|| err(&at, "expected an object"))?;
        let name = f
            .get("file_path")
            .and_then(Value::as_str)
            .ok_or_else(|| err(&format!("{at}.file_path"), "missing or not a string"))?;
        let name = name.trim_start_matches("./").to_string();
        let image = resolve_image(dir, &name);
        let m = matrix(f.get("transform_matrix"))
            .map_err(|m| err(&format!("{at}.transform_matrix"), &m))?;
        // OpenGL camera axes → OpenCV: flip the camera's y and z.
        let flip = Matrix4::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0));
        let pose = Pose::from_camera_to_world_matrix(&(m * flip))
            .map_err(|e| err(&format!("{at}.transform_matrix"), &e.to_string()))?;
        let camera = camera(top, f, image.as_deref()).map_err(|(field, m)| {
            let field = if f.contains_key(&field) {
                format!("{at}.{field}")
            } else {
                field
            };
            err(&field, &m)
        })?;
        out.push(TransformsFrame {
            name,
            image,
            camera,
            pose,
        });
    }
    let names = |key: &str| -> Result<Option<Vec<String>>, FormatError> {
        let Some(v) = top.get(key) else {
            return Ok(None);
        };
        let list = v.as_array().ok_or_else(|| err(key, "not a list"))?;
        list.iter()
            .map(|s| {
                s.as_str()
                    .map(|s| s.trim_start_matches("./").to_string())
                    .ok_or_else(|| err(key, "holds a non-string"))
            })
            .collect::<Result<Vec<_>, _>>()
            .map(Some)
    };
    let mut train = names("train_filenames")?;
    if let (Some(t), Some(v)) = (&mut train, names("val_filenames")?) {
        t.extend(v);
    }
    Ok(TransformsFile {
        frames: out,
        train_filenames: train,
        test_filenames: names("test_filenames")?,
    })
}

fn resolve_image(dir: &Path, name: &str) -> Option<PathBuf> {
    let p = dir.join(name);
    if p.is_file() {
        return Some(p);
    }
    EXTENSIONS
        .iter()
        .map(|e| dir.join(format!("{name}.{e}")))
        .find(|p| p.is_file())
}

fn matrix(v: Option<&Value>) -> Result<Matrix4<f64>, String> {
    let rows = v
        .and_then(Value::as_array)
        .ok_or("missing or not a list of rows")?;
    if !(rows.len() == 4 || rows.len() == 3) {
        return Err(format!("expected 4 rows (or 3), found {}", rows.len()));
    }
    let mut m = Matrix4::identity();
    for (r, row) in rows.iter().enumerate() {
        let row = row
            .as_array()
            .filter(|r| r.len() == 4)
            .ok_or(format!("row {r} is not a list of 4 numbers"))?;
        for (c, x) in row.iter().enumerate() {
            m[(r, c)] = x
                .as_f64()
                .filter(|x| x.is_finite())
                .ok_or(format!("row {r}, column {c} is not a finite number"))?;
        }
    }
    Ok(m)
}

/// The frame's camera: its own keys first, then the file's. Errors carry the key.
fn camera(
    top: &Map<String, Value>,
    frame: &Map<String, Value>,
    image: Option<&Path>,
) -> Result<Camera, (String, String)> {
    let get = |k: &str| -> Result<Option<f64>, (String, String)> {
        match frame.get(k).or_else(|| top.get(k)) {
            None => Ok(None),
            Some(v) => v
                .as_f64()
                .filter(|x| x.is_finite())
                .map(Some)
                .ok_or_else(|| (k.to_string(), "not a finite number".to_string())),
        }
    };
    let (width, height) = match (get("w")?, get("h")?) {
        (Some(w), Some(h)) if w >= 1.0 && h >= 1.0 => (w as u32, h as u32),
        (Some(_), Some(_)) => return Err(("w".into(), "image size must be positive".into())),
        _ => {
            let image = image.ok_or_else(|| {
                (
                    "w".to_string(),
                    "missing, and the image to read it from is missing too".to_string(),
                )
            })?;
            image::image_dimensions(image).map_err(|e| {
                (
                    "w".to_string(),
                    format!("missing, and {}: {e}", image.display()),
                )
            })?
        }
    };
    let focal = |f: &str, angle: &str, side: u32| -> Result<f64, (String, String)> {
        if let Some(v) = get(f)? {
            return Ok(v);
        }
        let a =
            get(angle)?.ok_or_else(|| (f.to_string(), format!("missing (and no `{angle}`)")))?;
        Ok(0.5 * side as f64 / (0.5 * a).tan())
    };
    let fx = match get("fl_x")? {
        Some(v) => v,
        None => focal("fl_x", "camera_angle_x", width)?,
    };
    let fy = match (get("fl_y")?, get("camera_angle_y")?) {
        (Some(v), _) => v,
        (None, Some(_)) => focal("fl_y", "camera_angle_y", height)?,
        (None, None) => fx,
    };
    if !(fx > 0.0 && fy > 0.0) {
        return Err((
            "fl_x".into(),
            format!("focal lengths must be positive, found {fx}, {fy}"),
        ));
    }
    let intrinsics = Intrinsics {
        width,
        height,
        fx,
        fy,
        cx: get("cx")?.unwrap_or(width as f64 / 2.0),
        cy: get("cy")?.unwrap_or(height as f64 / 2.0),
    };
    let d = |k: &str| Ok::<_, (String, String)>(get(k)?.unwrap_or(0.0));
    let distortion = Distortion {
        k1: d("k1")?,
        k2: d("k2")?,
        k3: d("k3")?,
        p1: d("p1")?,
        p2: d("p2")?,
    };
    if get("k4")?.is_some_and(|k| k != 0.0) {
        return Err((
            "k4".into(),
            "fisheye/rational distortion is not supported".into(),
        ));
    }
    Ok(Camera {
        intrinsics,
        distortion,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn instant_ngp_file_reads_in_opencv_axes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("transforms.json");
        // A camera at (1, 2, 3) looking down the world's -z with OpenGL axes = identity rotation.
        let text = r#"{"fl_x": 1375.5, "fl_y": 1374.5, "cx": 554.6, "cy": 965.3, "w": 1080, "h": 1920,
            "k1": 0.0578, "k2": -0.0805, "p1": -0.00098, "p2": 0.000156,
            "frames": [{"file_path": "./images/0001.jpg",
               "transform_matrix": [[1,0,0,1],[0,1,0,2],[0,0,1,3],[0,0,0,1]]}]}"#;
        std::fs::write(&p, text).unwrap();
        let t = read_transforms(&p).unwrap();
        let f = &t.frames[0];
        assert_eq!(f.name, "images/0001.jpg");
        assert_eq!(f.image, None);
        assert_eq!(f.camera.intrinsics.width, 1080);
        assert_eq!(f.camera.distortion.k2, -0.0805);
        assert!((f.pose.centre - Point3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
        // OpenCV forward (camera z) is the world's -z; camera y (down) is the world's -y.
        let fwd = f.pose.rotation * nalgebra::Vector3::z();
        let down = f.pose.rotation * nalgebra::Vector3::y();
        assert!((fwd + nalgebra::Vector3::z()).norm() < 1e-12);
        assert!((down + nalgebra::Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn blender_file_takes_focal_from_angle_and_size_from_image() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("train")).unwrap();
        image::RgbImage::new(80, 60)
            .save(dir.path().join("train/r_0.png"))
            .unwrap();
        let p = dir.path().join("transforms_train.json");
        let text = r#"{"camera_angle_x": 0.6911112070083618, "frames": [{"file_path": "./train/r_0",
            "rotation": 0.0, "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]}]}"#;
        std::fs::write(&p, text).unwrap();
        let f = &read_transforms(&p).unwrap().frames[0];
        assert_eq!(
            f.image.as_deref(),
            Some(dir.path().join("train/r_0.png").as_path())
        );
        let k = f.camera.intrinsics;
        assert_eq!((k.width, k.height, k.cx, k.cy), (80, 60, 40.0, 30.0));
        assert!((k.fx - 40.0 / (0.5f64 * 0.6911112070083618).tan()).abs() < 1e-9);
        assert_eq!(k.fy, k.fx);
    }

    #[test]
    fn bad_fields_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("transforms.json");
        let e = |text: &str| {
            std::fs::write(&p, text).unwrap();
            read_transforms(&p).unwrap_err().to_string()
        };
        let m = r#""transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]"#;
        let msg = e(&format!(
            r#"{{"w": 8, "h": 6, "fl_x": 5, "frames": [{{"file_path": "a.png", {m}}}, {{"file_path": "b.png", "transform_matrix": [[1,0,0]]}}]}}"#
        ));
        assert!(
            msg.contains("field `frames[1].transform_matrix`: expected 4 rows"),
            "{msg}"
        );
        let msg = e(&format!(
            r#"{{"w": 8, "h": 6, "frames": [{{"file_path": "a.png", {m}}}]}}"#
        ));
        assert!(
            msg.contains("field `fl_x`: missing (and no `camera_angle_x`)"),
            "{msg}"
        );
        let msg = e(r#"{"camera_model": "OPENCV_FISHEYE", "frames": []}"#);
        assert!(msg.contains("OPENCV_FISHEYE is not supported"), "{msg}");
        let msg = e("{\"frames\": [\n1,,]}");
        assert!(msg.contains("transforms.json:2: invalid JSON"), "{msg}");
    }
}
