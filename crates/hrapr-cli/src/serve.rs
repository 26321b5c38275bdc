//! `hrapr serve`'s flags, and what they resolve to: the localizer's settings, the queue's limits
//! and the address.

use crate::dataset::DatasetArgs;
use crate::learn::OnnxArgs;
use crate::parse::GammaArg;
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use hrapr_pipeline::demo::DemoPaths;
use hrapr_pipeline::learn::{DfModelDir, MsModel};
use hrapr_pipeline::refine::{
    GeometricSettings, Hierarchical, PoseModeConfig, RefineRecord, RefineSchedule,
};
use hrapr_pipeline::refine_dir::LiveRun;
use hrapr_serve::{AprSource, GeometricServing, Limits, LocalizerSettings, RefinementSettings};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// `--schedule` of `hrapr serve` (without `--refine-settings`).
#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServeSchedule {
    /// HR-APR's rule: hs steps when S ≥ γ, ls otherwise.
    Hierarchical,
    /// Every query hs steps; the unconverged and the unreliable go on to ls (`hrapr refine
    /// --schedule escalate` with its defaults).
    Escalate,
}

/// Arguments of `hrapr serve`.
#[derive(Args, Debug)]
pub struct ServeArgs {
    /// A `hrapr demo` output folder: serve its PoseNet, database, field and dataset with its
    /// d_th, γ and escalating schedule (`refine/escalate.json`); other flags override.
    #[arg(long)]
    pub demo: Option<PathBuf>,
    /// Trained model folder: a PoseNet (E and the APR, `hrapr train`) or a DFNet (`hrapr train
    /// --apr dfnet`, with --extractor).
    #[arg(long, conflicts_with = "onnx")]
    pub model: Option<PathBuf>,
    /// An APR exported to ONNX instead of --model (read with the `hrapr predict --onnx` flags);
    /// its embedding output (--embedding-output) or --extractor gives the embeddings.
    #[arg(long)]
    pub onnx: Option<PathBuf>,
    /// With --onnx: how to feed and read the graph.
    #[command(flatten)]
    pub onnx_io: OnnxArgs,
    /// With --onnx or a DFNet --model: a PoseNet model folder whose E gives the embeddings S
    /// needs.
    #[arg(long)]
    pub extractor: Option<PathBuf>,
    /// The feature database (`hrapr db build`).
    #[arg(long)]
    pub db: Option<PathBuf>,
    /// Retrieval radius d_th in metres (paper: 0.2 indoors, 1.5 outdoors).
    #[arg(long)]
    pub dth: Option<f64>,
    /// Keep only database entries within DEG of the predicted rotation.
    #[arg(long, value_name = "DEG")]
    pub max_angle: Option<f64>,
    /// γ: S ≥ γ is reliable; `auto`: the γ `hrapr gamma` chose, read from --calibration
    /// [default: the refine settings' γ, else 0.95].
    #[arg(long)]
    pub gamma: Option<GammaArg>,
    /// With --gamma auto: the choice written by `hrapr gamma --out`.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Feature field (`hrapr field train`): refinement on request (`refine=auto|N`).
    #[arg(long)]
    pub field: Option<PathBuf>,
    /// The dataset the field was trained on: checked against the field (its training split).
    #[arg(long, requires = "field")]
    pub dataset: Option<PathBuf>,
    /// How to read --dataset.
    #[command(flatten)]
    pub read: DatasetArgs,
    /// A record written by `hrapr refine` (`OUT/<schedule>.json` or `OUT/refine.json`): refine
    /// with its pose mode, schedule and verification, as that run did.
    #[arg(long, requires = "field")]
    pub refine_settings: Option<PathBuf>,
    /// A map (`hrapr map build`): every refinement ends with the geometric step (matching +
    /// PnP; the answer's `refined` carries its `inliers`); with --refine-settings of a run
    /// with a map, that run's geometric settings.
    #[arg(long, requires = "field")]
    pub map: Option<PathBuf>,
    /// With --map: `refine=auto` sends reliable queries (S ≥ γ) straight to the geometric step.
    #[arg(long, requires = "map")]
    pub geometric_when_reliable: bool,
    /// Without --refine-settings: the schedule of `refine=auto`.
    #[arg(long, value_enum, default_value = "hierarchical")]
    pub schedule: ServeSchedule,
    /// Without --refine-settings: steps for reliable queries.
    #[arg(long, default_value_t = Hierarchical::INDOOR.hs_steps as usize)]
    pub hs_steps: usize,
    /// Without --refine-settings: steps for the others.
    #[arg(long, default_value_t = Hierarchical::INDOOR.ls_steps as usize)]
    pub ls_steps: usize,
    /// Without --refine-settings: NeFeS's outdoor rates instead of the indoor ones.
    #[arg(long)]
    pub outdoor: bool,
    /// Without --refine-settings: keep the APR's pose when refinement made the loss worse.
    #[arg(long)]
    pub verify: bool,
    /// Address to listen on (port 0: any free port, logged at start).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// Most images one pass of E / the APR takes.
    #[arg(long, default_value_t = Limits::default().batch)]
    pub batch: usize,
    /// How long the first request of a batch waits for others, ms.
    #[arg(long, default_value_t = Limits::default().batch_wait.as_millis() as u64)]
    pub batch_wait_ms: u64,
    /// Requests that may wait (for the APR; refinement has a queue of its own as long); beyond,
    /// 503 with Retry-After.
    #[arg(long, default_value_t = Limits::default().max_queue)]
    pub max_queue: usize,
    /// Per-request deadline, ms: past it 504.
    #[arg(long, default_value_t = Limits::default().timeout.as_millis() as u64)]
    pub timeout_ms: u64,
    /// Largest request body, bytes: beyond it 413.
    #[arg(long, default_value_t = Limits::default().max_body_bytes)]
    pub max_body_bytes: usize,
    /// Most steps `refine=N` may ask for.
    #[arg(long, default_value_t = Limits::default().max_steps)]
    pub max_steps: usize,
}

