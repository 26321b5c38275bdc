//! `hrapr sweep` and `hrapr iterations`: the paper's Fig. 5 and Fig. 4 for one scene.

use crate::parse::parse_refined;
use clap::Args;
use hrapr_pipeline::figures::{
    run_iterations, run_sweep, FigureFiles, IterationsSettings, SweepSettings,
};
use std::path::PathBuf;

/// Arguments of `hrapr sweep`.
#[derive(Args, Debug)]
pub struct SweepArgs {
    /// Test ground truth.
    #[arg(long)]
    pub gt: PathBuf,
    /// APR predictions.
    #[arg(long)]
    pub predictions: PathBuf,
    /// Similarity scores.
    #[arg(long)]
    pub similarity: PathBuf,
    /// Number of γ intervals between 0 and 1.
    #[arg(long, default_value_t = SweepSettings::default().intervals)]
    pub intervals: usize,
    /// A γ to mark on the plot.
    #[arg(long)]
    pub gamma: Option<f64>,
    /// Output stem: writes STEM.csv, STEM.png and STEM.svg.
    #[arg(long)]
    pub out: PathBuf,
    /// Plot title.
    #[arg(long, default_value_t = SweepSettings::default().title)]
    pub title: String,
    /// Redo outputs that already exist.
    #[arg(long)]
    pub overwrite: bool,
}

/// Runs `hrapr sweep`; returns the CSV it prints.
pub fn sweep(a: SweepArgs) -> anyhow::Result<String> {
    let settings = SweepSettings {
        intervals: a.intervals,
        gamma: a.gamma,
        title: a.title,
    };
    let files = FigureFiles {
        gt: a.gt,
        predictions: a.predictions,
        similarity: a.similarity,
        refined: Vec::new(),
        out: a.out,
    };
    run_sweep(&settings, &files, a.overwrite)
}

/// Arguments of `hrapr iterations`.
#[derive(Args, Debug)]
pub struct IterationsArgs {
    /// Test ground truth.
    #[arg(long)]
    pub gt: PathBuf,
    /// APR predictions (iteration 0).
    #[arg(long)]
    pub predictions: PathBuf,
    /// Similarity scores.
    #[arg(long)]
    pub similarity: PathBuf,
    /// γ splitting reliable (S ≥ γ) from unreliable queries.
    #[arg(long)]
    pub gamma: f64,
    /// Refined poses after N steps, as N=FILE (repeatable).
    #[arg(long = "refined", value_parser = parse_refined, required = true)]
    pub refined: Vec<(u32, PathBuf)>,
    /// Output stem: writes STEM.json, STEM.png and STEM.svg.
    #[arg(long)]
    pub out: PathBuf,
    /// Plot title prefix (APR · scene).
    #[arg(long, default_value_t = IterationsSettings::default().title)]
    pub title: String,
    /// Redo outputs that already exist.
    #[arg(long)]
    pub overwrite: bool,
}

/// Runs `hrapr iterations`; returns the JSON it prints.
pub fn iterations(a: IterationsArgs) -> anyhow::Result<String> {
    let settings = IterationsSettings {
        gamma: a.gamma,
        title: a.title,
    };
    let files = FigureFiles {
        gt: a.gt,
        predictions: a.predictions,
        similarity: a.similarity,
        refined: a.refined,
        out: a.out,
    };
    run_iterations(&settings, &files, a.overwrite)
}
