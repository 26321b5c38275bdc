//! Image datasets in the layouts they are distributed in, each frame with its own camera:
//!
//! | layout | recognised by | cameras | split |
//! |---|---|---|---|
//! | 7Scenes | `TrainSplit.txt`/`TestSplit.txt` | the colour camera (f 525 at 640×480; poses moved from the depth camera to it), or `scene.json` | split files |
//! | Cambridge Landmarks | `dataset_train.txt`/`dataset_test.txt` | per image from `reconstruction.nvm`, else estimated (with a warning), or `scene.json` | split files |
//! | COLMAP | `sparse/0`, `sparse`, … with `cameras.txt`/`.bin` | the model's | `train.txt`/`test.txt`, else holdout |
//! | instant-ngp / nerfstudio / Blender | `transforms.json`, `transforms_{train,test,val}.json` | the file's | the files, `train_filenames`, else holdout |
//! | kapture | `sensors/` or `mapping/` + `query/` | `sensors.txt` | mapping/query, else holdout |
//!
//! Holdout: every `holdout_every`-th image in name order, from the first, is a test image
//! (the LLFF convention). hrapr's synthetic datasets add a `scene.json` with exact intrinsics.
//! [`Dataset::intrinsics`] is the one pinhole camera the learning stages work in; frames
//! whose camera differs (lens distortion, another focal length or size) are remapped into it
//! by [`Dataset::undistorted`].

pub mod extent;
mod layouts;
mod undistort;

pub use undistort::{undistortion_map, UNDISTORTED_FORMAT};

use crate::FormatError;
use hrapr_geometry::{Camera, Intrinsics, Pose};
use image::RgbImage;
use std::path::{Path, PathBuf};

/// A dataset layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Layout {
    /// Microsoft 7Scenes.
    #[serde(rename = "7scenes")]
    SevenScenes,
    /// Cambridge Landmarks.
    Cambridge,
    /// A COLMAP sparse model beside an `images/` folder.
    Colmap,
    /// NeRF `transforms*.json` (instant-ngp, nerfstudio, Blender).
    Transforms,
    /// kapture 1.1.
    Kapture,
}

impl Layout {
    /// Every layout.
    pub const ALL: [Layout; 5] = [
        Layout::SevenScenes,
        Layout::Cambridge,
        Layout::Colmap,
        Layout::Transforms,
        Layout::Kapture,
    ];

    /// The layout's name as `--layout` spells it.
    pub fn name(self) -> &'static str {
        match self {
            Layout::SevenScenes => "7scenes",
            Layout::Cambridge => "cambridge",
            Layout::Colmap => "colmap",
            Layout::Transforms => "transforms",
            Layout::Kapture => "kapture",
        }
    }
}

/// How a dataset folder is read: what its files leave open.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DatasetOptions {
    /// The layout; detected from the folder's files when `None`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layout: Option<Layout>,
    /// Without a split in the folder, every this-many-th image in name order (from the
    /// first) is a test image.
    pub holdout_every: usize,
    /// `fx fy cx cy` in pixels for every frame, replacing the layout's (its distortion kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intrinsics: Option<[f64; 4]>,
    /// Leave out frames whose image file is missing (else an error names the first).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub skip_missing: bool,
    /// The dataset's scale: its coordinates are multiplied into metres on reading.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<Scale>,
}

impl Default for DatasetOptions {
    fn default() -> Self {
        Self {
            layout: None,
            holdout_every: 8,
            intrinsics: None,
            skip_missing: false,
            scale: None,
        }
    }
}

/// How a dataset's units relate to metres (a COLMAP or transforms.json capture has none of its
/// own).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scale {
    /// Metres per unit of the dataset's coordinates.
    MetresPerUnit(f64),
    /// Two images whose cameras lie this many metres apart.
    From {
        /// One image's name.
        a: String,
        /// The other's.
        b: String,
        /// The distance between their camera centres, in metres.
        metres: f64,
    },
}

/// What a dataset's coordinates measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Units {
    /// Metres: the layout's own (7-Scenes, Cambridge, kapture, hrapr's scenes) or scaled.
    Metres,
    /// A reconstruction's arbitrary units (COLMAP, transforms.json without a scale).
    Scene,
}

impl Units {
    /// The label beside a translation: `m` or `units`.
    pub fn label(self) -> &'static str {
        match self {
            Units::Metres => "m",
            Units::Scene => "units",
        }
    }
}

/// Which part of a dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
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
    /// The camera that took the image, as the layout gives it.
    pub camera: Camera,
}

