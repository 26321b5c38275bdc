//! The sizes and settings of a demo run — the default plan and the quick one — and the demo's
//! stages as the settings of the commands they are.

use crate::learn::{
    DatasetSplit, DfnetSettings, FeatureMatching, Holdout, ImageTransform, MsTransformerSettings,
    Optimisation, PoseNetSettings, Synthesis, TrainJob, TrainMode, TrainSettings, Weights,
};
use crate::refine::{FieldFiles, RefineFiles, RefineSettings};
use crate::synth::{Scenes, SynthSettings};
use hrapr_io::dataset::Dataset;
use hrapr_refine::fit::FieldTrainConfig;
use hrapr_refine::refine::{PoseModeConfig, PoseOptimizer};
use hrapr_refine::schedule::{Hierarchical, RefineSchedule};
use hrapr_synth::generate::OutputLayout;
use hrapr_synth::scene::SceneKind;
use std::path::PathBuf;

/// Sizes of one demo run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DemoPlan {
    /// The generated scene (the room, or the street: `summary.json`'s `scene`).
    #[serde(skip)]
    pub scene: SceneKind,
    /// Training frames of the room.
    pub train_frames: usize,
    /// Test frames.
    pub test_frames: usize,
    /// Image size.
    pub size: (u32, u32),
    /// Shorter side and crop of the PoseNet's input.
    pub resize: u32,
    /// Crop.
    pub crop: u32,
    /// Augmented views cached per training image.
    pub aug_copies: usize,
    /// Partial fine-tuning from this stage of the backbone (8: the head convolution); `None`
    /// trains the head alone on the frozen backbone.
    pub train_from_stage: Option<usize>,
    /// With `train_from_stage`: keep those stages' weights and re-estimate only their
    /// BatchNorm statistics.
    pub adapt_bn: bool,
    /// Training epochs.
    pub epochs: usize,
    /// Adam learning rate of the training.
    pub lr: f64,
    /// Field optimisation steps.
    pub field_steps: usize,
    /// Rays per field step.
    pub field_rays: usize,
    /// Render grid.
    pub grid: (usize, usize),
    /// Samples per ray.
    pub samples: usize,
    /// Field grid resolutions.
    pub resolutions: Vec<usize>,
    /// Near-cubic field voxels (each resolution counts the longest side's voxels).
    pub isotropic: bool,
    /// A direction-only background behind the field's box (the sky).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub background: bool,
    /// Every K-th test frame is refined (an even subset: refinement is the slow stage).
    pub refine_every: usize,
    /// γ.
    pub gamma: f64,
    /// d_th (m).
    pub dth: f64,
    /// Adam rate of the pose mode's rotation (rad).
    pub lr_rotation: f64,
    /// Adam rate of the pose mode's translation (m).
    pub lr_translation: f64,
    /// Levenberg–Marquardt steps (clipped to 0.1 rad / 0.25 m) instead of Adam.
    pub levenberg_marquardt: bool,
    /// Coarse-to-fine blur of both maps at the first step (render-grid pixels).
    pub blur_sigma: f64,
    /// Steps over which the blur falls to none.
    pub blur_steps: usize,
    /// Stop a query once it moved < 5 mm and < 0.1° over this many steps (0: never).
    pub stop_patience: usize,
    /// Escalating schedule: the step at which a query may stop (its short budget).
    pub escalate_at: usize,
    /// Escalating schedule: largest loss at that step that counts as converged (reliable
    /// queries).
    pub escalate_loss: f64,
    /// Escalating schedule: steps over which progress is measured at step hs.
    pub escalate_window: usize,
    /// Escalating schedule: relative loss decrease over the window under which a query stalls.
    pub escalate_progress: f64,
    /// Steps for reliable queries.
    pub hs_steps: usize,
    /// Steps for the others.
    pub ls_steps: usize,
    /// Seed of the scene.
    pub seed: u64,
    /// Seed of the learned stages (E/APR, calibration, DFNet, MS-Transformer and the field:
    /// initialisation, batch order, augmentation); the scene stays `seed`'s.
    pub train_seed: u64,
    /// The retrieval fallback: queries with S < γ also start from the pose of their most
    /// similar training image, refined uniformly and with the hierarchical rule.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub fallback: bool,
    /// DFNet's recipe (`--apr dfnet`): its synthetic views' perturbation and its feature
    /// matching's length, rate and weight (the rest follows E's training; summary.json's
    /// `plan.dfnet` keeps these six).
    #[serde(serialize_with = "serialize_recipe")]
    pub dfnet: DfnetSettings,
    /// The user's dataset in place of the generated scene (`--dataset`), with how to read it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dataset: Option<PathBuf>,
    /// How to read `dataset`.
    pub read: hrapr_io::dataset::DatasetOptions,
}

