//! The feature field (`hrapr field train`) and test-time pose refinement against it
//! (`hrapr refine`): uniform, or with HR-APR's schedule, live; with a map, the geometric step.

use crate::learn::{DatasetSplit, Weights};
use crate::refine_dir::{LiveRun, RefineDir};
use crate::util::{given, progress, Record};
use anyhow::{bail, Context, Result};
use hrapr_io::dataset::{load_rgb, DatasetOptions};
use hrapr_io::pose_file::{read_pose_file, write_pose_file, PoseList};
use hrapr_io::similarity::read_similarity_file;
use hrapr_learn::efficientnet::{EfficientNet, EfficientNetKind};
use hrapr_learn::model::TrainedModel;
use hrapr_learn::weights::load_backbone;
pub use hrapr_localize::GeometricSettings;
use hrapr_localize::{GeometricOutcome, GeometricRefiner};
use hrapr_refine::dense::DenseExtractor;
use hrapr_refine::field_dir::{save_field, train_fingerprint, FieldDir, FieldMeta, LoadedField};
use hrapr_refine::fit::fit_field;
pub use hrapr_refine::fit::FieldTrainConfig;
pub use hrapr_refine::refine::{PoseModeConfig, PoseOptimizer};
use hrapr_refine::refine::{Query, Refiner};
pub use hrapr_refine::schedule::{Hierarchical, RefineSchedule};
use hrapr_refine::RefineError;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `--grid`'s default: as many cells as the field training's default grid (30 × 40) at the
/// images' aspect ratio.
pub fn default_grid(width: u32, height: u32) -> (usize, usize) {
    let d = FieldTrainConfig::default();
    grid_at_aspect(d.height * d.width, width, height)
}

/// A render grid of about `cells` cells at a `width × height` image's aspect ratio.
pub(crate) fn grid_at_aspect(cells: usize, width: u32, height: u32) -> (usize, usize) {
    let cells = cells as f64;
    let rows = (cells * height as f64 / width as f64)
        .sqrt()
        .round()
        .max(2.0);
    let cols = (cells / rows).round().max(2.0);
    (rows as usize, cols as usize)
}

/// The files a field training reads and the folder it writes.
#[derive(Debug, Clone)]
pub struct FieldFiles {
    /// Dataset folder.
    pub dataset: PathBuf,
    /// How to read it.
    pub read: DatasetOptions,
    /// A trained model folder whose backbone gives G (else `weights`).
    pub model: Option<PathBuf>,
    /// G's backbone weights without `model`: `pretrained` (Lite0) or a file.
    pub weights: Weights,
    /// Output field folder.
    pub out: PathBuf,
}

/// Trains a feature field as `cfg` says on `files.dataset` into `files.out` (a [`FieldDir`]);
/// a finished field of the same inputs and settings is reused unless `overwrite`.
pub fn train_field(cfg: &FieldTrainConfig, files: &FieldFiles, overwrite: bool) -> Result<()> {
    cfg.validate()?;
    let dir = FieldDir(files.out.clone());
    let record = Record::inside(
        &files.out,
        "field train",
        &serde_json::json!({"train": cfg, "weights": files.weights, "dataset": files.read}),
        &given(&[
            ("the dataset", Some(&files.dataset)),
            ("the model", files.model.as_deref()),
        ]),
    )?;
    if record.reuse(&[&dir.meta(), &dir.grids(), &dir.backbone()], overwrite) {
        return Ok(());
    }
    let raw = crate::dataset::open_checked(&files.dataset, &files.read)?;
    let ds = crate::dataset::prepare(raw)?;
    let device = burn::tensor::Device::flex();
    let (backbone, kind) = g_backbone(files, &device)?;
    let mut g = DenseExtractor::new(backbone, &device);
    let pb = progress(0, "field");
    let fitted = fit_field(&ds, &mut g, cfg, &device, &pb)?;
    pb.finish_and_clear();
    let tail = &fitted.history[fitted.history.len().saturating_sub(50)..];
    let mean = |f: fn(&hrapr_refine::fit::FitRecord) -> f64| {
        tail.iter().map(f).sum::<f64>() / tail.len().max(1) as f64
    };
    let meta = FieldMeta {
        format: FieldMeta::FORMAT,
        dataset: files.dataset.display().to_string(),
        train_fingerprint: train_fingerprint(&ds),
        intrinsics: ds.intrinsics,
        field: fitted.field_config.clone(),
        render: fitted.render,
        pca: fitted.pca.clone(),
        backbone: kind,
        train: cfg.clone(),
        train_secs: fitted.target_secs + fitted.train_secs,
        final_psnr: mean(|r| r.psnr),
        final_feature_l1: mean(|r| r.feature_l1),
        extent: fitted.extent.clone(),
        units: ds.units,
    };
    if let Some(e) = &fitted.extent {
        tracing::info!(
            "field box from {} ({} points): {:.2?} – {:.2?} {}, rays {:.2}–{:.2}; {}",
            serde_json::to_value(e.source)?.as_str().unwrap_or_default(),
            e.points,
            e.min,
            e.max,
            ds.units.label(),
            e.near,
            e.far,
            match (
                fitted.field_config.background,
                fitted.field_config.isotropic
            ) {
                (true, true) => "unbounded: a direction-only background, near-cubic voxels",
                (true, false) => "unbounded: a direction-only background",
                _ => "bounded",
            }
        );
    }
    save_field(
        &files.out,
        &meta,
        &fitted.field,
        &g.into_backbone(),
        &fitted.history,
    )?;
    let fig = hrapr_refine::fit::CurvesFigure {
        history: fitted.history.clone(),
    };
    hrapr_io::figure::save(&fig, &dir.curves())?;
    tracing::info!(
        "field trained in {:.0} s (targets {:.0} s, {} steps {:.0} s): PSNR {:.1} dB, feature L1 {:.3}; wrote {}",
        meta.train_secs,
        fitted.target_secs,
        meta.train.steps,
        fitted.train_secs,
        meta.final_psnr,
        meta.final_feature_l1,
        files.out.display()
    );
    record.done()
}

