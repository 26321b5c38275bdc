//! One scene's evaluation (`hrapr eval`): the APR alone, the filter, each refinement and the
//! hierarchical schedule, from pose and similarity files aligned by image name.

use crate::gamma::GammaSource;
use anyhow::{bail, Context, Result};
use hrapr_eval::consistency::{check_similarity, ConsistencyReport};
use hrapr_eval::metrics::Metrics;
use hrapr_eval::scene::{AlignedScene, Hierarchical, SceneInputs, SceneReport, Source};
use hrapr_eval::uncertainty::Detection;
use hrapr_io::pose_file::read_pose_file;
use hrapr_io::similarity::read_similarity_file;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

/// How one scene is evaluated besides the files it reads.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalSettings {
    /// Where γ comes from: S ≥ γ is reliable.
    pub gamma: GammaSource,
    /// Steps for reliable queries in the hierarchical schedule.
    pub hs_steps: u32,
    /// Steps for unreliable queries.
    pub ls_steps: u32,
    /// Check that the similarity file can belong to the predictions.
    pub consistency: Option<ConsistencyCheck>,
    /// Also evaluate each sequence (the first folder of the image names) on its own.
    pub by_sequence: bool,
}

impl Default for EvalSettings {
    /// The paper's indoor schedule, no consistency check, the scene as a whole.
    fn default() -> Self {
        Self {
            gamma: GammaSource::default(),
            hs_steps: Hierarchical::INDOOR.hs_steps,
            ls_steps: Hierarchical::INDOOR.ls_steps,
            consistency: None,
            by_sequence: false,
        }
    }
}

impl EvalSettings {
    /// A given γ within 0..1; the consistency check's d_th a positive distance.
    pub fn validate(&self) -> Result<()> {
        if let GammaSource::Value(g) = self.gamma {
            if !(0.0..=1.0).contains(&g) {
                bail!("γ = {g} is not within 0..1");
            }
        }
        if let Some(c) = &self.consistency {
            if !(c.dth.is_finite() && c.dth > 0.0) {
                bail!(
                    "the consistency check's d_th must be a positive distance, got {}",
                    c.dth
                );
            }
        }
        Ok(())
    }
}

/// The check that a similarity file can belong to the predictions: every score must come from
/// training images within d_th of its prediction.
#[derive(Debug, Clone, PartialEq)]
pub struct ConsistencyCheck {
    /// Training ground truth (HR-APR pose file).
    pub train_gt: PathBuf,
    /// Retrieval radius d_th of the similarity file (in the dataset's units).
    pub dth: f64,
    /// Fail, instead of warning, when the similarity file cannot belong to the predictions.
    pub strict: bool,
}

/// One scene's evaluation: the report, the consistency check's outcome, the sequences'.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// The scene's report.
    pub report: SceneReport,
    /// The consistency check, when asked for.
    pub consistency: Option<ConsistencyReport>,
    /// Each sequence's report, when asked for.
    pub by_sequence: Option<BTreeMap<String, SceneReport>>,
}

impl Evaluation {
    /// The report as one JSON object (`consistency` and `by_sequence` beside its keys).
    pub fn json(&self) -> Result<serde_json::Value> {
        let mut v = serde_json::to_value(&self.report)?;
        if let Some(c) = &self.consistency {
            v["consistency"] = serde_json::to_value(c)?;
        }
        if let Some(b) = &self.by_sequence {
            v["by_sequence"] = serde_json::to_value(b)?;
        }
        Ok(v)
    }

    /// The readable tables: the scene's, then each sequence's.
    pub fn tables(&self) -> String {
        let mut out = table(&self.report);
        for (seq, r) in self.by_sequence.iter().flatten() {
            let name = if seq.is_empty() { "(no folder)" } else { seq };
            let _ = write!(out, "\nsequence {name}: {}", table(r));
        }
        out
    }
}

/// The files one scene's evaluation reads.
#[derive(Debug, Clone)]
pub struct EvalFiles {
    /// Test ground truth; its images are the queries.
    pub gt: PathBuf,
    /// APR predictions.
    pub predictions: PathBuf,
    /// Similarity scores of the predictions.
    pub similarity: Option<PathBuf>,
    /// Refined poses after N steps.
    pub refined: Vec<(u32, PathBuf)>,
}

/// Reads `files` and aligns them to the ground truth.
pub fn load(args: &EvalFiles) -> Result<AlignedScene> {
    let src = |p: &PathBuf| -> Result<Source<hrapr_io::PoseList>> {
        Ok(Source {
            path: p.clone(),
            data: read_pose_file(p)?,
        })
    };
    let mut refined = BTreeMap::new();
    for (n, f) in &args.refined {
        if refined.insert(*n, src(f)?).is_some() {
            bail!("refined poses after {n} steps are given twice");
        }
    }
    let similarity = match &args.similarity {
        Some(p) => Some(Source {
            path: p.clone(),
            data: read_similarity_file(p)?,
        }),
        None => None,
    };
    let inputs = SceneInputs {
        gt: src(&args.gt)?,
        predictions: src(&args.predictions)?,
        similarity,
        refined,
    };
    Ok(inputs.align()?)
}