/// DFNet's recipe as `plan.dfnet` has it: the synthetic views' shift and turn, the feature
/// matching's epochs, rate and weight, and whether it matches the training images.
fn serialize_recipe<S: serde::Serializer>(d: &DfnetSettings, s: S) -> Result<S::Ok, S::Error> {
    use serde::Serialize;
    #[derive(Serialize)]
    struct Recipe {
        synthetic_translation: f64,
        synthetic_rotation: f64,
        feature_epochs: usize,
        feature_lr: f64,
        feature_weight: f64,
        match_train: bool,
    }
    Recipe {
        synthetic_translation: d.synthesis.translation,
        synthetic_rotation: d.synthesis.rotation_deg,
        feature_epochs: d.matching.epochs,
        feature_lr: d.matching.lr,
        feature_weight: d.matching.weight,
        match_train: d.matching.match_train,
    }
    .serialize(s)
}

impl DemoPlan {
    /// The default or the quick plan.
    pub fn new(quick: bool) -> Self {
        if quick {
            Self::quick()
        } else {
            Self::default_plan()
        }
    }

    /// The quick plan: the default's settings on a smaller room, smaller images, half the
    /// epochs, a smaller field and grid, every 2nd query refined.
    pub fn quick() -> Self {
        DemoPlan {
            train_frames: 240,
            test_frames: 60,
            size: (160, 120),
            resize: 128,
            crop: 112,
            aug_copies: 1,
            epochs: 40,
            field_steps: 200,
            field_rays: 512,
            grid: (12, 16),
            samples: 24,
            resolutions: vec![16, 32, 48],
            refine_every: 2,
            // The quick E's scores top out near 0.96 on its small images.
            gamma: 0.9,
            // A tenth of the grid's width, as the default's.
            blur_sigma: 1.6,
            ..Self::default_plan()
        }
    }

    /// The default plan.
    pub fn default_plan() -> Self {
        DemoPlan {
            scene: SceneKind::Room,
            train_frames: 1000,
            test_frames: 300,
            size: (320, 240),
            resize: 256,
            crop: 224,
            aug_copies: 0,
            // The head convolution's BatchNorm statistics re-estimated on the room while
            // the head trains (cached stage-7 output): S separates good predictions from
            // bad far better than with the ImageNet statistics, at about the same training
            // time; training the head convolution's weights too did worse (docs/results.md,
            // "Training E").
            train_from_stage: Some(8),
            adapt_bn: true,
            epochs: 80,
            lr: 5e-4,
            field_steps: 600,
            field_rays: 1024,
            grid: (30, 40),
            samples: 48,
            resolutions: vec![16, 32, 64],
            isotropic: false,
            background: false,
            refine_every: 3,
            // γ and the rates: see "What `hrapr demo` prints" in docs/results.md — the room's
            // APR is off by 0.2–0.4 m where S is high, more than NeFeS's indoor rates
            // (0.0087 rad, 0.01 m a step) travel in 10–50 Adam steps.
            gamma: 0.95,
            lr_rotation: 0.02,
            lr_translation: 0.05,
            // Levenberg–Marquardt from a 4-pixel blur (a tenth of the grid's width) fading
            // over 10 steps: 50 steps cut both medians by more than 40 %, where Adam at the
            // rates above reached −44 % / −10 % (docs/results.md).
            levenberg_marquardt: true,
            blur_sigma: 4.0,
            blur_steps: 10,
            // Stop a query once still for 5 steps: −22 % steps at the same medians (docs/results.md).
            stop_patience: 5,
            escalate_at: 20,
            escalate_loss: 0.4,
            escalate_window: 10,
            escalate_progress: 0.02,
            dth: 0.2,
            hs_steps: 10,
            ls_steps: 50,
            seed: 0,
            train_seed: 0,
            fallback: false,
            dfnet: DfnetSettings::default(),
            dataset: None,
            read: Default::default(),
        }
    }

