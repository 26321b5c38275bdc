//! The flag spellings of the libraries' enums (`--layout`, `--from` / `--to`, `--normalize`,
//! `--rotation-format`, `--split`, `--apr`, `--engine`, `--backbone`, `--heads`): the libraries know nothing of flags,
//! so each enum's values and their help live here, mapped onto the library's type by a value
//! parser.

use clap::builder::{EnumValueParser, TypedValueParser};
use clap::ValueEnum;
use hrapr_pipeline::convert::PoseFormat;
use hrapr_pipeline::dataset::Layout;
use hrapr_pipeline::learn::{AprKind, DatasetSplit, EfficientNetKind, Engine, Heads};
use hrapr_pipeline::onnx::{Normalize, RotationFormat};

/// `--layout`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LayoutFlag {
    /// Microsoft 7Scenes.
    #[value(name = "7scenes")]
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

impl From<LayoutFlag> for Layout {
    fn from(f: LayoutFlag) -> Self {
        match f {
            LayoutFlag::SevenScenes => Layout::SevenScenes,
            LayoutFlag::Cambridge => Layout::Cambridge,
            LayoutFlag::Colmap => Layout::Colmap,
            LayoutFlag::Transforms => Layout::Transforms,
            LayoutFlag::Kapture => Layout::Kapture,
        }
    }
}

/// `--from` / `--to` of `hrapr convert`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FormatFlag {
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

impl From<FormatFlag> for PoseFormat {
    fn from(f: FormatFlag) -> Self {
        match f {
            FormatFlag::Hrapr => PoseFormat::Hrapr,
            FormatFlag::Cambridge => PoseFormat::Cambridge,
            FormatFlag::SfmPgt => PoseFormat::SfmPgt,
            FormatFlag::Submission => PoseFormat::Submission,
            FormatFlag::Mapfree => PoseFormat::Mapfree,
            FormatFlag::Nefes => PoseFormat::Nefes,
            FormatFlag::Dsac => PoseFormat::Dsac,
            FormatFlag::Ace => PoseFormat::Ace,
            FormatFlag::Kapture => PoseFormat::Kapture,
        }
    }
}

/// `--normalize`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum NormalizeFlag {
    /// `(pixel / 255 − mean) / std` per channel with ImageNet's mean and std (torchvision's
    /// `Normalize` after `ToTensor`).
    Imagenet,
    /// `pixel / 255`.
    Unit,
}

impl From<NormalizeFlag> for Normalize {
    fn from(f: NormalizeFlag) -> Self {
        match f {
            NormalizeFlag::Imagenet => Normalize::Imagenet,
            NormalizeFlag::Unit => Normalize::Unit,
        }
    }
}

/// `--rotation-format`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RotationFormatFlag {
    /// A quaternion `w x y z` of the camera-to-world rotation, 4 values; or 7 values
    /// `x y z w x y z` when the position and the rotation are one output.
    Quaternion,
    /// The 12 values of a 3 × 4 camera-to-world matrix `[R | c]`, row-major, OpenCV camera axes.
    Matrix,
    /// As `matrix`, in the OpenGL camera axes of NeRF code, as DFNet regresses it.
    MatrixOpengl,
}

impl From<RotationFormatFlag> for RotationFormat {
    fn from(f: RotationFormatFlag) -> Self {
        match f {
            RotationFormatFlag::Quaternion => RotationFormat::Quaternion,
            RotationFormatFlag::Matrix => RotationFormat::Matrix,
            RotationFormatFlag::MatrixOpengl => RotationFormat::MatrixOpengl,
        }
    }
}

/// `--split`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SplitFlag {
    /// Training images.
    Train,
    /// Test (query) images.
    Test,
}

impl From<SplitFlag> for DatasetSplit {
    fn from(f: SplitFlag) -> Self {
        match f {
            SplitFlag::Train => DatasetSplit::Train,
            SplitFlag::Test => DatasetSplit::Test,
        }
    }
}

/// `--apr`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum AprFlag {
    /// The built-in PoseNet: E and the APR, one scene.
    Posenet,
    /// MS-Transformer: one network for every scene of a multi-scene dataset folder.
    Mstransformer,
    /// DFNet: pose regression trained with the feature field's synthetic views and direct
    /// feature matching against it (`--field`).
    Dfnet,
}

impl From<AprFlag> for AprKind {
    fn from(f: AprFlag) -> Self {
        match f {
            AprFlag::Posenet => AprKind::Posenet,
            AprFlag::Mstransformer => AprKind::Mstransformer,
            AprFlag::Dfnet => AprKind::Dfnet,
        }
    }
}

