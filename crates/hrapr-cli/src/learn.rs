//! `hrapr train`, `hrapr predict` and `hrapr extract`: the flags of the APR stages, turned
//! into their jobs.

use crate::arg_enums::{
    parser, AprFlag, BackboneFlag, EngineFlag, HeadsFlag, NormalizeFlag, RotationFormatFlag,
    SplitFlag,
};
use crate::dataset::DatasetArgs;
use clap::Args;
use hrapr_pipeline::learn::{
    AprKind, DatasetSplit, DfnetSettings, EfficientNetKind, Engine, FeatureMatching, Heads,
    Holdout, ImageTransform, MsTransformerSettings, Optimisation, PoseLoss, PoseNetSettings,
    PredictJob, Synthesis, TrainJob, TrainMode, TrainSettings, Weights,
};
use hrapr_pipeline::onnx::{Normalize, OnnxIo, RotationFormat};

use std::path::PathBuf;

/// Arguments of `hrapr train`. The flags a user leaves out take the chosen APR's defaults
/// (`PoseNetSettings`, `MsTransformerSettings`, `DfnetSettings`); a flag of another APR is
/// refused.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Dataset folder (7Scenes or Cambridge layout, real or from `hrapr synth`); with --apr
    /// mstransformer a folder of such scene folders (7Scenes as distributed, `hrapr synth
    /// --scene indoor`).
    #[arg(long)]
    pub dataset: PathBuf,
    /// How to read the dataset.
    #[command(flatten)]
    pub read: DatasetArgs,
    /// The APR: `posenet` (E and the built-in APR), `mstransformer` (the paper's multi-scene
    /// APR, trained on a fixed backbone whose two activation maps are computed once per view;
    /// its defaults are the authors': 30 epochs, batch 8, weight decay 1e-4, learning rate
    /// × 0.1 after every third of the epochs) or `dfnet` (DFNet on Lite0 from stage 8 —
    /// --train-from-stage, --adapt-bn — trained against --field: pose loss, synthetic views,
    /// feature matching).
    #[arg(long, default_value = "posenet", value_parser = parser::<AprFlag, AprKind>())]
    pub apr: AprKind,
    /// MS-Transformer's pose heads [default: per-scene].
    #[arg(long, value_parser = parser::<HeadsFlag, Heads>())]
    pub heads: Option<Heads>,
    /// MS-Transformer: epochs between learning-rate drops (× 0.1) [default: a third of the
    /// epochs, 10 of the authors' 30].
    #[arg(long)]
    pub lr_step: Option<usize>,
    /// Output model folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Backbone [default: lite0; dfnet trains on lite0 only].
    #[arg(long, value_parser = parser::<BackboneFlag, EfficientNetKind>())]
    pub backbone: Option<EfficientNetKind>,
    /// Backbone weights: a .pth/.safetensors file with PyTorch EfficientNet names, `pretrained`
    /// (Lite0's ImageNet weights, fetched once into the cache) or `none` (random)
    /// [default: pretrained].
    #[arg(long)]
    pub weights: Option<Weights>,
    /// PoseNet: fine-tune the whole network instead of training the head on a frozen backbone.
    #[arg(long, conflicts_with = "train_from_stage")]
    pub full: bool,
    /// Partial fine-tuning: keep the stem and stages 1..K−1 fixed (their output is computed
    /// once per cached view), train stages K..=7, the head convolution and the head. K is 1..=8
    /// (8: the 1×1 head convolution alone; Lite0/B0 stage 6 starts at block 11, 7 at 15)
    /// [default: PoseNet the frozen backbone; dfnet 8].
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u8).range(1..=8))]
    pub train_from_stage: Option<u8>,
    /// With --train-from-stage K: keep the weights of stages K.. fixed too and only
    /// re-estimate their BatchNorm statistics on the scene while the head trains.
    #[arg(long, requires = "train_from_stage")]
    pub adapt_bn: bool,
    /// Epochs (DFNet: of the pose loss, before its feature-matching epochs) [default: 300;
    /// mstransformer 30; dfnet 40].
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Batch size [default: 64; mstransformer 8].
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Adam learning rate [default: 1e-4; dfnet 5e-4].
    #[arg(long)]
    pub lr: Option<f64>,
    /// Adam weight decay [default: 5e-4; mstransformer 1e-4].
    #[arg(long)]
    pub weight_decay: Option<f64>,
    /// PoseNet: keep sx, sq fixed at their initial values.
    #[arg(long)]
    pub fixed_weights: bool,
    /// Initial sx [default: 0].
    #[arg(long, allow_hyphen_values = true)]
    pub sx: Option<f32>,
    /// Initial sq [default: -3].
    #[arg(long, allow_hyphen_values = true)]
    pub sq: Option<f32>,
    /// Shorter image side after resizing.
    #[arg(long, default_value_t = ImageTransform::default().resize_short)]
    pub resize: u32,
    /// Side of the square crop fed to the network.
    #[arg(long, default_value_t = ImageTransform::default().crop)]
    pub crop: u32,
    /// Colour jitter strength (0 turns it off).
    #[arg(long, default_value_t = ImageTransform::default().jitter)]
    pub jitter: f32,
    /// Frozen and partial modes: augmented views cached per training image besides the
    /// centred one [default: 2; dfnet 0, whose synthetic views add other poses instead].
    #[arg(long)]
    pub aug_copies: Option<usize>,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// PoseNet: also train a calibration model the same way on every training sequence but
    /// SEQ (`last`: the last one), from the activations already cached, and write its
    /// predictions and embeddings of the held-out sequence and the others' embeddings to
    /// OUT/calibration/ — what `hrapr gamma` needs to choose γ without test labels. Not with
    /// --full.
    #[arg(long, value_name = "SEQ", conflicts_with = "full")]
    pub calibration_holdout: Option<Holdout>,
    /// Run on GPU 0 (needs the cuda feature).
    #[arg(long)]
    pub gpu: bool,
    /// With --apr mstransformer: do not predict every scene's test images after training to
    /// log their median errors (`hrapr predict` writes them; the demo predicts them anyway).
    #[arg(long)]
    pub no_test_log: bool,
    /// DFNet's settings (--apr dfnet).
    #[command(flatten)]
    pub dfnet: DfnetArgs,
    /// Retrain when the model exists.
    #[arg(long)]
    pub overwrite: bool,
}