    /// The plan on the user's dataset: the render grid at its images' aspect ratio (as many
    /// cells as the plan's), d_th from its training cameras' spacing (the median distance to a
    /// camera's 5th nearest neighbour: the plan's 0.2 m assumes the room's scale), every
    /// query refined when there are fewer than 100.
    pub fn on_dataset(
        mut self,
        root: PathBuf,
        read: hrapr_io::dataset::DatasetOptions,
        ds: &Dataset,
    ) -> Self {
        let k = ds.intrinsics;
        let grid = crate::refine::grid_at_aspect(self.grid.0 * self.grid.1, k.width, k.height);
        self = self.with_grid(grid);
        if let Some(d) = neighbour_spacing(ds, 5) {
            self.dth = d;
        }
        if ds.test.len() < 100 {
            self.refine_every = 1;
        }
        // What the report and DFNet's synthetic views (half this size) take from the plan:
        // the dataset's counts, and its images at the plan's pixel count.
        (self.train_frames, self.test_frames) = (ds.train.len(), ds.test.len());
        let s = ((self.size.0 * self.size.1) as f64 / (k.width as f64 * k.height as f64)).sqrt();
        self.size = (
            ((k.width as f64 * s).round() as u32).max(2),
            ((k.height as f64 * s).round() as u32).max(2),
        );
        self.dataset = Some(root);
        self.read = read;
        self
    }
}

/// The median over training cameras of the distance to their `k`-th nearest training camera
/// (`None` with fewer than `k + 1` cameras).
fn neighbour_spacing(ds: &Dataset, k: usize) -> Option<f64> {
    let c: Vec<_> = ds.train.iter().map(|f| f.pose.centre).collect();
    if c.len() <= k {
        return None;
    }
    let mut kth: Vec<f64> = c
        .iter()
        .map(|a| {
            let mut d: Vec<f64> = c.iter().map(|b| (a - b).norm()).collect();
            d.sort_by(f64::total_cmp);
            d[k]
        })
        .collect();
    kth.sort_by(f64::total_cmp);
    Some(kth[kth.len() / 2])
}

impl DemoPlan {
    /// The plan on the street (Cambridge-sized, Cambridge layout) with the paper's outdoor
    /// settings — d_th 1.5 m, 30 steps for reliable queries, 50 for the others — and a field of
    /// near-cubic voxels over its long box (32 / 64 / 128 / 256 along the street: 0.31-m cells;
    /// the quick plan's 16 / 32 / 64 / 128) with the sky as a direction-only background,
    /// trained longer.
    ///
    /// ```
    /// use hrapr_pipeline::demo::DemoPlan;
    /// let plan = DemoPlan::default_plan().on_street(false);
    /// assert_eq!((plan.dth, plan.hs_steps, plan.ls_steps), (1.5, 30, 50));
    /// assert!(plan.isotropic && plan.background && plan.resolutions.last() == Some(&256));
    /// ```
    pub fn on_street(self, quick: bool) -> Self {
        DemoPlan {
            scene: SceneKind::Street,
            train_frames: if quick { 240 } else { 400 },
            test_frames: if quick { 60 } else { 90 },
            resolutions: if quick {
                vec![16, 32, 64, 128]
            } else {
                vec![32, 64, 128, 256]
            },
            isotropic: true,
            // The sky as a direction-only background: without it the far queries' rotation
            // drifts from 5° to 8.7° in 50 steps (docs/results.md, "The street").
            background: true,
            field_steps: if quick { 300 } else { 1500 },
            refine_every: if quick { 2 } else { 1 },
            dth: 1.5,
            hs_steps: 30,
            escalate_at: 30,
            dfnet: DfnetSettings::street(),
            // The street's APRs are off by 2–5 m along the repeated facades, beyond the
            // refiner's reach, where their most similar training image is within about 1 m
            // and 3° (docs/results.md, "The street").
            fallback: true,
            ..self
        }
    }

    /// The plan at another render grid `(H, W)`; the coarse-to-fine blur scales with the
    /// width, so that it covers the same angle (the plans use a tenth of the width).
    ///
    /// ```
    /// let plan = hrapr_pipeline::demo::DemoPlan::default_plan().with_grid((60, 80));
    /// assert_eq!((plan.grid, plan.blur_sigma), ((60, 80), 8.0));
    /// ```
    pub fn with_grid(mut self, grid: (usize, usize)) -> Self {
        self.blur_sigma *= grid.1 as f64 / self.grid.1 as f64;
        self.grid = grid;
        self
    }
}

