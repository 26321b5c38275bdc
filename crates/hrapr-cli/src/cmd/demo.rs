//! `hrapr demo`: the whole HR-APR pipeline on a generated room — images → APR → uncertainty →
//! filter → hierarchical refinement → tables and pictures. Every stage is one of hrapr's
//! subcommands, reading and writing files under `--out` and skipping finished outputs (hloc's
//! way), so an interrupted demo resumes and `--overwrite` redoes everything.

use crate::cmd::gamma::{self, GammaArg};
use crate::cmd::{db, eval, learn, refine, score, synth};
use anyhow::{Context, Result};
use clap::Args;
use hrapr_eval::auroc::auroc;
use hrapr_eval::gamma::{choose_gamma, GammaChoice};
use hrapr_eval::iterations::{curves, GroupCurve};
use hrapr_eval::metrics::Metrics;
use hrapr_eval::scene::{errors, Schedule};
use hrapr_eval::sweep::{gamma_grid, sweep, SweepPoint};
use hrapr_eval::uncertainty::{risk_coverage, CoveragePoint, Detection};
use hrapr_geometry::PoseError;
use hrapr_io::dataset::Dataset;
use hrapr_io::pose_file::{read_pose_file, write_pose_file, NamedPose, PoseList};
use hrapr_learn::calibration::CalibrationDir;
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

/// Sizes of one demo run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DemoPlan {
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
}

impl DemoPlan {
    /// The default or the quick plan.
    pub fn new(quick: bool) -> Self {
        if quick {
            DemoPlan {
                train_frames: 240,
                test_frames: 60,
                size: (160, 120),
                resize: 128,
                crop: 112,
                aug_copies: 1,
                train_from_stage: Some(8),
                adapt_bn: true,
                epochs: 80,
                lr: 5e-4,
                field_steps: 200,
                field_rays: 512,
                grid: (12, 16),
                samples: 24,
                resolutions: vec![16, 32, 48],
                refine_every: 2,
                // The quick E's scores top out near 0.96 on its small images.
                gamma: 0.9,
                lr_rotation: 0.02,
                lr_translation: 0.05,
                levenberg_marquardt: true,
                blur_sigma: 1.6,
                blur_steps: 10,
                stop_patience: 5,
                escalate_at: 20,
                escalate_loss: 0.4,
                escalate_window: 10,
                escalate_progress: 0.02,
                dth: 0.2,
                hs_steps: 10,
                ls_steps: 50,
                seed: 0,
            }
        } else {
            DemoPlan {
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
            }
        }
    }
}

/// The files of a demo folder.
pub struct DemoPaths {
    /// The root.
    pub root: PathBuf,
}

impl DemoPaths {
    fn p(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }
}

fn stage(n: usize, total: usize, what: &str) {
    eprintln!("\n[{n}/{total}] {what}");
}

/// Runs `hrapr demo`.
pub fn run(a: DemoArgs) -> Result<()> {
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
        max_rotation_step: 0.1,
        max_translation_step: 0.25,
        stop_patience: plan.stop_patience,
        stop_translation: 0.005,
        stop_rotation: 0.1,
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
    crate::cmd::demo_report::write(
        &d.root,
        &plan,
        &summary,
        &ds,
        &sweep_points,
        &coverage,
        &iteration_curves,
    )?;
    print_summary(&summary);
    eprintln!(
        "\ndone in {:.0} s: open {}",
        t0.elapsed().as_secs_f64(),
        d.p("report.html").display()
    );
    Ok(())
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
    let list = PoseList::from_entries(frames.iter().map(|f| NamedPose {
        name: f.name.clone(),
        pose: f.pose,
    }))
    .map_err(|n| anyhow::anyhow!("duplicate image name `{n}`"))?;
    write_pose_file(out, &list)?;
    Ok(())
}

