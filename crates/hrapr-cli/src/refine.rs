//! `hrapr field train` and `hrapr refine`: the flags of the feature field and of
//! refinement, turned into their stages' settings.

use crate::arg_enums::{parser, SplitFlag};
use crate::dataset::DatasetArgs;
use crate::parse::GammaArg;
use anyhow::{bail, Result};
use clap::{Args, Subcommand};
use hrapr_pipeline::dataset::open_checked;
use hrapr_pipeline::dataset::DatasetSplit;
use hrapr_pipeline::learn::Weights;
use hrapr_pipeline::refine::{
    default_grid, refine, train_field, FieldFiles, FieldTrainConfig, GeometricSettings,
    Hierarchical, PoseModeConfig, PoseOptimizer, RefineFiles, RefineSchedule, RefineSettings,
    RetrievalFiles,
};
use std::path::PathBuf;

/// `hrapr field …`
#[derive(Subcommand, Debug)]
pub enum FieldCommand {
    /// Train a feature field from a dataset's training images and poses.
    Train(FieldTrainArgs),
}

/// Arguments of `hrapr field train`.
#[derive(Args, Debug)]
pub struct FieldTrainArgs {
    /// Dataset folder.
    #[arg(long)]
    pub dataset: PathBuf,
    /// How to read the dataset.
    #[command(flatten)]
    pub read: DatasetArgs,
    /// A trained model folder whose backbone gives G (else --weights).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Backbone weights for G without --model: `pretrained` (Lite0) or a file.
    #[arg(long, default_value = "pretrained")]
    pub weights: Weights,
    /// Output field folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Optimisation steps.
    #[arg(long, default_value_t = FieldTrainConfig::default().steps)]
    pub steps: usize,
    /// Rays per step.
    #[arg(long, default_value_t = FieldTrainConfig::default().rays_per_step)]
    pub rays: usize,
    /// Render grid HxW [default: about 1200 cells at the images' aspect ratio: 30x40 at 4:3,
    /// 46x26 for portrait 9:16].
    #[arg(long, value_name = "HxW", value_parser = parse_grid)]
    pub grid: Option<(usize, usize)>,
    /// Samples per ray.
    #[arg(long, default_value_t = FieldTrainConfig::default().samples)]
    pub samples: usize,
    /// Grid resolutions, coarse to fine.
    #[arg(long, default_values_t = FieldTrainConfig::default().resolutions, value_delimiter = ',')]
    pub resolutions: Vec<usize>,
    /// Feature channels D_f.
    #[arg(long, default_value_t = FieldTrainConfig::default().feature_dim)]
    pub feature_dim: usize,
    /// Ignore the dataset's depth (no depth loss, no warm start).
    #[arg(long)]
    pub no_depth: bool,
    /// No exposure compensation (NeFeS's histogram-conditioned colour transform): for images
    /// taken at one fixed exposure.
    #[arg(long)]
    pub no_exposure: bool,
    /// With depth: half of each training ray's samples within ± this many metres of its depth
    /// (samples concentrated where density is); 0 = uniform stratified samples only.
    #[arg(long, default_value_t = FieldTrainConfig::default().depth_band)]
    pub depth_band: f64,
    /// Near-cubic voxels: each of --resolutions counts the voxels along the box's longest side
    /// and the other sides get as many as their extent needs (for long scenes such as a
    /// street; off: R × R × R over the box, whatever its shape).
    #[arg(long)]
    pub isotropic: bool,
    /// A background behind the field's box that depends on the ray's direction only (the
    /// sky): light that leaves the box shows it, instead of black, so that the field need not
    /// paint the sky onto density inside the box.
    #[arg(long)]
    pub background: bool,
    /// Whether the scene reaches beyond the field's box: `on` adds the direction-only
    /// background (and near-cubic voxels for a long box); `auto` is on when the box comes from
    /// COLMAP's sparse points, off when depth or the cameras bound it.
    #[arg(long, value_enum, default_value = "auto")]
    pub unbounded: Switch,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Retrain when the field exists.
    #[arg(long)]
    pub overwrite: bool,
}

/// A setting that is on, off, or chosen from the data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Switch {
    /// Chosen from the data.
    Auto,
    /// On.
    On,
    /// Off.
    Off,
}

impl Switch {
    /// `None` for auto.
    pub fn choice(self) -> Option<bool> {
        match self {
            Switch::Auto => None,
            Switch::On => Some(true),
            Switch::Off => Some(false),
        }
    }
}

/// Runs a `field` subcommand.
pub fn run_field(c: FieldCommand) -> Result<()> {
    match c {
        FieldCommand::Train(a) => field_train(a),
    }
}

/// `--grid`: a render grid `HxW`, both sides at least 2.
pub(crate) fn parse_grid(s: &str) -> Result<(usize, usize), String> {
    hrapr_pipeline::util::parse_hxw(s, 2)
}