/// G's backbone: the model's, or Lite0 with `weights`.
fn g_backbone(
    files: &FieldFiles,
    device: &burn::tensor::Device,
) -> Result<(EfficientNet, EfficientNetKind)> {
    Ok(match &files.model {
        Some(m) => {
            let model = TrainedModel::load(m, device)?;
            let kind = model.config.backbone;
            (model.into_backbone(), kind)
        }
        None => {
            let kind = EfficientNetKind::Lite0;
            let mut net = EfficientNet::new(kind, device);
            if let Some(w) = files.weights.resolve(kind)? {
                load_backbone(&mut net, &w, kind.name())?;
            }
            (net, kind)
        }
    })
}

/// What a refinement run does, apart from the files it reads: the pose mode, the schedule
/// (uniform, or a live one that reads scores), the kept step counts of a uniform run, whether
/// a refined pose must lower the loss, and which queries. The record keeps these.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RefineSettings {
    /// The pose mode (rates, optimiser, blur, early stop).
    pub pose_mode: PoseModeConfig,
    /// The schedule: `Uniform` runs to its steps; the others read the similarity file.
    pub schedule: RefineSchedule,
    /// Keep the initial pose when the loss got worse.
    pub verify: bool,
    /// Which split the predictions are for.
    pub split: DatasetSplit,
    /// Uniform run: the step counts whose poses are written (the run goes to the largest).
    pub steps: Vec<usize>,
    /// Refine every K-th query only.
    pub every: usize,
    /// Refine only the first N queries.
    pub limit: Option<usize>,
    /// With a map: the geometric step that ends each query (matching + PnP).
    pub geometric: GeometricSettings,
    /// With a map and a live schedule: reliable queries (S ≥ γ) take no field steps, only the
    /// geometric step (the hierarchy by S that measured best: the field's steps pay before
    /// matching only where the APR's pose is off).
    pub geometric_when_reliable: bool,
}

impl Default for RefineSettings {
    /// NeFeS's indoor pose mode, a uniform run of 50 steps keeping 10, 30 and 50.
    fn default() -> Self {
        Self::new(
            PoseModeConfig::indoor(),
            RefineSchedule::Uniform { steps: 50 },
        )
    }
}

impl RefineSettings {
    /// The step counts a uniform run keeps by default.
    pub const STEPS: [usize; 3] = [10, 30, 50];

    /// A run of `schedule` on every test query with `pose_mode`, keeping the default step
    /// counts, without verification (as NeFeS, and as `hrapr refine` without `--verify`).
    pub fn new(pose_mode: PoseModeConfig, schedule: RefineSchedule) -> Self {
        RefineSettings {
            pose_mode,
            schedule,
            verify: false,
            split: DatasetSplit::Test,
            steps: Self::STEPS.to_vec(),
            every: 1,
            limit: None,
            geometric: GeometricSettings::default(),
            geometric_when_reliable: false,
        }
    }

