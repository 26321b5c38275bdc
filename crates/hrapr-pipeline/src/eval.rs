//! `hrapr eval`: one scene.

use crate::gamma::GammaArg;
use crate::util::parse_refined;
use anyhow::{bail, Context, Result};
use clap::Args;
use hrapr_eval::consistency::check_similarity;
use hrapr_eval::metrics::Metrics;
use hrapr_eval::scene::{AlignedScene, Hierarchical, SceneInputs, SceneReport, Source};
use hrapr_eval::uncertainty::Detection;
use hrapr_io::pose_file::read_pose_file;
use hrapr_io::similarity::read_similarity_file;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

/// Arguments of `hrapr eval`.
#[derive(Args, Debug, Clone)]
pub struct EvalArgs {
    /// Test ground truth (HR-APR pose file); its images are the queries.
    #[arg(long)]
    pub gt: PathBuf,
    /// APR predictions (HR-APR pose file).
    #[arg(long)]
    pub predictions: PathBuf,
    /// Similarity scores of the predictions (`name score`).
    #[arg(long)]
    pub similarity: Option<PathBuf>,
    /// Similarity threshold γ: S ≥ γ is reliable; `auto`: the γ that `hrapr gamma` chose on
    /// calibration queries, read from --calibration.
    #[arg(long, default_value_t = GammaArg::Value(Hierarchical::INDOOR.gamma))]
    pub gamma: GammaArg,
    /// With --gamma auto: the choice written by `hrapr gamma --out`.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Refined poses after N steps, as N=FILE (repeatable).
    #[arg(long = "refined", value_parser = parse_refined)]
    pub refined: Vec<(u32, PathBuf)>,
    /// Steps for reliable (high-similarity) queries in the hierarchical schedule.
    #[arg(long, default_value_t = Hierarchical::INDOOR.hs_steps)]
    pub hs_steps: u32,
    /// Steps for unreliable (low-similarity) queries.
    #[arg(long, default_value_t = Hierarchical::INDOOR.ls_steps)]
    pub ls_steps: u32,
    /// Training ground truth, to check that the similarity file belongs to the predictions.
    #[arg(long)]
    pub train_gt: Option<PathBuf>,
    /// Retrieval radius d_th (m) of the similarity file, for the consistency check.
    #[arg(long)]
    pub dth: Option<f64>,
    /// Fail (instead of warning) when the similarity file cannot belong to the predictions.
    #[arg(long)]
    pub strict: bool,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also evaluate each sequence (the first folder of the image names) on its own: a table
    /// per sequence, or `by_sequence` in the JSON.
    #[arg(long)]
    pub by_sequence: bool,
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

impl EvalArgs {
    /// The files the flags name.
    pub fn files(&self) -> EvalFiles {
        EvalFiles {
            gt: self.gt.clone(),
            predictions: self.predictions.clone(),
            similarity: self.similarity.clone(),
            refined: self.refined.clone(),
        }
    }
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
            bail!("--refined {n}= is given twice");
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

/// Runs `hrapr eval`.
pub fn run(args: EvalArgs) -> Result<String> {
    let mut stdout = String::new();
    let gamma = args.gamma.resolve(args.calibration.as_deref())?;
    let scene = load(&args.files())?;
    let schedule = Hierarchical {
        gamma,
        hs_steps: args.hs_steps,
        ls_steps: args.ls_steps,
    };
    let has_sim = scene.scores.is_some();
    let mut report = scene.evaluate(has_sim.then_some(schedule))?;
    let mut consistency = None;
    match (&args.train_gt, args.dth, &scene.scores) {
        (Some(train), Some(dth), Some(scores)) => {
            let train = read_pose_file(train).with_context(|| "reading --train-gt")?;
            let train: Vec<_> = train.iter().map(|e| e.pose).collect();
            let c = check_similarity(&train, &scene.predictions, &scene.names, scores, dth);
            if !c.consistent() {
                if args.strict {
                    bail!("{}", c.summary(dth));
                }
                report.warnings.push(c.summary(dth));
            }
            consistency = Some(c);
        }
        (Some(_), None, _) | (None, Some(_), _) => {
            bail!("the consistency check needs both --train-gt and --dth")
        }
        (Some(_), Some(_), None) => bail!("the consistency check needs --similarity"),
        _ if args.strict => bail!("--strict needs --train-gt, --dth and --similarity"),
        _ => {}
    }
    for w in &report.warnings {
        tracing::warn!("{w}");
    }
    let by_sequence = if args.by_sequence {
        let schedule = has_sim.then_some(schedule);
        scene
            .by_sequence()
            .into_iter()
            .map(|(seq, s)| Ok((seq, s.evaluate(schedule)?)))
            .collect::<Result<BTreeMap<_, _>>>()?
    } else {
        BTreeMap::new()
    };
    if args.json {
        let mut v = serde_json::to_value(&report)?;
        if let Some(c) = consistency {
            v["consistency"] = serde_json::to_value(c)?;
        }
        if args.by_sequence {
            v["by_sequence"] = serde_json::to_value(&by_sequence)?;
        }
        let _ = writeln!(stdout, "{}", serde_json::to_string_pretty(&v)?);
    } else {
        let _ = write!(stdout, "{}", table(&report));
        for (seq, r) in &by_sequence {
            let name = if seq.is_empty() { "(no folder)" } else { seq };
            let _ = write!(stdout, "\nsequence {name}: {}", table(r));
        }
    }
    Ok(stdout)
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