/// Evaluates one scene: the APR alone, the filter, each refinement and the hierarchical
/// schedule (when `files` has similarity scores), S as a detector of errors.
pub fn run(s: &EvalSettings, files: &EvalFiles) -> Result<Evaluation> {
    s.validate()?;
    let gamma = s.gamma.resolve()?;
    let scene = load(files)?;
    let schedule = Hierarchical {
        gamma,
        hs_steps: s.hs_steps,
        ls_steps: s.ls_steps,
    };
    let schedule = scene.scores.is_some().then_some(schedule);
    let mut report = scene.evaluate(schedule)?;
    let consistency = match (&s.consistency, &scene.scores) {
        (Some(check), Some(scores)) => {
            let train = read_pose_file(&check.train_gt)
                .with_context(|| format!("reading {}", check.train_gt.display()))?;
            let train: Vec<_> = train.iter().map(|e| e.pose).collect();
            let c = check_similarity(&train, &scene.predictions, &scene.names, scores, check.dth);
            if !c.consistent() {
                if check.strict {
                    bail!("{}", c.summary(check.dth));
                }
                report.warnings.push(c.summary(check.dth));
            }
            Some(c)
        }
        (Some(_), None) => bail!("the consistency check needs similarity scores"),
        (None, _) => None,
    };
    for w in &report.warnings {
        tracing::warn!("{w}");
    }
    let by_sequence = s
        .by_sequence
        .then(|| {
            scene
                .by_sequence()
                .into_iter()
                .map(|(seq, sub)| Ok((seq, sub.evaluate(schedule)?)))
                .collect::<Result<BTreeMap<_, _>>>()
        })
        .transpose()?;
    Ok(Evaluation {
        report,
        consistency,
        by_sequence,
    })
}

fn row(label: &str, m: &Metrics, steps: Option<f64>) -> String {
    let steps = steps
        .map(|s| format!("{s:>7.1}"))
        .unwrap_or_else(|| format!("{:>7}", "–"));
    format!(
        "{label:<34} {:>6} {:>8.3} {:>8.2} {:>8.3} {:>8.2} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {steps}\n",
        m.count,
        m.median_t_m,
        m.median_r_deg,
        m.mean_t_m,
        m.mean_r_deg,
        100.0 * m.acc_high,
        100.0 * m.acc_medium,
        100.0 * m.acc_low,
        100.0 * m.acc_5cm_5deg
    )
}

/// The readable table of a report.
pub fn table(r: &SceneReport) -> String {
    let mut s = format!("{} queries\n", r.queries);
    s += &format!(
        "{:<34} {:>6} {:>8} {:>8} {:>8} {:>8} {:>9} {:>9} {:>9} {:>9} {:>7}\n",
        "method",
        "n",
        "med t/m",
        "med r/°",
        "mean t/m",
        "mean r/°",
        "0.25m,2°%",
        "0.5m,5°%",
        "5m,10°%",
        "5cm,5°%",
        "steps"
    );
    s += &row("APR", &r.original, None);
    if let (Some(f), Some(sc)) = (&r.filter, &r.schedule) {
        let label = format!("filter S≥{} ({:.1}% kept)", sc.gamma, 100.0 * f.retained);
        match &f.metrics {
            Some(m) => s += &row(&label, m, None),
            None => s += &format!("{label:<34} nothing retained\n"),
        }
    }
    for (n, m) in &r.refined {
        s += &row(&format!("refined {n} steps"), m, Some(*n as f64));
    }
    if let (Some(h), Some(sc)) = (&r.hierarchical, &r.schedule) {
        s += &row(
            &format!(
                "hierarchical {}/{} ({} reliable)",
                sc.hs_steps, sc.ls_steps, h.hs_count
            ),
            &h.metrics,
            Some(h.avg_steps),
        );
    }
    if let Some(u) = &r.uncertainty {
        s += &format!("{}\n", detection_line(u));
    }
    s
}

/// One line on S as a detector: AUROC (error ≤ median) and Spearman correlation with the error.
pub fn detection_line(u: &Detection) -> String {
    let f = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |v| format!("{v:.3}"));
    format!(
        "S as a detector of errors ≤ the median: AUROC t {} / r {}; Spearman(S, error) t {} / r {} ({} queries)",
        f(u.auroc_t),
        f(u.auroc_r),
        f(u.spearman_t),
        f(u.spearman_r),
        u.count
    )
}