impl TrainArgs {
    /// The job the flags ask for: the APR's defaults where a flag is left out.
    pub fn job(&self) -> anyhow::Result<TrainJob> {
        let settings = match self.apr {
            AprKind::Posenet => TrainSettings::Posenet(self.posenet()?),
            AprKind::Mstransformer => TrainSettings::Mstransformer(self.mstransformer()?),
            AprKind::Dfnet => self.dfnet()?,
        };
        Ok(TrainJob {
            dataset: self.dataset.clone(),
            read: self.read.options(),
            out: self.out.clone(),
            settings,
            seed: self.seed,
            gpu: self.gpu,
        })
    }

    fn posenet(&self) -> anyhow::Result<PoseNetSettings> {
        refuse(
            "the built-in PoseNet",
            &[
                ("--heads", self.heads.is_some()),
                ("--lr-step", self.lr_step.is_some()),
                ("--no-test-log", self.no_test_log),
            ],
        )?;
        self.dfnet.refuse("the built-in PoseNet")?;
        let d = PoseNetSettings::default();
        let mode = match (self.full, self.train_from_stage) {
            (true, _) => TrainMode::Full,
            (false, Some(k)) if self.adapt_bn => TrainMode::Adapted {
                from_stage: k.into(),
            },
            (false, Some(k)) => TrainMode::Partial {
                from_stage: k.into(),
            },
            (false, None) => TrainMode::Frozen,
        };
        Ok(PoseNetSettings {
            backbone: self.backbone.unwrap_or(d.backbone),
            weights: self.weights.clone().unwrap_or(d.weights),
            mode,
            optimisation: self.optimisation(d.optimisation),
            loss: self.loss(d.loss),
            learn_loss_weights: !self.fixed_weights,
            transform: self.transform(),
            aug_copies: self.aug_copies.unwrap_or(d.aug_copies),
            calibration_holdout: self.calibration_holdout.clone(),
        })
    }

