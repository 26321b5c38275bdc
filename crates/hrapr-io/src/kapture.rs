//! kapture (NAVER LABS' pivot format, v1.1): a folder whose `sensors/` holds `sensors.txt`,
//! `records_camera.txt` (`timestamp, device_id, image_path`), `trajectories.txt`
//! (`timestamp, device_id, qw, qx, qy, qz, tx, ty, tz`, **world-to-device**) and optionally
//! `rigs.txt` (`rig_id, sensor_id, qw, qx, qy, qz, tx, ty, tz`, rig-to-sensor).
//!
//! Images are named by their `image_path` (relative to `sensors/records_data/`). A written
//! kapture has a sensor `cam0`, `cam1`, … per distinct camera of its images (kapture's format
//! requires each camera's model and size: a COLMAP model when the intrinsics are known, else
//! `UNKNOWN_CAMERA, width, height`), and timestamps 0, 1, … in pose order.
//!
//! ```
//! use hrapr_geometry::Pose;
//! use hrapr_io::kapture::{read_kapture, write_kapture, SensorCamera};
//! use hrapr_io::PoseList;
//! let mut poses = PoseList::new();
//! poses.push("query/frame-000000.png".into(), Pose::identity()).unwrap();
//! let dir = tempfile::tempdir().unwrap();
//! let camera = SensorCamera::Unknown { width: 640, height: 480 };
//! write_kapture(&dir.path().join("kapture"), &poses, &[camera]).unwrap();
//! let back = read_kapture(&dir.path().join("kapture")).unwrap();
//! assert!(back.get("query/frame-000000.png").is_some());
//! ```

use crate::atomic::{write_atomically, write_dir_atomically};
use crate::camera_model::{camera_from_model, model_of};
use crate::parse::{fmt_f64, pose_from_world_to_camera, read_text, world_to_camera_fields, Fields};
use crate::{FormatError, PoseList};
use hrapr_geometry::{Camera, Pose};
use nalgebra::{Isometry3, Translation3};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

const HEADER: &str = "# kapture format: 1.1";

/// The camera a written sensor declares.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SensorCamera {
    /// Known intrinsics (and distortion): written as the COLMAP model that holds them
    /// (SIMPLE_PINHOLE, PINHOLE, OPENCV or FULL_OPENCV).
    Model(Camera),
    /// Only the image size is known: `UNKNOWN_CAMERA, width, height`.
    Unknown {
        /// Image width in pixels.
        width: u32,
        /// Image height in pixels.
        height: u32,
    },
}

impl SensorCamera {
    /// The `sensors.txt` fields after `camera, `: the model, the size and the parameters.
    fn fields(&self) -> String {
        match self {
            SensorCamera::Model(c) => {
                let (model, params) = model_of(c);
                let mut s = format!("{model}, {}, {}", c.intrinsics.width, c.intrinsics.height);
                for p in params {
                    s += &format!(", {}", fmt_f64(p));
                }
                s
            }
            SensorCamera::Unknown { width, height } => format!("UNKNOWN_CAMERA, {width}, {height}"),
        }
    }

    fn check(&self) -> Result<(), String> {
        let (w, h) = match self {
            SensorCamera::Model(c) => (c.intrinsics.width, c.intrinsics.height),
            SensorCamera::Unknown { width, height } => (*width, *height),
        };
        if w == 0 || h == 0 {
            return Err(format!("image size {w} × {h} is empty"));
        }
        if let SensorCamera::Model(c) = self {
            let (model, params) = model_of(c);
            camera_from_model(model, w, h, &params)?;
        }
        Ok(())
    }
}