/// Every number of the demo's tables.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DemoSummary {
    /// Queries evaluated (those refined).
    pub queries: usize,
    /// The APR alone.
    pub original: Metrics,
    /// The filter: retained share and metrics of the kept queries.
    pub filter: serde_json::Value,
    /// Hierarchical refinement, the paper's rule (live run), with `avg_steps`.
    pub hierarchical: serde_json::Value,
    /// The escalating schedule (live run), with `avg_steps`: 10 steps for all, 50 unless the
    /// query is reliable and converged, or stalled.
    pub escalate: serde_json::Value,
    /// 10 steps everywhere, with `avg_steps`.
    pub uniform_10: serde_json::Value,
    /// 50 steps everywhere, with `avg_steps`.
    pub uniform_50: serde_json::Value,
    /// AUROC of S for detecting predictions worse than (0.25 m, 5°).
    pub auroc: Option<f64>,
    /// S as a detector of predictions with errors ≤ the median, over all test queries.
    pub uncertainty: Option<Detection>,
    /// The same over only the queries that retrieved something (S > 0): the embeddings' own
    /// contribution beyond retrieval coming back empty.
    pub uncertainty_retrieved: Option<Detection>,
    /// γ without test labels (`auto`, from the calibration sequence), the same rule on the test
    /// queries (`hindsight`), and what each — and the plan's γ — gives.
    pub gamma: GammaComparison,
    /// Median errors of test frames near the training views and far from them (the APR).
    pub near_far: serde_json::Value,
    /// Wall time and steps of the three refinement runs.
    pub timing: serde_json::Value,
    /// The plan.
    pub plan: DemoPlan,
}

/// γ chosen without test labels, in hindsight, and by the plan, with what each gives on the
/// refined queries: the filter, and the paper's hierarchical rule applied to the uniform run's
/// poses after 10 and 50 steps (offline).
#[derive(Debug, Clone, serde::Serialize)]
pub struct GammaComparison {
    /// The rule of `auto` and `hindsight`.
    pub rule: String,
    /// Chosen on the calibration model's held-out training sequence.
    pub auto: GammaChoice,
    /// The same rule on the test queries' own errors (not available in practice).
    pub hindsight: Option<GammaChoice>,
    /// One row per γ: `auto`, `hindsight`, `plan`.
    pub rows: Vec<GammaRow>,
}

/// What one γ gives.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GammaRow {
    /// `auto`, `hindsight` or `plan`.
    pub label: String,
    /// γ.
    pub gamma: f64,
    /// The filter S ≥ γ.
    pub filter: Option<hrapr_eval::scene::FilterReport>,
    /// The hierarchical rule, offline.
    pub hierarchical: Option<hrapr_eval::scene::HierarchicalReport>,
}

/// What the evaluation stage gives the report.
struct Evaluation {
    summary: DemoSummary,
    sweep: Vec<SweepPoint>,
    curves: Vec<GroupCurve>,
    coverage: Vec<CoveragePoint>,
}

fn metrics_json(m: &Metrics, steps: Option<f64>) -> serde_json::Value {
    let mut v = serde_json::to_value(m).unwrap_or_default();
    if let Some(s) = steps {
        v["avg_steps"] = serde_json::json!(s);
    }
    v
}