    fn mstransformer(&self) -> anyhow::Result<MsTransformerSettings> {
        refuse(
            "MS-Transformer, which trains its transformers and heads on a fixed backbone,",
            &[
                ("--full", self.full),
                ("--train-from-stage", self.train_from_stage.is_some()),
                ("--adapt-bn", self.adapt_bn),
                ("--calibration-holdout", self.calibration_holdout.is_some()),
                ("--fixed-weights", self.fixed_weights),
            ],
        )?;
        self.dfnet.refuse("MS-Transformer")?;
        let d = MsTransformerSettings::default();
        Ok(MsTransformerSettings {
            backbone: self.backbone.unwrap_or(d.backbone),
            weights: self.weights.clone().unwrap_or(d.weights),
            heads: self.heads.unwrap_or(d.heads),
            optimisation: self.optimisation(d.optimisation),
            lr_step: self.lr_step,
            loss: self.loss(d.loss),
            transform: self.transform(),
            aug_copies: self.aug_copies.unwrap_or(d.aug_copies),
            test_log: !self.no_test_log,
        })
    }

    fn dfnet(&self) -> anyhow::Result<TrainSettings> {
        refuse(
            "DFNet, which trains from --train-from-stage K (default 8) on Lite0,",
            &[
                ("--full", self.full),
                ("--calibration-holdout", self.calibration_holdout.is_some()),
                ("--fixed-weights", self.fixed_weights),
                ("--heads", self.heads.is_some()),
                ("--lr-step", self.lr_step.is_some()),
                ("--no-test-log", self.no_test_log),
                ("--sx", self.sx.is_some()),
                ("--sq", self.sq.is_some()),
                (
                    "--backbone b0 (VGG-16's ImageNet weights ship in no registry package; load an authors' VGG-16 checkpoint instead)",
                    self.backbone.is_some_and(|b| b != EfficientNetKind::Lite0),
                ),
            ],
        )?;
        let Some(field) = self.dfnet.field.clone() else {
            anyhow::bail!("--apr dfnet needs --field: the feature field (`hrapr field train`) of this dataset");
        };
        let d = DfnetSettings::default();
        let f = &self.dfnet;
        let settings = DfnetSettings {
            weights: self.weights.clone().unwrap_or(d.weights),
            from_stage: self.train_from_stage.unwrap_or(d.from_stage),
            adapt_bn: self.adapt_bn,
            optimisation: self.optimisation(d.optimisation),
            transform: self.transform(),
            aug_copies: self.aug_copies.unwrap_or(d.aug_copies),
            synthesis: Synthesis {
                views: f.synthetic_views.unwrap_or(d.synthesis.views),
                translation: f.synthetic_translation.unwrap_or(d.synthesis.translation),
                rotation_deg: f.synthetic_rotation.unwrap_or(d.synthesis.rotation_deg),
                size: f.synthetic_size,
            },
            matching: FeatureMatching {
                epochs: f.feature_epochs.unwrap_or(d.matching.epochs),
                lr: f.feature_lr.unwrap_or(d.matching.lr),
                weight: f.feature_weight.unwrap_or(d.matching.weight),
                blur: f.feature_blur.unwrap_or(d.matching.blur),
                unlabelled: f.unlabelled,
                match_train: !f.no_match_train,
            },
        };
        if !settings.matching.match_train && settings.matching.unlabelled.is_none() {
            anyhow::bail!("--no-match-train leaves nothing to match: give --unlabelled test");
        }
        Ok(TrainSettings::Dfnet { field, settings })
    }