/// Writes `dir/sensors/{sensors,records_camera,trajectories}.txt` (replacing `dir`);
/// `cameras[i]` is pose `i`'s camera: images with equal cameras share a sensor.
pub fn write_kapture(
    dir: &Path,
    poses: &PoseList,
    cameras: &[SensorCamera],
) -> Result<(), FormatError> {
    if cameras.len() != poses.len() {
        return Err(FormatError::file(
            dir,
            format!(
                "{} poses but {} cameras: kapture needs each image's camera",
                poses.len(),
                cameras.len()
            ),
        ));
    }
    let mut sensors: Vec<SensorCamera> = Vec::new();
    let mut sensor_of = Vec::with_capacity(poses.len());
    for (e, camera) in poses.iter().zip(cameras) {
        if e.name.contains(',') || e.name.trim() != e.name {
            return Err(FormatError::file(
                dir,
                format!(
                    "image `{}`: kapture paths allow no comma or surrounding space",
                    e.name
                ),
            ));
        }
        camera
            .check()
            .map_err(|m| FormatError::file(dir, format!("image `{}`: {m}", e.name)))?;
        let i = match sensors.iter().position(|s| s == camera) {
            Some(i) => i,
            None => {
                sensors.push(*camera);
                sensors.len() - 1
            }
        };
        sensor_of.push(i);
    }
    write_dir_atomically(dir, |tmp| {
        let sensors_dir = tmp.join("sensors");
        write_atomically(&sensors_dir.join("sensors.txt"), |w: &mut dyn Write| {
            writeln!(
                w,
                "{HEADER}\n# sensor_device_id, name, sensor_type, [sensor_params]+"
            )?;
            for (i, s) in sensors.iter().enumerate() {
                writeln!(w, "cam{i}, hrapr, camera, {}", s.fields())?;
            }
            Ok(())
        })?;
        write_atomically(
            &sensors_dir.join("records_camera.txt"),
            |w: &mut dyn Write| {
                writeln!(w, "{HEADER}\n# timestamp, device_id, image_path")?;
                for (i, (e, s)) in poses.iter().zip(&sensor_of).enumerate() {
                    writeln!(w, "{i}, cam{s}, {}", e.name)?;
                }
                Ok(())
            },
        )?;
        write_atomically(
            &sensors_dir.join("trajectories.txt"),
            |w: &mut dyn Write| {
                writeln!(
                    w,
                    "{HEADER}\n# timestamp, device_id, qw, qx, qy, qz, tx, ty, tz"
                )?;
                for (i, (e, s)) in poses.iter().zip(&sensor_of).enumerate() {
                    write!(w, "{i}, cam{s}")?;
                    for v in world_to_camera_fields(&e.pose) {
                        write!(w, ", {}", fmt_f64(v))?;
                    }
                    writeln!(w)?;
                }
                Ok(())
            },
        )
    })
}

/// Reads the camera images that have a pose in `trajectories.txt` (directly, or through a rig
/// of `rigs.txt`), in `records_camera.txt` order.
pub fn read_kapture(dir: &Path) -> Result<PoseList, FormatError> {
    let mut list = PoseList::new();
    for r in read_records(dir)? {
        // Names are unique: read_records refuses a repeated image.
        let _ = list.push(r.image, r.pose);
    }
    Ok(list)
}

/// One camera image of a kapture folder with its camera and pose.
#[derive(Debug, Clone, PartialEq)]
pub struct KaptureImage {
    /// `image_path` (relative to `sensors/records_data/`).
    pub name: String,
    /// The image file.
    pub image: PathBuf,
    /// Its camera, from `sensors.txt`.
    pub camera: Camera,
    /// Camera-to-world pose (through the rig where the trajectory is the rig's).
    pub pose: Pose,
}