fn evaluate(
    d: &DemoPaths,
    plan: &DemoPlan,
    steps: &[usize],
    gamma_auto: GammaChoice,
) -> Result<Evaluation> {
    let rdir = d.p("refine");
    let refined: Vec<(u32, PathBuf)> = steps
        .iter()
        .map(|n| (*n as u32, rdir.join(format!("refined_{n}.txt"))))
        .collect();
    // Evaluate the refined queries (all, unless the plan limits them).
    let live = read_pose_file(&rdir.join("hierarchical.txt"))?;
    let gt_all = read_pose_file(&d.p("test_gt.txt"))?;
    let gt_sub = PoseList::from_entries(
        gt_all
            .iter()
            .filter(|e| live.get(&e.name).is_some())
            .cloned(),
    )
    .map_err(|n| anyhow::anyhow!("duplicate `{n}`"))?;
    let gt_path = d.p("eval_gt.txt");
    write_pose_file(&gt_path, &gt_sub)?;
    let args = eval::EvalArgs {
        gt: gt_path.clone(),
        predictions: d.p("predictions.txt"),
        similarity: Some(d.p("similarity.txt")),
        gamma: GammaArg::Value(plan.gamma),
        calibration: None,
        refined: refined.clone(),
        hs_steps: plan.hs_steps as u32,
        ls_steps: plan.ls_steps as u32,
        train_gt: None,
        dth: None,
        strict: false,
        json: true,
    };
    let scene = eval::load(&args)?;
    let schedule = Schedule {
        gamma: plan.gamma,
        hs_steps: plan.hs_steps as u32,
        ls_steps: plan.ls_steps as u32,
    };
    let report = scene.evaluate(Some(schedule))?;
    // A live run's poses and record, as a row with the steps it spent.
    let live_row = |name: &str| -> Result<(serde_json::Value, serde_json::Value)> {
        let poses = read_pose_file(&rdir.join(format!("{name}.txt")))?;
        let mut errs = Vec::with_capacity(scene.names.len());
        for (n, g) in scene.names.iter().zip(&scene.gt) {
            let p = poses
                .get(n)
                .with_context(|| format!("{name}.txt has no pose for `{n}`"))?;
            errs.push(PoseError::between(p, g));
        }
        let m = Metrics::from_errors(&errs).context("no query to evaluate")?;
        let record: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(rdir.join(format!("{name}.json")))?)?;
        Ok((metrics_json(&m, record["avg_steps"].as_f64()), record))
    };
    let (hier_row, hier_json) = live_row("hierarchical")?;
    let (esc_row, esc_json) = live_row("escalate")?;
    let uni_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rdir.join("refine.json"))?)?;
    // The score's quality (AUROC, γ sweep, near/far) over every test query, refined or not.
    let all = eval::load(&eval::EvalArgs {
        gt: d.p("test_gt.txt"),
        refined: Vec::new(),
        ..args.clone()
    })?;
    let scores = all.scores.clone().unwrap_or_default();
    let bad: Vec<bool> = all
        .predictions
        .iter()
        .zip(&all.gt)
        .map(|(p, g)| !PoseError::between(p, g).within(0.25, 5.0))
        .collect();
    let a = auroc(&scores, &bad);
    let all_errors = errors(&all.predictions, &all.gt);
    let uncertainty = Detection::of(&scores, &all_errors);
    let uncertainty_retrieved = Detection::of_retrieved(&scores, &all_errors);
    // Near / far from the training views, as the generator labelled them.
    let labels = hrapr_synth::generate::read_test_labels(&d.p("room"))?;
    let mut near = Vec::new();
    let mut far = Vec::new();
    for (i, n) in all.names.iter().enumerate() {
        let e = PoseError::between(&all.predictions[i], &all.gt[i]);
        match labels.get(n) {
            Some(true) => near.push(e),
            Some(false) => far.push(e),
            None => {}
        }
    }
    let nf = |v: &[PoseError]| {
        Metrics::from_errors(v).map(|m| serde_json::json!({"count": m.count, "median_t_m": m.median_t_m, "median_r_deg": m.median_r_deg}))
    };
    let filter = match &report.filter {
        Some(f) => serde_json::to_value(f)?,
        None => serde_json::Value::Null,
    };
    // Curves and sweep for the report.
    let sweep_points = sweep(&all, &gamma_grid(100));
    let c = curves(&scene, plan.gamma);
    let write_json = |name: &str, text: String| {
        hrapr_io::atomic::write_atomically(&d.p(name), |w| w.write_all(text.as_bytes()))
    };
    write_json("sweep.json", serde_json::to_string_pretty(&sweep_points)?)?;
    let coverage = risk_coverage(&scores, &all_errors);
    write_json(
        "risk_coverage.json",
        serde_json::to_string_pretty(&coverage)?,
    )?;
    write_json("iterations.json", serde_json::to_string_pretty(&c)?)?;
    let hindsight = choose_gamma(&scores, &all_errors);
    let mut gamma_rows = Vec::new();
    for (label, g) in [
        ("auto", Some(gamma_auto.gamma)),
        ("hindsight", hindsight.map(|h| h.gamma)),
        ("plan", Some(plan.gamma)),
    ] {
        let Some(g) = g else { continue };
        let r = scene.evaluate(Some(Schedule {
            gamma: g,
            ..schedule
        }))?;
        gamma_rows.push(GammaRow {
            label: label.into(),
            gamma: g,
            filter: r.filter,
            hierarchical: r.hierarchical,
        });
    }
    let gamma = GammaComparison {
        rule: gamma_auto.rule.describe().into(),
        auto: gamma_auto,
        hindsight,
        rows: gamma_rows,
    };
    let m10 = report.refined.get(&10).context("no 10-step refinement")?;
    let m50 = report.refined.get(&50).context("no 50-step refinement")?;
    let summary = DemoSummary {
        queries: scene.names.len(),
        original: report.original,
        filter,
        hierarchical: hier_row,
        escalate: esc_row,
        uniform_10: metrics_json(m10, Some(10.0)),
        // Steps the run spent: 50 a query, or fewer where it stopped once still.
        uniform_50: metrics_json(m50, uni_json["avg_steps"].as_f64().or(Some(50.0))),
        auroc: a,
        uncertainty,
        uncertainty_retrieved,
        gamma,
        near_far: serde_json::json!({"near": nf(&near), "far": nf(&far)}),
        timing: serde_json::json!({"uniform": uni_json, "hierarchical": hier_json, "escalate": esc_json}),
        plan: plan.clone(),
    };
    let text = serde_json::to_string_pretty(&summary)?;
    write_json("summary.json", text)?;
    Ok(Evaluation {
        summary,
        sweep: sweep_points,
        curves: c,
        coverage,
    })
}