    fn optimisation(&self, d: Optimisation) -> Optimisation {
        Optimisation {
            epochs: self.epochs.unwrap_or(d.epochs),
            batch_size: self.batch_size.unwrap_or(d.batch_size),
            lr: self.lr.unwrap_or(d.lr),
            weight_decay: self.weight_decay.unwrap_or(d.weight_decay),
        }
    }

    fn loss(&self, d: PoseLoss) -> PoseLoss {
        PoseLoss {
            sx: self.sx.unwrap_or(d.sx),
            sq: self.sq.unwrap_or(d.sq),
        }
    }

    fn transform(&self) -> ImageTransform {
        ImageTransform {
            resize_short: self.resize,
            crop: self.crop,
            jitter: self.jitter,
        }
    }
}

/// Refuses the flags given that `apr` does not take.
fn refuse(apr: &str, flags: &[(&str, bool)]) -> anyhow::Result<()> {
    let given: Vec<&str> = flags.iter().filter(|(_, g)| *g).map(|(f, _)| *f).collect();
    if !given.is_empty() {
        anyhow::bail!("{apr} takes no {}", given.join(", "));
    }
    Ok(())
}

/// `hrapr train`'s settings of `--apr dfnet` (none given: every field's default).
#[derive(Args, Debug, Clone, Default)]
pub struct DfnetArgs {
    /// With --apr dfnet: the feature field (`hrapr field train` on this dataset) that renders
    /// the synthetic views and that predicted poses are matched against.
    #[arg(long)]
    pub field: Option<PathBuf>,
    /// DFNet: synthetic views rendered by the field per training image, at poses perturbed
    /// uniformly within ±--synthetic-translation per axis and ±--synthetic-rotation about each
    /// camera axis (random view synthesis; 0: none) [default: 1].
    #[arg(long, value_name = "N")]
    pub synthetic_views: Option<usize>,
    /// DFNet: largest shift of a synthetic view's centre per axis, metres [default: 0.2, the
    /// authors' indoor value].
    #[arg(long, value_name = "M")]
    pub synthetic_translation: Option<f64>,
    /// DFNet: largest turn of a synthetic view about each camera axis, degrees [default: 10].
    #[arg(long, value_name = "DEG")]
    pub synthetic_rotation: Option<f64>,
    /// DFNet: synthetic views' size HxW [default: half the dataset's images].
    #[arg(long, value_name = "HxW", value_parser = parse_synthetic_size)]
    pub synthetic_size: Option<(usize, usize)>,
    /// DFNet: epochs of direct feature matching after the pose epochs (0: none) [default: 10].
    #[arg(long, value_name = "N")]
    pub feature_epochs: Option<usize>,
    /// DFNet: Adam learning rate of the first feature-matching epoch, falling linearly to a
    /// tenth of it at the last [default: 5e-4].
    #[arg(long)]
    pub feature_lr: Option<f64>,
    /// DFNet: weight of the matching loss against a labelled batch's pose loss [default: 1].
    #[arg(long)]
    pub feature_weight: Option<f64>,
    /// DFNet: blur of the matching at its first epoch, render-grid pixels, falling to none at
    /// the last [default: 4].
    #[arg(long)]
    pub feature_blur: Option<f64>,
    /// DFNet: also match the images of this split, without their labels (`test`: the queries,
    /// as the authors' DFNet_dm).
    #[arg(long, value_parser = parser::<SplitFlag, DatasetSplit>())]
    pub unlabelled: Option<DatasetSplit>,
    /// DFNet: match only the --unlabelled images, not the training images.
    #[arg(long)]
    pub no_match_train: bool,
}