fn field_train(a: FieldTrainArgs) -> Result<()> {
    let read = a.read.options();
    let raw = open_checked(&a.dataset, &read)?;
    let (height, width) = a
        .grid
        .unwrap_or_else(|| default_grid(raw.intrinsics.width, raw.intrinsics.height));
    let cfg = FieldTrainConfig {
        height,
        width,
        samples: a.samples,
        resolutions: a.resolutions.clone(),
        feature_dim: a.feature_dim,
        steps: a.steps,
        rays_per_step: a.rays,
        use_depth: !a.no_depth,
        exposure: !a.no_exposure,
        depth_band: a.depth_band,
        isotropic: a.isotropic,
        background: a.background,
        unbounded: a.unbounded.choice(),
        seed: a.seed,
        ..Default::default()
    };
    let files = FieldFiles {
        dataset: a.dataset,
        read,
        model: a.model,
        weights: a.weights,
        out: a.out,
    };
    train_field(&cfg, &files, a.overwrite)
}

/// Arguments of `hrapr refine`.
#[derive(Args, Debug)]
pub struct RefineArgs {
    /// Trained field folder (`hrapr field train`); not needed for the geometric step alone
    /// (`--map MAP --steps 0`).
    #[arg(long)]
    pub field: Option<PathBuf>,
    /// Dataset folder (the one the field was trained on).
    #[arg(long)]
    pub dataset: PathBuf,
    /// How to read the dataset.
    #[command(flatten)]
    pub read: DatasetArgs,
    /// Which split the predictions are for.
    #[arg(long, default_value = "test", value_parser = parser::<SplitFlag, DatasetSplit>())]
    pub split: DatasetSplit,
    /// APR predictions (HR-APR pose format).
    #[arg(long)]
    pub predictions: PathBuf,
    /// Uniform run: write OUT/refined_N.txt for every N (the run goes to the largest).
    // The string keeps `--help` in the flag's own syntax; a test ties it to STEPS.
    #[arg(long, value_delimiter = ',', default_value = "10,30,50")]
    pub steps: Vec<usize>,
    /// Output folder.
    #[arg(long)]
    pub out_dir: PathBuf,
    /// Similarity scores (`hrapr score`): refine with the hierarchical schedule, live.
    #[arg(long)]
    pub similarity: Option<PathBuf>,
    /// γ of the hierarchical schedule; `auto`: the γ that `hrapr gamma` chose on calibration
    /// queries, read from --calibration.
    #[arg(long, default_value_t = GammaArg::Value(Hierarchical::INDOOR.gamma))]
    pub gamma: GammaArg,
    /// With --gamma auto: the choice written by `hrapr gamma --out`.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Steps for reliable queries (S ≥ γ).
    #[arg(long, default_value_t = Hierarchical::INDOOR.hs_steps as usize)]
    pub hs_steps: usize,
    /// Steps for the others.
    #[arg(long, default_value_t = Hierarchical::INDOOR.ls_steps as usize)]
    pub ls_steps: usize,
    /// With --similarity: a continuous schedule S_LOW,S_HIGH instead (ls steps at S ≤ S_LOW,
    /// hs at S ≥ S_HIGH, linear between).
    #[arg(long, value_delimiter = ',', conflicts_with = "schedule")]
    pub continuous: Option<Vec<f64>>,
    /// With --similarity: `hierarchical` (the paper's: hs steps when S ≥ γ, else ls) or
    /// `escalate` (every query gets hs steps and stops there when S ≥ γ and its loss is
    /// ≤ --escalate-loss, or when its loss fell by less than --escalate-progress over the last
    /// --escalate-window steps; the others go on to ls).
    #[arg(long, value_enum, default_value = "hierarchical")]
    pub schedule: ScheduleArg,
    /// Escalating schedule: the largest loss at step hs that counts as converged (reliable
    /// queries only).
    #[arg(long, default_value_t = RefineSchedule::ESCALATE_MAX_LOSS)]
    pub escalate_loss: f64,
    /// Escalating schedule: steps over which progress is measured at step hs (0: no stall test).
    #[arg(long, default_value_t = RefineSchedule::ESCALATE_WINDOW)]
    pub escalate_window: usize,
    /// Escalating schedule: a relative loss decrease over the window below this is a stall.
    #[arg(long, default_value_t = RefineSchedule::ESCALATE_MIN_PROGRESS)]
    pub escalate_progress: f64,
    /// Keep the initial pose when the loss got worse.
    #[arg(long)]
    pub verify: bool,
    /// NeFeS's outdoor learning rates (rotation 0.01, translation 0.1) instead of the indoor ones.
    #[arg(long)]
    pub outdoor: bool,
    /// Adam rate of the rotation (axis-angle, rad), instead of the preset's.
    #[arg(long)]
    pub lr_rotation: Option<f64>,
    /// Adam rate of the translation (m), instead of the preset's.
    #[arg(long)]
    pub lr_translation: Option<f64>,
    /// Coarse-to-fine: blur both feature maps by a Gaussian of this many render-grid pixels at
    /// the first step, falling linearly to none after --blur-steps steps (0: off, as NeFeS).
    #[arg(long, default_value_t = PoseModeConfig::indoor().blur_sigma)]
    pub blur_sigma: f64,
    /// Steps over which the blur falls to none.
    #[arg(long, default_value_t = PoseModeConfig::indoor().blur_steps)]
    pub blur_steps: usize,
    /// Pose optimiser: `adam` (NeFeS: --lr-rotation/--lr-translation per step) or `lm`
    /// (Levenberg–Marquardt on the least-squares form of the loss, steps clipped to
    /// --max-rotation-step / --max-translation-step).
    #[arg(long, value_enum, default_value = "adam")]
    pub optimizer: OptimizerArg,
    /// Largest rotation of one Levenberg–Marquardt step (rad).
    #[arg(long, default_value_t = PoseOptimizer::LM_MAX_ROTATION)]
    pub max_rotation_step: f64,
    /// Largest translation of one Levenberg–Marquardt step (m).
    #[arg(long, default_value_t = PoseOptimizer::LM_MAX_TRANSLATION)]
    pub max_translation_step: f64,
    /// Stop a query early once its pose moved less than --stop-translation and
    /// --stop-rotation over this many steps (after the blur has faded); 0: never.
    #[arg(long, default_value_t = PoseModeConfig::indoor().stop_patience)]
    pub stop_patience: usize,
    /// Translation under which a pose counts as still (m).
    #[arg(long, default_value_t = PoseModeConfig::indoor().stop_translation)]
    pub stop_translation: f64,
    /// Rotation under which a pose counts as still (degrees).
    #[arg(long, default_value_t = PoseModeConfig::indoor().stop_rotation)]
    pub stop_rotation: f64,
    /// A map (`hrapr map build`): each query ends with the geometric step — its SIFT
    /// keypoints matched to the map's training images nearest its pose, PnP in RANSAC — whose
    /// pose replaces the field's when it has --min-inliers inliers (`--steps 0`: the geometric
    /// step alone).
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// With --map: training images matched per query (the nearest to its pose).
    #[arg(long, default_value_t = GeometricSettings::default().references)]
    pub references: usize,
    /// With --map: a feature database (`hrapr db build`) whose embeddings retrieve, for each
    /// query, the --retrieved training images most like it over the whole map (hloc's global
    /// retrieval), matched besides those nearest its pose; needs --embeddings.
    #[arg(long, requires = "embeddings")]
    pub retrieval_db: Option<PathBuf>,
    /// With --retrieval-db: the queries' embeddings (`hrapr extract`: `[N, D]` .npy, row i
    /// belonging to the split's i-th image).
    #[arg(long, requires = "retrieval_db")]
    pub embeddings: Option<PathBuf>,
    /// With --retrieval-db: training images retrieved per query.
    #[arg(long, default_value_t = GeometricSettings::default().retrieved)]
    pub retrieved: usize,
    /// With --map and --similarity: reliable queries (S ≥ γ) skip the field's steps and go
    /// straight to the geometric step; the others get the schedule's steps, then it.
    #[arg(long, requires = "map")]
    pub geometric_when_reliable: bool,
    /// With --map: the fewest PnP inliers that let the geometric pose replace the previous one.
    #[arg(long, default_value_t = GeometricSettings::default().min_inliers)]
    pub min_inliers: usize,
    /// Refine only the first N queries (a quick look).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Refine every K-th query only (an even subset of the split).
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// Redo when the outputs exist.
    #[arg(long)]
    pub overwrite: bool,
}