/// Frames' names with one pose each (`poses`, or their ground truth when `None`), as a pose
/// list: what a pose file of a split holds. Names are unique within a dataset; a repeated one
/// is an error naming it.
///
/// ```
/// use hrapr_geometry::Pose;
/// use hrapr_io::dataset::{frames_with_poses, DatasetFrame};
/// let at = |x| Pose::from_centre_wxyz([x, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]).unwrap();
/// let camera = hrapr_geometry::Camera::pinhole(hrapr_geometry::Intrinsics::seven_scenes_like(64, 48));
/// let f = |n: &str| DatasetFrame { name: n.into(), image: n.into(), depth: None, pose: at(0.0), camera };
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
    /// The pinhole camera the learning stages work in: the most common image size's median
    /// camera, without distortion (see [`Camera::undistorted`]).
    pub intrinsics: Intrinsics,
    /// Training frames in file order.
    pub train: Vec<DatasetFrame>,
    /// Test frames in file order.
    pub test: Vec<DatasetFrame>,
    /// What the reader had to guess (an estimated focal length), for the stage to report.
    pub warnings: Vec<String>,
    /// The sparse points at least two training images saw (a COLMAP model's `points3D`), in
    /// world coordinates; empty for layouts without them.
    pub points: Vec<[f64; 3]>,
    /// What its coordinates measure.
    pub units: Units,
    /// The factor [`DatasetOptions::scale`] multiplied the coordinates by (`None`: read as
    /// written).
    pub metres_per_unit: Option<f64>,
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
    /// Opens a dataset folder with the default options, detecting its layout.
    pub fn open(root: &Path) -> Result<Self, FormatError> {
        Self::open_with(root, &DatasetOptions::default())
    }

    /// Opens a dataset folder.
    pub fn open_with(root: &Path, options: &DatasetOptions) -> Result<Self, FormatError> {
        if !root.is_dir() {
            return Err(FormatError::file(root, "dataset folder does not exist"));
        }
        if options.holdout_every < 2 {
            return Err(FormatError::file(
                root,
                "the holdout must take every n-th image with n ≥ 2",
            ));
        }
        let layout = match options.layout {
            Some(l) => l,
            None => layouts::detect(root)?,
        };
        let mut read = layouts::read(root, layout, options)?;
        if let Some([fx, fy, cx, cy]) = options.intrinsics {
            if !(fx > 0.0 && fy > 0.0 && cx.is_finite() && cy.is_finite()) {
                return Err(FormatError::file(
                    root,
                    "intrinsics: fx and fy must be positive, cx and cy finite",
                ));
            }
            for f in read.train.iter_mut().chain(read.test.iter_mut()) {
                let k = &mut f.camera.intrinsics;
                (k.fx, k.fy, k.cx, k.cy) = (fx, fy, cx, cy);
            }
        }
        if read.train.is_empty() && read.test.is_empty() {
            return Err(FormatError::file(root, "dataset has no frames"));
        }
        let intrinsics = match read.working {
            Some(k) if options.intrinsics.is_none() => k,
            _ => working_camera(read.train.iter().chain(&read.test)),
        };
        let native = match layout {
            Layout::Colmap | Layout::Transforms => Units::Scene,
            _ => Units::Metres,
        };
        let mut ds = Self {
            root: root.to_path_buf(),
            layout,
            intrinsics,
            train: read.train,
            test: read.test,
            warnings: read.warnings,
            points: read.points,
            units: native,
            metres_per_unit: None,
        };
        if let Some(scale) = &options.scale {
            let s = ds.metres_per_unit_of(scale)?;
            ds.rescale(s);
        }
        Ok(ds)
    }

    /// The factor a [`Scale`] stands for in this dataset.
    fn metres_per_unit_of(&self, scale: &Scale) -> Result<f64, FormatError> {
        let s = match scale {
            Scale::MetresPerUnit(s) => *s,
            Scale::From { a, b, metres } => {
                let centre = |n: &str| {
                    self.train
                        .iter()
                        .chain(&self.test)
                        .find(|f| f.name == n)
                        .map(|f| f.pose.centre)
                        .ok_or_else(|| {
                            FormatError::file(
                                &self.root,
                                format!("the scale's image `{n}` is not in the dataset"),
                            )
                        })
                };
                let d = (centre(a)? - centre(b)?).norm();
                if d <= 0.0 {
                    return Err(FormatError::file(
                        &self.root,
                        format!("the scale's images `{a}` and `{b}` share one camera centre"),
                    ));
                }
                metres / d
            }
        };
        if !(s > 0.0 && s.is_finite()) {
            return Err(FormatError::file(
                &self.root,
                format!("the scale must be a positive number of metres per unit, found {s}"),
            ));
        }
        Ok(s)
    }

    /// Multiplies every camera centre and point by `s` (metres per unit).
    fn rescale(&mut self, s: f64) {
        for f in self.train.iter_mut().chain(self.test.iter_mut()) {
            f.pose.centre.coords *= s;
        }
        for p in &mut self.points {
            *p = p.map(|v| v * s);
        }
        self.units = Units::Metres;
        self.metres_per_unit = Some(s);
    }

    /// The frames of a split.
    pub fn frames(&self, split: DatasetSplit) -> &[DatasetFrame] {
        match split {
            DatasetSplit::Train => &self.train,
            DatasetSplit::Test => &self.test,
        }
    }

    /// Checks every image's size (from its header) against its camera's: the same size, or
    /// the same aspect ratio within 1 % (an image stored smaller or larger than calibrated).
    /// A mismatch is an error naming the file; a rotated image (a phone photo whose pixels
    /// stand the other way than its camera's) says so.
    pub fn check_image_sizes(&self) -> Result<(), FormatError> {
        use rayon::prelude::*;
        let frames: Vec<&DatasetFrame> = self.train.iter().chain(&self.test).collect();
        frames.par_iter().try_for_each(|f| {
            let (w, h) = image_size(&f.image)?;
            let k = &f.camera.intrinsics;
            let aspect = |w: u32, h: u32| w as f64 / h as f64;
            if (w, h) == (k.width, k.height)
                || (aspect(w, h) / aspect(k.width, k.height) - 1.0).abs() < 0.01
            {
                return Ok(());
            }
            let why = if (w, h) == (k.height, k.width) {
                " (turned by 90°: the camera was calibrated on the pixels as stored, not as an EXIF orientation shows them)"
            } else {
                ""
            };
            Err(FormatError::file(
                &f.image,
                format!(
                    "image is {w}×{h} but its camera is {}×{}{why}",
                    k.width, k.height
                ),
            ))
        })
    }

    /// The frames whose camera is not [`Self::intrinsics`] without distortion: those that
    /// [`Self::undistorted`] remaps.
    pub fn frames_to_remap(&self) -> usize {
        let k = Camera::pinhole(self.intrinsics);
        self.train
            .iter()
            .chain(&self.test)
            .filter(|f| f.camera != k)
            .count()
    }
}

