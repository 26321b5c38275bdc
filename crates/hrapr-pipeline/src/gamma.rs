//! γ chosen on calibration queries (no test labels; `hrapr gamma`), and where `eval` and
//! `refine` take γ from: a number, or that choice read back.

use crate::util::Record;
use anyhow::{bail, Context, Result};
use hrapr_eval::gamma::{choose_gamma, GammaChoice};
use hrapr_eval::scene::{errors, SceneInputs, Source};
use hrapr_io::pose_file::read_pose_file;
use hrapr_io::similarity::read_similarity_file;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Where the threshold γ of `eval` and `refine` comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum GammaSource {
    /// This threshold, within 0..1.
    Value(f64),
    /// The choice [`write_choice`] wrote to this file (`hrapr gamma --out`).
    Calibrated(PathBuf),
}

impl Default for GammaSource {
    /// The paper's indoor γ.
    fn default() -> Self {
        GammaSource::Value(hrapr_eval::scene::Hierarchical::INDOOR.gamma)
    }
}

impl GammaSource {
    /// The threshold: the number (checked), or γ of the calibration file.
    pub fn resolve(&self) -> Result<f64> {
        match self {
            GammaSource::Value(g) if (0.0..=1.0).contains(g) => Ok(*g),
            GammaSource::Value(g) => bail!("γ = {g} is not within 0..1"),
            GammaSource::Calibrated(p) => Ok(read_choice(p)?.gamma),
        }
    }
}

/// Reads a choice written by `hrapr gamma --out`.
pub fn read_choice(path: &Path) -> Result<GammaChoice> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let c: GammaChoice = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a γ choice of `hrapr gamma`", path.display()))?;
    if !(0.0..=1.0).contains(&c.gamma) {
        bail!("{}: gamma {} is not within 0..1", path.display(), c.gamma);
    }
    Ok(c)
}

/// γ by the rule for the queries of three files, aligned by image name to the ground truth.
pub fn choose(gt: &Path, predictions: &Path, similarity: &Path) -> Result<GammaChoice> {
    let inputs = SceneInputs {
        gt: Source {
            path: gt.to_path_buf(),
            data: read_pose_file(gt)?,
        },
        predictions: Source {
            path: predictions.to_path_buf(),
            data: read_pose_file(predictions)?,
        },
        similarity: Some(Source {
            path: similarity.to_path_buf(),
            data: read_similarity_file(similarity)?,
        }),
        refined: BTreeMap::new(),
    };
    let scene = inputs.align()?;
    let scores = scene.scores.clone().unwrap_or_default();
    choose_gamma(&scores, &errors(&scene.predictions, &scene.gt)).with_context(|| {
        format!(
            "{}: no γ separates the {} calibration queries (too few, or their errors are all equal)",
            similarity.display(),
            scores.len()
        )
    })
}

/// The calibration queries' files γ is chosen from.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CalibrationFiles {
    /// Their ground truth.
    pub gt: PathBuf,
    /// The APR's poses of them.
    pub predictions: PathBuf,
    /// Their similarity scores.
    pub similarity: PathBuf,
}

/// What the record of a written choice keeps (as `hrapr gamma`'s flags name it).
#[derive(serde::Serialize)]
struct GammaRecord<'a> {
    #[serde(flatten)]
    files: &'a CalibrationFiles,
    out: &'a Path,
}

/// γ chosen on `files`, logged.
pub fn choose_logged(files: &CalibrationFiles) -> Result<GammaChoice> {
    let c = choose(&files.gt, &files.predictions, &files.similarity)?;
    tracing::info!(
        "γ = {:.4} ({}): over {} calibration queries, keeps {:.1} % — {:.1} % of those within the median {:.3} m and {:.1} % of the others (J = {:.3})",
        c.gamma,
        c.rule.describe(),
        c.count,
        100.0 * c.retained,
        100.0 * c.tpr,
        c.median_t_m,
        100.0 * c.fpr,
        c.youden_j
    );
    Ok(c)
}

/// Chooses γ on `files` and writes the choice to `out` as JSON (what `--gamma auto
/// --calibration FILE` reads); reused when made from these files, unless `overwrite`.
pub fn write_choice(files: &CalibrationFiles, out: &Path, overwrite: bool) -> Result<()> {
    let record = Record::beside(
        out,
        "gamma",
        &GammaRecord { files, out },
        &[
            ("the ground truth", &files.gt),
            ("the predictions", &files.predictions),
            ("the similarity scores", &files.similarity),
        ],
    )?;
    if record.reuse(&[out], overwrite) {
        return Ok(());
    }
    let text = serde_json::to_string_pretty(&choose_logged(files)?)?;
    hrapr_io::atomic::write_bytes_atomically(out, text)?;
    record.done()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_given_gamma_is_within_0_and_1() {
        assert_eq!(GammaSource::Value(0.9).resolve().unwrap(), 0.9);
        assert!(GammaSource::Value(1.5).resolve().is_err());
        assert!(GammaSource::Calibrated("/nonexistent/gamma.json".into())
            .resolve()
            .is_err());
    }
}
