//! `hrapr gamma`: γ chosen on calibration queries, written or printed.

use clap::Args;
use hrapr_pipeline::gamma::{choose_logged, write_choice, CalibrationFiles};
use std::path::PathBuf;

/// Arguments of `hrapr gamma`.
#[derive(Args, Debug)]
pub struct GammaArgs {
    /// Ground truth of the calibration queries (e.g. `<model>/calibration/holdout_gt.txt`).
    #[arg(long)]
    pub gt: PathBuf,
    /// The APR's poses of them (`<model>/calibration/holdout_predictions.txt`).
    #[arg(long)]
    pub predictions: PathBuf,
    /// Their similarity scores (`hrapr score` against a database without them).
    #[arg(long)]
    pub similarity: PathBuf,
    /// Write the choice here as JSON (what `--gamma auto --calibration FILE` reads); printed
    /// otherwise.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Recompute when --out exists.
    #[arg(long)]
    pub overwrite: bool,
}

/// Runs `hrapr gamma`; returns what it prints (the choice, without --out).
pub fn run(a: GammaArgs) -> anyhow::Result<String> {
    let files = CalibrationFiles {
        gt: a.gt,
        predictions: a.predictions,
        similarity: a.similarity,
    };
    match &a.out {
        Some(out) => {
            write_choice(&files, out, a.overwrite)?;
            Ok(String::new())
        }
        None => Ok(serde_json::to_string_pretty(&choose_logged(&files)?)? + "\n"),
    }
}
