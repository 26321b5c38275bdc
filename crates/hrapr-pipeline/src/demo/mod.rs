//! `hrapr demo`: the whole HR-APR pipeline on a generated room — images → APR → uncertainty →
//! filter → hierarchical refinement → tables and pictures. Every stage is one of the
//! pipeline's stages, reading and writing files under `--out` and reusing finished outputs
//! whose record matches (hloc's way), so an interrupted demo resumes and `--overwrite` redoes
//! everything. [`plan`] holds its sizes, [`summary`] its numbers, [`report`] the HTML page.

pub mod plan;
pub mod report;
pub mod summary;

pub use plan::{DemoPlan, RefineInputs, REFINE_STEPS};
use summary::{evaluate, Evaluation};
pub use summary::{DemoSummary, GammaComparison, GammaRow};

use crate::gamma;
use crate::{db, learn, refine, score, synth};
use anyhow::{Context, Result};
use clap::Args;
use hrapr_eval::gamma::GammaChoice;
use hrapr_io::dataset::Dataset;
use hrapr_io::pose_file::write_pose_file;
use hrapr_learn::calibration::CalibrationDir;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `hrapr demo`.
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output folder: the dataset, the model, the field, every intermediate file, `report.html`
    /// and `summary.json`.
    #[arg(long, default_value = "results/demo")]
    pub out: PathBuf,
    /// A smaller scene with smaller images and shorter training (≈ 3 minutes).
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
    #[arg(long, value_name = "HxW")]
    pub grid: Option<String>,
    /// Samples per ray of the field and of refinement (the plan's: 48; NeFeS: 64).
    #[arg(long)]
    pub samples: Option<usize>,
}

/// The files of a demo folder.
pub struct DemoPaths {
    /// The root.
    pub root: PathBuf,
}

impl DemoPaths {
    pub(crate) fn p(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }
}

fn stage(n: usize, total: usize, what: &str) {
    tracing::info!("[{n}/{total}] {what}");
}

/// Runs `hrapr demo`.
pub fn run(a: DemoArgs) -> Result<DemoRun> {
    let mut plan = DemoPlan::new(a.quick);
    if let Some(grid) = &a.grid {
        plan = plan.with_grid(crate::refine::parse_grid(grid)?);
    }
    if let Some(samples) = a.samples {
        anyhow::ensure!(samples >= 2, "--samples must be at least 2");
        plan.samples = samples;
    }
    let d = DemoPaths {
        root: a.out.clone(),
    };
    std::fs::create_dir_all(&d.root).with_context(|| format!("creating {}", d.root.display()))?;
    let t0 = Instant::now();
    let total = 10;
    let ow = a.overwrite;
    let room = d.p("room");

    stage(1, total, "generating the room (images, depth, poses)");
    synth::run(plan.synth(room.clone(), ow))?;
    let ds = Dataset::open(&room)?;
    let gt = d.p("test_gt.txt");
    let train_gt = d.p("train_gt.txt");
    write_split(&ds.test, &gt)?;
    write_split(&ds.train, &train_gt)?;

    stage(
        2,
        total,
        "training the PoseNet (E and the APR) on the pretrained Lite0 backbone",
    );
    let model = d.p("model");
    learn::run_train(plan.train(room.clone(), model.clone(), a.gpu, ow))?;

    stage(
        3,
        total,
        "APR predictions and query embeddings for the test images",
    );
    let pred = d.p("predictions.txt");
    let feats = d.p("test_features.npy");
    learn::run_predict(learn::InferArgs {
        model: Some(model.clone()),
        onnx: None,
        onnx_io: Default::default(),
        dataset: room.clone(),
        split: learn::SplitArg::Test,
        out: pred.clone(),
        embeddings: Some(feats.clone()),
        batch: 16,
        gpu: a.gpu,
        engine: Default::default(),
        scene: None,
        overwrite: ow,
    })?;

    stage(
        4,
        total,
        "feature database of the training images, and similarity scores S",
    );
    let dbf = d.p("db.safetensors");
    db::run(db::DbCommand::Build(db::BuildArgs {
        poses: None,
        model: Some(model.clone()),
        dataset: Some(room.clone()),
        batch: 16,
        gpu: a.gpu,
        engine: Default::default(),
        features: None,
        features_dir: None,
        out: dbf.clone(),
        dtype: hrapr_uncertainty::EmbeddingDtype::F32,
        extractor: "unknown".into(),
        extractor_version: "unknown".into(),
        scene: Some("synthetic room".into()),
        overwrite: ow,
    }))?;
    let simi = d.p("similarity.txt");
    let details = d.p("similarity_details.csv");
    score::run(score::ScoreArgs {
        db: dbf.clone(),
        predictions: pred.clone(),
        features: Some(feats.clone()),
        features_dir: None,
        dth: plan.dth,
        max_angle: None,
        out: simi.clone(),
        details: Some(details.clone()),
        overwrite: ow,
    })?;
    let gamma_auto = calibrate(&d, &model, &plan, ow)?;

    stage(
        5,
        total,
        "training the feature field (colour, G's features, depth)",
    );
    let field = d.p("field");
    refine::run_field(refine::FieldCommand::Train(plan.field(
        room.clone(),
        model.clone(),
        field.clone(),
        ow,
    )))?;

    let rdir = d.p("refine");
    let inputs = RefineInputs {
        field: field.clone(),
        dataset: room.clone(),
        predictions: pred.clone(),
        out_dir: rdir.clone(),
    };
    let refine_args =
        |similarity: Option<PathBuf>, schedule| plan.refine(&inputs, similarity, schedule, ow);
    stage(
        6,
        total,
        "refining every query for 50 steps (uniform; poses kept at 5, 10, 20, 30, 40, 50)",
    );
    refine::run_refine(refine_args(None, refine::ScheduleArg::Hierarchical))?;
    stage(
        7,
        total,
        "refining with HR-APR's hierarchical schedule, live (10 steps if S ≥ γ, else 50)",
    );
    refine::run_refine(refine_args(
        Some(simi.clone()),
        refine::ScheduleArg::Hierarchical,
    ))?;
    stage(
        8,
        total,
        "refining with the escalating schedule, live (stop at 20 steps when reliable and converged, or stalled; else 50)",
    );
    refine::run_refine(refine_args(
        Some(simi.clone()),
        refine::ScheduleArg::Escalate,
    ))?;

    stage(9, total, "evaluation");
    let Evaluation {
        summary,
        sweep: sweep_points,
        curves: iteration_curves,
        coverage,
    } = evaluate(&d, &plan, REFINE_STEPS, gamma_auto)?;
    stage(10, total, "report");
    report::write(
        &d.root,
        &plan,
        &summary,
        &ds,
        &sweep_points,
        &coverage,
        &iteration_curves,
    )?;
    Ok(DemoRun {
        summary,
        secs: t0.elapsed().as_secs_f64(),
        report: d.p("report.html"),
    })
}