    /// The live run `schedule` is (none for a uniform one).
    pub fn live(&self) -> Option<LiveRun> {
        match self.schedule {
            RefineSchedule::Uniform { .. } => None,
            RefineSchedule::Hierarchical(_) => Some(LiveRun::Hierarchical),
            RefineSchedule::Escalate { .. } => Some(LiveRun::Escalate),
            RefineSchedule::Continuous { .. } => Some(LiveRun::Continuous),
        }
    }

    /// Checks what no type rules out, apart from the files: the pose mode, the schedule's
    /// ranges, a positive query stride.
    pub fn validate(&self) -> Result<()> {
        self.pose_mode.validate()?;
        check_schedule(&self.schedule)?;
        if self.every == 0 {
            bail!("a run refines every K-th query for some K ≥ 1, got 0");
        }
        Ok(())
    }

    /// [`Self::validate`], then the settings against the files.
    fn check(&self, files: &RefineFiles) -> Result<()> {
        self.validate()?;
        let geometric_only = files.map.is_some() && self.steps == [0];
        if self.steps.is_empty()
            || self.steps.contains(&0) && self.live().is_none() && !geometric_only
        {
            bail!("a run keeps positive step counts (or 0 alone with a map: the geometric step alone)");
        }
        if files.map.is_some() {
            self.geometric.validate()?;
        } else if files.retrieval.is_some() || self.geometric_when_reliable {
            bail!("retrieval and the geometric step for reliable queries need the map");
        }
        if self.geometric_when_reliable && self.live().is_none() {
            bail!("the geometric step alone for reliable queries needs a live schedule (the scores say which are reliable)");
        }
        if files.field.is_none() && self.schedule.max_steps() > 0 {
            bail!("refining with the field needs a field folder (only the geometric step alone, a map with 0 steps, runs without one)");
        }
        match (&self.schedule, &files.similarity) {
            (RefineSchedule::Uniform { steps }, None) => {
                if Some(steps) != self.steps.iter().max() {
                    bail!("a uniform run goes to its largest kept step count");
                }
            }
            (RefineSchedule::Uniform { .. }, Some(_)) => {
                bail!("a uniform run reads no similarity file")
            }
            (_, None) => bail!("a live schedule needs the similarity file"),
            (_, Some(_)) => {}
        }
        Ok(())
    }
}

/// The schedule's numbers within their ranges.
pub fn check_schedule(schedule: &RefineSchedule) -> Result<()> {
    match *schedule {
        RefineSchedule::Escalate {
            rule,
            max_loss,
            window,
            min_progress,
        } => {
            if !(max_loss.is_finite() && max_loss >= 0.0) {
                bail!("the escalating schedule's converged loss must be a finite number ≥ 0, got {max_loss}");
            }
            if !(min_progress.is_finite() && min_progress >= 0.0) {
                bail!("the escalating schedule's least progress must be a finite number ≥ 0, got {min_progress}");
            }
            if window > rule.hs_steps as usize {
                bail!(
                    "the escalating schedule measures progress over {window} steps, more than the {} steps of reliable queries",
                    rule.hs_steps
                );
            }
        }
        RefineSchedule::Continuous { s_low, s_high, .. }
            if s_low.is_nan() || s_high.is_nan() || s_low >= s_high =>
        {
            bail!("the continuous schedule needs S_LOW < S_HIGH, got {s_low} and {s_high}");
        }
        _ => {}
    }
    Ok(())
}

/// The files a refinement run reads and the folder it writes.
#[derive(Debug, Clone)]
pub struct RefineFiles {
    /// Trained field folder (none for the geometric step alone).
    pub field: Option<PathBuf>,
    /// Dataset folder (the one the field was trained on).
    pub dataset: PathBuf,
    /// How to read the dataset.
    pub read: DatasetOptions,
    /// APR predictions (HR-APR pose format).
    pub predictions: PathBuf,
    /// Similarity scores, for a live schedule.
    pub similarity: Option<PathBuf>,
    /// A map (`hrapr map build`): each query ends with the geometric step.
    pub map: Option<PathBuf>,
    /// With a map: the training images retrieved by appearance for each query.
    pub retrieval: Option<RetrievalFiles>,
    /// Output folder.
    pub out_dir: PathBuf,
}

/// What the geometric step's global retrieval reads.
#[derive(Debug, Clone)]
pub struct RetrievalFiles {
    /// The feature database of the training images.
    pub db: PathBuf,
    /// The queries' embeddings, row i for the split's i-th image.
    pub embeddings: PathBuf,
}