/// The posed camera images of a kapture folder with their cameras from `sensors.txt` (COLMAP
/// camera models), in `records_camera.txt` order.
pub fn read_kapture_images(dir: &Path) -> Result<Vec<KaptureImage>, FormatError> {
    let sensors_path = dir.join("sensors").join("sensors.txt");
    let text = read_text(&sensors_path)?;
    let mut cameras: HashMap<String, Camera> = HashMap::new();
    for f in csv_lines(&text, &sensors_path) {
        f.expect(&["sensor_id", "name", "sensor_type"], true)?;
        if f.fields[2] != "camera" {
            continue;
        }
        f.expect(
            &[
                "sensor_id",
                "name",
                "sensor_type",
                "model",
                "width",
                "height",
            ],
            true,
        )?;
        let size = |i: usize, n: &str| {
            f.fields[i]
                .parse::<u32>()
                .map_err(|_| f.error(format!("field `{n}` is not a positive integer")))
        };
        let (w, h) = (size(4, "width")?, size(5, "height")?);
        let params = (6..f.fields.len())
            .map(|i| f.number(i, "params"))
            .collect::<Result<Vec<_>, _>>()?;
        let cam = camera_from_model(f.fields[3], w, h, &params).map_err(|m| f.error(m))?;
        cameras.insert(f.fields[0].to_string(), cam);
    }
    let data = dir.join("sensors").join("records_data");
    read_records(dir)?
        .into_iter()
        .map(|r| {
            let camera = *cameras.get(&r.device).ok_or_else(|| {
                FormatError::line(
                    &r.path,
                    r.line,
                    format!("camera `{}` is not a camera of sensors.txt", r.device),
                )
            })?;
            Ok(KaptureImage {
                image: data.join(&r.image),
                name: r.image,
                camera,
                pose: r.pose,
            })
        })
        .collect()
}

/// A camera record with its pose, and where it was read.
struct Record {
    image: String,
    device: String,
    pose: Pose,
    path: PathBuf,
    line: usize,
}

fn read_records(dir: &Path) -> Result<Vec<Record>, FormatError> {
    let sensors = dir.join("sensors");
    let records_path = sensors.join("records_camera.txt");
    let records = read_text(&records_path)?;
    let traj_path = sensors.join("trajectories.txt");
    let traj_text = read_text(&traj_path)?;
    let mut trajectories: HashMap<(String, String), Isometry3<f64>> = HashMap::new();
    for f in csv_lines(&traj_text, &traj_path) {
        let (key, iso) = keyed_transform(&f, ["timestamp", "device_id"])?;
        trajectories.insert(key, iso);
    }
    // rig → [(sensor, rig-to-sensor)]
    let rigs_path = sensors.join("rigs.txt");
    let mut rigs: HashMap<String, Vec<(String, Isometry3<f64>)>> = HashMap::new();
    if rigs_path.exists() {
        let text = read_text(&rigs_path)?;
        for f in csv_lines(&text, &rigs_path) {
            let ((rig, sensor), iso) = rig_transform(&f)?;
            rigs.entry(rig).or_default().push((sensor, iso));
        }
    }
    let mut out: Vec<Record> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for f in csv_lines(&records, &records_path) {
        f.expect(&["timestamp", "device_id", "image_path"], false)?;
        let (ts, device, image) = (f.fields[0], f.fields[1], f.fields[2]);
        let direct = trajectories
            .get(&(ts.to_string(), device.to_string()))
            .copied();
        let via_rig = || {
            rigs.iter().find_map(|(rig, members)| {
                let (_, rig_to_sensor) = members.iter().find(|(s, _)| s == device)?;
                let world_to_rig = trajectories.get(&(ts.to_string(), rig.clone()))?;
                Some(rig_to_sensor * world_to_rig)
            })
        };
        let Some(world_to_camera) = direct.or_else(via_rig) else {
            continue;
        };
        let pose = Pose::from_world_to_camera(
            world_to_camera.rotation,
            world_to_camera.translation.vector,
        );
        if !seen.insert(image.to_string()) {
            return Err(f.error(format!("duplicate image `{image}`")));
        }
        out.push(Record {
            image: image.to_string(),
            device: device.to_string(),
            pose,
            path: records_path.clone(),
            line: f.line,
        });
    }
    if out.is_empty() {
        return Err(FormatError::file(
            &records_path,
            "no image has a pose in trajectories.txt",
        ));
    }
    Ok(out)
}

