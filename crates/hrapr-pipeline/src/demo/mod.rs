//! `hrapr demo`: the whole HR-APR pipeline on generated scenes — images → APR → uncertainty →
//! filter → hierarchical refinement → tables and pictures — on the room or the street with
//! the built-in PoseNet or DFNet, or on four indoor scenes with MS-Transformer ([`multi`]). Every stage is one of the
//! pipeline's stages, reading and writing files under `--out` and reusing finished outputs
//! whose record matches (hloc's way), so an interrupted demo resumes and `--overwrite` redoes
//! everything. [`plan`] holds its sizes, [`summary`] its numbers, [`report`] the HTML page.

pub mod geometric;
mod matches;
pub mod multi;
pub mod plan;
pub mod report;
pub mod sequences;
pub mod summary;

pub use multi::MultiSceneSummary;
pub use plan::{DemoPlan, MsDemoPlan, RefineInputs, REFINE_STEPS};
use summary::{evaluate, Evaluation};
pub use summary::{DemoSummary, GammaComparison, GammaRow};

use crate::gamma;
use crate::learn::AprKind;
use crate::refine_dir::{LiveRun, RefineDir};
use crate::{db, learn, refine, score, synth};
use anyhow::{Context, Result};
use hrapr_eval::gamma::GammaChoice;
use hrapr_io::dataset::Dataset;
use hrapr_io::pose_file::write_pose_file;
use hrapr_learn::calibration::CalibrationDir;
pub use hrapr_synth::scene::SceneKind;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What a demo runs: the plan of its APR and scene, with the caller's changes. The one place
/// the demo's defaults are written; `hrapr demo`'s flags build it.
///
/// ```no_run
/// use hrapr_pipeline::demo::{run, DemoSettings};
/// let done = run(&DemoSettings { quick: true, ..Default::default() }).unwrap();
/// println!("{}", done.report.display());
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct DemoSettings {
    /// Output folder.
    pub out: PathBuf,
    /// The quick plan: a smaller scene, smaller images, shorter training.
    pub quick: bool,
    /// Redo every stage.
    pub overwrite: bool,
    /// Run the networks on GPU 0 (needs the cuda feature).
    pub gpu: bool,
    /// Render grid (rows, columns) in place of the plan's.
    pub grid: Option<(usize, usize)>,
    /// Samples a ray in place of the plan's.
    pub samples: Option<usize>,
    /// The APR.
    pub apr: AprKind,
    /// The generated scene of the PoseNet's or DFNet's demo: the room or the street.
    pub scene: SceneKind,
    /// The retrieval fallback indoors too (the street's plan always runs it).
    pub fallback: bool,
    /// A user's dataset in place of the generated scene, and how to read it.
    pub dataset: Option<(PathBuf, hrapr_io::dataset::DatasetOptions)>,
    /// Seed of the learned stages.
    pub train_seed: u64,
    /// Training frames of each generated scene in place of the plan's.
    pub train_frames: Option<usize>,
    /// Test frames of each generated scene in place of the plan's.
    pub test_frames: Option<usize>,
    /// Epochs of the networks' training in place of the plan's.
    pub epochs: Option<usize>,
}

impl Default for DemoSettings {
    fn default() -> Self {
        Self {
            out: PathBuf::from("results/demo"),
            quick: false,
            overwrite: false,
            gpu: false,
            grid: None,
            samples: None,
            apr: AprKind::Posenet,
            scene: SceneKind::Room,
            fallback: false,
            dataset: None,
            train_seed: 0,
            train_frames: None,
            test_frames: None,
            epochs: None,
        }
    }
}