/// `--backbone`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BackboneFlag {
    /// EfficientNet-Lite0 (ReLU6, no squeeze-and-excitation): ImageNet weights ship on PyPI.
    #[value(alias = "efficientnet-lite0")]
    Lite0,
    /// EfficientNet-B0 (swish, squeeze-and-excitation): the paper's; its weights from a file.
    #[value(alias = "efficientnet-b0")]
    B0,
}

impl From<BackboneFlag> for EfficientNetKind {
    fn from(f: BackboneFlag) -> Self {
        match f {
            BackboneFlag::Lite0 => EfficientNetKind::Lite0,
            BackboneFlag::B0 => EfficientNetKind::B0,
        }
    }
}

/// `--heads`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum HeadsFlag {
    /// One pair of pose heads per scene (the authors' MSTransPoseNet).
    PerScene,
    /// One pair shared by every scene (their EMSTransPoseNet).
    Shared,
}

impl From<HeadsFlag> for Heads {
    fn from(f: HeadsFlag) -> Self {
        match f {
            HeadsFlag::PerScene => Heads::PerScene,
            HeadsFlag::Shared => Heads::Shared,
        }
    }
}

/// `--engine`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EngineFlag {
    /// tract on the CPU, burn with --gpu.
    Auto,
    /// The network as an ONNX graph run by tract, batch norms folded, one image per core (the
    /// fastest on a CPU; docs/performance.md).
    Tract,
    /// The training backend, in batches of --batch.
    Burn,
}

impl From<EngineFlag> for Engine {
    fn from(f: EngineFlag) -> Self {
        match f {
            EngineFlag::Auto => Engine::Auto,
            EngineFlag::Tract => Engine::Tract,
            EngineFlag::Burn => Engine::Burn,
        }
    }
}

/// The value parser of a flag enum, giving the library's type.
pub fn parser<F, T>() -> impl TypedValueParser<Value = T>
where
    F: ValueEnum + Clone + Send + Sync + 'static,
    T: From<F> + Clone + Send + Sync + 'static,
{
    EnumValueParser::<F>::new().map(T::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every flag value maps to the library variant of the same name, and every library
    /// variant has a flag.
    #[test]
    fn flags_spell_the_libraries_names() {
        let layouts: Vec<&str> = LayoutFlag::value_variants()
            .iter()
            .map(|f| Layout::from(*f).name())
            .collect();
        let flags: Vec<String> = LayoutFlag::value_variants()
            .iter()
            .map(|f| f.to_possible_value().unwrap().get_name().to_string())
            .collect();
        assert_eq!(layouts, flags);
        assert_eq!(layouts.len(), Layout::ALL.len());
        let formats: Vec<&str> = FormatFlag::value_variants()
            .iter()
            .map(|f| PoseFormat::from(*f).name())
            .collect();
        let names: Vec<&str> = PoseFormat::ALL.iter().map(|f| f.name()).collect();
        assert_eq!(formats, names);
        for f in FormatFlag::value_variants() {
            assert_eq!(
                f.to_possible_value().unwrap().get_name(),
                PoseFormat::from(*f).name()
            );
        }
        // The ONNX enums serialise (in stage records) as their flags spell them.
        for f in NormalizeFlag::value_variants() {
            let json = serde_json::to_value(Normalize::from(*f)).unwrap();
            assert_eq!(json, f.to_possible_value().unwrap().get_name());
        }
        for f in RotationFormatFlag::value_variants() {
            let json = serde_json::to_value(RotationFormat::from(*f)).unwrap();
            assert_eq!(json, f.to_possible_value().unwrap().get_name());
        }
        // So do the APR stages' (`--apr` in lower case, the others as their records have them).
        for f in AprFlag::value_variants() {
            let json = serde_json::to_value(AprKind::from(*f)).unwrap();
            assert_eq!(json, f.to_possible_value().unwrap().get_name());
        }
        for f in EngineFlag::value_variants() {
            let json = serde_json::to_value(Engine::from(*f)).unwrap();
            assert_eq!(json, f.to_possible_value().unwrap().get_name());
        }
        for f in BackboneFlag::value_variants() {
            let json = serde_json::to_value(EfficientNetKind::from(*f)).unwrap();
            assert_eq!(json, f.to_possible_value().unwrap().get_name());
        }
        for f in HeadsFlag::value_variants() {
            let json = serde_json::to_value(Heads::from(*f)).unwrap();
            assert_eq!(json, f.to_possible_value().unwrap().get_name());
        }
        for f in SplitFlag::value_variants() {
            let name = f.to_possible_value().unwrap().get_name().to_string();
            let json = serde_json::to_value(DatasetSplit::from(*f)).unwrap();
            assert_eq!(json.as_str().map(str::to_lowercase), Some(name));
        }
    }
}
