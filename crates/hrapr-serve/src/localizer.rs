//! The models the service holds — the APR, E, the database and the field — and what it computes
//! with them: a batch's poses, embeddings and S (as `hrapr predict` and `hrapr score`), one
//! query's refinement (as `hrapr refine`).

use anyhow::{Context, Result};
use hrapr_geometry::Pose;
use hrapr_geometry::{Camera, Intrinsics};
use hrapr_io::dataset::DatasetFrame;
use hrapr_io::dataset::DatasetOptions;
use hrapr_learn::dfnet::train::DfModel;
use hrapr_learn::tract::TractPoseNet;
use hrapr_learn::train::Progress;
use hrapr_localize::{GeometricRefiner, GeometricSettings};
use hrapr_onnx::{OnnxConfig, OnnxModel};
use hrapr_refine::field_dir::LoadedField;
use hrapr_refine::refine::{FieldRefiner, PoseModeConfig, Query, Refiner};
use hrapr_refine::RefineError;
use hrapr_uncertainty::schedule::{reliable, RefineSchedule};
use hrapr_uncertainty::{FeatureDb, ScoreConfig, SimilarityScorer};
use image::RgbImage;
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Where the APR (and E) come from.
#[derive(Debug, Clone)]
pub enum AprSource {
    /// A PoseNet model folder: E and the APR in one pass.
    PoseNet(PathBuf),
    /// A DFNet model folder; embeddings from a PoseNet folder's E.
    DfNet {
        /// The DFNet folder (`hrapr train --apr dfnet`).
        model: PathBuf,
        /// The PoseNet folder whose E gives the embeddings.
        extractor: PathBuf,
    },
    /// An ONNX APR; embeddings from its embedding output or from a PoseNet folder's E.
    Onnx {
        /// The graph.
        path: PathBuf,
        /// How to feed and read it.
        config: OnnxConfig,
        /// A PoseNet model folder whose E gives the embeddings.
        extractor: Option<PathBuf>,
    },
}

/// The refinement `refine=auto|N` runs.
#[derive(Debug, Clone)]
pub struct RefinementSettings {
    /// The field folder.
    pub field: PathBuf,
    /// The dataset the field was trained on, checked against it.
    pub dataset: Option<(PathBuf, DatasetOptions)>,
    /// Rates, optimiser, blur, early stop.
    pub pose_mode: PoseModeConfig,
    /// `refine=auto`'s schedule.
    pub schedule: RefineSchedule,
    /// Keep the APR's pose when the loss got worse.
    pub verify: bool,
    /// A map: each refinement ends with the geometric step (as `hrapr refine --map`).
    pub geometric: Option<GeometricServing>,
}

/// The geometric step the service ends each refinement with.
#[derive(Debug, Clone)]
pub struct GeometricServing {
    /// The map (`hrapr map build`).
    pub map: PathBuf,
    /// References, matching, RANSAC, the inlier threshold; `retrieved` training images are
    /// found by the query's embedding over the database (its entries named as the map's images).
    pub settings: GeometricSettings,
    /// `refine=auto`: reliable queries (S ≥ γ) take no field steps.
    pub when_reliable: bool,
}

impl RefinementSettings {
    /// γ of the schedule, where it has one.
    pub fn schedule_gamma(&self) -> Option<f64> {
        match self.schedule {
            RefineSchedule::Hierarchical(rule) | RefineSchedule::Escalate { rule, .. } => {
                Some(rule.gamma)
            }
            RefineSchedule::Uniform { .. } | RefineSchedule::Continuous { .. } => None,
        }
    }
}

/// Everything [`Localizer::load`] needs.
#[derive(Debug, Clone)]
pub struct LocalizerSettings {
    /// The APR.
    pub apr: AprSource,
    /// The feature database.
    pub db: PathBuf,
    /// d_th and the orientation gate.
    pub score: ScoreConfig,
    /// S ≥ γ is reliable.
    pub gamma: f64,
    /// Refinement, when a field is given.
    pub refinement: Option<RefinementSettings>,
}