/// `--schedule` values.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScheduleArg {
    /// HR-APR's two-level rule.
    Hierarchical,
    /// hs steps for all; ls unless reliable and converged, or stalled.
    Escalate,
}

/// `--optimizer` values.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum OptimizerArg {
    /// Adam with a rate for rotation and one for translation (NeFeS).
    Adam,
    /// Levenberg–Marquardt.
    Lm,
}

impl RefineArgs {
    /// The run's settings: the flags checked and turned into a pose mode and a schedule.
    pub fn settings(&self) -> Result<RefineSettings> {
        let gamma = self.gamma.resolve(self.calibration.as_deref())?;
        Ok(RefineSettings {
            pose_mode: pose_mode_of(self)?,
            schedule: schedule_of(self, gamma)?,
            verify: self.verify,
            split: self.split,
            steps: self.steps.clone(),
            every: self.every,
            limit: self.limit,
            geometric: GeometricSettings {
                references: self.references,
                retrieved: self.retrieved,
                min_inliers: self.min_inliers,
                ..GeometricSettings::default()
            },
            geometric_when_reliable: self.geometric_when_reliable,
        })
    }

    /// The files it reads and writes.
    pub fn files(&self) -> Result<RefineFiles> {
        Ok(RefineFiles {
            field: self.field.clone(),
            dataset: self.dataset.clone(),
            read: self.read.options(),
            predictions: self.predictions.clone(),
            similarity: self.similarity.clone(),
            map: self.map.clone(),
            retrieval: match (&self.retrieval_db, &self.embeddings) {
                (Some(db), Some(e)) => Some(RetrievalFiles {
                    db: db.clone(),
                    embeddings: e.clone(),
                }),
                _ => None,
            },
            out_dir: self.out_dir.clone(),
        })
    }
}