/// The plan of `hrapr demo --apr mstransformer`: the four indoor scenes, each with E, field
/// and refinement as [`DemoPlan`] sets them (on fewer frames than the room, so that four
/// scenes fit the time of one), and one MS-Transformer trained over all of them.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MsDemoPlan {
    /// Every scene's sizes and E, field and refinement settings.
    pub scene: DemoPlan,
    /// MS-Transformer: epochs.
    pub ms_epochs: usize,
    /// MS-Transformer: batch size.
    pub ms_batch: usize,
    /// MS-Transformer: Adam learning rate (the authors' 1e-4).
    pub ms_lr: f64,
    /// MS-Transformer: the learning rate falls × 0.1 after every `ms_lr_step` epochs.
    pub ms_lr_step: usize,
    /// MS-Transformer: shorter image side after resizing.
    pub ms_resize: u32,
    /// MS-Transformer: crop (the backbone's maps are 1/8 and 1/16 of it).
    pub ms_crop: u32,
    /// MS-Transformer: augmented views whose backbone maps are cached per training image
    /// besides the centred one.
    pub ms_aug_copies: usize,
}

impl MsDemoPlan {
    /// The default or the quick plan around `scene` (the room's plan of the same kind, whose
    /// `--grid`/`--samples` were applied).
    pub fn new(quick: bool, scene: DemoPlan) -> Self {
        if quick {
            // Every stage on four small scenes: E's trainings (four scenes, each with its
            // calibration model) take most of the time, MS-Transformer's one epoch the rest.
            MsDemoPlan {
                scene: DemoPlan {
                    train_frames: 80,
                    test_frames: 32,
                    ..scene
                },
                ms_epochs: 1,
                ms_batch: 8,
                ms_lr: 1e-4,
                ms_lr_step: 1,
                ms_resize: 80,
                ms_crop: 64,
                ms_aug_copies: 0,
            }
        } else {
            MsDemoPlan {
                scene: DemoPlan {
                    train_frames: 250,
                    test_frames: 90,
                    ..scene
                },
                // 112-pixel crops beat 96-pixel ones at the same cost in translation (all
                // test images: 1.012 against 1.067 m; docs/results.md). Three epochs, two at
                // 1e-4 and one at 1e-5, fit in the time two took before the hand-written
                // transformer pass and lower the test medians of every image of seed 0's
                // scenes from 1.042 m / 36.2° to 0.972 m / 33.2° (E: 1.047 m / 34.4°).
                ms_epochs: 3,
                ms_batch: 8,
                ms_lr: 1e-4,
                ms_lr_step: 2,
                ms_resize: 128,
                ms_crop: 112,
                ms_aug_copies: 1,
            }
        }
    }

    /// The four indoor scenes, one folder each.
    pub fn synth(&self) -> (Scenes, SynthSettings) {
        (Scenes::indoor(), self.scene.synth().1)
    }

    /// `hrapr train --apr mstransformer` over the scenes in `dataset`.
    pub fn train(&self, dataset: PathBuf, out: PathBuf, gpu: bool) -> TrainJob {
        let d = MsTransformerSettings::default();
        let settings = MsTransformerSettings {
            optimisation: Optimisation {
                epochs: self.ms_epochs,
                batch_size: self.ms_batch,
                lr: self.ms_lr,
                ..d.optimisation
            },
            lr_step: Some(self.ms_lr_step),
            transform: ImageTransform {
                resize_short: self.ms_resize,
                crop: self.ms_crop,
                ..d.transform
            },
            aug_copies: self.ms_aug_copies,
            // The demo's next stage predicts them.
            test_log: false,
            ..d
        };
        TrainJob {
            settings: TrainSettings::Mstransformer(settings),
            ..self.scene.train(dataset, out, gpu)
        }
    }
}

/// The step counts at which the uniform run keeps its poses.
pub const REFINE_STEPS: &[usize] = &[5, 10, 20, 30, 40, 50];

/// The files a refinement stage of the demo reads and where it writes.
#[derive(Debug, Clone)]
pub struct RefineInputs {
    /// The feature field.
    pub field: PathBuf,
    /// The room.
    pub dataset: PathBuf,
    /// The APR's predictions.
    pub predictions: PathBuf,
    /// The refinement folder.
    pub out_dir: PathBuf,
}

