//! Image datasets in the layouts they are distributed in: 7Scenes
//! (`seq-XX/frame-XXXXXX.{color,depth}.png` + `.pose.txt`, `TrainSplit.txt`/`TestSplit.txt`) and
//! Cambridge Landmarks (`seqN/frameXXXXX.png`, `dataset_train.txt`/`dataset_test.txt`). The same
//! loader reads hrapr's synthetic datasets, which add a `scene.json` with exact intrinsics.

use crate::cambridge::read_cambridge_split;
use crate::seven_scenes::{read_split_frames, Split};
use crate::FormatError;
use hrapr_geometry::{Intrinsics, Pose};
use image::RgbImage;
use std::path::{Path, PathBuf};

/// A dataset layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// Microsoft 7Scenes.
    SevenScenes,
    /// Cambridge Landmarks.
    Cambridge,
}

/// Which part of a dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DatasetSplit {
    /// Training images.
    Train,
    /// Test (query) images.
    Test,
}

/// One image of a dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetFrame {
    /// Name as in HR-APR's files (`seq-01/frame-000000.color.png`, `seq1/frame00001.png`).
    pub name: String,
    /// Colour image.
    pub image: PathBuf,
    /// Depth image (uint16 millimetres), when the dataset has one.
    pub depth: Option<PathBuf>,
    /// Camera-to-world pose.
    pub pose: Pose,
}

/// Frames' names with one pose each (`poses`, or their ground truth when `None`), as a pose
/// list: what a pose file of a split holds. Names are unique within a dataset; a repeated one
/// is an error naming it.
///
/// ```
/// use hrapr_geometry::Pose;
/// use hrapr_io::dataset::{frames_with_poses, DatasetFrame};
/// let at = |x| Pose::from_centre_wxyz([x, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]).unwrap();
/// let f = |n: &str| DatasetFrame { name: n.into(), image: n.into(), depth: None, pose: at(0.0) };
/// let frames = [f("seq-01/a.png"), f("seq-01/b.png")];
/// let gt = frames_with_poses(&frames, None).unwrap();
/// let pred = frames_with_poses(&frames, Some(&[at(1.0), at(2.0)])).unwrap();
/// assert_eq!(gt.get("seq-01/b.png"), Some(&at(0.0)));
/// assert_eq!(pred.get("seq-01/b.png"), Some(&at(2.0)));
/// ```
pub fn frames_with_poses(
    frames: &[DatasetFrame],
    poses: Option<&[Pose]>,
) -> Result<crate::PoseList, FormatError> {
    let pose = |i: usize| poses.map_or(frames[i].pose, |p| p[i]);
    crate::PoseList::from_entries(frames.iter().enumerate().map(|(i, f)| {
        crate::pose_file::NamedPose {
            name: f.name.clone(),
            pose: pose(i),
        }
    }))
    .map_err(|n| {
        FormatError::file(
            frames.first().map_or(Path::new(""), |f| f.image.as_path()),
            format!("image name `{n}` appears twice"),
        )
    })
}

/// A dataset folder.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Its folder.
    pub root: PathBuf,
    /// Its layout.
    pub layout: Layout,
    /// Camera intrinsics (from `scene.json`, or the dataset's published values scaled to the
    /// image size).
    pub intrinsics: Intrinsics,
    /// Training frames in file order.
    pub train: Vec<DatasetFrame>,
    /// Test frames in file order.
    pub test: Vec<DatasetFrame>,
}

/// A metric depth map.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Metres along the optical axis, row-major; 0 where invalid.
    pub metres: Vec<f32>,
}