/// The pose mode `a` asks for: the indoor or outdoor preset with the flags' changes.
fn pose_mode_of(a: &RefineArgs) -> Result<PoseModeConfig> {
    let mut pose_mode = if a.outdoor {
        PoseModeConfig::outdoor()
    } else {
        PoseModeConfig::indoor()
    };
    if let Some(lr) = a.lr_rotation {
        pose_mode.lr_rotation = lr;
    }
    if let Some(lr) = a.lr_translation {
        pose_mode.lr_translation = lr;
    }
    (pose_mode.blur_sigma, pose_mode.blur_steps) = (a.blur_sigma, a.blur_steps);
    (
        pose_mode.stop_patience,
        pose_mode.stop_translation,
        pose_mode.stop_rotation,
    ) = (a.stop_patience, a.stop_translation, a.stop_rotation);
    if a.optimizer == OptimizerArg::Lm {
        pose_mode.optimizer = PoseOptimizer::LevenbergMarquardt {
            max_rotation: a.max_rotation_step,
            max_translation: a.max_translation_step,
        };
    }
    Ok(pose_mode)
}

/// The schedule `a` asks for: uniform without scores; the paper's rule, the escalating or the
/// continuous one with them.
fn schedule_of(a: &RefineArgs, gamma: f64) -> Result<RefineSchedule> {
    let hierarchical = Hierarchical {
        gamma,
        hs_steps: a.hs_steps as u32,
        ls_steps: a.ls_steps as u32,
    };
    Ok(match (&a.similarity, &a.continuous) {
        (None, _) => RefineSchedule::Uniform {
            steps: *a.steps.iter().max().unwrap_or(&50),
        },
        (Some(_), None) if a.schedule == ScheduleArg::Escalate => RefineSchedule::Escalate {
            rule: hierarchical,
            max_loss: a.escalate_loss,
            window: a.escalate_window,
            min_progress: a.escalate_progress,
        },
        (Some(_), None) => RefineSchedule::Hierarchical(hierarchical),
        (Some(_), Some(c)) => {
            let [s_low, s_high] = c[..] else {
                bail!("--continuous takes two scores, S_LOW,S_HIGH");
            };
            RefineSchedule::Continuous {
                s_low,
                s_high,
                min: a.hs_steps,
                max: a.ls_steps,
            }
        }
    })
}

/// Runs `hrapr refine`.
pub fn run_refine(a: RefineArgs) -> Result<()> {
    refine(&a.settings()?, &a.files()?, a.overwrite)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    fn args(extra: &[&str]) -> RefineArgs {
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            refine: RefineArgs,
        }
        let base = [
            "hrapr",
            "--field",
            "f",
            "--dataset",
            "d",
            "--predictions",
            "p",
            "--out-dir",
            "o",
        ];
        Cli::parse_from(base.iter().chain(extra)).refine
    }

    #[test]
    fn the_flags_defaults_are_the_librarys() {
        let a = args(&[]);
        assert_eq!(a.settings().unwrap(), RefineSettings::default());
        let files = a.files().unwrap();
        assert_eq!(files.read, Default::default());
        let live = args(&["--similarity", "s"]).settings().unwrap();
        assert_eq!(
            live.schedule,
            RefineSchedule::Hierarchical(Hierarchical::INDOOR)
        );
        let escalate = args(&["--similarity", "s", "--schedule", "escalate"])
            .settings()
            .unwrap();
        assert_eq!(
            escalate.schedule,
            RefineSchedule::escalate(Hierarchical::INDOOR)
        );
    }

    #[test]
    fn continuous_takes_two_scores() {
        let a = args(&["--similarity", "s", "--continuous", "0.8"]);
        assert!(a.settings().unwrap_err().to_string().contains("two scores"));
        let a = args(&["--similarity", "s", "--continuous", "0.8,0.95"]);
        assert!(matches!(
            a.settings().unwrap().schedule,
            RefineSchedule::Continuous { .. }
        ));
    }
}
