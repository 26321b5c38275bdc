//! The paper's Fig. 5 (γ sweep) and Fig. 4 (median error against refinement iterations) for one
//! scene: the numbers as CSV / JSON beside the plots (`hrapr sweep`, `hrapr iterations`).

use crate::eval::{load, EvalFiles};
use crate::util::Record;
use anyhow::{bail, Context, Result};
use hrapr_eval::iterations::curves;
use hrapr_eval::plot::{save, IterationsFigure, SweepFigure};
use hrapr_eval::sweep::{gamma_grid, sweep, to_csv};
use std::path::{Path, PathBuf};

/// How the γ sweep is drawn.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SweepSettings {
    /// Number of γ intervals between 0 and 1 (at least 1).
    pub intervals: usize,
    /// A γ to mark on the plot.
    pub gamma: Option<f64>,
    /// Plot title.
    pub title: String,
}

impl Default for SweepSettings {
    fn default() -> Self {
        Self {
            intervals: 100,
            gamma: None,
            title: "γ sweep".into(),
        }
    }
}

impl SweepSettings {
    /// At least one interval; a marked γ within 0..1.
    pub fn validate(&self) -> Result<()> {
        if self.intervals == 0 {
            bail!("a γ sweep needs at least 1 interval");
        }
        check_gamma(self.gamma)
    }
}

fn check_gamma(gamma: Option<f64>) -> Result<()> {
    match gamma {
        Some(g) if !(0.0..=1.0).contains(&g) => bail!("γ = {g} is not within 0..1"),
        _ => Ok(()),
    }
}

/// The files a figure reads, and the stem it writes (`STEM.csv` or `STEM.json`, `STEM.png`,
/// `STEM.svg`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FigureFiles {
    /// Test ground truth.
    pub gt: PathBuf,
    /// APR predictions (iteration 0).
    pub predictions: PathBuf,
    /// Similarity scores.
    pub similarity: PathBuf,
    /// Refined poses after N steps (the iterations figure's points).
    pub refined: Vec<(u32, PathBuf)>,
    /// Output stem.
    pub out: PathBuf,
}

impl FigureFiles {
    fn eval_files(&self) -> EvalFiles {
        EvalFiles {
            gt: self.gt.clone(),
            predictions: self.predictions.clone(),
            similarity: Some(self.similarity.clone()),
            refined: self.refined.clone(),
        }
    }

    fn inputs(&self) -> Vec<(String, PathBuf)> {
        let mut inputs = vec![
            ("the ground truth".to_string(), self.gt.clone()),
            ("the predictions".to_string(), self.predictions.clone()),
            ("the similarity file".to_string(), self.similarity.clone()),
        ];
        for (n, f) in &self.refined {
            inputs.push((format!("the refined poses after {n} steps"), f.clone()));
        }
        inputs
    }

    /// The record beside `written` for this figure's settings and files.
    fn record(
        &self,
        stage: &str,
        settings: &impl serde::Serialize,
        written: &Path,
    ) -> Result<Record> {
        #[derive(serde::Serialize)]
        struct Inputs<'a, S> {
            #[serde(flatten)]
            settings: &'a S,
            #[serde(flatten)]
            files: &'a FigureFiles,
        }
        let inputs = self.inputs();
        let named: Vec<(&str, &Path)> = inputs
            .iter()
            .map(|(n, p)| (n.as_str(), p.as_path()))
            .collect();
        Record::beside(
            written,
            stage,
            &Inputs {
                settings,
                files: self,
            },
            &named,
        )
    }
}

fn read_back(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))
}

/// The γ sweep (Fig. 5): retained share and normalised mean errors for γ from 0 to 1, written
/// as `STEM.csv` and plotted; returns the CSV. A finished sweep of the same inputs and settings
/// is reused unless `overwrite`.
pub fn run_sweep(s: &SweepSettings, files: &FigureFiles, overwrite: bool) -> Result<String> {
    s.validate()?;
    let csv = files.out.with_extension("csv");
    let (png, svg) = (
        files.out.with_extension("png"),
        files.out.with_extension("svg"),
    );
    let record = files.record("sweep", s, &csv)?;
    if record.reuse(&[&csv, &png, &svg], overwrite) {
        return read_back(&csv);
    }
    let scene = load(&files.eval_files())?;
    let points = sweep(&scene, &gamma_grid(s.intervals));
    let text = to_csv(&points);
    hrapr_io::atomic::write_bytes_atomically(&csv, &text)?;
    save(
        &SweepFigure {
            title: s.title.clone(),
            points: &points,
            gamma: s.gamma,
        },
        &files.out,
    )?;
    tracing::info!(
        "wrote {}, {} and {}",
        csv.display(),
        png.display(),
        svg.display()
    );
    record.done()?;
    Ok(text)
}

/// How the iterations figure is drawn.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct IterationsSettings {
    /// γ splitting reliable (S ≥ γ) from unreliable queries.
    pub gamma: f64,
    /// Plot title prefix (APR · scene).
    pub title: String,
}

impl Default for IterationsSettings {
    /// The paper's indoor γ, titled "APR".
    fn default() -> Self {
        Self {
            gamma: hrapr_eval::scene::Hierarchical::INDOOR.gamma,
            title: "APR".into(),
        }
    }
}

impl IterationsSettings {
    /// γ within 0..1.
    pub fn validate(&self) -> Result<()> {
        check_gamma(Some(self.gamma))
    }
}

/// Median error against refinement iterations for reliable and unreliable queries (Fig. 4),
/// written as `STEM.json` and plotted; returns the JSON. Reused as the sweep is.
pub fn run_iterations(
    s: &IterationsSettings,
    files: &FigureFiles,
    overwrite: bool,
) -> Result<String> {
    s.validate()?;
    if files.refined.is_empty() {
        bail!("the iterations figure needs refined poses after at least one step count");
    }
    let json = files.out.with_extension("json");
    let record = files.record("iterations", s, &json)?;
    let written = [
        json.clone(),
        files.out.with_extension("png"),
        files.out.with_extension("svg"),
    ];
    if record.reuse(&written.each_ref().map(PathBuf::as_path), overwrite) {
        return read_back(&json);
    }
    let scene = load(&files.eval_files())?;
    let c = curves(&scene, s.gamma);
    let text = serde_json::to_string_pretty(&c)? + "\n";
    hrapr_io::atomic::write_bytes_atomically(&json, &text)?;
    let title = format!(
        "{}: median error vs refinement iterations (γ = {})",
        s.title, s.gamma
    );
    save(&IterationsFigure { title, curves: &c }, &files.out)?;
    record.done()?;
    Ok(text)
}
