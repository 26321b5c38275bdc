//! The demo's evaluation: every number of its tables, computed from the stages' files and
//! written to `summary.json`.

use super::geometric::errors_of;
use super::geometric::{GeometricConfidence, GeometricRow, GeometricRuns};
use super::sequences::{sequence_rows, SequenceRow, SequenceRuns};
use super::{DemoPaths, DemoPlan};
use crate::eval;
use crate::learn::AprKind;
use crate::refine::RefineRecord;
use crate::refine_dir::{LiveRun, RefineDir};
use anyhow::{Context, Result};
use hrapr_eval::auroc::auroc;
use hrapr_eval::gamma::{choose_gamma, GammaChoice, GammaRule};
use hrapr_eval::iterations::{curves, GroupCurve};
use hrapr_eval::metrics::Metrics;
use hrapr_eval::scene::AlignedScene;
use hrapr_eval::scene::FilterReport;
use hrapr_eval::scene::{errors, Hierarchical};
use hrapr_eval::sweep::{gamma_grid, sweep, SweepPoint};
use hrapr_eval::uncertainty::{risk_coverage, CoveragePoint, Detection};
use hrapr_geometry::PoseError;
use hrapr_io::pose_file::{read_pose_file, write_pose_file, PoseList};
use std::path::PathBuf;

/// Every number of the demo's tables.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DemoSummary {
    /// The scene (`room`, `street`, or an indoor scene's name).
    pub scene: String,
    /// The APR whose poses are scored and refined.
    pub apr: AprKind,
    /// Queries evaluated (those refined).
    pub queries: usize,
    /// The APR alone.
    pub original: Metrics,
    /// With `--apr dfnet`: the built-in PoseNet's own poses on the same queries.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub posenet: Option<Metrics>,
    /// The filter: retained share and metrics of the kept queries.
    pub filter: Option<FilterReport>,
    /// Hierarchical refinement, the paper's rule (live run).
    pub hierarchical: MethodRow,
    /// The escalating schedule (live run): every query gets the short budget, and goes on to
    /// the long one unless it is reliable and converged, or stalled.
    pub escalate: MethodRow,
    /// 10 steps everywhere.
    pub uniform_10: MethodRow,
    /// Up to 50 steps everywhere (fewer where a query stopped once still).
    pub uniform_50: MethodRow,
    /// The retrieval fallback (the plan's `fallback`): its starts and refinement from them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fallback: Option<FallbackRows>,
    /// The geometric step alone, one shot from the APR's poses (matching + PnP against the map).
    pub geometric: GeometricRow,
    /// The escalating schedule, then the geometric step.
    pub escalate_geometric: GeometricRow,
    /// The hierarchy by S with the geometric step: reliable queries (S ≥ γ) go straight to
    /// it, the others get the escalating schedule's field steps first.
    pub hierarchical_geometric: GeometricRow,
    /// The geometric step's inliers as the final pose's confidence.
    pub geometric_confidence: GeometricConfidence,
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
    pub near_far: NearFar,
    /// The refined queries' rows per test sequence (none for a single sequence).
    pub sequences: Vec<SequenceRow>,
    /// Wall time and steps of the three refinement runs.
    pub timing: Timing,
    /// The plan.
    pub plan: DemoPlan,
    /// What the dataset's translations measure: `m`, or `units` for a reconstruction without
    /// a scale (then every `_m` figure is in its units).
    pub units: UnitsReport,
    /// What the run decided for itself because the data fell short (also logged as it ran).
    pub warnings: Vec<String>,
}

/// The units of a demo's translations.
#[derive(Debug, Clone, serde::Serialize)]
pub struct UnitsReport {
    /// `m` or `units`.
    pub translation: &'static str,
    /// The scale applied on reading (`--metres-per-unit`, `--scale-from`).
    pub metres_per_unit: Option<f64>,
}

impl UnitsReport {
    /// A dataset's units.
    pub fn of(ds: &hrapr_io::dataset::Dataset) -> Self {
        Self {
            translation: ds.units.label(),
            metres_per_unit: ds.metres_per_unit,
        }
    }
}

