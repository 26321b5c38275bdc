//! How images enter the graph and which of its outputs mean what.

/// Pixel normalisation before the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Normalize {
    /// `(pixel / 255 − mean) / std` per channel with ImageNet's mean (0.485, 0.456, 0.406) and
    /// std (0.229, 0.224, 0.225): torchvision's `Normalize` after `ToTensor`.
    #[default]
    Imagenet,
    /// `pixel / 255`.
    Unit,
}

/// What the rotation output holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RotationFormat {
    /// A quaternion `w x y z` of the camera-to-world rotation (normalised here), 4 values; or 7
    /// values `x y z w x y z` when the position and the rotation are one output (PoseNet-style).
    #[default]
    Quaternion,
    /// The 12 values of a 3 × 4 camera-to-world matrix `[R | c]`, row-major, OpenCV camera axes
    /// (x right, y down, z forwards); R is projected onto the nearest rotation.
    Matrix,
    /// As `matrix`, in the OpenGL camera axes of NeRF code (x right, y up, z backwards), as
    /// DFNet regresses it.
    MatrixOpengl,
}

/// How to feed a graph and read it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OnnxConfig {
    /// Input width × height; `None`: the graph's fixed size. Images of another size are resized
    /// (bilinear).
    pub input_size: Option<(u32, u32)>,
    /// Pixel normalisation.
    pub normalize: Normalize,
    /// The output holding the position (camera centre, 3 values); `None`: the first output.
    pub position_output: Option<String>,
    /// The output holding the rotation; `None`: the second output (or the first, when it has 7
    /// or 12 values a row).
    pub rotation_output: Option<String>,
    /// What the rotation output holds.
    pub rotation_format: RotationFormat,
    /// The output holding the embedding; `None`: no embedding.
    pub embedding_output: Option<String>,
    /// Read poses at all (`false` for a feature extractor E, which has only an embedding).
    pub poses: bool,
    /// Images a run when the graph's batch dimension is free; `None`: 8. A graph with a fixed
    /// batch runs at its own.
    pub batch: Option<usize>,
}

impl OnnxConfig {
    /// An APR's configuration: poses read, the defaults otherwise.
    pub fn apr() -> Self {
        Self {
            poses: true,
            ..Self::default()
        }
    }
}
