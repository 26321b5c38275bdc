//! `hrapr sweep` and `hrapr iterations`: the paper's Fig. 5 and Fig. 4 for one scene.

use crate::eval::{load, EvalFiles};
use crate::util::{parse_refined, Record};
use anyhow::{bail, Result};
use clap::Args;
use hrapr_eval::iterations::curves;
use hrapr_eval::plot::{save, IterationsFigure, SweepFigure};
use hrapr_eval::sweep::{gamma_grid, sweep, to_csv};
use std::fmt::Write as _;
use std::path::PathBuf;

/// Arguments of `hrapr sweep`.
#[derive(Args, Debug, serde::Serialize)]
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
    #[arg(long, default_value_t = 100)]
    pub intervals: usize,
    /// A γ to mark on the plot.
    #[arg(long)]
    pub gamma: Option<f64>,
    /// Output stem: writes STEM.csv, STEM.png and STEM.svg.
    #[arg(long)]
    pub out: PathBuf,
    /// Plot title.
    #[arg(long, default_value = "γ sweep")]
    pub title: String,
    /// Redo outputs that already exist.
    #[arg(long)]
    #[serde(skip)]
    pub overwrite: bool,
}

fn eval_files(
    gt: PathBuf,
    predictions: PathBuf,
    similarity: PathBuf,
    refined: Vec<(u32, PathBuf)>,
) -> EvalFiles {
    EvalFiles {
        gt,
        predictions,
        similarity: Some(similarity),
        refined,
    }
}

/// Runs `hrapr sweep`.
pub fn run_sweep(a: SweepArgs) -> Result<String> {
    let mut stdout = String::new();
    if a.intervals == 0 {
        bail!("--intervals must be at least 1");
    }
    let csv = a.out.with_extension("csv");
    let (png, svg) = (a.out.with_extension("png"), a.out.with_extension("svg"));
    let record = Record::beside(
        &csv,
        "sweep",
        &a,
        &[
            ("the ground truth", &a.gt),
            ("the predictions", &a.predictions),
            ("the similarity file", &a.similarity),
        ],
    )?;
    if record.reuse(&[&csv, &png, &svg], a.overwrite) {
        return Ok(stdout);
    }
    let scene = load(&eval_files(a.gt, a.predictions, a.similarity, Vec::new()))?;
    let points = sweep(&scene, &gamma_grid(a.intervals));
    hrapr_io::atomic::write_bytes_atomically(&csv, to_csv(&points))?;
    save(
        &SweepFigure {
            title: a.title,
            points: &points,
            gamma: a.gamma,
        },
        &a.out,
    )?;
    let _ = write!(stdout, "{}", to_csv(&points));
    tracing::info!(
        "wrote {}, {} and {}",
        csv.display(),
        png.display(),
        svg.display()
    );
    record.done()?;
    Ok(stdout)
}

/// Arguments of `hrapr iterations`.
#[derive(Args, Debug, serde::Serialize)]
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
    #[arg(long, default_value = "APR")]
    pub title: String,
    /// Redo outputs that already exist.
    #[arg(long)]
    #[serde(skip)]
    pub overwrite: bool,
}

/// Runs `hrapr iterations`.
pub fn run_iterations(a: IterationsArgs) -> Result<String> {
    let mut stdout = String::new();
    let json = a.out.with_extension("json");
    let mut inputs = vec![
        ("the ground truth".to_string(), a.gt.clone()),
        ("the predictions".to_string(), a.predictions.clone()),
        ("the similarity file".to_string(), a.similarity.clone()),
    ];
    for (n, f) in &a.refined {
        inputs.push((format!("the refined poses after {n} steps"), f.clone()));
    }
    let named: Vec<(&str, &std::path::Path)> = inputs
        .iter()
        .map(|(n, p)| (n.as_str(), p.as_path()))
        .collect();
    let record = Record::beside(&json, "iterations", &a, &named)?;
    if record.reuse(
        &[
            &json,
            &a.out.with_extension("png"),
            &a.out.with_extension("svg"),
        ],
        a.overwrite,
    ) {
        return Ok(stdout);
    }
    let scene = load(&eval_files(a.gt, a.predictions, a.similarity, a.refined))?;
    let c = curves(&scene, a.gamma);
    let text = serde_json::to_string_pretty(&c)?;
    hrapr_io::atomic::write_bytes_atomically(&json, &text)?;
    let title = format!(
        "{}: median error vs refinement iterations (γ = {})",
        a.title, a.gamma
    );
    save(&IterationsFigure { title, curves: &c }, &a.out)?;
    let _ = writeln!(stdout, "{text}");
    record.done()?;
    Ok(stdout)
}