impl DemoSettings {
    /// Checks the settings against each other, before any work.
    pub fn validate(&self) -> Result<()> {
        anyhow::ensure!(
            matches!(self.scene, SceneKind::Room | SceneKind::Street),
            "the demo generates the room or the street, not {}",
            self.scene.name()
        );
        let ms = self.apr == AprKind::Mstransformer;
        anyhow::ensure!(
            !(ms && self.scene == SceneKind::Street),
            "MS-Transformer's demo runs on the generated indoor scenes, not the street"
        );
        anyhow::ensure!(
            !(ms && self.dataset.is_some()),
            "MS-Transformer's demo runs on the generated indoor scenes; a user's dataset runs \
             the built-in PoseNet or DFNet on one scene"
        );
        anyhow::ensure!(
            !(self.dataset.is_some()
                && (self.train_frames.is_some() || self.test_frames.is_some())),
            "a user's dataset has its own frames: the generated scene's counts do not apply"
        );
        anyhow::ensure!(self.epochs != Some(0), "training needs at least one epoch");
        anyhow::ensure!(
            self.samples.is_none_or(|s| s >= 2),
            "a ray needs at least 2 samples"
        );
        anyhow::ensure!(
            self.grid.is_none_or(|(h, w)| h >= 2 && w >= 2),
            "the render grid needs at least 2 × 2 cells"
        );
        Ok(())
    }

    /// The scene's size and the epochs given in place of the plan's.
    fn scale(&self, plan: &mut DemoPlan) {
        if let Some(n) = self.train_frames {
            plan.train_frames = n;
        }
        if let Some(n) = self.test_frames {
            plan.test_frames = n;
        }
        if let Some(n) = self.epochs {
            plan.epochs = n;
        }
    }
}

/// The files of a demo folder, their names defined here once.
pub struct DemoPaths {
    /// The root.
    pub root: PathBuf,
}

impl DemoPaths {
    /// A folder of one scene (or a generated dataset) inside the demo's.
    pub fn sub(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }

    /// The refinement runs from the APR's poses.
    pub fn refine(&self) -> RefineDir {
        RefineDir::new(self.root.join("refine"))
    }

    /// The refinement runs from the retrieval fallback's starts.
    pub fn refine_fallback(&self) -> RefineDir {
        RefineDir::new(self.root.join("refine_fallback"))
    }

    /// The geometric refiner's map of the training images.
    pub fn map(&self) -> PathBuf {
        self.root.join("map.safetensors")
    }

    /// The geometric step alone from the APR's poses (`refined_0.txt`).
    pub fn refine_geometric(&self) -> RefineDir {
        RefineDir::new(self.root.join("refine_geometric"))
    }

    /// The geometric step after the escalating schedule (`refined_0.txt`).
    pub fn refine_escalate_geometric(&self) -> RefineDir {
        RefineDir::new(self.root.join("refine_escalate_geometric"))
    }

    /// The escalating schedule live with the geometric step, reliable queries straight to it
    /// (`escalate.txt`).
    pub fn refine_hierarchical_geometric(&self) -> RefineDir {
        RefineDir::new(self.root.join("refine_hierarchical_geometric"))
    }

    /// The calibration model's database.
    pub fn calibration_db(&self) -> PathBuf {
        self.root.join("calibration_db.safetensors")
    }

    /// S of the calibration queries.
    pub fn calibration_similarity(&self) -> PathBuf {
        self.root.join("calibration_similarity.txt")
    }

    /// The feature database of the training images.
    pub fn db(&self) -> PathBuf {
        self.root.join("db.safetensors")
    }

    /// The DFNet model folder.
    pub fn dfnet_model(&self) -> PathBuf {
        self.root.join("dfnet")
    }

    /// The ground truth of the refined (evaluated) queries.
    pub fn eval_gt(&self) -> PathBuf {
        self.root.join("eval_gt.txt")
    }

    /// The retrieval fallback's starting poses.
    pub fn fallback_starts(&self) -> PathBuf {
        self.root.join("fallback.txt")
    }

    /// The feature field folder.
    pub fn field(&self) -> PathBuf {
        self.root.join("field")
    }

    /// The figures' PNG and SVG files.
    pub fn figures(&self) -> PathBuf {
        self.root.join("figures")
    }

    /// γ chosen on the calibration sequence.
    pub fn gamma_auto(&self) -> PathBuf {
        self.root.join("gamma_auto.json")
    }

    /// Error against refinement iterations.
    pub fn iterations(&self) -> PathBuf {
        self.root.join("iterations.json")
    }