/// The demo's stages as the settings of the commands they are.
impl DemoPlan {
    /// The plan's scene, in its own layout.
    pub fn synth(&self) -> (Scenes, SynthSettings) {
        let settings = SynthSettings {
            train_frames: self.train_frames,
            test_frames: self.test_frames,
            test_coverage: None,
            size: self.size,
            seed: self.seed,
            antialias: false,
            layout: Some(if self.scene == SceneKind::Street {
                OutputLayout::Cambridge
            } else {
                OutputLayout::SevenScenes
            }),
        };
        (Scenes::one(self.scene), settings)
    }

    /// `hrapr train`: E and the APR, and the calibration model (the last training sequence
    /// held out).
    pub fn train(&self, dataset: PathBuf, out: PathBuf, gpu: bool) -> TrainJob {
        TrainJob {
            dataset,
            read: self.read.clone(),
            out,
            settings: TrainSettings::Posenet(self.posenet()),
            seed: self.train_seed,
            gpu,
        }
    }

    /// E's and the APR's settings: Lite0 on ImageNet, the plan's mode, epochs, rate and images.
    fn posenet(&self) -> PoseNetSettings {
        let d = PoseNetSettings::default();
        PoseNetSettings {
            mode: match (self.train_from_stage, self.adapt_bn) {
                (Some(from_stage), true) => TrainMode::Adapted { from_stage },
                (Some(from_stage), false) => TrainMode::Partial { from_stage },
                (None, _) => TrainMode::Frozen,
            },
            optimisation: Optimisation {
                epochs: self.epochs,
                lr: self.lr,
                ..d.optimisation
            },
            transform: ImageTransform {
                resize_short: self.resize,
                crop: self.crop,
                ..d.transform
            },
            aug_copies: self.aug_copies,
            calibration_holdout: Some(Holdout::Last),
            ..d
        }
    }

    /// `hrapr train --apr dfnet`: DFNet with its whole recipe against the field — the head
    /// convolution trained with the pose head (from stage 8) for half E's epochs at E's rate,
    /// one synthetic view per training image at the recipe's perturbation rendered at half the
    /// image size, then the recipe's epochs of feature matching on the training and the
    /// (unlabelled) test images, blurred at first as the refiner's. Training the head
    /// convolution's weights beats re-estimating its BatchNorm statistics alone
    /// (docs/results.md, "DFNet on the room"), and half the epochs keep the demo within its
    /// time.
    pub fn train_dfnet(
        &self,
        dataset: PathBuf,
        field: PathBuf,
        out: PathBuf,
        gpu: bool,
    ) -> TrainJob {
        TrainJob {
            settings: TrainSettings::Dfnet {
                field,
                settings: self.dfnet_settings(),
            },
            ..self.train(dataset, out, gpu)
        }
    }

    /// DFNet's settings in [`DemoPlan::train_dfnet`].
    pub fn dfnet_settings(&self) -> DfnetSettings {
        let e = self.posenet();
        let r = &self.dfnet;
        DfnetSettings {
            weights: e.weights,
            from_stage: 8,
            adapt_bn: false,
            optimisation: Optimisation {
                epochs: (self.epochs / 2).max(1),
                ..e.optimisation
            },
            transform: e.transform,
            aug_copies: e.aug_copies,
            synthesis: Synthesis {
                views: 1,
                size: Some((self.size.1 as usize / 2, self.size.0 as usize / 2)),
                ..r.synthesis
            },
            matching: FeatureMatching {
                blur: self.blur_sigma,
                unlabelled: Some(DatasetSplit::Test),
                ..r.matching
            },
        }
    }

    /// The feature field's training, G from the model's backbone.
    pub fn field(
        &self,
        dataset: PathBuf,
        model: PathBuf,
        out: PathBuf,
    ) -> (FieldTrainConfig, FieldFiles) {
        let cfg = FieldTrainConfig {
            height: self.grid.0,
            width: self.grid.1,
            samples: self.samples,
            resolutions: self.resolutions.clone(),
            steps: self.field_steps,
            rays_per_step: self.field_rays,
            isotropic: self.isotropic,
            background: self.background,
            seed: self.train_seed,
            ..Default::default()
        };
        let files = FieldFiles {
            dataset,
            read: self.read.clone(),
            model: Some(model),
            weights: Weights::Pretrained,
            out,
        };
        (cfg, files)
    }

