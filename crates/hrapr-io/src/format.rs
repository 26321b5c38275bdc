//! Every pose format by name: one reader and one writer that dispatch on [`PoseFormat`], for
//! `hrapr convert` and the Python package alike.
//!
//! ```
//! use hrapr_io::format::{read_poses, write_poses, PoseFormat};
//! use hrapr_io::PoseList;
//! let mut poses = PoseList::new();
//! poses.push("a.png".into(), hrapr_geometry::Pose::identity()).unwrap();
//! let dir = tempfile::tempdir().unwrap();
//! let out = dir.path().join("poses.txt");
//! write_poses(PoseFormat::Nefes, &out, &poses, None, None).unwrap();
//! let (back, confidence) = read_poses(PoseFormat::Nefes, &out).unwrap();
//! assert_eq!((back.len(), confidence), (1, None));
//! assert_eq!("nefes".parse::<PoseFormat>().unwrap(), PoseFormat::Nefes);
//! // The names are clap's: `--to sfm-pgt` and `"sfm-pgt".parse()` agree.
//! for f in PoseFormat::ALL {
//!     let clap_name = clap::ValueEnum::to_possible_value(&f).unwrap();
//!     assert_eq!(clap_name.get_name(), f.name());
//! }
//! ```

use crate::{FormatError, PoseList, SimilarityList};
use std::path::Path;

/// A pose file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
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

/// Writes poses in `format`; `confidence` is map-free's column (required there) and `scene`
/// its scene for every pose (see [`crate::mapfree::write_mapfree`]). A map-free zip is checked
/// against the benchmark's rules after writing.
pub fn write_poses(
    format: PoseFormat,
    path: &Path,
    poses: &PoseList,
    confidence: Option<&SimilarityList>,
    scene: Option<&str>,
) -> Result<(), FormatError> {
    let only_mapfree =
        |what: &str| FormatError::file(path, format!("{what} belongs to the map-free format only"));
    if format != PoseFormat::Mapfree {
        if confidence.is_some() {
            return Err(only_mapfree("a confidence column"));
        }
        if scene.is_some() {
            return Err(only_mapfree("a scene name"));
        }
    }
    match format {
        PoseFormat::Hrapr => crate::pose_file::write_pose_file(path, poses),
        PoseFormat::Cambridge => crate::cambridge::write_cambridge_split(path, poses),
        PoseFormat::Submission => crate::submission::write_submission(path, poses),
        PoseFormat::Mapfree => {
            let confidence = confidence.ok_or_else(|| {
                FormatError::file(
                    path,
                    "a map-free submission needs a confidence (S) per pose",
                )
            })?;
            crate::mapfree::write_mapfree(path, poses, confidence, scene)?;
            crate::mapfree::check_mapfree(path).map(|_| ())
        }
        PoseFormat::Nefes => crate::nefes::write_nefes(path, poses),
        PoseFormat::Dsac => crate::dsac::write_pose_folder(path, poses),
        PoseFormat::Kapture => crate::kapture::write_kapture(path, poses),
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