    /// The PoseNet model folder (E and the built-in APR).
    pub fn model(&self) -> PathBuf {
        self.root.join("model")
    }

    /// The MS-Transformer model folder.
    pub fn mstransformer_model(&self) -> PathBuf {
        self.root.join("mstransformer")
    }

    /// The built-in PoseNet's poses (beside another APR's).
    pub fn posenet_predictions(&self) -> PathBuf {
        self.root.join("posenet.txt")
    }

    /// MS-Transformer's predicted scene per test image.
    pub fn predicted_scenes(&self) -> PathBuf {
        self.root.join("predictions.scenes.txt")
    }

    /// The APR's poses of the test images.
    pub fn predictions(&self) -> PathBuf {
        self.root.join("predictions.txt")
    }

    /// The self-contained HTML report.
    pub fn report(&self) -> PathBuf {
        self.root.join("report.html")
    }

    /// The risk–coverage curve.
    pub fn risk_coverage(&self) -> PathBuf {
        self.root.join("risk_coverage.json")
    }

    /// The generated scenes' folder (multi-scene).
    pub fn scenes(&self) -> PathBuf {
        self.root.join("scenes")
    }

    /// S of every test image.
    pub fn similarity(&self) -> PathBuf {
        self.root.join("similarity.txt")
    }

    /// Neighbour counts and best matches per test image.
    pub fn similarity_details(&self) -> PathBuf {
        self.root.join("similarity_details.csv")
    }

    /// Every number of the demo.
    pub fn summary(&self) -> PathBuf {
        self.root.join("summary.json")
    }

    /// The γ sweep.
    pub fn sweep(&self) -> PathBuf {
        self.root.join("sweep.json")
    }

    /// E's embeddings of the test images.
    pub fn test_features(&self) -> PathBuf {
        self.root.join("test_features.npy")
    }

    /// The test images' ground-truth poses.
    pub fn test_gt(&self) -> PathBuf {
        self.root.join("test_gt.txt")
    }

    /// The training images' ground-truth poses.
    pub fn train_gt(&self) -> PathBuf {
        self.root.join("train_gt.txt")
    }
}

fn stage(n: usize, total: usize, what: &str) {
    let name = format!("[{n}/{total}] {what}");
    crate::memory::next_stage(Some(&name));
    tracing::info!("{name}");
}

/// Runs the demo `a` describes (see [`DemoSettings`]).
pub fn run(a: &DemoSettings) -> Result<DemoRun> {
    a.validate()?;
    let mut plan = DemoPlan::new(a.quick);
    if a.scene == SceneKind::Street {
        plan = plan.on_street(a.quick);
    }
    plan.fallback |= a.fallback;
    plan.train_seed = a.train_seed;
    a.scale(&mut plan);
    if let Some(grid) = a.grid {
        plan = plan.with_grid(grid);
    }
    if let Some(samples) = a.samples {
        plan.samples = samples;
    }
    if let Some((root, read)) = &a.dataset {
        let ds = crate::dataset::open_checked(root, read)?;
        check_capture(&ds)?;
        plan = plan.on_dataset(root.clone(), read.clone(), &ds);
        if let Some(grid) = a.grid {
            plan = plan.with_grid(grid);
        }
    }
    let d = DemoPaths {
        root: a.out.clone(),
    };
    std::fs::create_dir_all(&d.root).with_context(|| format!("creating {}", d.root.display()))?;
    let t0 = Instant::now();
    let (outcome, report) = match a.apr {
        AprKind::Posenet => {
            let summary = run_one(&d, &plan, a.gpu, a.overwrite)?;
            (DemoOutcome::Room(Box::new(summary)), d.report())
        }
        AprKind::Dfnet => {
            let summary = run_dfnet(&d, &plan, a.gpu, a.overwrite)?;
            (DemoOutcome::Room(Box::new(summary)), d.report())
        }
        AprKind::Mstransformer => {
            let mut plan = MsDemoPlan::new(a.quick, plan);
            a.scale(&mut plan.scene);
            if let Some(n) = a.epochs {
                plan.ms_epochs = n;
            }
            let summary = multi::run(&d, &plan, a.gpu, a.overwrite)?;
            (DemoOutcome::Scenes(Box::new(summary)), d.report())
        }
    };
    crate::memory::next_stage(None);
    Ok(DemoRun {
        outcome,
        secs: t0.elapsed().as_secs_f64(),
        report,
    })
}