impl LocalizerSettings {
    /// Checks d_th and the angle limit, γ within 0..1, and the refinement's pose mode,
    /// schedule and geometric step.
    pub fn validate(&self) -> Result<()> {
        hrapr_pipeline::score::score_config(self.score.dth_m, self.score.max_angle_deg)?;
        if !(0.0..=1.0).contains(&self.gamma) {
            anyhow::bail!("γ must lie within 0..1, got {}", self.gamma);
        }
        if let Some(r) = &self.refinement {
            r.pose_mode.validate()?;
            hrapr_pipeline::refine::check_schedule(&r.schedule)?;
            if let Some(g) = &r.geometric {
                g.settings.validate()?;
            }
        }
        Ok(())
    }
}

/// What `refine=` asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RefineRequest {
    /// No refinement.
    #[default]
    None,
    /// As many steps as the schedule gives the query's S.
    Auto,
    /// This many steps.
    Steps(usize),
}

impl std::str::FromStr for RefineRequest {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(RefineRequest::None),
            "auto" => Ok(RefineRequest::Auto),
            n => match n.parse::<usize>() {
                Ok(0) => Ok(RefineRequest::None),
                Ok(n) => Ok(RefineRequest::Steps(n)),
                Err(_) => Err(format!(
                    "refine=`{s}`: expected none, auto or a number of steps"
                )),
            },
        }
    }
}

/// One image's pose and score.
#[derive(Debug, Clone, PartialEq)]
pub struct Localized {
    /// The APR's pose (camera centre, camera-to-world rotation).
    pub pose: Pose,
    /// S.
    pub similarity: f64,
    /// S ≥ γ.
    pub reliable: bool,
    /// With a map: the map images retrieved by the query's embedding for the geometric step.
    pub retrieved: Vec<usize>,
}

/// What the geometric step said of a refined pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeometricAnswer {
    /// Its pose passed the inlier threshold and replaced the field's.
    pub accepted: bool,
    /// PnP inliers.
    pub inliers: usize,
    /// 2D–3D correspondences.
    pub correspondences: usize,
    /// RMS reprojection error of the inliers (pixels).
    pub rms_px: f64,
}

/// A refined pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefinedPose {
    /// The pose after refinement (the APR's where the field has nothing to render, or where
    /// verification kept it).
    pub pose: Pose,
    /// Steps taken.
    pub steps: usize,
    /// The APR's pose lay outside the field's bounds: kept unrefined.
    pub outside_bounds: bool,
    /// With a map: the geometric step's verdict.
    pub geometric: Option<GeometricAnswer>,
}

/// Time spent on one batch, by stage.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BatchTimes {
    /// E and the APR.
    pub apr: Duration,
    /// S against the database.
    pub score: Duration,
}

/// Why a computation gave no answer.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The request's content cannot be used (400).
    #[error("{0}")]
    BadInput(String),
    /// The server failed (500).
    #[error(transparent)]
    Internal(#[from] anyhow::Error),
}

enum Apr {
    PoseNet(TractPoseNet),
    /// DFNet predicts through the same code as `hrapr predict` (its cache of the backbone's
    /// fixed part over image files), one batch at a time.
    DfNet {
        model: Box<Mutex<DfModel>>,
        extractor: Box<TractPoseNet>,
    },
    Onnx {
        model: Box<OnnxModel>,
        extractor: Option<TractPoseNet>,
    },
}

struct Refinement {
    refiner: FieldRefiner,
    schedule: RefineSchedule,
    verify: bool,
    /// The field's camera: refinement renders at its intrinsics, so queries must have its size.
    size: (u32, u32),
    geometric: Option<Geometric>,
}

struct Geometric {
    refiner: GeometricRefiner,
    when_reliable: bool,
    /// Each database entry's image in the map.
    in_map: Vec<Option<usize>>,
}

/// The loaded models and database, shared by every request.
pub struct Localizer {
    apr: Apr,
    scorer: SimilarityScorer,
    gamma: f64,
    refinement: Option<Refinement>,
    description: String,
}