impl DfnetArgs {
    /// Refuses DFNet's flags for another APR.
    fn refuse(&self, apr: &str) -> anyhow::Result<()> {
        refuse(
            apr,
            &[
                ("--field", self.field.is_some()),
                ("--synthetic-views", self.synthetic_views.is_some()),
                (
                    "--synthetic-translation",
                    self.synthetic_translation.is_some(),
                ),
                ("--synthetic-rotation", self.synthetic_rotation.is_some()),
                ("--synthetic-size", self.synthetic_size.is_some()),
                ("--feature-epochs", self.feature_epochs.is_some()),
                ("--feature-lr", self.feature_lr.is_some()),
                ("--feature-weight", self.feature_weight.is_some()),
                ("--feature-blur", self.feature_blur.is_some()),
                ("--unlabelled", self.unlabelled.is_some()),
                ("--no-match-train", self.no_match_train),
            ],
        )
    }
}

/// `--synthetic-size`: `HxW`, both sides at least 8.
fn parse_synthetic_size(s: &str) -> Result<(usize, usize), String> {
    hrapr_pipeline::util::parse_hxw(s, 8)
}

/// Arguments shared by `hrapr extract` and `hrapr predict`.
#[derive(Args, Debug)]
pub struct InferArgs {
    /// Trained model folder (from `hrapr train`).
    #[arg(long, required_unless_present = "onnx")]
    pub model: Option<PathBuf>,
    /// An APR (predict) or feature extractor E (extract) exported to ONNX, run by tract
    /// instead of a trained model; its first input is a float32 NCHW RGB batch.
    #[arg(long, conflicts_with_all = ["model", "gpu"])]
    pub onnx: Option<PathBuf>,
    /// With --onnx: how to feed and read the graph.
    #[command(flatten)]
    pub onnx_io: OnnxArgs,
    /// Dataset folder.
    #[arg(long)]
    pub dataset: PathBuf,
    /// How to read the dataset.
    #[command(flatten)]
    pub read: DatasetArgs,
    /// Which split.
    #[arg(long, default_value = "test", value_parser = parser::<SplitFlag, DatasetSplit>())]
    pub split: DatasetSplit,
    /// Output file.
    #[arg(long)]
    pub out: PathBuf,
    /// `hrapr predict`: also write the embeddings here (as `hrapr extract` would), in the same pass.
    #[arg(long)]
    pub embeddings: Option<PathBuf>,
    /// Images per batch.
    #[arg(long, default_value_t = PredictJob::BATCH)]
    pub batch: usize,
    /// Run on GPU 0 (needs the cuda feature).
    #[arg(long)]
    pub gpu: bool,
    /// Inference engine of a trained model (--model).
    #[arg(long, default_value = "auto", conflicts_with = "onnx", value_parser = parser::<EngineFlag, Engine>())]
    pub engine: Engine,
    /// `hrapr predict` with an MS-Transformer model: the scene folder of the multi-scene
    /// --dataset to predict, written to the pose file --out (with the predicted scenes in
    /// `<out stem>.scenes.txt`); without it, every scene into the folder --out
    /// (`<scene>.txt`, `<scene>.scenes.txt`).
    #[arg(long)]
    pub scene: Option<String>,
    /// Redo when the output exists.
    #[arg(long)]
    pub overwrite: bool,
}

impl InferArgs {
    /// The job the flags ask for.
    pub fn job(&self) -> PredictJob {
        PredictJob {
            model: self.model.clone(),
            onnx: self.onnx.clone(),
            onnx_io: self.onnx_io.io(),
            dataset: self.dataset.clone(),
            read: self.read.options(),
            split: self.split,
            out: self.out.clone(),
            embeddings: self.embeddings.clone(),
            batch: self.batch,
            gpu: self.gpu,
            engine: self.engine,
            scene: self.scene.clone(),
        }
    }
}