/// The retrieval fallback's rows: queries with S < γ start from the pose of the training image
/// most similar to them (`fallback.txt`, by `hrapr score --fallback`), the others from the
/// APR's pose.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct FallbackRows {
    /// Queries that start from a retrieved pose.
    pub retrieved: usize,
    /// The starts themselves.
    pub starts: Metrics,
    /// Up to 50 steps from them (`refine_fallback/`).
    pub uniform_50: MethodRow,
    /// The paper's hierarchical rule from them: hs steps from the APR's pose where S ≥ γ, ls
    /// from the retrieved pose elsewhere.
    pub hierarchical: MethodRow,
    /// The escalating schedule from them.
    pub escalate: MethodRow,
}

/// Which method a row of the results table is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RowKind {
    /// The built-in PoseNet on the same queries, when another APR is the demo's.
    PoseNet,
    /// The APR alone.
    Apr,
    /// The filter S ≥ γ.
    Filter,
    /// 10 steps everywhere.
    Uniform10,
    /// Up to 50 steps everywhere.
    Uniform50,
    /// The paper's hierarchical rule.
    Hierarchical,
    /// The escalating schedule.
    Escalate,
    /// The retrieval fallback's starts.
    Fallback,
    /// Up to 50 steps from the fallback's starts.
    FallbackUniform50,
    /// The hierarchical rule from the fallback's starts.
    FallbackHierarchical,
    /// The escalating schedule from the fallback's starts.
    FallbackEscalate,
    /// The geometric step alone from the APR's poses.
    Geometric,
    /// The escalating schedule, then the geometric step.
    EscalateGeometric,
    /// Reliable: the geometric step alone; the others: the escalating schedule, then it.
    HierarchicalGeometric,
}

/// One row of the demo's results table: what the terminal and the report both render.
#[derive(Debug, Clone, Copy)]
pub struct SummaryRow {
    /// The method.
    pub kind: RowKind,
    /// Its short name.
    pub label: &'static str,
    /// Its metrics (`None`: the filter kept nothing).
    pub metrics: Option<Metrics>,
    /// Refinement steps per query.
    pub avg_steps: Option<f64>,
}

impl DemoSummary {
    /// The results table, in order.
    pub fn rows(&self) -> Vec<SummaryRow> {
        let row = |kind, label, m: &MethodRow| SummaryRow {
            kind,
            label,
            metrics: Some(m.metrics),
            avg_steps: Some(m.avg_steps),
        };
        let posenet = self.posenet.map(|m| SummaryRow {
            kind: RowKind::PoseNet,
            label: "built-in PoseNet (E)",
            metrics: Some(m),
            avg_steps: None,
        });
        posenet
            .into_iter()
            .chain([
                SummaryRow {
                    kind: RowKind::Apr,
                    label: match self.apr {
                        AprKind::Posenet => "APR (built-in PoseNet)",
                        AprKind::Mstransformer => "APR (MS-Transformer)",
                        AprKind::Dfnet => "APR (DFNet)",
                    },
                    metrics: Some(self.original),
                    avg_steps: None,
                },
                SummaryRow {
                    kind: RowKind::Filter,
                    label: "filter S ≥ γ",
                    metrics: self.filter.as_ref().and_then(|f| f.metrics),
                    avg_steps: None,
                },
                row(RowKind::Uniform10, "refined, 10 steps", &self.uniform_10),
                row(RowKind::Uniform50, "refined, ≤ 50 steps", &self.uniform_50),
                row(
                    RowKind::Hierarchical,
                    "hierarchical (paper's rule)",
                    &self.hierarchical,
                ),
                row(
                    RowKind::Escalate,
                    "escalating (HR-APR + refiner)",
                    &self.escalate,
                ),
                geo_row(
                    RowKind::Geometric,
                    "geometric (matching + PnP)",
                    &self.geometric,
                ),
                geo_row(
                    RowKind::EscalateGeometric,
                    "escalating, then geometric",
                    &self.escalate_geometric,
                ),
                geo_row(
                    RowKind::HierarchicalGeometric,
                    "hierarchical + geometric",
                    &self.hierarchical_geometric,
                ),
            ])
            .chain(self.fallback.iter().flat_map(|f| {
                [
                    SummaryRow {
                        kind: RowKind::Fallback,
                        label: "retrieval fallback (S < γ)",
                        metrics: Some(f.starts),
                        avg_steps: None,
                    },
                    row(
                        RowKind::FallbackUniform50,
                        "fallback, ≤ 50 steps",
                        &f.uniform_50,
                    ),
                    row(
                        RowKind::FallbackHierarchical,
                        "fallback, hierarchical",
                        &f.hierarchical,
                    ),
                    row(
                        RowKind::FallbackEscalate,
                        "fallback, escalating",
                        &f.escalate,
                    ),
                ]
            }))
            .collect()
    }
}