/// Non-comment lines of a kapture CSV file, fields trimmed.
fn csv_lines<'a>(text: &'a str, path: &'a Path) -> impl Iterator<Item = Fields<'a>> {
    text.lines().enumerate().filter_map(move |(i, l)| {
        let l = l.trim();
        (!l.is_empty() && !l.starts_with('#')).then(|| Fields {
            path,
            line: i + 1,
            fields: l.split(',').map(str::trim).collect(),
        })
    })
}

/// A `rigs.txt` line; empty pose fields are the identity, as the kapture library reads them
/// (its `t265` sample writes them so).
fn rig_transform(f: &Fields<'_>) -> Result<((String, String), Isometry3<f64>), FormatError> {
    if f.fields.len() == 9 && f.fields[2..].iter().all(|v| v.is_empty()) {
        let keys = (f.fields[0].to_string(), f.fields[1].to_string());
        return Ok((keys, Isometry3::identity()));
    }
    keyed_transform(f, ["rig_device_id", "sensor_device_id"])
}

/// `key1, key2, qw, qx, qy, qz, tx, ty, tz` → the keys and the transform.
fn keyed_transform(
    f: &Fields<'_>,
    keys: [&str; 2],
) -> Result<((String, String), Isometry3<f64>), FormatError> {
    f.expect(
        &[keys[0], keys[1], "qw", "qx", "qy", "qz", "tx", "ty", "tz"],
        false,
    )?;
    // The same parsing as a world-to-camera pose; read back as the transform it encodes.
    let pose = pose_from_world_to_camera(f, 2)?;
    let (r, t) = pose.to_world_to_camera();
    let iso = Isometry3::from_parts(Translation3::from(t), r);
    Ok(((f.fields[0].to_string(), f.fields[1].to_string()), iso))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, UnitQuaternion};

    #[test]
    fn round_trip() {
        let mut list = PoseList::new();
        for i in 0..4 {
            let p = Pose::new(
                Point3::new(0.1 * i as f64, 2.0, -1.0),
                UnitQuaternion::from_euler_angles(0.3, -0.1 * i as f64, 2.0),
            );
            list.push(format!("query/seq-01/frame-{i:06}.color.png"), p)
                .unwrap();
        }
        let dir = tempfile::tempdir().unwrap();
        let k = dir.path().join("k");
        let phone = Camera {
            intrinsics: hrapr_geometry::Intrinsics {
                width: 640,
                height: 480,
                fx: 500.0,
                fy: 505.0,
                cx: 319.5,
                cy: 241.0,
            },
            distortion: hrapr_geometry::Distortion {
                k1: -0.1,
                k2: 0.02,
                p1: 1e-3,
                p2: -2e-4,
                k3: 0.0,
            },
        };
        let unknown = SensorCamera::Unknown {
            width: 320,
            height: 240,
        };
        let cameras = [
            SensorCamera::Model(phone),
            unknown,
            unknown,
            SensorCamera::Model(phone),
        ];
        assert!(write_kapture(&k, &list, &cameras[..3]).is_err());
        write_kapture(&k, &list, &cameras).unwrap();
        let text = std::fs::read_to_string(k.join("sensors/trajectories.txt")).unwrap();
        assert!(text.starts_with(HEADER));
        let sensors = std::fs::read_to_string(k.join("sensors/sensors.txt")).unwrap();
        let lines: Vec<&str> = sensors.lines().filter(|l| !l.starts_with('#')).collect();
        assert_eq!(
            lines,
            [
                "cam0, hrapr, camera, OPENCV, 640, 480, 500, 505, 319.5, 241, -0.1, 0.02, 0.001, -0.0002",
                "cam1, hrapr, camera, UNKNOWN_CAMERA, 320, 240",
            ]
        );
        let records = std::fs::read_to_string(k.join("sensors/records_camera.txt")).unwrap();
        assert!(records.contains("\n3, cam0, query/seq-01/frame-000003.color.png\n"));
        let back = read_kapture(&k).unwrap();
        assert_eq!(back.len(), 4);
        for (a, b) in list.iter().zip(back.iter()) {
            assert_eq!(a.name, b.name);
            assert!((a.pose.centre - b.pose.centre).norm() < 1e-12);
            assert!(a.pose.rotation.angle_to(&b.pose.rotation) < 1e-9);
        }
        // A kapture of known cameras reads back with them.
        write_kapture(&k, &list, &[SensorCamera::Model(phone); 4]).unwrap();
        for image in read_kapture_images(&k).unwrap() {
            assert_eq!(image.camera, phone);
        }
        let empty = [SensorCamera::Unknown {
            width: 0,
            height: 240,
        }; 4];
        let e = write_kapture(&k, &list, &empty).unwrap_err().to_string();
        assert!(e.contains("image size 0 × 240 is empty"), "{e}");
    }

    #[test]
    fn rig_poses_compose() {
        // The rig sits at the world origin rotated by Rz(0.5); the camera is 1 m along the
        // rig's x with the rig's axes: its centre is Rz(0.5)·(1, 0, 0)... seen from the world,
        // with world-to-camera = rig-to-camera ∘ world-to-rig.
        let dir = tempfile::tempdir().unwrap();
        let s = dir.path().join("sensors");
        std::fs::create_dir_all(&s).unwrap();
        let r = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5);
        let wr = r.inverse().quaternion().to_owned();
        std::fs::write(s.join("sensors.txt"), "cam1, , camera, UNKNOWN_CAMERA\n").unwrap();
        std::fs::write(
            s.join("records_camera.txt"),
            "7, cam1, a.jpg\n8, cam1, b.jpg\n",
        )
        .unwrap();
        std::fs::write(
            s.join("trajectories.txt"),
            format!("7, rig, {}, {}, {}, {}, 0, 0, 0\n", wr.w, wr.i, wr.j, wr.k),
        )
        .unwrap();
        std::fs::write(s.join("rigs.txt"), "rig, cam1, 1, 0, 0, 0, -1, 0, 0\n").unwrap();
        let poses = read_kapture(dir.path()).unwrap();
        assert_eq!(poses.len(), 1, "b.jpg has no pose");
        let c = poses.get("a.jpg").unwrap().centre;
        let want = r * Point3::new(1.0, 0.0, 0.0);
        assert!((c - want).norm() < 1e-12, "{c} vs {want}");
        // Empty pose fields: the camera is the rig.
        std::fs::write(s.join("rigs.txt"), "rig, cam1, , , , , , , \n").unwrap();
        let c = read_kapture(dir.path())
            .unwrap()
            .get("a.jpg")
            .unwrap()
            .centre;
        assert!(c.coords.norm() < 1e-12, "{c}");
        // Some fields empty, others not: an error naming the field.
        std::fs::write(s.join("rigs.txt"), "rig, cam1, 1, , , , , , \n").unwrap();
        let e = read_kapture(dir.path()).unwrap_err().to_string();
        assert!(e.contains("rigs.txt:1: field `qx` is not a number"), "{e}");
    }

    #[test]
    fn errors_name_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let s = dir.path().join("sensors");
        std::fs::create_dir_all(&s).unwrap();
        std::fs::write(s.join("records_camera.txt"), "0, cam0, a.jpg\n").unwrap();
        std::fs::write(
            s.join("trajectories.txt"),
            "# c\n0, cam0, 1, 0, 0, 0, 0, x, 0\n",
        )
        .unwrap();
        let e = read_kapture(dir.path()).unwrap_err().to_string();
        assert!(e.contains("trajectories.txt:2: field `ty`"), "{e}");
    }
}