/// What a demo run gives its caller.
#[derive(Debug, Clone)]
pub struct DemoRun {
    /// Every number of its tables (also in `summary.json`).
    pub summary: DemoSummary,
    /// Wall time of the run (s).
    pub secs: f64,
    /// The report page.
    pub report: PathBuf,
}

/// γ without test labels: the calibration model's held-out training sequence scored against a
/// database of its embeddings of the other sequences, and γ chosen on it by `hrapr gamma`'s rule.
fn calibrate(d: &DemoPaths, model: &Path, plan: &DemoPlan, ow: bool) -> Result<GammaChoice> {
    let cal = CalibrationDir::of(model);
    let cal_db = d.p("calibration_db.safetensors");
    db::run(db::DbCommand::Build(db::BuildArgs {
        poses: Some(cal.others_gt()),
        model: None,
        dataset: None,
        batch: 16,
        gpu: false,
        engine: Default::default(),
        features: Some(cal.others_embeddings()),
        features_dir: None,
        out: cal_db.clone(),
        dtype: hrapr_uncertainty::EmbeddingDtype::F32,
        extractor: "hrapr calibration model".into(),
        extractor_version: "unknown".into(),
        scene: Some("synthetic room without its last training sequence".into()),
        overwrite: ow,
    }))?;
    let cal_simi = d.p("calibration_similarity.txt");
    score::run(score::ScoreArgs {
        db: cal_db,
        predictions: cal.holdout_predictions(),
        features: Some(cal.holdout_embeddings()),
        features_dir: None,
        dth: plan.dth,
        max_angle: None,
        out: cal_simi.clone(),
        details: None,
        overwrite: ow,
    })?;
    let out = d.p("gamma_auto.json");
    gamma::run(gamma::GammaArgs {
        gt: cal.holdout_gt(),
        predictions: cal.holdout_predictions(),
        similarity: cal_simi,
        out: Some(out.clone()),
        overwrite: ow,
    })?;
    gamma::read_choice(&out)
}

fn write_split(frames: &[hrapr_io::dataset::DatasetFrame], out: &Path) -> Result<()> {
    write_pose_file(out, &hrapr_io::dataset::frames_with_poses(frames, None)?)?;
    Ok(())
}