impl Localizer {
    /// Loads the models, the database and the field.
    pub fn load(settings: &LocalizerSettings) -> Result<Self> {
        settings.validate()?;
        let (apr, description) = load_apr(&settings.apr)?;
        let db = FeatureDb::load(&settings.db)?;
        let dim = apr_embedding_dim(&apr);
        if let Some(d) = dim.filter(|&d| d != db.dim()) {
            anyhow::bail!(
                "the model gives embeddings of dimension {d}, the database {} has {}",
                settings.db.display(),
                db.dim()
            );
        }
        let refinement = match &settings.refinement {
            Some(r) => Some(load_refinement(r, &db)?),
            None => None,
        };
        tracing::info!(
            "serving {description}; database {} ({} entries), d_th {} m, γ {}; refinement {}",
            settings.db.display(),
            db.len(),
            settings.score.dth_m,
            settings.gamma,
            refinement
                .as_ref()
                .map_or("off (no --field)".to_string(), |r| format!(
                    "{:?}",
                    r.schedule
                ))
        );
        Ok(Localizer {
            apr,
            scorer: SimilarityScorer::new(db, settings.score),
            gamma: settings.gamma,
            refinement,
            description,
        })
    }

    /// The APR and E served, in words.
    pub fn description(&self) -> &str {
        &self.description
    }

    /// γ.
    pub fn gamma(&self) -> f64 {
        self.gamma
    }

    /// The embedding dimension the database holds.
    pub fn embedding_dim(&self) -> usize {
        self.scorer.db().dim()
    }

    /// Whether S keeps only entries within an angle of the predicted rotation (`/v1/score`
    /// then needs the rotation).
    pub fn gates_rotation(&self) -> bool {
        self.scorer.config().max_angle_deg.is_some()
    }

    /// Whether a field is loaded.
    pub fn can_refine(&self) -> bool {
        self.refinement.is_some()
    }

    /// The image size refinement needs (the field's camera), when a field is loaded.
    pub fn refine_size(&self) -> Option<(u32, u32)> {
        self.refinement.as_ref().map(|r| r.size)
    }

    /// Poses, embeddings and S of decoded images, in order: the numbers `hrapr predict` and
    /// `hrapr score` give for the same pixels.
    pub fn locate(&self, images: &[RgbImage]) -> Result<(Vec<Localized>, BatchTimes)> {
        let t = Instant::now();
        let (poses, embeddings) = self.infer(images)?;
        let apr = t.elapsed();
        let t = Instant::now();
        let scores = self.scorer.score_batch(&embeddings, &poses)?;
        let dim = self.scorer.db().dim();
        let located = poses
            .into_iter()
            .zip(scores)
            .enumerate()
            .map(|(i, (pose, s))| {
                let mut l = self.localized(pose, s.value as f64);
                l.retrieved = self.retrieved(&embeddings[i * dim..(i + 1) * dim]);
                l
            })
            .collect();
        let times = BatchTimes {
            apr,
            score: t.elapsed(),
        };
        Ok((located, times))
    }

    fn localized(&self, pose: Pose, similarity: f64) -> Localized {
        Localized {
            pose,
            similarity,
            reliable: reliable(similarity, self.gamma),
            retrieved: Vec::new(),
        }
    }

    /// The map images most like a query by its embedding (none without a map).
    fn retrieved(&self, embedding: &[f32]) -> Vec<usize> {
        let Some(g) = self.refinement.as_ref().and_then(|r| r.geometric.as_ref()) else {
            return Vec::new();
        };
        let k = g.refiner.settings().retrieved;
        hrapr_uncertainty::fallback::retrieve(self.scorer.db(), embedding, k)
            .into_iter()
            .filter_map(|(i, _)| g.in_map[i])
            .collect()
    }

    fn infer(&self, images: &[RgbImage]) -> Result<(Vec<Pose>, Vec<f32>)> {
        match &self.apr {
            Apr::PoseNet(model) => {
                let inf = model.infer_images(images)?;
                Ok((inf.poses, inf.embeddings))
            }
            Apr::DfNet { model, extractor } => {
                let poses = dfnet_poses(model, images)?;
                Ok((poses, extractor.infer_images(images)?.embeddings))
            }
            Apr::Onnx { model, extractor } => {
                let out = hrapr_onnx::multithreaded(|| model.run(images))?;
                let poses = out.poses.context("the ONNX graph gave no poses")?;
                let embeddings = match (out.embeddings, extractor) {
                    (_, Some(e)) => e.infer_images(images)?.embeddings,
                    (Some(e), None) => e,
                    (None, None) => anyhow::bail!("the ONNX graph gave no embeddings"),
                };
                Ok((poses, embeddings))
            }
        }
    }