fn geo_row(kind: RowKind, label: &'static str, g: &GeometricRow) -> SummaryRow {
    SummaryRow {
        kind,
        label,
        metrics: Some(g.metrics),
        avg_steps: Some(g.avg_steps),
    }
}

/// A refinement method's metrics and the steps it spent per query.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct MethodRow {
    /// Its metrics.
    #[serde(flatten)]
    pub metrics: Metrics,
    /// Steps per query.
    pub avg_steps: f64,
}

impl GeometricRow {
    /// Its metrics and field steps, as the other refinement rows have them.
    pub fn method(&self) -> MethodRow {
        MethodRow {
            metrics: self.metrics,
            avg_steps: self.avg_steps,
        }
    }
}

/// The APR's median errors over a group of test frames.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct GroupMedians {
    /// Frames.
    pub count: usize,
    /// Median translation error (m).
    pub median_t_m: f64,
    /// Median rotation error (°).
    pub median_r_deg: f64,
}

/// Test frames near the training views and far from them, as the generator labelled them.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct NearFar {
    /// Near (`None` when there is none).
    pub near: Option<GroupMedians>,
    /// Far.
    pub far: Option<GroupMedians>,
}

/// The records of the three refinement runs.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Timing {
    /// Up to 50 steps everywhere.
    pub uniform: RefineRecord,
    /// The paper's rule.
    pub hierarchical: RefineRecord,
    /// The escalating schedule.
    pub escalate: RefineRecord,
}

