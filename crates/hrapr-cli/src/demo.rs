//! `hrapr demo`: the flags of the whole pipeline's run, turned into its settings.

use crate::arg_enums::{parser, AprFlag};
use crate::dataset::DatasetArgs;
use clap::Args;
use hrapr_pipeline::demo::{DemoSettings, SceneKind};
use hrapr_pipeline::learn::AprKind;
use std::path::PathBuf;

/// Arguments of `hrapr demo`.
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output folder: the dataset, the model, the field, every intermediate file, `report.html`
    /// and `summary.json`.
    #[arg(long, default_value_os_t = DemoSettings::default().out)]
    pub out: PathBuf,
    /// A smaller scene with smaller images and shorter training (2–4 minutes).
    #[arg(long)]
    pub quick: bool,
    /// Redo every stage.
    #[arg(long)]
    pub overwrite: bool,
    /// Run the networks on GPU 0 (needs the cuda feature).
    #[arg(long)]
    pub gpu: bool,
    /// Render grid HxW of the feature field and of refinement (the plan's: 30x40; NeFeS
    /// renders 60x80). The coarse-to-fine blur keeps its angular size: a tenth of the grid's
    /// width in pixels.
    #[arg(long, value_name = "HxW", value_parser = |s: &str| hrapr_pipeline::util::parse_hxw(s, 2))]
    pub grid: Option<(usize, usize)>,
    /// Samples per ray of the field and of refinement (the plan's: 48; NeFeS: 64).
    #[arg(long)]
    pub samples: Option<usize>,
    /// The APR: `posenet` (the built-in PoseNet on the room), `mstransformer` (one
    /// MS-Transformer over the four indoor scenes, per-scene rows and their average as the
    /// paper's Table II) or `dfnet` (DFNet on the room or the street, trained against the
    /// field; E stays the PoseNet, whose own poses `summary.json` gives as `posenet`).
    #[arg(long, default_value = "posenet", value_parser = parser::<AprFlag, AprKind>())]
    pub apr: AprKind,
    /// The scene of the PoseNet's or DFNet's demo: `room` (7Scenes-sized) or `street`
    /// (Cambridge-sized, with the paper's outdoor settings, a field of near-cubic voxels, the
    /// sky as a direction-only background, and the retrieval fallback for queries with S < γ).
    #[arg(long, value_parser = ["room", "street"], default_value = "room")]
    pub scene: String,
    /// The retrieval fallback indoors too (the street's plan always runs it): queries with
    /// S < γ also start from their most similar training image's pose, refined uniformly,
    /// with the hierarchical and with the escalating schedule (with `--apr mstransformer`,
    /// in every scene, its rows averaged as the others).
    #[arg(long)]
    pub fallback: bool,
    /// Your own dataset in place of the generated scene (any layout `hrapr dataset info`
    /// reads: COLMAP, transforms.json, kapture, 7Scenes, Cambridge): the same stages on its
    /// images, the plan's grid at their aspect ratio and d_th at their cameras' spacing.
    #[arg(long, conflicts_with = "scene")]
    pub dataset: Option<PathBuf>,
    /// How to read --dataset.
    #[command(flatten)]
    pub read: DatasetArgs,
    /// Seed of the learned stages (E/APR and its calibration model, DFNet, MS-Transformer, the
    /// feature field); the generated scene stays the same. Reruns with one seed are identical
    /// on one machine; docs/results.md gives the spread over seeds.
    #[arg(long, default_value_t = DemoSettings::default().train_seed)]
    pub train_seed: u64,
    /// Training frames of each generated scene in place of the plan's (1000 in the room).
    #[arg(long, conflicts_with = "dataset")]
    pub train_frames: Option<usize>,
    /// Test frames of each generated scene in place of the plan's.
    #[arg(long, conflicts_with = "dataset")]
    pub test_frames: Option<usize>,
    /// Epochs of E's (and DFNet's or MS-Transformer's) training in place of the plan's.
    #[arg(long)]
    pub epochs: Option<usize>,
}

impl From<DemoArgs> for DemoSettings {
    fn from(a: DemoArgs) -> Self {
        Self {
            out: a.out,
            quick: a.quick,
            overwrite: a.overwrite,
            gpu: a.gpu,
            grid: a.grid,
            samples: a.samples,
            apr: a.apr,
            scene: if a.scene == "street" {
                SceneKind::Street
            } else {
                SceneKind::Room
            },
            fallback: a.fallback,
            dataset: a.dataset.map(|d| (d, a.read.options())),
            train_seed: a.train_seed,
            train_frames: a.train_frames,
            test_frames: a.test_frames,
            epochs: a.epochs,
        }
    }
}