/// Stages 1 and 2 of a one-scene demo: the generated scene and E (the PoseNet), returned as
/// the dataset's folder, the dataset and the model's folder.
fn scene_and_e(
    d: &DemoPaths,
    plan: &DemoPlan,
    total: usize,
    gpu: bool,
    ow: bool,
) -> Result<(PathBuf, Dataset, PathBuf)> {
    let name = plan.scene.name();
    let (room, ds) = match &plan.dataset {
        Some(root) => {
            stage(1, total, &format!("reading {}", root.display()));
            let ds = crate::dataset::open_dataset(root, &plan.read)?;
            (root.clone(), ds)
        }
        None => {
            let room = d.sub(name);
            stage(
                1,
                total,
                &format!("generating the {name} (images, depth, poses)"),
            );
            let (scenes, settings) = plan.synth();
            synth::synthesize(&scenes, &settings, &room, ow)?;
            let ds = Dataset::open(&room)?;
            (room, ds)
        }
    };
    stage(
        2,
        total,
        "training the PoseNet (E and the APR) on the pretrained Lite0 backbone",
    );
    let model = d.model();
    learn::train(&plan.train(room.clone(), model.clone(), gpu), ow)?;
    Ok((room, ds, model))
}

/// What the demo runs on, for records and the report.
fn dataset_label(plan: &DemoPlan) -> String {
    match &plan.dataset {
        Some(root) => format!("{} (your dataset)", root.display()),
        None => format!("synthetic {}", plan.scene.name()),
    }
}

/// `summary.json`'s `scene`: the generated scene's name, or the dataset folder's.
fn scene_name(plan: &DemoPlan) -> String {
    match &plan.dataset {
        Some(root) => root
            .file_name()
            .map_or("dataset".into(), |n| n.to_string_lossy().into_owned()),
        None => plan.scene.name().to_string(),
    }
}

/// The room or the street with the built-in PoseNet as the APR.
fn run_one(d: &DemoPaths, plan: &DemoPlan, gpu: bool, ow: bool) -> Result<DemoSummary> {
    let total = 11 + plan.fallback as usize;
    let (room, ds, model) = scene_and_e(d, plan, total, gpu, ow)?;

    stage(
        3,
        total,
        "APR predictions and query embeddings for the test images",
    );
    predict_with_e(&room, plan, &model, &d.predictions(), d, gpu, ow)?;
    let label = dataset_label(plan);
    let scene = SceneStages {
        dir: d,
        dataset: &room,
        scene: &scene_name(plan),
        dataset_label: &label,
        model: &model,
        apr_kind: AprKind::Posenet,
        apr: "built-in PoseNet",
        apr_setup: None,
        gpu,
    };
    Ok(scene.run(plan, &ds, (4, total), ow)?.summary)
}