/// What a demo's folder holds for the service (its plan's values in `summary.json`).
struct DemoFolder {
    model: PathBuf,
    extractor: Option<PathBuf>,
    db: PathBuf,
    field: PathBuf,
    dataset: PathBuf,
    refine_settings: PathBuf,
    map: Option<PathBuf>,
    dth: f64,
}

impl DemoFolder {
    fn read(dir: &Path) -> Result<Self> {
        let d = DemoPaths {
            root: dir.to_path_buf(),
        };
        let path = d.summary();
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "{}: not a finished `hrapr demo` folder (run the demo first)",
                path.display()
            )
        })?;
        let summary: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
        let field = |key: &str| {
            summary
                .get(key)
                .with_context(|| format!("{}: no `{key}`", path.display()))
        };
        let (model, extractor) = match field("apr")?.as_str() {
            Some("posenet") => (d.model(), None),
            Some("dfnet") => (d.dfnet_model(), Some(d.model())),
            _ => bail!(
                "{}: a demo of another APR; --demo serves the PoseNet and DFNet demos (give --onnx for others)",
                dir.display()
            ),
        };
        let scene = field("scene")?
            .as_str()
            .with_context(|| format!("{}: `scene` is not a string", path.display()))?;
        let dth = field("plan")?
            .get("dth")
            .and_then(|v| v.as_f64())
            .with_context(|| format!("{}: no number `plan.dth`", path.display()))?;
        // The demo's hierarchy with the geometric step where it ran; else the escalating run.
        let geometric = d
            .refine_hierarchical_geometric()
            .live_record(LiveRun::Escalate);
        let (refine_settings, map) = if geometric.is_file() && d.map().is_file() {
            (geometric, Some(d.map()))
        } else {
            (d.refine().live_record(LiveRun::Escalate), None)
        };
        Ok(DemoFolder {
            model,
            extractor,
            db: d.db(),
            field: d.field(),
            dataset: d.sub(scene),
            refine_settings,
            map,
            dth,
        })
    }
}

impl ServeArgs {
    fn limits(&self) -> Result<Limits> {
        if self.batch == 0 || self.max_queue == 0 {
            bail!("--batch and --max-queue must be at least 1");
        }
        if self.timeout_ms == 0 {
            bail!("--timeout-ms must be positive");
        }
        Ok(Limits {
            batch: self.batch,
            batch_wait: Duration::from_millis(self.batch_wait_ms),
            max_queue: self.max_queue,
            timeout: Duration::from_millis(self.timeout_ms),
            max_body_bytes: self.max_body_bytes,
            max_steps: self.max_steps,
        })
    }