/// How to feed and read an ONNX graph (with `--onnx`).
#[derive(Args, Debug, Clone, Default)]
pub struct OnnxArgs {
    /// Input width × height (default: the graph's fixed size); images are resized to it
    /// (bilinear).
    #[arg(long, value_name = "WxH", value_parser = hrapr_pipeline::util::parse_wxh, requires = "onnx")]
    pub input_size: Option<(u32, u32)>,
    /// Pixel normalisation: imagenet (torchvision's mean/std after /255) or unit (pixel / 255).
    #[arg(long, requires = "onnx", value_parser = parser::<NormalizeFlag, Normalize>())]
    pub normalize: Option<Normalize>,
    /// The output holding the position (default: the first).
    #[arg(long, value_name = "NAME", requires = "onnx")]
    pub position_output: Option<String>,
    /// The output holding the rotation (default: the second, or the first when it has 7 or 12
    /// values an image).
    #[arg(long, value_name = "NAME", requires = "onnx")]
    pub rotation_output: Option<String>,
    /// quaternion (w x y z, camera-to-world), matrix (3 × 4 camera-to-world, row-major) or
    /// matrix-opengl (the same in NeRF's camera axes, as DFNet regresses it).
    #[arg(long, requires = "onnx", value_parser = parser::<RotationFormatFlag, RotationFormat>())]
    pub rotation_format: Option<RotationFormat>,
    /// The output holding the embedding (needed by extract, and by predict --embeddings).
    #[arg(long, value_name = "NAME", requires = "onnx")]
    pub embedding_output: Option<String>,
}

impl OnnxArgs {
    /// How the flags feed and read the graph.
    pub(crate) fn io(&self) -> OnnxIo {
        OnnxIo {
            input_size: self.input_size,
            normalize: self.normalize,
            position_output: self.position_output.clone(),
            rotation_output: self.rotation_output.clone(),
            rotation_format: self.rotation_format,
            embedding_output: self.embedding_output.clone(),
        }
    }
}

/// Runs `hrapr train`.
pub fn train(a: TrainArgs) -> anyhow::Result<()> {
    hrapr_pipeline::learn::train(&a.job()?, a.overwrite)
}

/// Runs `hrapr predict`.
pub fn predict(a: InferArgs) -> anyhow::Result<()> {
    if a.embeddings.is_some() && a.onnx.is_some() && a.onnx_io.embedding_output.is_none() {
        anyhow::bail!("--embeddings with --onnx needs --embedding-output NAME");
    }
    hrapr_pipeline::learn::predict(&a.job(), a.overwrite)
}

