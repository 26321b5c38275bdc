//! `hrapr demo`: the whole HR-APR pipeline on a generated room — images → APR → uncertainty →
//! filter → hierarchical refinement → tables and pictures. Every stage is one of the
//! pipeline's stages, reading and writing files under `--out` and reusing finished outputs
//! whose record matches (hloc's way), so an interrupted demo resumes and `--overwrite` redoes
//! everything. [`plan`] holds its sizes, [`summary`] its numbers, [`report`] the HTML page.

pub mod plan;
pub mod report;
pub mod summary;

pub use plan::DemoPlan;
use summary::{evaluate, Evaluation};
pub use summary::{DemoSummary, GammaComparison, GammaRow};

use crate::gamma::{self, GammaArg};
use crate::{db, learn, refine, score, synth};
use anyhow::{Context, Result};
use clap::Args;
use hrapr_eval::gamma::GammaChoice;
use hrapr_io::dataset::Dataset;
use hrapr_io::pose_file::write_pose_file;
use hrapr_learn::calibration::CalibrationDir;
use hrapr_refine::refine::{PoseModeConfig, PoseOptimizer};
use hrapr_synth::generate::OutputLayout;
use hrapr_synth::scene::SceneKind;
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
    let plan = DemoPlan::new(a.quick);
    let d = DemoPaths {
        root: a.out.clone(),
    };
    std::fs::create_dir_all(&d.root).with_context(|| format!("creating {}", d.root.display()))?;
    let t0 = Instant::now();
    let total = 10;
    let ow = a.overwrite;
    let room = d.p("room");

    stage(1, total, "generating the room (images, depth, poses)");
    synth::run(synth::SynthArgs {
        scene: SceneKind::Room,
        out: room.clone(),
        train_frames: plan.train_frames,
        test_frames: plan.test_frames,
        size: plan.size,
        seed: plan.seed,
        antialias: false,
        layout: Some(OutputLayout::SevenScenes),
        preview: None,
        overwrite: ow,
    })?;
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
    learn::run_train(learn::TrainArgs {
        dataset: room.clone(),
        out: model.clone(),
        backbone: "lite0".into(),
        weights: "pretrained".into(),
        full: false,
        train_from_stage: plan.train_from_stage.map(|k| k as u8),
        adapt_bn: plan.adapt_bn,
        epochs: plan.epochs,
        batch_size: 64,
        lr: plan.lr,
        weight_decay: 5e-4,
        fixed_weights: false,
        sx: 0.0,
        sq: -3.0,
        resize: plan.resize,
        crop: plan.crop,
        jitter: 0.3,
        aug_copies: plan.aug_copies,
        seed: plan.seed,
        calibration_holdout: Some("last".into()),
        gpu: a.gpu,
        overwrite: ow,
    })?;

    stage(
        3,
        total,
        "APR predictions and query embeddings for the test images",
    );
    let pred = d.p("predictions.txt");
    let feats = d.p("test_features.npy");
    learn::run_predict(learn::InferArgs {
        model: model.clone(),
        dataset: room.clone(),
        split: learn::SplitArg::Test,
        out: pred.clone(),
        embeddings: Some(feats.clone()),
        batch: 16,
        gpu: a.gpu,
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
    refine::run_field(refine::FieldCommand::Train(refine::FieldTrainArgs {
        dataset: room.clone(),
        model: Some(model.clone()),
        weights: "pretrained".into(),
        out: field.clone(),
        steps: plan.field_steps,
        rays: plan.field_rays,
        grid: format!("{}x{}", plan.grid.0, plan.grid.1),
        samples: plan.samples,
        resolutions: plan.resolutions.clone(),
        feature_dim: 16,
        no_depth: false,
        no_exposure: false,
        depth_band: hrapr_refine::fit::FieldTrainConfig::default().depth_band,
        seed: plan.seed,
        overwrite: ow,
    }))?;

    let steps: Vec<usize> = vec![5, 10, 20, 30, 40, 50];
    let rdir = d.p("refine");
    let refine_args = |similarity: Option<PathBuf>, schedule| refine::RefineArgs {
        hs_steps: if schedule == refine::ScheduleArg::Escalate {
            plan.escalate_at
        } else {
            plan.hs_steps
        },
        field: field.clone(),
        dataset: room.clone(),
        split: learn::SplitArg::Test,
        predictions: pred.clone(),
        steps: steps.clone(),
        out_dir: rdir.clone(),
        similarity,
        gamma: GammaArg::Value(plan.gamma),
        calibration: None,
        ls_steps: plan.ls_steps,
        continuous: None,
        schedule,
        escalate_loss: plan.escalate_loss,
        escalate_window: plan.escalate_window,
        escalate_progress: plan.escalate_progress,
        verify: true,
        outdoor: false,
        lr_rotation: Some(plan.lr_rotation),
        lr_translation: Some(plan.lr_translation),
        blur_sigma: plan.blur_sigma,
        blur_steps: plan.blur_steps,
        optimizer: if plan.levenberg_marquardt {
            refine::OptimizerArg::Lm
        } else {
            refine::OptimizerArg::Adam
        },
        max_rotation_step: PoseOptimizer::LM_MAX_ROTATION,
        max_translation_step: PoseOptimizer::LM_MAX_TRANSLATION,
        stop_patience: plan.stop_patience,
        stop_translation: PoseModeConfig::STOP_TRANSLATION,
        stop_rotation: PoseModeConfig::STOP_ROTATION,
        limit: None,
        every: plan.refine_every,
        overwrite: ow,
    };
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
    } = evaluate(&d, &plan, &steps, gamma_auto)?;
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
