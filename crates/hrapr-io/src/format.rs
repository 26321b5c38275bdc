//! Every pose format by name: one reader and one writer that dispatch on [`PoseFormat`], for
//! `hrapr convert` and the Python package alike.
//!
//! ```
//! use hrapr_io::format::{read_poses, write_poses, PoseFormat, WriteOptions};
//! use hrapr_io::PoseList;
//! let mut poses = PoseList::new();
//! poses.push("a.png".into(), hrapr_geometry::Pose::identity()).unwrap();
//! let dir = tempfile::tempdir().unwrap();
//! let out = dir.path().join("poses.txt");
//! write_poses(PoseFormat::Nefes, &out, &poses, &WriteOptions::default()).unwrap();
//! let (back, confidence) = read_poses(PoseFormat::Nefes, &out).unwrap();
//! assert_eq!((back.len(), confidence), (1, None));
//! assert_eq!("nefes".parse::<PoseFormat>().unwrap(), PoseFormat::Nefes);
//! // Names and parsing agree: `"sfm-pgt".parse()` is `PoseFormat::SfmPgt`.
//! for f in PoseFormat::ALL {
//!     assert_eq!(f.name().parse::<PoseFormat>().unwrap(), f);
//! }
//! ```

use crate::kapture::SensorCamera;
use crate::{FormatError, PoseList, SimilarityList};
use std::path::Path;

/// A pose file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PoseFormat {
    /// HR-APR `name x y z qw qx qy qz` (centre, camera-to-world).
    Hrapr,
    /// Cambridge Landmarks `dataset_*.txt` (3 header lines, centre, world-to-camera W P Q R).
    Cambridge,
    /// 7Scenes SfM pseudo ground truth `rgb_file qw qx qy qz tx ty tz f` (world-to-camera; input only).
    SfmPgt,
    /// visuallocalization.net submission `name qw qx qy qz tx ty tz` (world-to-camera).
    Submission,
    /// Map-free benchmark submission zip, `pose_SCENE.txt` lines `frame qw qx qy qz tx ty tz
    /// confidence` (world-to-camera; the confidence is S).
    Mapfree,
    /// NeFeS/DFNet `name` + 3 × 4 camera-to-world `[R | c]` row-major, OpenGL camera axes.
    Nefes,
    /// DSAC*/ACE `poses/` folder, one 4 × 4 camera-to-world `<frame>.pose.txt` per image.
    Dsac,
    /// ACE estimates `frame qw qx qy qz tx ty tz rot_err trans_err inliers` (input only).
    Ace,
    /// kapture folder (`sensors/trajectories.txt`, `records_camera.txt`; world-to-camera).
    Kapture,
}

impl PoseFormat {
    /// Every format.
    pub const ALL: [PoseFormat; 9] = [
        PoseFormat::Hrapr,
        PoseFormat::Cambridge,
        PoseFormat::SfmPgt,
        PoseFormat::Submission,
        PoseFormat::Mapfree,
        PoseFormat::Nefes,
        PoseFormat::Dsac,
        PoseFormat::Ace,
        PoseFormat::Kapture,
    ];

    /// The command-line name (`sfm-pgt`, `mapfree`, …).
    pub fn name(self) -> &'static str {
        match self {
            PoseFormat::Hrapr => "hrapr",
            PoseFormat::Cambridge => "cambridge",
            PoseFormat::SfmPgt => "sfm-pgt",
            PoseFormat::Submission => "submission",
            PoseFormat::Mapfree => "mapfree",
            PoseFormat::Nefes => "nefes",
            PoseFormat::Dsac => "dsac",
            PoseFormat::Ace => "ace",
            PoseFormat::Kapture => "kapture",
        }
    }

    /// Whether the format carries a per-image confidence (S for map-free, inliers for ACE).
    pub fn has_confidence(self) -> bool {
        matches!(self, PoseFormat::Mapfree | PoseFormat::Ace)
    }
}