/// The room or the street with DFNet as the APR: E (the PoseNet) is trained and gives the embeddings and
/// G's backbone as in the PoseNet's demo, its own poses go to `posenet.txt`; the field is
/// trained before the APR, since DFNet trains against it; DFNet's poses go to
/// `predictions.txt` and the scene's stages run on them.
fn run_dfnet(d: &DemoPaths, plan: &DemoPlan, gpu: bool, ow: bool) -> Result<DemoSummary> {
    let total = 14 + plan.fallback as usize;
    let (room, ds, model) = scene_and_e(d, plan, total, gpu, ow)?;
    stage(3, total, "E's poses and embeddings of the test images");
    predict_with_e(&room, plan, &model, &d.posenet_predictions(), d, gpu, ow)?;
    stage(
        4,
        total,
        "training the feature field (colour, G's features, depth)",
    );
    let field = train_field(d, plan, &room, &model, ow)?;
    stage(
        5,
        total,
        if plan.dfnet.matching.match_train {
            "training DFNet: pose loss, the field's synthetic views, feature matching on the training and the test images"
        } else {
            "training DFNet: pose loss, the field's synthetic views, feature matching on the test images"
        },
    );
    let dfnet = d.dfnet_model();
    let train = plan.train_dfnet(room.clone(), field, dfnet.clone(), gpu);
    let r = plan.dfnet_settings();
    let setup = format!(
        "DFNet on Lite0 (from stage {}), {} epochs of the pose loss on the training images and {} synthetic view(s) each (±{} m, ±{}°), then {} of feature matching against the field on {} (rate {:e}, weight {})",
        r.from_stage,
        r.optimisation.epochs,
        r.synthesis.views,
        r.synthesis.translation,
        r.synthesis.rotation_deg,
        r.matching.epochs,
        if r.matching.match_train {
            "the training and the test images"
        } else {
            "the test images"
        },
        r.matching.lr,
        r.matching.weight,
    );
    learn::train(&train, ow)?;
    stage(6, total, "DFNet's poses of the test images");
    predict_test(&room, &plan.read, &dfnet, &d.predictions(), None, gpu, ow)?;
    let label = dataset_label(plan);
    let scene = SceneStages {
        dir: d,
        dataset: &room,
        scene: &scene_name(plan),
        dataset_label: &label,
        model: &model,
        apr_kind: AprKind::Dfnet,
        apr: "DFNet",
        apr_setup: Some(setup),
        gpu,
    };
    Ok(scene.run(plan, &ds, (7, total), ow)?.summary)
}

/// The scene's feature field into `field/` (G from E's backbone); its folder.
fn train_field(
    d: &DemoPaths,
    plan: &DemoPlan,
    dataset: &Path,
    model: &Path,
    ow: bool,
) -> Result<PathBuf> {
    let field = d.field();
    let (cfg, files) = plan.field(dataset.to_path_buf(), model.to_path_buf(), field.clone());
    refine::train_field(&cfg, &files, ow)?;
    Ok(field)
}

/// E's (the PoseNet's) poses of the test images into `poses` and their embeddings into the
/// scene folder's `test_features.npy`.
fn predict_with_e(
    dataset: &Path,
    plan: &DemoPlan,
    model: &Path,
    poses: &Path,
    d: &DemoPaths,
    gpu: bool,
    ow: bool,
) -> Result<()> {
    let embeddings = d.test_features();
    predict_test(
        dataset,
        &plan.read,
        model,
        poses,
        Some(&embeddings),
        gpu,
        ow,
    )
}

/// `hrapr predict` of a model's poses of the test images into `poses` (and, for E, their
/// embeddings into `embeddings`).
pub(crate) fn predict_test(
    dataset: &Path,
    read: &hrapr_io::dataset::DatasetOptions,
    model: &Path,
    poses: &Path,
    embeddings: Option<&Path>,
    gpu: bool,
    ow: bool,
) -> Result<()> {
    let job = learn::PredictJob {
        read: read.clone(),
        embeddings: embeddings.map(Path::to_path_buf),
        gpu,
        ..learn::PredictJob::new(
            model.to_path_buf(),
            dataset.to_path_buf(),
            poses.to_path_buf(),
        )
    };
    learn::predict(&job, ow)
}

/// The stages of one scene once the APR's poses of its test images are in `predictions.txt`
/// and E's embeddings in `test_features.npy`: database and S, γ without labels, the field,
/// the three refinement runs, the evaluation and the report.
pub(crate) struct SceneStages<'a> {
    /// The scene's demo folder.
    pub(crate) dir: &'a DemoPaths,
    /// The scene's dataset.
    pub(crate) dataset: &'a Path,
    /// The scene's name (`summary.json`'s `scene`).
    pub(crate) scene: &'a str,
    /// What the dataset is, for records and the report.
    pub(crate) dataset_label: &'a str,
    /// E (a PoseNet model folder trained with a calibration holdout).
    pub(crate) model: &'a Path,
    /// The APR.
    pub(crate) apr_kind: AprKind,
    /// The APR's name in the report.
    pub(crate) apr: &'a str,
    /// How the APR was trained, when it is not E.
    pub(crate) apr_setup: Option<String>,
    /// Run E on GPU 0.
    pub(crate) gpu: bool,
}