    /// The refiner's pose mode: NeFeS's indoor (outdoor on the street) preset with the plan's
    /// rates, blur, early stop and optimiser.
    pub fn pose_mode(&self) -> PoseModeConfig {
        let mut mode = if self.scene == SceneKind::Street {
            PoseModeConfig::outdoor()
        } else {
            PoseModeConfig::indoor()
        };
        mode.lr_rotation = self.lr_rotation;
        mode.lr_translation = self.lr_translation;
        (mode.blur_sigma, mode.blur_steps) = (self.blur_sigma, self.blur_steps);
        mode.stop_patience = self.stop_patience;
        (mode.stop_translation, mode.stop_rotation) = (
            PoseModeConfig::STOP_TRANSLATION,
            PoseModeConfig::STOP_ROTATION,
        );
        if self.levenberg_marquardt {
            mode.optimizer = PoseOptimizer::LevenbergMarquardt {
                max_rotation: PoseOptimizer::LM_MAX_ROTATION,
                max_translation: PoseOptimizer::LM_MAX_TRANSLATION,
            };
        }
        mode
    }

    /// The uniform run: every query to the last of [`REFINE_STEPS`].
    pub fn uniform(&self) -> RefineSchedule {
        RefineSchedule::Uniform {
            steps: *REFINE_STEPS.last().expect("steps"),
        }
    }

    /// HR-APR's rule at the plan's γ and step counts.
    pub fn hierarchical(&self) -> RefineSchedule {
        RefineSchedule::Hierarchical(self.rule(self.hs_steps))
    }

    /// The escalating schedule: every query to `escalate_at`, the rest to `ls_steps`.
    pub fn escalating(&self) -> RefineSchedule {
        RefineSchedule::Escalate {
            rule: self.rule(self.escalate_at),
            max_loss: self.escalate_loss,
            window: self.escalate_window,
            min_progress: self.escalate_progress,
        }
    }

    fn rule(&self, hs_steps: usize) -> Hierarchical {
        Hierarchical {
            gamma: self.gamma,
            hs_steps: hs_steps as u32,
            ls_steps: self.ls_steps as u32,
        }
    }

    /// A refinement stage: `schedule` on every `refine_every`-th query, live runs reading
    /// `similarity`.
    pub fn refine(
        &self,
        inputs: &RefineInputs,
        schedule: RefineSchedule,
        similarity: Option<PathBuf>,
    ) -> (RefineSettings, RefineFiles) {
        let settings = RefineSettings {
            steps: REFINE_STEPS.to_vec(),
            every: self.refine_every,
            // A refined pose is kept only when it lowers the loss.
            verify: true,
            ..RefineSettings::new(self.pose_mode(), schedule)
        };
        let files = RefineFiles {
            field: Some(inputs.field.clone()),
            dataset: inputs.dataset.clone(),
            read: self.read.clone(),
            predictions: inputs.predictions.clone(),
            similarity,
            map: None,
            retrieval: None,
            out_dir: inputs.out_dir.clone(),
        };
        (settings, files)
    }

    /// `hrapr map build` of the scene's training images.
    pub fn map_build(&self) -> anyhow::Result<crate::map::MapBuildSettings> {
        Ok(crate::map::MapBuildSettings {
            map: Default::default(),
            read: self.read.clone(),
        })
    }

    /// `hrapr refine --map MAP --steps 0`: the geometric step alone from `inputs`' poses.
    pub fn geometric(&self, inputs: &RefineInputs, map: PathBuf) -> (RefineSettings, RefineFiles) {
        let (mut settings, mut files) =
            self.refine(inputs, RefineSchedule::Uniform { steps: 0 }, None);
        settings.steps = vec![0];
        files.map = Some(map);
        (settings, files)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// summary.json's `plan.dfnet` keeps the recipe's six keys, from the settings the plan
    /// trains DFNet with.
    #[test]
    fn the_plans_dfnet_recipe_serialises_as_its_six_keys() {
        let plan = DemoPlan::new(false);
        let v = serde_json::to_value(&plan).unwrap();
        let keys: Vec<&str> = v["dfnet"]
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        let mut expected = vec![
            "synthetic_translation",
            "synthetic_rotation",
            "feature_epochs",
            "feature_lr",
            "feature_weight",
            "match_train",
        ];
        let mut sorted = keys.clone();
        sorted.sort_unstable();
        expected.sort_unstable();
        assert_eq!(sorted, expected);
        let s = plan.dfnet_settings();
        assert_eq!(v["dfnet"]["feature_epochs"], s.matching.epochs);
        assert_eq!(v["dfnet"]["synthetic_rotation"], s.synthesis.rotation_deg);
        s.validate().unwrap();
    }
}
