//! Pose files between the conventions hrapr reads and writes (`hrapr convert`).

use crate::dataset::open_checked;
use crate::util::{given, Record};
use anyhow::{bail, Context, Result};
use hrapr_geometry::{Camera, Intrinsics};
use hrapr_io::dataset::DatasetOptions;
pub use hrapr_io::format::PoseFormat;
use hrapr_io::format::{read_poses, write_poses, WriteOptions};
use hrapr_io::kapture::SensorCamera;
use hrapr_io::mapfree::{rename_frames, write_frame_names};
use hrapr_io::PoseList;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Where a kapture's sensors (each image's camera) come from.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum Sensors {
    /// The cameras of the dataset the images belong to, by name.
    Dataset {
        /// The dataset folder.
        root: PathBuf,
        /// How to read it.
        read: DatasetOptions,
    },
    /// Each image's size read from the folder its names are relative to.
    Images {
        /// That folder.
        dir: PathBuf,
        /// `fx, fy, cx, cy` for every image, where known.
        intrinsics: Option<[f64; 4]>,
    },
    /// One size for every image.
    Size {
        /// Width and height in pixels.
        size: (u32, u32),
        /// `fx, fy, cx, cy` for every image, where known.
        intrinsics: Option<[f64; 4]>,
    },
}

/// One pose file converted: what is read, what is written, in which conventions.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Conversion {
    /// Input file (a folder for dsac and kapture).
    pub input: PathBuf,
    /// Its format.
    pub from: PoseFormat,
    /// Output format.
    pub to: PoseFormat,
    /// Output file (a folder for dsac and kapture, a .zip for mapfree).
    pub out: PathBuf,
    /// Scores (`name score`) written as the confidence column (map-free; without them a
    /// map-free input keeps its own).
    pub similarity: Option<PathBuf>,
    /// Map-free: the scene of every pose (else a name's first folder is its scene).
    pub scene: Option<String>,
    /// Map-free: rename every frame to `SCENE/frame_NNNNN.jpg` and write the mapping here.
    pub rename_frames: Option<PathBuf>,
    /// Kapture: where each image's camera comes from.
    pub sensors: Option<Sensors>,
    /// Also write the input's confidence column (map-free's, ACE's inliers) as `name score`.
    pub confidence_out: Option<PathBuf>,
}

impl Conversion {
    /// The conversion's parts agree with its formats.
    pub fn validate(&self) -> Result<()> {
        if self.confidence_out.is_some() && !self.from.has_confidence() {
            bail!(
                "{:?} poses have no confidence column to write (map-free's and ACE's do)",
                self.from
            );
        }
        if self.rename_frames.is_some() && self.to != PoseFormat::Mapfree {
            bail!("frames are renamed for the map-free format only");
        }
        if self.sensors.is_some() && self.to != PoseFormat::Kapture {
            bail!("sensors (cameras) are written for kapture only");
        }
        if self.to == PoseFormat::Kapture && self.sensors.is_none() {
            bail!(
                "kapture's sensors need each image's camera: from a dataset, from the images' \
                 sizes or from one size, with intrinsics where they are known"
            );
        }
        Ok(())
    }

    fn inputs(&self) -> Vec<(&'static str, Option<&Path>)> {
        let (dataset, images) = match &self.sensors {
            Some(Sensors::Dataset { root, .. }) => (Some(root.as_path()), None),
            Some(Sensors::Images { dir, .. }) => (None, Some(dir.as_path())),
            _ => (None, None),
        };
        vec![
            ("the input", Some(self.input.as_path())),
            ("the scores", self.similarity.as_deref()),
            ("the dataset", dataset),
            ("the images", images),
        ]
    }
}

/// Converts a pose file; reused when written from the same inputs and settings, unless
/// `overwrite`.
pub fn run(c: &Conversion, overwrite: bool) -> Result<()> {
    c.validate()?;
    let record = Record::beside(&c.out, "convert", c, &given(&c.inputs()))?;
    let mut outputs = vec![c.out.as_path()];
    outputs.extend(c.confidence_out.as_deref());
    outputs.extend(c.rename_frames.as_deref());
    if record.reuse(&outputs, overwrite) {
        return Ok(());
    }
    let (poses, confidence) = read_poses(c.from, &c.input)?;
    let scores = match &c.similarity {
        Some(p) => Some(hrapr_io::similarity::read_similarity_file(p)?),
        None if c.to == PoseFormat::Mapfree => confidence.clone(),
        None => None,
    };
    if c.to == PoseFormat::Mapfree && scores.is_none() {
        bail!("the map-free format needs a confidence per pose: give similarity scores (S)");
    }
    let cameras = match &c.sensors {
        Some(s) => Some(sensor_cameras(s, &poses)?),
        None => None,
    };
    let renamed = match (&c.rename_frames, &scores) {
        (Some(_), Some(scores)) => Some(rename_frames(&c.out, &poses, scores, c.scene.as_deref())?),
        _ => None,
    };
    let (poses, scores) = match &renamed {
        Some(r) => (&r.poses, Some(&r.confidence)),
        None => (&poses, scores.as_ref()),
    };
    let options = WriteOptions {
        confidence: scores,
        scene: c.scene.as_deref(),
        cameras: cameras.as_deref(),
    };
    write_poses(c.to, &c.out, poses, &options)?;
    if let (Some(path), Some(r)) = (&c.rename_frames, &renamed) {
        write_frame_names(path, &r.names)?;
    }
    if let (Some(path), Some(conf)) = (&c.confidence_out, &confidence) {
        hrapr_io::similarity::write_similarity_file(path, conf)?;
    }
    tracing::info!("wrote {} poses to {}", poses.len(), c.out.display());
    record.done()
}

/// Each pose's camera for a kapture, from `sensors`.
fn sensor_cameras(sensors: &Sensors, poses: &PoseList) -> Result<Vec<SensorCamera>> {
    type SizeOf<'a> = Box<dyn Fn(&str) -> Result<(u32, u32)> + 'a>;
    let (intrinsics, size_of): (&Option<[f64; 4]>, SizeOf) = match sensors {
        Sensors::Dataset { root, read } => return dataset_cameras(root, read, poses),
        Sensors::Images { dir, intrinsics } => (intrinsics, Box::new(|n| image_size(dir, n))),
        Sensors::Size { size, intrinsics } => (intrinsics, Box::new(|_| Ok(*size))),
    };
    poses
        .iter()
        .map(|e| {
            let (width, height) = size_of(&e.name)?;
            Ok(match intrinsics {
                Some(k) => SensorCamera::Model(Camera::pinhole(Intrinsics::from_size_and_params(
                    width, height, *k,
                ))),
                None => SensorCamera::Unknown { width, height },
            })
        })
        .collect()
}

fn dataset_cameras(
    root: &Path,
    read: &DatasetOptions,
    poses: &PoseList,
) -> Result<Vec<SensorCamera>> {
    let ds = open_checked(root, read)?;
    let by_name: HashMap<&str, &Camera> = ds
        .train
        .iter()
        .chain(&ds.test)
        .map(|f| (f.name.as_str(), &f.camera))
        .collect();
    poses
        .iter()
        .map(|e| match by_name.get(e.name.as_str()) {
            Some(c) => Ok(SensorCamera::Model(**c)),
            None => bail!("image `{}` is not a frame of {}", e.name, root.display()),
        })
        .collect()
}

fn image_size(dir: &Path, name: &str) -> Result<(u32, u32)> {
    let path = dir.join(name);
    hrapr_io::dataset::image_size(&path)
        .with_context(|| format!("the size of image `{name}` for its kapture sensor"))
}