impl SceneStages<'_> {
    /// Runs the stages, numbered from `first` of `total`.
    pub(crate) fn run(
        &self,
        plan: &DemoPlan,
        ds: &Dataset,
        (first, total): (usize, usize),
        ow: bool,
    ) -> Result<Evaluation> {
        let d = self.dir;
        let (model, dataset) = (self.model.to_path_buf(), self.dataset.to_path_buf());
        write_split(&ds.test, &d.test_gt())?;
        write_split(&ds.train, &d.train_gt())?;
        let pred = d.predictions();
        stage(
            first,
            total,
            "feature database of the training images, and similarity scores S",
        );
        let simi = self.score(plan, ow)?;
        let mut warnings = Warnings::default();
        for w in &ds.warnings {
            warnings.push(format!("{}: {w}", ds.root.display()));
        }
        capture_warnings(ds, &mut warnings);
        let gamma_auto = calibrate(d, &model, plan, self.dataset_label, (ow, &mut warnings))?;

        stage(
            first + 1,
            total,
            "training the feature field (colour, G's features, depth)",
        );
        let field = train_field(d, plan, &dataset, &model, ow)?;

        let inputs = RefineInputs {
            field,
            dataset,
            predictions: pred,
            out_dir: d.refine().0,
        };
        let fb = self.refine_stages(plan, &inputs, &simi, (first + 2, total), ow)?;
        stage(first + 6 + fb, total, "evaluation");
        let evaluation = evaluate(
            d,
            (self.dataset, self.scene),
            self.apr_kind,
            plan,
            REFINE_STEPS,
            (
                gamma_auto,
                warnings.into_vec(),
                summary::UnitsReport::of(ds),
            ),
        )?;
        stage(first + 7 + fb, total, "report");
        report::write(
            &d.root,
            &report::Labels {
                scene: self.dataset_label,
                apr: self.apr,
                apr_setup: self.apr_setup.clone(),
            },
            plan,
            &evaluation.summary,
            ds,
            &evaluation.sweep,
            &evaluation.coverage,
            &evaluation.curves,
        )?;
        Ok(evaluation)
    }

    /// The database of E's training embeddings and the test queries' scores S (with the
    /// fallback's starts when the plan asks); returns the similarity file.
    fn score(&self, plan: &DemoPlan, ow: bool) -> Result<PathBuf> {
        let d = self.dir;
        let dbf = d.db();
        let db_settings = db::ModelDbSettings {
            gpu: self.gpu,
            scene: Some(self.dataset_label.into()),
            ..db::ModelDbSettings::new(plan.read.clone())
        };
        db::build_from_model(self.model, self.dataset, &db_settings, &dbf, ow)?;
        let simi = d.similarity();
        let settings = score::ScoreSettings {
            config: score::score_config(plan.dth, None)?,
            fallback_gamma: plan.gamma,
        };
        let files = score::ScoreFiles {
            db: dbf,
            predictions: d.predictions(),
            embeddings: db::Embeddings::Matrix(d.test_features()),
            out: simi.clone(),
            details: Some(d.similarity_details()),
            fallback: plan.fallback.then(|| d.fallback_starts()),
        };
        score::score(&settings, &files, ow)?;
        Ok(simi)
    }

    /// The refinement stages, numbered from `first`: uniform, hierarchical and escalating from
    /// the APR's poses, then (with the fallback) the same from its starts. Returns how many
    /// fallback stages ran.
    fn refine_stages(
        &self,
        plan: &DemoPlan,
        inputs: &RefineInputs,
        simi: &Path,
        (first, total): (usize, usize),
        ow: bool,
    ) -> Result<usize> {
        let d = self.dir;
        let simi = simi.to_path_buf();
        let refine = |schedule, similarity: Option<&PathBuf>| {
            let (settings, files) = plan.refine(inputs, schedule, similarity.cloned());
            refine::refine(&settings, &files, ow)
        };
        stage(
            first,
            total,
            "refining every query for 50 steps (uniform; poses kept at 5, 10, 20, 30, 40, 50)",
        );
        refine(plan.uniform(), None)?;
        stage(
            first + 1,
            total,
            &format!(
                "refining with HR-APR's hierarchical schedule, live ({} steps if S ≥ γ, else {})",
                plan.hs_steps, plan.ls_steps
            ),
        );
        refine(plan.hierarchical(), Some(&simi))?;
        stage(
            first + 2,
            total,
            &format!(
                "refining with the escalating schedule, live (stop at {} steps when reliable and converged, or stalled; else {})",
                plan.escalate_at, plan.ls_steps
            ),
        );
        refine(plan.escalating(), Some(&simi))?;
        if plan.fallback {
            stage(
                first + 3,
                total,
                "refining from the retrieval fallback's starts (S < γ: the most similar training image's pose): ≤ 50 steps, the hierarchical and the escalating schedule",
            );
            let fallback = RefineInputs {
                predictions: d.fallback_starts(),
                out_dir: d.refine_fallback().0,
                ..inputs.clone()
            };
            // The same three runs as from the APR's poses: uniform, hierarchical, escalating.
            for (schedule, similarity) in [
                (plan.uniform(), None),
                (plan.hierarchical(), Some(simi.clone())),
                (plan.escalating(), Some(simi.clone())),
            ] {
                let (settings, files) = plan.refine(&fallback, schedule, similarity);
                refine::refine(&settings, &files, ow)?;
            }
        }

        let fb = plan.fallback as usize;
        stage(
            first + 3 + fb,
            total,
            "the map of the training images (SIFT keypoints, 3D points from depth or triangulation), and the geometric step (matching + PnP) from the APR's poses and after the escalating schedule",
        );
        let map = d.map();
        crate::map::build(&plan.map_build()?, &inputs.dataset, &map, ow)?;
        let retrieval = refine::RetrievalFiles {
            db: d.db(),
            embeddings: d.test_features(),
        };
        for (predictions, out) in [
            (inputs.predictions.clone(), d.refine_geometric()),
            (
                d.refine().live(LiveRun::Escalate),
                d.refine_escalate_geometric(),
            ),
        ] {
            let from = RefineInputs {
                predictions,
                out_dir: out.0,
                ..inputs.clone()
            };
            let (settings, mut files) = plan.geometric(&from, map.clone());
            files.retrieval = Some(retrieval.clone());
            refine::refine(&settings, &files, ow)?;
        }
        // The hierarchy by S: reliable queries straight to matching, the others after the
        // escalating schedule's steps (docs/results.md, "Geometric refinement": the order that
        // measured best).
        let hier = RefineInputs {
            out_dir: d.refine_hierarchical_geometric().0,
            ..inputs.clone()
        };
        let (mut settings, mut files) = plan.refine(&hier, plan.escalating(), Some(simi.clone()));
        settings.geometric_when_reliable = true;
        files.map = Some(map.clone());
        files.retrieval = Some(retrieval);
        refine::refine(&settings, &files, ow)?;
        Ok(fb)
    }
}