/// What a refinement run's outputs depend on besides its input files.
fn record_settings(s: &RefineSettings, files: &RefineFiles) -> serde_json::Value {
    let mut v = serde_json::json!({
        "pose_mode": s.pose_mode,
        "schedule": s.schedule,
        "verify": s.verify,
        "split": s.split,
        "steps": s.steps,
        "every": s.every,
        "limit": s.limit,
        "dataset": files.read,
    });
    // Only runs with a map carry the geometric step's settings: records of runs without one
    // stay as they were.
    if files.map.is_some() {
        v["geometric"] = serde_json::json!(s.geometric);
    }
    if s.geometric_when_reliable {
        v["geometric_when_reliable"] = serde_json::json!(true);
    }
    v
}

/// What a refinement run spent, written as `refine.json` (uniform) or `<schedule>.json` (live).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RefineRecord {
    /// The refiner.
    pub refiner: String,
    /// Its pose mode (rates, optimiser, blur, early stop).
    pub pose_mode: PoseModeConfig,
    /// The schedule.
    pub schedule: RefineSchedule,
    /// Queries refined.
    pub queries: usize,
    /// Steps spent in all.
    pub steps_spent: u64,
    /// Steps spent per query.
    pub avg_steps: f64,
    /// Wall time (s).
    pub wall_s: f64,
    /// Wall time per step (s).
    pub s_per_step: f64,
    /// Predictions outside the field's bounds, kept unrefined.
    pub outside_bounds: u64,
    /// Whether a refined pose is kept only when its loss is below the initial one.
    pub verify: bool,
    /// Queries whose initial pose was kept by the verification.
    pub kept_initial: u64,
    /// With a map: what the geometric step did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geometric: Option<GeometricRecord>,
    /// Reliable queries went straight to the geometric step.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub geometric_when_reliable: bool,
}

/// What the geometric step did over a run (over every kept step count of a uniform run).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct GeometricRecord {
    /// Its settings (the defaults in records written before they were kept).
    #[serde(default)]
    pub settings: GeometricSettings,
    /// Geometric steps taken.
    pub solves: usize,
    /// Those whose pose passed the inlier threshold (the others keep their pose, unverified).
    pub accepted: usize,
    /// Median inliers.
    pub median_inliers: f64,
    /// Mean wall time of one query's geometric step: its keypoints, matching, RANSAC (ms).
    pub ms_per_query: f64,
    /// Median of the same (ms).
    pub p50_ms: f64,
}

impl RefineRecord {
    /// Reads a record written by `hrapr refine`.
    pub fn read(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("{}: not a record of `hrapr refine`", path.display()))
    }
}

/// What a run writes: its poses and record (the last), named by its folder.
fn outputs(s: &RefineSettings, dir: &RefineDir) -> Vec<PathBuf> {
    match s.live() {
        Some(run) => vec![dir.live(run), dir.live_record(run)],
        None => s
            .steps
            .iter()
            .map(|&n| dir.uniform(n))
            .chain([dir.uniform_record()])
            .collect(),
    }
}

/// What a refinement run reads: the refiner over the field, the queries, their APR poses and
/// (live) their scores.
struct RefineInputs {
    refiner: Option<hrapr_refine::refine::FieldRefiner>,
    geometric: Option<GeometricRefiner>,
    retrieval: Option<Retrieval>,
    /// The queries, each with its row in the split (and so in the embeddings).
    frames: Vec<(usize, hrapr_io::dataset::DatasetFrame)>,
    preds: PoseList,
    scores: Option<hrapr_io::SimilarityList>,
}

impl RefineInputs {
    fn load(s: &RefineSettings, files: &RefineFiles) -> Result<Self> {
        let ds = crate::dataset::open_dataset(&files.dataset, &files.read)?;
        let refiner = match &files.field {
            Some(path) => {
                let field = LoadedField::load(path, &burn::tensor::Device::flex())?;
                field.check_dataset(&ds)?;
                Some(field.refiner(s.pose_mode))
            }
            None => None,
        };
        let split = ds.frames(s.split);
        let frames = split
            .iter()
            .cloned()
            .enumerate()
            .step_by(s.every.max(1))
            .take(s.limit.unwrap_or(usize::MAX))
            .collect();
        let geometric = match &files.map {
            Some(path) => {
                let map = hrapr_io::map::Map::load(path)?;
                if map.header().intrinsics != ds.intrinsics {
                    bail!(
                        "{}: the map's camera {:?} is not the dataset's {:?}: build it from this dataset",
                        path.display(),
                        map.header().intrinsics,
                        ds.intrinsics
                    );
                }
                Some(
                    GeometricRefiner::new(map, s.geometric)
                        .with_context(|| path.display().to_string())?,
                )
            }
            None => None,
        };
        let retrieval = match (&files.retrieval, &geometric) {
            (Some(r), Some(g)) => Some(Retrieval::load(r, g, split.len())?),
            _ => None,
        };
        Ok(RefineInputs {
            geometric,
            retrieval,
            refiner,
            frames,
            preds: read_pose_file(&files.predictions)?,
            scores: files
                .similarity
                .as_deref()
                .map(read_similarity_file)
                .transpose()?,
        })
    }
}