/// An image's width and height from its header, its format told by its content (a `.png`
/// that holds a JPEG reads).
pub fn image_size(path: &Path) -> Result<(u32, u32), FormatError> {
    let err =
        |e: &dyn std::fmt::Display| FormatError::file(path, format!("cannot read image: {e}"));
    image::ImageReader::open(path)
        .map_err(|e| FormatError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| err(&e))?
        .into_dimensions()
        .map_err(|e| err(&e))
}

/// The most common image size's median focal lengths and principal point, each camera
/// undistorted first.
fn working_camera<'a>(frames: impl Iterator<Item = &'a DatasetFrame>) -> Intrinsics {
    let cams: Vec<Intrinsics> = frames.map(|f| f.camera.undistorted()).collect();
    let mut sizes: Vec<(u32, u32)> = cams.iter().map(|k| (k.width, k.height)).collect();
    sizes.sort_unstable();
    let mut best = (sizes[0], 0);
    for run in sizes.chunk_by(|a, b| a == b) {
        if run.len() > best.1 {
            best = (run[0], run.len());
        }
    }
    let (width, height) = best.0;
    let same: Vec<&Intrinsics> = cams
        .iter()
        .filter(|k| (k.width, k.height) == (width, height))
        .collect();
    let median = |f: fn(&Intrinsics) -> f64| {
        let mut v: Vec<f64> = same.iter().map(|k| f(k)).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    Intrinsics {
        width,
        height,
        fx: median(|k| k.fx),
        fy: median(|k| k.fy),
        cx: median(|k| k.cx),
        cy: median(|k| k.cy),
    }
}

/// The file that marks hrapr's generated datasets (their camera, seed and sequences' roles).
pub const SCENE_FILE: &str = "scene.json";

/// Intrinsics from a synthetic dataset's [`SCENE_FILE`], if there is one.
pub(crate) fn read_scene_intrinsics(root: &Path) -> Result<Option<Intrinsics>, FormatError> {
    let p = root.join(SCENE_FILE);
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

/// Decodes a frame's colour image (its format from its content, whatever its extension says).
pub fn load_rgb(frame: &DatasetFrame) -> Result<RgbImage, FormatError> {
    let p = &frame.image;
    let img = image::ImageReader::open(p)
        .map_err(|e| FormatError::io(p, e))?
        .with_guessed_format()
        .map_err(|e| FormatError::io(p, e))?
        .decode()
        .map_err(|e| FormatError::file(p, format!("cannot decode image: {e}")))?;
    Ok(img.into_rgb8())
}

/// Decodes a frame's depth (uint16 millimetres; 0 and 65535 are invalid, as in 7Scenes).
pub fn load_depth(frame: &DatasetFrame) -> Result<Option<DepthMap>, FormatError> {
    let Some(p) = &frame.depth else {
        return Ok(None);
    };
    read_depth_png(p).map(Some)
}

/// Decodes a depth PNG (uint16 millimetres; 0 and 65535 are invalid, as in 7Scenes).
pub fn read_depth_png(p: &Path) -> Result<DepthMap, FormatError> {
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
    Ok(DepthMap {
        width,
        height,
        metres,
    })
}