/// The scenes of a multi-scene dataset folder — 7Scenes as distributed, or `hrapr synth
/// --scene indoor`: one dataset folder per scene — as (folder name, dataset) in the folder
/// names' order. Subfolders without split files are skipped; a folder with none is an error.
pub fn open_scenes(root: &Path) -> Result<Vec<(String, Dataset)>, FormatError> {
    if !root.is_dir() {
        return Err(FormatError::file(root, "dataset folder does not exist"));
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .map_err(|e| FormatError::file(root, e.to_string()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            [
                "TrainSplit.txt",
                "TestSplit.txt",
                "dataset_train.txt",
                "dataset_test.txt",
            ]
            .iter()
            .any(|f| p.join(f).is_file())
        })
        .collect();
    dirs.sort();
    if dirs.is_empty() {
        return Err(FormatError::file(
            root,
            "no scene folders inside (each a 7Scenes or Cambridge dataset folder with its split files)",
        ));
    }
    dirs.into_iter()
        .map(|d| {
            let name = d
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            Ok((name, Dataset::open(&d)?))
        })
        .collect()
}

impl Dataset {
    /// Opens a dataset folder, detecting its layout from its split files.
    pub fn open(root: &Path) -> Result<Self, FormatError> {
        if !root.is_dir() {
            return Err(FormatError::file(root, "dataset folder does not exist"));
        }
        let (layout, train, test) = if root.join("TrainSplit.txt").exists()
            || root.join("TestSplit.txt").exists()
        {
            let frames = |s: Split| -> Result<Vec<DatasetFrame>, FormatError> {
                Ok(read_split_frames(root, s)?
                    .into_iter()
                    .map(|f| DatasetFrame {
                        name: f.name,
                        depth: f.depth.exists().then_some(f.depth),
                        image: f.color,
                        pose: f.pose,
                    })
                    .collect())
            };
            (
                Layout::SevenScenes,
                frames(Split::Train)?,
                frames(Split::Test)?,
            )
        } else if root.join("dataset_train.txt").exists() || root.join("dataset_test.txt").exists()
        {
            let frames = |file: &str| -> Result<Vec<DatasetFrame>, FormatError> {
                let list = read_cambridge_split(&root.join(file))?;
                Ok(list
                    .iter()
                    .map(|e| {
                        let image = root.join(&e.name);
                        let depth = image.with_extension("depth.png");
                        DatasetFrame {
                            name: e.name.clone(),
                            depth: depth.exists().then_some(depth),
                            image,
                            pose: e.pose,
                        }
                    })
                    .collect())
            };
            (
                Layout::Cambridge,
                frames("dataset_train.txt")?,
                frames("dataset_test.txt")?,
            )
        } else {
            return Err(FormatError::file(
                root,
                "not a dataset folder: expected TrainSplit.txt/TestSplit.txt (7Scenes) or dataset_train.txt/dataset_test.txt (Cambridge)",
            ));
        };
        let intrinsics = match read_scene_intrinsics(root)? {
            Some(k) => k,
            None => {
                let first = train
                    .first()
                    .or(test.first())
                    .ok_or_else(|| FormatError::file(root, "dataset has no frames"))?;
                let (w, h) = image::image_dimensions(&first.image).map_err(|e| {
                    FormatError::file(&first.image, format!("cannot read image: {e}"))
                })?;
                match layout {
                    Layout::SevenScenes => Intrinsics::seven_scenes_like(w, h),
                    Layout::Cambridge => Intrinsics::cambridge_like(w, h),
                }
            }
        };
        Ok(Self {
            root: root.to_path_buf(),
            layout,
            intrinsics,
            train,
            test,
        })
    }

    /// The frames of a split.
    pub fn frames(&self, split: DatasetSplit) -> &[DatasetFrame] {
        match split {
            DatasetSplit::Train => &self.train,
            DatasetSplit::Test => &self.test,
        }
    }
}

/// Intrinsics from a synthetic dataset's `scene.json`, if there is one.
fn read_scene_intrinsics(root: &Path) -> Result<Option<Intrinsics>, FormatError> {
    let p = root.join("scene.json");
    if !p.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&p).map_err(|e| FormatError::io(&p, e))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| FormatError::file(&p, format!("invalid JSON: {e}")))?;
    let k = &v["intrinsics"];
    let f = |key: &str| {
        k[key].as_f64().ok_or_else(|| {
            FormatError::file(&p, format!("intrinsics.{key} is missing or not a number"))
        })
    };
    Ok(Some(Intrinsics {
        width: f("width")? as u32,
        height: f("height")? as u32,
        fx: f("fx")?,
        fy: f("fy")?,
        cx: f("cx")?,
        cy: f("cy")?,
    }))
}

/// Decodes a frame's colour image.
pub fn load_rgb(frame: &DatasetFrame) -> Result<RgbImage, FormatError> {
    let img = image::open(&frame.image)
        .map_err(|e| FormatError::file(&frame.image, format!("cannot decode image: {e}")))?;
    Ok(img.into_rgb8())
}

/// Decodes a frame's depth (uint16 millimetres; 0 and 65535 are invalid, as in 7Scenes).
pub fn load_depth(frame: &DatasetFrame) -> Result<Option<DepthMap>, FormatError> {
    let Some(p) = &frame.depth else {
        return Ok(None);
    };
    let img = image::open(p)
        .map_err(|e| FormatError::file(p, format!("cannot decode depth image: {e}")))?;
    let img = match img {
        image::DynamicImage::ImageLuma16(i) => i,
        other => {
            return Err(FormatError::file(
                p,
                format!("depth must be a 16-bit grey PNG, found {:?}", other.color()),
            ))
        }
    };
    let (width, height) = img.dimensions();
    let metres = img
        .into_raw()
        .into_iter()
        .map(|mm| {
            if mm == 0 || mm == u16::MAX {
                0.0
            } else {
                mm as f32 / 1000.0
            }
        })
        .collect();
    Ok(Some(DepthMap {
        width,
        height,
        metres,
    }))
}