/// The geometric step's global retrieval: the training images' embeddings, the queries', and
/// each database entry's image in the map.
struct Retrieval {
    db: hrapr_uncertainty::FeatureDb,
    queries: hrapr_io::npy::Matrix,
    in_map: Vec<Option<usize>>,
}

impl Retrieval {
    fn load(r: &RetrievalFiles, g: &GeometricRefiner, split_len: usize) -> Result<Self> {
        let db = hrapr_uncertainty::FeatureDb::load(&r.db)?;
        let queries = hrapr_io::npy::read_npy_matrix(&r.embeddings)?;
        if queries.rows != split_len || queries.cols != db.dim() {
            bail!(
                "{}: {} × {} embeddings, but the split has {split_len} images and {} has dimension {}",
                r.embeddings.display(),
                queries.rows,
                queries.cols,
                r.db.display(),
                db.dim()
            );
        }
        let in_map = g.map().indices_of(db.names());
        Ok(Retrieval {
            db,
            queries,
            in_map,
        })
    }

    /// The map images of the training images most like query `row`.
    fn references(&self, row: usize, k: usize) -> Vec<usize> {
        let q = &self.queries.data[row * self.queries.cols..(row + 1) * self.queries.cols];
        hrapr_uncertainty::fallback::retrieve(&self.db, q, k)
            .into_iter()
            .filter_map(|(i, _)| self.in_map[i])
            .collect()
    }
}

/// One query's outcome: its APR pose, its score, the steps its schedule planned, and the
/// refinement (none where the pose lay outside the field).
struct QueryRun {
    name: String,
    initial: hrapr_geometry::Pose,
    similarity: Option<f64>,
    planned: usize,
    refined: Option<hrapr_refine::refine::Refined>,
    /// With a map: the geometric step after each kept step count, and its wall time (ms).
    geometric: Vec<(usize, GeometricOutcome, f64)>,
}