fn print_summary(s: &DemoSummary) {
    let get = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    eprintln!(
        "\n{:<28} {:>7} {:>9} {:>9} {:>20} {:>7}",
        "method", "queries", "median m", "median °", "(0.25m,2°)/(0.5m,5°)", "steps"
    );
    let row = |name: &str, v: &serde_json::Value| {
        eprintln!(
            "{:<28} {:>7} {:>9.3} {:>9.2} {:>9.1}/{:<10.1} {:>7}",
            name,
            v["count"].as_u64().unwrap_or(0),
            get(v, "median_t_m"),
            get(v, "median_r_deg"),
            100.0 * get(v, "acc_high"),
            100.0 * get(v, "acc_medium"),
            v["avg_steps"]
                .as_f64()
                .map(|x| format!("{x:.1}"))
                .unwrap_or_else(|| "–".into())
        )
    };
    row(
        "APR (built-in PoseNet)",
        &serde_json::to_value(s.original).unwrap_or_default(),
    );
    row(
        &format!(
            "filter S ≥ γ (kept {:.0}%)",
            100.0 * get(&s.filter, "retained")
        ),
        &s.filter,
    );
    row("refined, 10 steps", &s.uniform_10);
    row("refined, 50 steps", &s.uniform_50);
    row("hierarchical (paper's rule)", &s.hierarchical);
    row("escalating (HR-APR + refiner)", &s.escalate);
    for r in &s.gamma.rows {
        let (kept, med) = r
            .filter
            .as_ref()
            .map(|f| {
                (
                    f.retained,
                    f.metrics.map(|m| m.median_t_m).unwrap_or(f64::NAN),
                )
            })
            .unwrap_or((f64::NAN, f64::NAN));
        let (hm, hs) = r
            .hierarchical
            .as_ref()
            .map(|h| (h.metrics.median_t_m, h.avg_steps))
            .unwrap_or((f64::NAN, f64::NAN));
        eprintln!(
            "γ {:<9} {:.4}: filter keeps {:>5.1} % at {:.3} m; hierarchical (offline) {:.3} m at {:.1} steps",
            r.label,
            r.gamma,
            100.0 * kept,
            med,
            hm,
            hs
        );
    }
    if let Some(a) = s.auroc {
        eprintln!("AUROC of S for predictions worse than (0.25 m, 5°): {a:.3}");
    }
    if let Some(u) = &s.uncertainty {
        eprintln!("{}", crate::cmd::eval::detection_line(u));
    }
    if let Some(u) = &s.uncertainty_retrieved {
        eprintln!(
            "only queries with S > 0: {}",
            crate::cmd::eval::detection_line(u)
        );
    }
}