    /// The localizer's settings, the limits and the address these flags ask for.
    pub fn resolve(mut self) -> Result<(LocalizerSettings, Limits, SocketAddr)> {
        if let Some(dir) = self.demo.clone() {
            let demo = DemoFolder::read(&dir)?;
            if self.onnx.is_none() && self.model.is_none() {
                self.model = Some(demo.model);
                if self.extractor.is_none() {
                    self.extractor = demo.extractor;
                }
            }
            self.db.get_or_insert(demo.db);
            self.dth.get_or_insert(demo.dth);
            self.field.get_or_insert(demo.field);
            self.dataset.get_or_insert(demo.dataset);
            self.refine_settings.get_or_insert(demo.refine_settings);
            if self.map.is_none() {
                self.map = demo.map;
            }
        }
        let limits = self.limits()?;
        let apr = self.apr()?;
        let db = self.db.clone().context("give --db (or --demo)")?;
        let dth = self.dth.context("give --dth (or --demo)")?;
        if !(dth.is_finite() && dth > 0.0) {
            bail!("--dth must be a positive number of metres, got {dth}");
        }
        let score = hrapr_pipeline::score::score_config(dth, self.max_angle)?;
        let given_gamma = match self.gamma {
            Some(g) => Some(g.resolve(self.calibration.as_deref())?),
            None if self.calibration.is_some() => bail!("--calibration is for --gamma auto"),
            None => None,
        };
        let refinement = self.refinement(given_gamma)?;
        let gamma = given_gamma
            .or(refinement.as_ref().and_then(|r| r.schedule_gamma()))
            .unwrap_or(DEFAULT_GAMMA);
        let settings = LocalizerSettings {
            apr,
            db,
            score,
            gamma,
            refinement,
        };
        Ok((settings, limits, self.addr))
    }

    fn apr(&self) -> Result<AprSource> {
        match (&self.model, &self.onnx) {
            (Some(model), None) => {
                if MsModel::is_model_dir(model) {
                    bail!(
                        "{}: an MS-Transformer model folder; `hrapr serve --model` serves PoseNet \
                         and DFNet folders; serve MS-Transformer as --onnx",
                        model.display()
                    );
                }
                if DfModelDir::is_dfnet(model) {
                    let extractor = self.extractor.clone().with_context(|| {
                        format!(
                            "{}: a DFNet gives poses only: give --extractor MODEL (a PoseNet folder) for S",
                            model.display()
                        )
                    })?;
                    return Ok(AprSource::DfNet {
                        model: model.clone(),
                        extractor,
                    });
                }
                if self.extractor.is_some() {
                    bail!("--extractor is for --onnx and DFNet models: a PoseNet is its own E");
                }
                Ok(AprSource::PoseNet(model.clone()))
            }
            (None, Some(onnx)) => {
                if self.onnx_io.embedding_output.is_none() && self.extractor.is_none() {
                    bail!("--onnx needs --embedding-output NAME or --extractor MODEL: S needs an embedding");
                }
                Ok(AprSource::Onnx {
                    path: onnx.clone(),
                    config: self.onnx_io.io().config(true, 1),
                    extractor: self.extractor.clone(),
                })
            }
            (None, None) => bail!("give --model, --onnx or --demo"),
            (Some(_), Some(_)) => bail!("give --model or --onnx, not both"),
        }
    }

    /// The refinement `refine=auto|N` runs (none without --field).
    fn refinement(&self, gamma: Option<f64>) -> Result<Option<RefinementSettings>> {
        let Some(field) = &self.field else {
            return Ok(None);
        };
        let record = match &self.refine_settings {
            Some(path) => Some(RefineRecord::read(path)?),
            None => None,
        };
        let (pose_mode, mut schedule, verify) = match &record {
            Some(r) => (r.pose_mode, r.schedule, r.verify),
            None => self.schedule_from_flags(gamma.unwrap_or(DEFAULT_GAMMA))?,
        };
        let geometric = self.map.as_ref().map(|map| GeometricServing {
            map: map.clone(),
            settings: record
                .as_ref()
                .and_then(|r| r.geometric.as_ref())
                .map_or_else(GeometricSettings::default, |g| g.settings),
            when_reliable: self.geometric_when_reliable
                || record.as_ref().is_some_and(|r| r.geometric_when_reliable),
        });
        if let Some(g) = gamma {
            set_gamma(&mut schedule, g);
        }
        let dataset = self
            .dataset
            .as_ref()
            .map(|d| (d.clone(), self.read.options()));
        Ok(Some(RefinementSettings {
            field: field.clone(),
            dataset,
            pose_mode,
            schedule,
            verify,
            geometric,
        }))
    }