/// What a demo run gives its caller.
#[derive(Debug, Clone)]
pub struct DemoRun {
    /// Every number of its tables (also in `summary.json`).
    pub outcome: DemoOutcome,
    /// Wall time of the run (s).
    pub secs: f64,
    /// The report page.
    pub report: PathBuf,
}

/// The summary of a demo run, by its APR.
#[derive(Debug, Clone)]
pub enum DemoOutcome {
    /// The room or the street with the built-in PoseNet.
    Room(Box<DemoSummary>),
    /// The indoor scenes with MS-Transformer.
    Scenes(Box<MultiSceneSummary>),
}

/// Fewer training images than this get a warning: the field, the map and E learn from few
/// views.
pub const FEW_TRAINING_IMAGES: usize = 10;

/// What no run can do without: two training images (one to train on, one to hold out for
/// γ) and a test image. Checked before any work.
fn check_capture(ds: &Dataset) -> Result<()> {
    anyhow::ensure!(
        ds.train.len() >= 2 && !ds.test.is_empty(),
        "{}: {} training and {} test images; the demo needs at least 2 training images and 1 \
         test image (hold out images for testing, or name them in test.txt)",
        ds.root.display(),
        ds.train.len(),
        ds.test.len()
    );
    Ok(())
}

/// The warnings a small capture gets before its stages run.
fn capture_warnings(ds: &Dataset, warnings: &mut Warnings) {
    let n = ds.train.len();
    if n < FEW_TRAINING_IMAGES {
        warnings.push(format!(
            "{n} training images (fewer than {FEW_TRAINING_IMAGES}): E, the field and the map \
             learn from few views, and queries away from them refine poorly"
        ));
    }
    if ds.test.len() < 2 {
        warnings.push(format!(
            "{} test image: S's AUROC, the detector lines and γ's hindsight row are undefined",
            ds.test.len()
        ));
    }
}

