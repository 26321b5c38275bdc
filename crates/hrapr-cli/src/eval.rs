//! `hrapr eval`: one scene's evaluation, as a table or JSON.

use crate::parse::parse_refined;
use crate::parse::GammaArg;
use anyhow::bail;
use clap::Args;
use hrapr_pipeline::eval::{run as evaluate, ConsistencyCheck, EvalFiles, EvalSettings};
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
    #[arg(long, default_value_t = GammaArg::default())]
    pub gamma: GammaArg,
    /// With --gamma auto: the choice written by `hrapr gamma --out`.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Refined poses after N steps, as N=FILE (repeatable).
    #[arg(long = "refined", value_parser = parse_refined)]
    pub refined: Vec<(u32, PathBuf)>,
    /// Steps for reliable (high-similarity) queries in the hierarchical schedule.
    #[arg(long, default_value_t = EvalSettings::default().hs_steps)]
    pub hs_steps: u32,
    /// Steps for unreliable (low-similarity) queries.
    #[arg(long, default_value_t = EvalSettings::default().ls_steps)]
    pub ls_steps: u32,
    /// Training ground truth, to check that the similarity file belongs to the predictions.
    #[arg(long, requires = "dth")]
    pub train_gt: Option<PathBuf>,
    /// Retrieval radius d_th (m) of the similarity file, for the consistency check.
    #[arg(long, requires = "train_gt")]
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

/// Runs `hrapr eval`; returns what it prints.
pub fn run(a: EvalArgs) -> anyhow::Result<String> {
    let consistency = match (a.train_gt, a.dth) {
        (Some(train_gt), Some(dth)) => {
            if a.similarity.is_none() {
                bail!("the consistency check needs --similarity");
            }
            Some(ConsistencyCheck {
                train_gt,
                dth,
                strict: a.strict,
            })
        }
        _ if a.strict => bail!("--strict needs --train-gt, --dth and --similarity"),
        _ => None,
    };
    let settings = EvalSettings {
        gamma: a.gamma.source(a.calibration.as_deref())?,
        hs_steps: a.hs_steps,
        ls_steps: a.ls_steps,
        consistency,
        by_sequence: a.by_sequence,
    };
    let files = EvalFiles {
        gt: a.gt,
        predictions: a.predictions,
        similarity: a.similarity,
        refined: a.refined,
    };
    let evaluation = evaluate(&settings, &files)?;
    Ok(if a.json {
        serde_json::to_string_pretty(&evaluation.json()?)? + "\n"
    } else {
        evaluation.tables()
    })
}