impl std::str::FromStr for PoseFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|f| f.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|f| f.name()).collect();
                format!("unknown pose format `{s}` (one of {})", names.join(", "))
            })
    }
}

/// Reads poses (camera-to-world) and, for formats that have one, the confidence column.
pub fn read_poses(
    format: PoseFormat,
    path: &Path,
) -> Result<(PoseList, Option<SimilarityList>), FormatError> {
    Ok(match format {
        PoseFormat::Hrapr => (crate::pose_file::read_pose_file(path)?, None),
        PoseFormat::Cambridge => (crate::cambridge::read_cambridge_split(path)?, None),
        PoseFormat::SfmPgt => (crate::sfm_pgt::read_sfm_pgt(path)?.poses, None),
        PoseFormat::Submission => (crate::submission::read_submission(path)?, None),
        PoseFormat::Mapfree => {
            let (p, c) = crate::mapfree::read_mapfree(path)?;
            (p, Some(c))
        }
        PoseFormat::Nefes => (crate::nefes::read_nefes(path)?, None),
        PoseFormat::Dsac => (crate::dsac::read_pose_folder(path)?, None),
        PoseFormat::Ace => {
            let (p, c) = crate::dsac::read_ace_poses(path)?;
            (p, Some(c))
        }
        PoseFormat::Kapture => (crate::kapture::read_kapture(path)?, None),
    })
}

/// What some formats carry beside the poses.
#[derive(Debug, Clone, Copy, Default)]
pub struct WriteOptions<'a> {
    /// Map-free's confidence column (required there): S per pose.
    pub confidence: Option<&'a SimilarityList>,
    /// Map-free: the scene of every pose (see [`crate::mapfree::write_mapfree`]).
    pub scene: Option<&'a str>,
    /// kapture: each pose's camera, in the poses' order (required there: kapture's sensors
    /// declare their model and size).
    pub cameras: Option<&'a [SensorCamera]>,
}

/// Writes poses in `format` with what the format needs of `options`; an option that belongs to
/// another format is an error. A map-free zip is checked against the benchmark's rules before
/// it is written.
pub fn write_poses(
    format: PoseFormat,
    path: &Path,
    poses: &PoseList,
    options: &WriteOptions<'_>,
) -> Result<(), FormatError> {
    let only = |what: &str, owner: &str| {
        FormatError::file(path, format!("{what} belongs to the {owner} format only"))
    };
    if format != PoseFormat::Mapfree {
        if options.confidence.is_some() {
            return Err(only("a confidence column", "map-free"));
        }
        if options.scene.is_some() {
            return Err(only("a scene name", "map-free"));
        }
    }
    if format != PoseFormat::Kapture && options.cameras.is_some() {
        return Err(only("a camera per image", "kapture"));
    }
    match format {
        PoseFormat::Hrapr => crate::pose_file::write_pose_file(path, poses),
        PoseFormat::Cambridge => crate::cambridge::write_cambridge_split(path, poses),
        PoseFormat::Submission => crate::submission::write_submission(path, poses),
        PoseFormat::Mapfree => {
            let confidence = options.confidence.ok_or_else(|| {
                FormatError::file(
                    path,
                    "a map-free submission needs a confidence (S) per pose",
                )
            })?;
            crate::mapfree::write_mapfree(path, poses, confidence, options.scene)
        }
        PoseFormat::Nefes => crate::nefes::write_nefes(path, poses),
        PoseFormat::Dsac => crate::dsac::write_pose_folder(path, poses),
        PoseFormat::Kapture => {
            let cameras = options.cameras.ok_or_else(|| {
                FormatError::file(
                    path,
                    "kapture's sensors need each image's camera (its intrinsics, or at least its size)",
                )
            })?;
            crate::kapture::write_kapture(path, poses, cameras)
        }
        PoseFormat::SfmPgt => Err(FormatError::file(
            path,
            "sfm-pgt needs a focal length per image and is an input format only",
        )),
        PoseFormat::Ace => Err(FormatError::file(
            path,
            "ace's error columns need the ground truth: it is an input format only",
        )),
    }
}