/// Fewer held-out calibration queries than this choose no γ: the demo keeps the plan's.
pub const MIN_CALIBRATION_QUERIES: usize = 8;

/// γ without test labels: the calibration model's held-out training sequence scored against a
/// database of its embeddings of the other sequences, and γ chosen on it by `hrapr gamma`'s rule.
/// `None`, with a warning, when there are too few held-out queries or no γ separates them.
fn calibrate(
    d: &DemoPaths,
    model: &Path,
    plan: &DemoPlan,
    scene: &str,
    (ow, warnings): (bool, &mut Warnings),
) -> Result<Option<GammaChoice>> {
    let cal = CalibrationDir::of(model);
    let held = hrapr_io::pose_file::read_pose_file(&cal.holdout_gt())?.len();
    if held < MIN_CALIBRATION_QUERIES {
        warnings.push(format!(
            "γ is not calibrated: {held} held-out training images are too few (at least \
             {MIN_CALIBRATION_QUERIES}); the plan's γ = {} is used",
            plan.gamma
        ));
        return Ok(None);
    }
    let cal_db = d.calibration_db();
    let db_settings = db::FilesDbSettings {
        dtype: hrapr_uncertainty::EmbeddingDtype::F32,
        extractor: "hrapr calibration model".into(),
        extractor_version: "unknown".into(),
        scene: Some(format!("{scene} without its last training sequence")),
    };
    let embeddings = db::Embeddings::Matrix(cal.others_embeddings());
    db::build_from_files(&cal.others_gt(), &embeddings, &db_settings, &cal_db, ow)?;
    let cal_simi = d.calibration_similarity();
    let settings = score::ScoreSettings {
        config: score::score_config(plan.dth, None)?,
        fallback_gamma: score::FALLBACK_GAMMA,
    };
    let files = score::ScoreFiles {
        db: cal_db,
        predictions: cal.holdout_predictions(),
        embeddings: db::Embeddings::Matrix(cal.holdout_embeddings()),
        out: cal_simi.clone(),
        details: None,
        fallback: None,
    };
    score::score(&settings, &files, ow)?;
    let out = d.gamma_auto();
    let files = gamma::CalibrationFiles {
        gt: cal.holdout_gt(),
        predictions: cal.holdout_predictions(),
        similarity: cal_simi,
    };
    if let Err(e) = gamma::write_choice(&files, &out, ow) {
        warnings.push(format!(
            "γ is not calibrated ({e:#}); the plan's γ = {} is used",
            plan.gamma
        ));
        return Ok(None);
    }
    gamma::read_choice(&out).map(Some)
}

/// What a run had to decide for itself because its data fell short: each said once in the
/// terminal as it happens, and kept for `summary.json`'s `warnings`.
#[derive(Debug, Default, Clone)]
pub struct Warnings(Vec<String>);

impl Warnings {
    /// Logs `w` and keeps it.
    pub fn push(&mut self, w: String) {
        tracing::warn!("{w}");
        self.0.push(w);
    }

    /// The warnings so far.
    pub fn into_vec(self) -> Vec<String> {
        self.0
    }
}

fn write_split(frames: &[hrapr_io::dataset::DatasetFrame], out: &Path) -> Result<()> {
    write_pose_file(out, &hrapr_io::dataset::frames_with_poses(frames, None)?)?;
    Ok(())
}