    /// S of poses and embeddings computed elsewhere (`/v1/score`).
    pub fn score(&self, poses: &[Pose], embeddings: &[f32]) -> Result<Vec<Localized>, ServeError> {
        let scores = self
            .scorer
            .score_batch(embeddings, poses)
            .map_err(|e| ServeError::BadInput(e.to_string()))?;
        Ok(poses
            .iter()
            .zip(scores)
            .map(|(p, s)| self.localized(*p, s.value as f64))
            .collect())
    }

    /// Refines one query from its APR pose, as `hrapr refine` does with the same settings;
    /// `cancelled` ends it early (its deadline passed, its client left).
    pub fn refine(
        &self,
        image: &RgbImage,
        start: &Localized,
        request: RefineRequest,
        cancelled: &(dyn Fn() -> bool + Sync),
    ) -> Result<Option<RefinedPose>, ServeError> {
        let Some(r) = &self.refinement else {
            return match request {
                RefineRequest::None => Ok(None),
                _ => Err(ServeError::BadInput(
                    "refinement needs a feature field: start the server with --field".into(),
                )),
            };
        };
        let s = start.similarity;
        let direct = r
            .geometric
            .as_ref()
            .is_some_and(|g| g.when_reliable && start.reliable);
        let (steps, by_schedule) = match request {
            RefineRequest::None => return Ok(None),
            RefineRequest::Auto if direct => (0, true),
            RefineRequest::Auto => (r.schedule.steps(s), true),
            RefineRequest::Steps(n) => (n, false),
        };
        if image.dimensions() != r.size {
            return Err(ServeError::BadInput(format!(
                "refinement needs {}×{} images (the field's camera), got {}×{}",
                r.size.0,
                r.size.1,
                image.width(),
                image.height()
            )));
        }
        let stop =
            |p: &[Pose], l: &[f64]| cancelled() || (by_schedule && r.schedule.stops_early(s, p, l));
        let query = Query {
            image,
            initial: start.pose,
        };
        let field = match steps {
            0 => Ok(RefinedPose {
                pose: start.pose,
                steps: 0,
                outside_bounds: false,
                geometric: None,
            }),
            _ => match r.refiner.refine_until(&query, steps, &stop) {
                Ok(out) => Ok(RefinedPose {
                    pose: out.pose_after(steps, r.verify),
                    steps: out.steps(),
                    outside_bounds: false,
                    geometric: None,
                }),
                Err(RefineError::OutsideBounds { .. }) => Ok(RefinedPose {
                    pose: start.pose,
                    steps: 0,
                    outside_bounds: true,
                    geometric: None,
                }),
                Err(e) => Err(ServeError::Internal(e.into())),
            },
        }?;
        match &r.geometric {
            Some(g) if !cancelled() => Ok(Some(geometric_step(g, image, field, &start.retrieved)?)),
            _ => Ok(Some(field)),
        }
    }
}

fn load_apr(source: &AprSource) -> Result<(Apr, String)> {
    match source {
        AprSource::PoseNet(dir) => {
            let model = TractPoseNet::load(dir)
                .with_context(|| format!("loading the model {}", dir.display()))?;
            let what = format!("PoseNet {} (E and the APR)", dir.display());
            Ok((Apr::PoseNet(model), what))
        }
        AprSource::DfNet { model, extractor } => {
            let device = hrapr_learn::device::select(false)?;
            let net = DfModel::load(model, &device)
                .with_context(|| format!("loading the DFNet {}", model.display()))?;
            let e = TractPoseNet::load(extractor)
                .with_context(|| format!("loading the extractor {}", extractor.display()))?;
            let what = format!(
                "DFNet {} with E from {}",
                model.display(),
                extractor.display()
            );
            Ok((
                Apr::DfNet {
                    model: Box::new(Mutex::new(net)),
                    extractor: Box::new(e),
                },
                what,
            ))
        }
        AprSource::Onnx {
            path,
            config,
            extractor,
        } => {
            let model = OnnxModel::load(path, config)?;
            let extractor = match extractor {
                Some(dir) => Some(
                    TractPoseNet::load(dir)
                        .with_context(|| format!("loading the extractor {}", dir.display()))?,
                ),
                None => None,
            };
            let what = match extractor {
                Some(_) => format!("ONNX APR {} with E from a PoseNet", path.display()),
                None => format!("ONNX APR {} (its embedding output as E)", path.display()),
            };
            Ok((
                Apr::Onnx {
                    model: Box::new(model),
                    extractor,
                },
                what,
            ))
        }
    }
}