    fn schedule_from_flags(&self, gamma: f64) -> Result<(PoseModeConfig, RefineSchedule, bool)> {
        if self.hs_steps == 0 || self.ls_steps == 0 {
            bail!("--hs-steps and --ls-steps must be at least 1");
        }
        let rule = Hierarchical {
            gamma,
            hs_steps: self.hs_steps as u32,
            ls_steps: self.ls_steps as u32,
        };
        let schedule = match self.schedule {
            ServeSchedule::Hierarchical => RefineSchedule::Hierarchical(rule),
            ServeSchedule::Escalate => RefineSchedule::escalate(rule),
        };
        let mode = if self.outdoor {
            PoseModeConfig::outdoor()
        } else {
            PoseModeConfig::indoor()
        };
        Ok((mode, schedule, self.verify))
    }
}

/// γ when neither a flag nor the refine settings give one: the low end of the paper's range.
pub const DEFAULT_GAMMA: f64 = Hierarchical::INDOOR.gamma;

fn set_gamma(schedule: &mut RefineSchedule, gamma: f64) {
    match schedule {
        RefineSchedule::Hierarchical(rule) | RefineSchedule::Escalate { rule, .. } => {
            rule.gamma = gamma
        }
        RefineSchedule::Uniform { .. } | RefineSchedule::Continuous { .. } => {}
    }
}

/// Runs `hrapr serve` until SIGTERM or Ctrl-C.
pub fn run(args: ServeArgs) -> Result<()> {
    let (settings, limits, addr) = args.resolve()?;
    hrapr_serve::run(&settings, limits, addr)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        serve: ServeArgs,
    }

    fn resolve(args: &[&str]) -> Result<(LocalizerSettings, Limits, SocketAddr)> {
        let mut all = vec!["hrapr"];
        all.extend_from_slice(args);
        Cli::try_parse_from(all)?.serve.resolve()
    }

    fn error(args: &[&str]) -> String {
        format!("{:#}", resolve(args).unwrap_err())
    }

    #[test]
    fn flags_resolve_to_settings_with_their_defaults() {
        let (s, limits, addr) =
            resolve(&["--model", "m", "--db", "d.safetensors", "--dth", "0.2"]).unwrap();
        assert!(matches!(s.apr, AprSource::PoseNet(_)));
        assert_eq!((s.gamma, s.score.dth_m), (DEFAULT_GAMMA, 0.2));
        assert!(s.refinement.is_none());
        assert_eq!(limits, Limits::default());
        assert_eq!(addr.to_string(), "127.0.0.1:8080");
        let (s, _, _) = resolve(&[
            "--model",
            "m",
            "--db",
            "d",
            "--dth",
            "1.5",
            "--gamma",
            "0.9",
            "--field",
            "f",
            "--schedule",
            "escalate",
            "--hs-steps",
            "20",
        ])
        .unwrap();
        let r = s.refinement.unwrap();
        assert_eq!(s.gamma, 0.9);
        assert_eq!(r.schedule_gamma(), Some(0.9));
        assert!(matches!(r.schedule, RefineSchedule::Escalate { rule, .. } if rule.hs_steps == 20));
    }

    /// The error of a PoseNet server's flags plus `extra`.
    fn error_with(extra: &[&str]) -> String {
        let mut args = vec!["--model", "m", "--db", "d", "--dth", "0.2"];
        args.extend_from_slice(extra);
        error(&args)
    }

    #[test]
    fn contradictory_or_missing_flags_are_refused_by_name() {
        assert!(error(&["--db", "d", "--dth", "0.2"]).contains("--model"));
        assert!(error(&["--model", "m", "--dth", "0.2"]).contains("--db"));
        assert!(error(&["--model", "m", "--db", "d"]).contains("--dth"));
        assert!(error(&["--model", "m", "--db", "d", "--dth", "0"]).contains("--dth"));
        assert!(error(&["--onnx", "a.onnx", "--db", "d", "--dth", "0.2"])
            .contains("--embedding-output"));
        assert!(error_with(&["--calibration", "c"]).contains("--gamma auto"));
        assert!(error_with(&["--batch", "0"]).contains("--batch"));
        assert!(error_with(&["--extractor", "e"]).contains("--extractor"));
        assert!(error(&["--demo", "/nonexistent-demo"]).contains("summary.json"));
    }
}