/// Refines every query of `inputs` as `schedule` says, with a progress bar.
fn refine_queries(
    s: &RefineSettings,
    files: &RefineFiles,
    inputs: &RefineInputs,
) -> Result<Vec<QueryRun>> {
    let schedule = &s.schedule;
    let pb = progress(inputs.frames.len() as u64, "refining");
    let mut runs = Vec::with_capacity(inputs.frames.len());
    for (row, f) in &inputs.frames {
        let initial = *inputs.preds.get(&f.name).with_context(|| {
            format!(
                "{}: no prediction for test image `{}`",
                files.predictions.display(),
                f.name
            )
        })?;
        let similarity = match &inputs.scores {
            Some(list) => Some(
                list.get(&f.name)
                    .with_context(|| format!("no similarity score for `{}`", f.name))?,
            ),
            None => None,
        };
        let direct =
            s.geometric_when_reliable && similarity.is_some_and(|v| reliable_under(schedule, v));
        let planned = match similarity {
            _ if direct => 0,
            Some(v) => schedule.steps(v),
            None => schedule.max_steps(),
        };
        let img = load_rgb(f)?;
        let stop = |p: &[hrapr_geometry::Pose], l: &[f64]| {
            similarity.is_some_and(|s| schedule.stops_early(s, p, l))
        };
        let query = Query {
            image: &img,
            initial,
        };
        let field = inputs.refiner.as_ref().filter(|_| planned > 0);
        let refined = match field.map(|r| r.refine_until(&query, planned, &stop)) {
            None => None,
            Some(Ok(r)) => Some(r),
            Some(Err(e @ RefineError::OutsideBounds { .. })) => {
                // Nothing to render there: keep the APR's pose, and say so.
                tracing::warn!("{}: {e}; kept unrefined", f.name);
                None
            }
            Some(Err(e)) => return Err(e).with_context(|| format!("refining {}", f.name)),
        };
        let geometric = match &inputs.geometric {
            Some(g) => {
                let counts = kept_counts(s, planned);
                let after = |n| {
                    refined
                        .as_ref()
                        .map_or(initial, |r| r.pose_after(n, s.verify))
                };
                let extra = inputs
                    .retrieval
                    .as_ref()
                    .map_or_else(Vec::new, |r| r.references(*row, s.geometric.retrieved));
                geometric_steps(g, &img, &counts, &extra, after)
                    .with_context(|| format!("the geometric step of {}", f.name))?
            }
            None => Vec::new(),
        };
        runs.push(QueryRun {
            name: f.name.clone(),
            initial,
            similarity,
            planned,
            refined,
            geometric,
        });
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(runs)
}

/// Whether a score counts as reliable under a live schedule's γ (its upper score for the
/// continuous one).
fn reliable_under(schedule: &RefineSchedule, s: f64) -> bool {
    match schedule {
        RefineSchedule::Uniform { .. } => false,
        RefineSchedule::Hierarchical(h) | RefineSchedule::Escalate { rule: h, .. } => h.reliable(s),
        RefineSchedule::Continuous { s_high, .. } => s >= *s_high,
    }
}

/// The step counts after which a query's pose is written: a uniform run's kept ones, a live
/// run's planned one.
fn kept_counts(s: &RefineSettings, planned: usize) -> Vec<usize> {
    match s.live() {
        Some(_) => vec![planned],
        None => s.steps.clone(),
    }
}

/// The geometric step from the pose after each of `counts` field steps (the query's keypoints
/// found once; each step's time includes them).
fn geometric_steps(
    g: &GeometricRefiner,
    img: &image::RgbImage,
    counts: &[usize],
    extra: &[usize],
    after: impl Fn(usize) -> hrapr_geometry::Pose,
) -> Result<Vec<(usize, GeometricOutcome, f64)>> {
    let t0 = Instant::now();
    let q = hrapr_localize::features::detect(img, &g.settings().sift)?;
    let detect_ms = t0.elapsed().as_secs_f64() * 1e3;
    counts
        .iter()
        .map(|&n| {
            let t = Instant::now();
            let o = g.refine_features(&q, &after(n), extra)?;
            Ok((n, o, detect_ms + t.elapsed().as_secs_f64() * 1e3))
        })
        .collect()
}

/// What the geometric steps of a run did.
fn geometric_record(s: &RefineSettings, runs: &[QueryRun]) -> Option<GeometricRecord> {
    let all: Vec<&(usize, GeometricOutcome, f64)> =
        runs.iter().flat_map(|r| &r.geometric).collect();
    if all.is_empty() {
        return None;
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        hrapr_geometry::quantile_sorted(&v, 0.5)
    };
    Some(GeometricRecord {
        settings: s.geometric,
        solves: all.len(),
        accepted: all.iter().filter(|g| g.1.accepted).count(),
        median_inliers: median(all.iter().map(|g| g.1.inliers as f64).collect()),
        ms_per_query: all.iter().map(|g| g.2).sum::<f64>() / all.len() as f64,
        p50_ms: median(all.iter().map(|g| g.2).collect()),
    })
}

/// The geometric step's CSV and inliers (as a confidence file) beside the poses file `poses`.
fn write_geometric(
    dir: &RefineDir,
    poses: &Path,
    runs: &[QueryRun],
    steps: impl Fn(&QueryRun) -> usize + Copy,
) -> Result<()> {
    write_text(&dir.geometric(poses), &geometric_csv(runs, steps))?;
    let mut conf = hrapr_io::SimilarityList::new();
    for q in runs {
        let n = steps(q);
        if let Some((_, o, _)) = q.geometric.iter().find(|g| g.0 == n) {
            conf.push(q.name.clone(), o.inliers as f64)
                .map_err(|_| anyhow::anyhow!("duplicate name `{}`", q.name))?;
        }
    }
    hrapr_io::similarity::write_similarity_file(&dir.confidence(poses), &conf)?;
    Ok(())
}

/// The geometric step's CSV after `steps` field steps: a row per query.
fn geometric_csv(runs: &[QueryRun], steps: impl Fn(&QueryRun) -> usize) -> String {
    let mut csv =
        String::from("name,steps,accepted,inliers,correspondences,inlier_ratio,rms_px,ms\n");
    for q in runs {
        let n = steps(q);
        // The field steps the query took before the geometric step (fewer than planned where it
        // stopped early).
        let taken = q.refined.as_ref().map_or(0, |r| r.steps().min(n));
        if let Some((_, o, ms)) = q.geometric.iter().find(|g| g.0 == n) {
            csv.push_str(&format!(
                "{},{taken},{},{},{},{:.6},{:.4},{:.3}\n",
                q.name, o.accepted, o.inliers, o.correspondences, o.inlier_ratio, o.rms_px, ms
            ));
        }
    }
    csv
}

/// The run's record: what it spent.
fn refine_record(s: &RefineSettings, name: String, runs: &[QueryRun], wall: f64) -> RefineRecord {
    let refined = || runs.iter().filter_map(|r| r.refined.as_ref());
    let spent: usize = refined().map(|r| r.steps()).sum();
    let kept = refined()
        .filter(|r| s.verify && r.losses[r.steps()] > r.losses[0])
        .count();
    RefineRecord {
        refiner: name,
        pose_mode: s.pose_mode,
        schedule: s.schedule,
        queries: runs.len(),
        steps_spent: spent as u64,
        avg_steps: spent as f64 / runs.len().max(1) as f64,
        wall_s: wall,
        s_per_step: if spent > 0 { wall / spent as f64 } else { 0.0 },
        // A run of no field steps (the geometric step alone) renders nothing.
        outside_bounds: runs
            .iter()
            .filter(|r| r.refined.is_none() && r.planned > 0)
            .count() as u64,
        verify: s.verify,
        kept_initial: kept as u64,
        geometric: geometric_record(s, runs),
        geometric_when_reliable: s.geometric_when_reliable,
    }
}

/// The losses CSV: a row per refined query (uniform runs add the loss after each kept step
/// count, `loss_N`).
fn losses_csv(s: &RefineSettings, runs: &[QueryRun]) -> String {
    let uniform = s.live().is_none();
    let mut csv = String::from("name,steps,loss_initial,loss_final,similarity");
    if uniform {
        for n in &s.steps {
            csv.push_str(&format!(",loss_{n}"));
        }
    }
    csv.push('\n');
    for q in runs {
        let Some(r) = &q.refined else { continue };
        csv.push_str(&format!(
            "{},{},{:.6},{:.6},{}",
            q.name,
            r.steps(),
            r.losses[0],
            r.losses[r.steps()],
            q.similarity.map_or(String::new(), |v| v.to_string())
        ));
        if uniform {
            for &n in &s.steps {
                csv.push_str(&format!(",{:.6}", r.losses[n.min(r.steps())]));
            }
        }
        csv.push('\n');
    }
    csv
}

/// The poses after `steps(query)` steps (the APR's where a query was not refined).
fn poses_after(
    runs: &[QueryRun],
    verify: bool,
    steps: impl Fn(&QueryRun) -> usize,
) -> Result<PoseList> {
    let mut list = PoseList::new();
    for q in runs {
        let n = steps(q);
        let pose = match q.geometric.iter().find(|g| g.0 == n) {
            Some((_, o, _)) => o.pose,
            None => q
                .refined
                .as_ref()
                .map_or(q.initial, |r| r.pose_after(n, verify)),
        };
        list.push(q.name.clone(), pose)
            .map_err(|_| anyhow::anyhow!("duplicate name `{}`", q.name))?;
    }
    Ok(list)
}

/// Writes a run's poses, losses and record.
fn write_refine_outputs(
    s: &RefineSettings,
    dir: &RefineDir,
    runs: &[QueryRun],
    record: &RefineRecord,
) -> Result<()> {
    std::fs::create_dir_all(&dir.0)?;
    let csv = losses_csv(s, runs);
    let json = serde_json::to_string_pretty(record)?;
    match s.live() {
        Some(run) => {
            write_text(&dir.live_losses(run), &csv)?;
            let poses = poses_after(runs, s.verify, |q| q.planned)?;
            write_pose_file(&dir.live(run), &poses)?;
            if record.geometric.is_some() {
                write_geometric(dir, &dir.live(run), runs, |q| q.planned)?;
            }
            write_text(&dir.live_record(run), &json)?;
        }
        None => {
            write_text(&dir.uniform_losses(), &csv)?;
            for &n in &s.steps {
                write_pose_file(&dir.uniform(n), &poses_after(runs, s.verify, |_| n)?)?;
                if record.geometric.is_some() {
                    write_geometric(dir, &dir.uniform(n), runs, |_| n)?;
                }
            }
            write_text(&dir.uniform_record(), &json)?;
        }
    }
    Ok(())
}

/// Refines `files`' predictions as `settings` say, into `files.out_dir` (a [`RefineDir`]);
/// finished outputs of the same inputs and settings are reused unless `overwrite`.
pub fn refine(settings: &RefineSettings, files: &RefineFiles, overwrite: bool) -> Result<()> {
    settings.check(files)?;
    let dir = RefineDir::new(&files.out_dir);
    let outputs = outputs(settings, &dir);
    // Finished outputs are reused only when they were made from these files with these
    // settings: a run with other predictions, rates, optimiser or schedule would otherwise be
    // passed off as this one.
    let record = Record::beside(
        outputs.last().expect("a run has outputs"),
        "refine",
        &record_settings(settings, files),
        &given(&[
            ("the field", files.field.as_deref()),
            ("the dataset", Some(&files.dataset)),
            ("the predictions", Some(&files.predictions)),
            ("the similarity file", files.similarity.as_deref()),
            ("the map", files.map.as_deref()),
            (
                "the retrieval database",
                files.retrieval.as_ref().map(|r| r.db.as_path()),
            ),
            (
                "the query embeddings",
                files.retrieval.as_ref().map(|r| r.embeddings.as_path()),
            ),
        ]),
    )?;
    if record.reuse(
        &outputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
        overwrite,
    ) {
        return Ok(());
    }
    let inputs = RefineInputs::load(settings, files)?;
    let t0 = Instant::now();
    let runs = refine_queries(settings, files, &inputs)?;
    let name = inputs
        .refiner
        .as_ref()
        .map_or_else(|| "geometric".to_string(), |r| r.name());
    let summary = refine_record(settings, name, &runs, t0.elapsed().as_secs_f64());
    write_refine_outputs(settings, &dir, &runs, &summary)?;
    tracing::info!(
        "refined {} queries with {} steps in all ({:.1} per query) in {:.1} s ({:.3} s per step); wrote {}",
        summary.queries,
        summary.steps_spent,
        summary.avg_steps,
        summary.wall_s,
        summary.s_per_step,
        files.out_dir.display()
    );
    record.done()
}

fn write_text(path: &Path, text: &str) -> Result<()> {
    hrapr_io::atomic::write_bytes_atomically(path, text)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_grid_keeps_the_cell_count_at_the_aspect_ratio() {
        assert_eq!(default_grid(640, 480), (30, 40));
        assert_eq!(default_grid(1080, 1920), (46, 26));
        assert_eq!(default_grid(1920, 1080), (26, 46));
    }

    fn defaults() -> (RefineSettings, RefineFiles) {
        let uniform = RefineSchedule::Uniform { steps: 50 };
        let files = RefineFiles {
            field: Some("f".into()),
            dataset: "d".into(),
            read: Default::default(),
            predictions: "p".into(),
            similarity: None,
            map: None,
            retrieval: None,
            out_dir: "o".into(),
        };
        (
            RefineSettings::new(PoseModeConfig::indoor(), uniform),
            files,
        )
    }

    #[test]
    fn settings_tell_apart_what_changes_the_outputs() {
        let (base, files) = defaults();
        assert_eq!(base.steps, RefineSettings::STEPS);
        let key = |s: &RefineSettings| record_settings(s, &files);
        assert_eq!(key(&base), key(&defaults().0));
        let changed = |f: &dyn Fn(&mut RefineSettings)| {
            let mut s = base.clone();
            f(&mut s);
            key(&s)
        };
        assert_ne!(key(&base), changed(&|s| s.verify = !s.verify));
        assert_ne!(
            key(&base),
            changed(&|s| {
                s.pose_mode.optimizer = PoseOptimizer::LevenbergMarquardt {
                    max_rotation: 0.1,
                    max_translation: PoseOptimizer::LM_MAX_TRANSLATION,
                }
            })
        );
        assert_ne!(
            key(&base),
            changed(&|s| s.schedule = RefineSchedule::Uniform { steps: 30 })
        );
        assert_ne!(key(&base), changed(&|s| s.every = 3));
    }

    #[test]
    fn settings_that_contradict_the_files_are_refused() {
        let (mut s, mut files) = defaults();
        assert!(s.check(&files).is_ok());
        s.schedule = RefineSchedule::Uniform { steps: 30 };
        assert!(s.check(&files).is_err(), "uniform beyond the kept steps");
        s.schedule = RefineSchedule::Hierarchical(Hierarchical::INDOOR);
        assert!(s.check(&files).is_err(), "live without scores");
        files.similarity = Some("s".into());
        assert!(s.check(&files).is_ok());
        assert_eq!(s.live(), Some(LiveRun::Hierarchical));
        s.schedule = RefineSchedule::Continuous {
            s_low: 0.9,
            s_high: 0.8,
            min: 5,
            max: 50,
        };
        assert!(s.check(&files).is_err(), "S_LOW above S_HIGH");
        s.schedule = RefineSchedule::Escalate {
            rule: Hierarchical::INDOOR,
            max_loss: RefineSchedule::ESCALATE_MAX_LOSS,
            window: Hierarchical::INDOOR.hs_steps as usize + 1,
            min_progress: RefineSchedule::ESCALATE_MIN_PROGRESS,
        };
        assert!(s.check(&files).is_err(), "a window longer than hs steps");
    }
}