/// DFNet's poses of decoded images: written losslessly (PNG) to a scratch folder and read by
/// `DfModel::predict` as `hrapr predict` reads a dataset's files, so the numbers are its own.
fn dfnet_poses(model: &Mutex<DfModel>, images: &[RgbImage]) -> Result<Vec<Pose>> {
    let scratch = tempfile::tempdir().context("creating a scratch folder for DFNet's images")?;
    let frames = images
        .iter()
        .enumerate()
        .map(|(i, img)| {
            let path = scratch.path().join(format!("{i}.png"));
            img.save(&path)
                .with_context(|| format!("writing {}", path.display()))?;
            let (w, h) = img.dimensions();
            Ok(DatasetFrame {
                name: format!("request-{i}"),
                image: path,
                depth: None,
                pose: Pose::identity(),
                camera: Camera::pinhole(Intrinsics::seven_scenes_like(w, h)),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let net = model
        .lock()
        .map_err(|_| anyhow::anyhow!("an earlier DFNet pass panicked"))?;
    Ok(net.predict(&frames, Progress::Quiet)?)
}

fn apr_embedding_dim(apr: &Apr) -> Option<usize> {
    match apr {
        Apr::PoseNet(_)
        | Apr::DfNet { .. }
        | Apr::Onnx {
            extractor: Some(_), ..
        } => Some(hrapr_learn::posenet::EMBED_DIM),
        Apr::Onnx { model, .. } => model.embedding_dim(),
    }
}

/// The geometric step after the field's: its pose replaces the field's when accepted.
fn geometric_step(
    g: &Geometric,
    image: &RgbImage,
    field: RefinedPose,
    retrieved: &[usize],
) -> Result<RefinedPose, ServeError> {
    let q = hrapr_localize::features::detect(image, &g.refiner.settings().sift)
        .map_err(|e| ServeError::Internal(e.into()))?;
    let o = g
        .refiner
        .refine_features(&q, &field.pose, retrieved)
        .map_err(|e| ServeError::Internal(e.into()))?;
    Ok(RefinedPose {
        pose: o.pose,
        geometric: Some(GeometricAnswer {
            accepted: o.accepted,
            inliers: o.inliers,
            correspondences: o.correspondences,
            rms_px: o.rms_px,
        }),
        ..field
    })
}

fn load_geometric(g: &GeometricServing, db: &FeatureDb, size: (u32, u32)) -> Result<Geometric> {
    let map = hrapr_io::map::Map::load(&g.map)?;
    let k = map.header().intrinsics;
    if (k.width, k.height) != size {
        anyhow::bail!(
            "{}: the map's camera is {}×{}, the field's {}×{}",
            g.map.display(),
            k.width,
            k.height,
            size.0,
            size.1
        );
    }
    let in_map = map.indices_of(db.names());
    Ok(Geometric {
        refiner: GeometricRefiner::new(map, g.settings)
            .with_context(|| g.map.display().to_string())?,
        when_reliable: g.when_reliable,
        in_map,
    })
}

fn load_refinement(s: &RefinementSettings, db: &FeatureDb) -> Result<Refinement> {
    let device = burn::tensor::Device::flex();
    let field = LoadedField::load(&s.field, &device)?;
    if let Some((dataset, options)) = &s.dataset {
        let ds = hrapr_pipeline::dataset::open_dataset(dataset, options)?;
        field.check_dataset(&ds)?;
    }
    let k = &field.meta.intrinsics;
    let size = (k.width, k.height);
    let geometric = match &s.geometric {
        Some(g) => Some(load_geometric(g, db, size)?),
        None => None,
    };
    Ok(Refinement {
        refiner: field.refiner(s.pose_mode),
        schedule: s.schedule,
        verify: s.verify,
        size,
        geometric,
    })
}