/// Runs `hrapr extract`.
pub fn extract(a: InferArgs) -> anyhow::Result<()> {
    hrapr_pipeline::learn::extract(&a.job(), a.overwrite)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    fn args(extra: &[&str]) -> TrainArgs {
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            train: TrainArgs,
        }
        let base = ["hrapr", "--dataset", "d", "--out", "o"];
        Cli::try_parse_from(base.iter().chain(extra)).unwrap().train
    }

    /// The flags left out are each APR's library defaults.
    #[test]
    fn the_flags_defaults_are_the_librarys() {
        let job = args(&[]).job().unwrap();
        assert_eq!(job.settings, TrainSettings::default());
        assert_eq!((job.seed, job.gpu), (0, false));
        assert_eq!(job.read, Default::default());
        assert_eq!(
            args(&["--apr", "mstransformer"]).job().unwrap().settings,
            TrainSettings::Mstransformer(Default::default())
        );
        assert_eq!(
            args(&["--apr", "dfnet", "--field", "f"])
                .job()
                .unwrap()
                .settings,
            TrainSettings::Dfnet {
                field: "f".into(),
                settings: Default::default()
            }
        );
    }

    /// The per-APR defaults the help states are each settings type's `Default`.
    #[test]
    fn the_help_states_each_aprs_defaults() {
        use clap::CommandFactory;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            train: TrainArgs,
        }
        let cmd = Cli::command();
        let help = |id: &str| {
            let arg = cmd.get_arguments().find(|a| a.get_id() == id).unwrap();
            arg.get_help().unwrap().to_string()
        };
        let (p, m, d) = (
            PoseNetSettings::default(),
            MsTransformerSettings::default(),
            DfnetSettings::default(),
        );
        let (po, mo, dop) = (p.optimisation, m.optimisation, d.optimisation);
        for (id, stated) in [
            (
                "epochs",
                format!(
                    "[default: {}; mstransformer {}; dfnet {}]",
                    po.epochs, mo.epochs, dop.epochs
                ),
            ),
            (
                "batch_size",
                format!(
                    "[default: {}; mstransformer {}]",
                    po.batch_size, mo.batch_size
                ),
            ),
            ("lr", format!("[default: {:e}; dfnet {:e}]", po.lr, dop.lr)),
            (
                "weight_decay",
                format!(
                    "[default: {:e}; mstransformer {:e}]",
                    po.weight_decay, mo.weight_decay
                ),
            ),
            (
                "aug_copies",
                format!("[default: {}; dfnet {}", p.aug_copies, d.aug_copies),
            ),
            ("sx", format!("[default: {}]", p.loss.sx)),
            ("sq", format!("[default: {}]", p.loss.sq)),
            (
                "synthetic_views",
                format!("[default: {}]", d.synthesis.views),
            ),
            (
                "synthetic_translation",
                format!("[default: {},", d.synthesis.translation),
            ),
            (
                "synthetic_rotation",
                format!("[default: {}]", d.synthesis.rotation_deg),
            ),
            (
                "feature_epochs",
                format!("[default: {}]", d.matching.epochs),
            ),
            ("feature_lr", format!("[default: {:e}]", d.matching.lr)),
            (
                "feature_weight",
                format!("[default: {}]", d.matching.weight),
            ),
            ("feature_blur", format!("[default: {}]", d.matching.blur)),
        ] {
            let h = help(id);
            assert!(
                h.replace('\n', " ").contains(&stated),
                "--{id}: {h:?} lacks {stated:?}"
            );
        }
        assert_eq!((m.loss, dop.batch_size), (p.loss, po.batch_size));
        assert_eq!((dop.weight_decay, mo.lr), (po.weight_decay, po.lr));
    }

    #[test]
    fn flags_become_typed_settings() {
        let job = args(&[
            "--weights",
            "none",
            "--train-from-stage",
            "6",
            "--adapt-bn",
            "--calibration-holdout",
            "last",
            "--epochs",
            "7",
        ])
        .job()
        .unwrap();
        let TrainSettings::Posenet(s) = job.settings else {
            panic!("{:?}", job.settings)
        };
        assert_eq!(s.weights, Weights::Random);
        assert_eq!(s.mode, TrainMode::Adapted { from_stage: 6 });
        assert_eq!(s.calibration_holdout, Some(Holdout::Last));
        assert_eq!(s.optimisation.epochs, 7);
        let ms = args(&[
            "--apr",
            "mstransformer",
            "--heads",
            "shared",
            "--backbone",
            "b0",
        ]);
        let TrainSettings::Mstransformer(m) = ms.job().unwrap().settings else {
            panic!("not MS-Transformer")
        };
        assert_eq!((m.heads, m.backbone), (Heads::Shared, EfficientNetKind::B0));
    }

    #[test]
    fn another_aprs_flags_are_refused_by_name() {
        let e = args(&["--heads", "shared"]).job().unwrap_err().to_string();
        assert!(e.contains("--heads"), "{e}");
        let e = args(&["--apr", "mstransformer", "--fixed-weights"])
            .job()
            .unwrap_err()
            .to_string();
        assert!(e.contains("--fixed-weights"), "{e}");
        let e = args(&["--apr", "dfnet"]).job().unwrap_err().to_string();
        assert!(e.contains("--field"), "{e}");
        let e = args(&["--apr", "dfnet", "--field", "f", "--backbone", "b0"])
            .job()
            .unwrap_err()
            .to_string();
        assert!(e.contains("--backbone b0"), "{e}");
        let e = args(&["--synthetic-views", "2"])
            .job()
            .unwrap_err()
            .to_string();
        assert!(e.contains("--synthetic-views"), "{e}");
    }
}