/// γ chosen without test labels, in hindsight, and by the plan, with what each gives on the
/// refined queries: the filter, and the paper's hierarchical rule applied to the uniform run's
/// poses after 10 and 50 steps (offline).
#[derive(Debug, Clone, serde::Serialize)]
pub struct GammaComparison {
    /// The rule of `auto` and `hindsight`.
    pub rule: String,
    /// Chosen on the calibration model's held-out training sequence; `None` (and a warning)
    /// when there were too few held-out images or no γ separated them.
    pub auto: Option<GammaChoice>,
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
pub(crate) struct Evaluation {
    pub(crate) summary: DemoSummary,
    pub(crate) sweep: Vec<SweepPoint>,
    pub(crate) curves: Vec<GroupCurve>,
    pub(crate) coverage: Vec<CoveragePoint>,
}

pub(crate) fn evaluate(
    d: &DemoPaths,
    (dataset, scene_name): (&std::path::Path, &str),
    apr: AprKind,
    plan: &DemoPlan,
    steps: &[usize],
    (gamma_auto, warnings, units): (Option<GammaChoice>, Vec<String>, UnitsReport),
) -> Result<Evaluation> {
    let rdir = d.refine();
    let args = refined_eval_files(d, steps)?;
    let scene = eval::load(&args)?;
    let schedule = Hierarchical {
        gamma: plan.gamma,
        hs_steps: plan.hs_steps as u32,
        ls_steps: plan.ls_steps as u32,
    };
    let report = scene.evaluate(Some(schedule))?;
    let (hier_row, hier_json) = live_row(&scene, &rdir, LiveRun::Hierarchical)?;
    let (esc_row, esc_json) = live_row(&scene, &rdir, LiveRun::Escalate)?;
    let fallback = if plan.fallback {
        Some(fallback_rows(d, plan, &scene)?)
    } else {
        None
    };
    let uni_json = RefineRecord::read(&rdir.uniform_record())?;
    // The score's quality (AUROC, γ sweep, near/far) over every test query, refined or not.
    let all = eval::load(&eval::EvalFiles {
        gt: d.test_gt(),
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
    let all_errors = errors(&all.predictions, &all.gt);
    // Curves and sweep for the report.
    let sweep_points = sweep(&all, &gamma_grid(100));
    let c = curves(&scene, plan.gamma);
    let coverage = risk_coverage(&scores, &all_errors);
    write_json(&d.sweep(), &sweep_points)?;
    write_json(&d.risk_coverage(), &coverage)?;
    write_json(&d.iterations(), &c)?;
    let hindsight = choose_gamma(&scores, &all_errors);
    let geo = GeometricRuns::read(d, &scene)?;
    let every: Vec<usize> = (0..scene.names.len()).collect();
    let geo_rows = geo.rows(&scene, &every)?;
    let m10 = report.refined.get(&10).context("no 10-step refinement")?;
    let m50 = report.refined.get(&50).context("no 50-step refinement")?;
    let summary = DemoSummary {
        scene: scene_name.to_string(),
        apr,
        queries: scene.names.len(),
        original: report.original,
        posenet: match apr {
            AprKind::Dfnet => Some(posenet_metrics(d)?),
            _ => None,
        },
        filter: report.filter.clone(),
        hierarchical: hier_row,
        escalate: esc_row,
        uniform_10: MethodRow {
            metrics: *m10,
            avg_steps: 10.0,
        },
        // Steps the run spent: 50 a query, or fewer where it stopped once still.
        uniform_50: MethodRow {
            metrics: *m50,
            avg_steps: uni_json.avg_steps,
        },
        fallback,
        geometric: geo_rows.alone,
        escalate_geometric: geo_rows.escalate,
        hierarchical_geometric: geo_rows.hierarchical,
        geometric_confidence: geo.confidence(&scene)?,
        auroc: auroc(&scores, &bad),
        uncertainty: Detection::of(&scores, &all_errors),
        uncertainty_retrieved: Detection::of_retrieved(&scores, &all_errors),
        gamma: gamma_comparison(&scene, schedule, hindsight, gamma_auto, plan)?,
        near_far: near_far(dataset, &all)?,
        sequences: sequences(d, plan, &scene, &geo)?,
        timing: Timing {
            uniform: uni_json,
            hierarchical: hier_json,
            escalate: esc_json,
        },
        plan: plan.clone(),
        units,
        warnings,
    };
    write_json(&d.summary(), &summary)?;
    Ok(Evaluation {
        summary,
        sweep: sweep_points,
        curves: c,
        coverage,
    })
}

/// Writes `value` as pretty JSON, atomically.
fn write_json(path: &std::path::Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    hrapr_io::atomic::write_bytes_atomically(path, text)?;
    Ok(())
}

/// The evaluation of the refined queries (all, unless the plan limits them): their ground
/// truth written as `eval_gt.txt`, with the uniform runs' poses after each of `steps`.
fn refined_eval_files(d: &DemoPaths, steps: &[usize]) -> Result<eval::EvalFiles> {
    let rdir = d.refine();
    let refined: Vec<(u32, PathBuf)> = steps.iter().map(|&n| (n as u32, rdir.uniform(n))).collect();
    let live = read_pose_file(&rdir.live(LiveRun::Hierarchical))?;
    let gt_all = read_pose_file(&d.test_gt())?;
    let gt_sub = PoseList::from_entries(
        gt_all
            .iter()
            .filter(|e| live.get(&e.name).is_some())
            .cloned(),
    )
    .map_err(|n| anyhow::anyhow!("duplicate `{n}`"))?;
    let gt_path = d.eval_gt();
    write_pose_file(&gt_path, &gt_sub)?;
    Ok(eval::EvalFiles {
        gt: gt_path,
        predictions: d.predictions(),
        similarity: Some(d.similarity()),
        refined,
    })
}

/// A pose file's metrics on the queries `scene` evaluates.
fn metrics_of(scene: &AlignedScene, path: &std::path::Path) -> Result<Metrics> {
    Metrics::from_errors(&errors_of(scene, path)?).context("no query to evaluate")
}

/// The rows per test sequence of the uniform, escalating and fallback runs.
fn sequences(
    d: &DemoPaths,
    plan: &DemoPlan,
    scene: &AlignedScene,
    geo: &GeometricRuns,
) -> Result<Vec<SequenceRow>> {
    let (rdir, fdir) = (d.refine(), d.refine_fallback());
    let (uniform, escalate) = (rdir.uniform(50), rdir.live(LiveRun::Escalate));
    let fallback = (d.fallback_starts(), fdir.uniform(50));
    sequence_rows(
        scene,
        &SequenceRuns {
            uniform_50: &uniform,
            escalate: &escalate,
            fallback: plan.fallback.then_some((&fallback.0, &fallback.1)),
            geometric: Some(geo),
        },
    )
}

/// A run's poses and record, as a row with the steps it spent.
fn run_row(
    scene: &AlignedScene,
    poses: PathBuf,
    record: PathBuf,
) -> Result<(MethodRow, RefineRecord)> {
    let metrics = metrics_of(scene, &poses)?;
    let record = RefineRecord::read(&record)?;
    let row = MethodRow {
        metrics,
        avg_steps: record.avg_steps,
    };
    Ok((row, record))
}

/// A live run's row and record.
fn live_row(
    scene: &AlignedScene,
    dir: &RefineDir,
    run: LiveRun,
) -> Result<(MethodRow, RefineRecord)> {
    run_row(scene, dir.live(run), dir.live_record(run))
}

/// The retrieval fallback's rows: its starts, and the runs refined from them.
fn fallback_rows(d: &DemoPaths, plan: &DemoPlan, scene: &AlignedScene) -> Result<FallbackRows> {
    let fdir = d.refine_fallback();
    // `hrapr score --fallback` moved exactly the queries the rule calls unreliable.
    let retrieved = scene
        .scores
        .as_ref()
        .context("the fallback needs similarity scores")?
        .iter()
        .filter(|&&s| !hrapr_uncertainty::schedule::reliable(s, plan.gamma))
        .count();
    Ok(FallbackRows {
        retrieved,
        starts: metrics_of(scene, &d.fallback_starts())?,
        uniform_50: run_row(scene, fdir.uniform(50), fdir.uniform_record())?.0,
        hierarchical: live_row(scene, &fdir, LiveRun::Hierarchical)?.0,
        escalate: live_row(scene, &fdir, LiveRun::Escalate)?.0,
    })
}

/// The APR's medians near and far from the training views, as the generator labelled them.
/// A user's dataset has no such labels: its near/far rows stay empty.
fn near_far(dataset: &std::path::Path, all: &AlignedScene) -> Result<NearFar> {
    let labels = if dataset.join(hrapr_io::dataset::SCENE_FILE).is_file() {
        hrapr_synth::generate::read_test_labels(dataset)?
    } else {
        Default::default()
    };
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
    let medians = |v: &[PoseError]| {
        Metrics::from_errors(v).map(|m| GroupMedians {
            count: m.count,
            median_t_m: m.median_t_m,
            median_r_deg: m.median_r_deg,
        })
    };
    Ok(NearFar {
        near: medians(&near),
        far: medians(&far),
    })
}

/// The filter and the paper's rule at the γ chosen without labels, in hindsight, and the plan's.
fn gamma_comparison(
    scene: &AlignedScene,
    schedule: Hierarchical,
    hindsight: Option<GammaChoice>,
    gamma_auto: Option<GammaChoice>,
    plan: &DemoPlan,
) -> Result<GammaComparison> {
    let mut rows = Vec::new();
    for (label, g) in [
        ("auto", gamma_auto.as_ref().map(|a| a.gamma)),
        ("hindsight", hindsight.map(|h| h.gamma)),
        ("plan", Some(plan.gamma)),
    ] {
        let Some(g) = g else { continue };
        let r = scene.evaluate(Some(Hierarchical {
            gamma: g,
            ..schedule
        }))?;
        rows.push(GammaRow {
            label: label.into(),
            gamma: g,
            filter: r.filter,
            hierarchical: r.hierarchical,
        });
    }
    Ok(GammaComparison {
        rule: GammaRule::Youden.describe().into(),
        auto: gamma_auto,
        hindsight,
        rows,
    })
}

/// E's own poses (`posenet.txt`) on the queries the scene's summary evaluates (`eval_gt.txt`).
pub(crate) fn posenet_metrics(sd: &DemoPaths) -> Result<Metrics> {
    let poses = read_pose_file(&sd.posenet_predictions())?;
    let gt = read_pose_file(&sd.eval_gt())?;
    let errors = gt
        .iter()
        .map(|g| {
            poses
                .get(&g.name)
                .map(|p| PoseError::between(p, &g.pose))
                .with_context(|| {
                    format!(
                        "{} has no pose for `{}`",
                        sd.posenet_predictions().display(),
                        g.name
                    )
                })
        })
        .collect::<Result<Vec<_>>>()?;
    Metrics::from_errors(&errors).context("no query evaluated")
}
