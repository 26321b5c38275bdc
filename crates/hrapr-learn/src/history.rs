//! The figures of a training run: one [`EpochRecord`] per epoch, kept in the checkpoint while
//! the run goes and written to the model folder's `history.csv` when it ends.

use std::path::Path;

use hrapr_geometry::{quantile_sorted, rotation_error_deg, translation_error_m, Pose};
use serde::{Deserialize, Serialize};

use crate::LearnError;

/// One epoch's figures (a row of `history.csv`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// Epoch number, from 1.
    pub epoch: usize,
    /// Mean weighted loss over the epoch's batches.
    pub loss: f64,
    /// Mean position loss `Lx` (normalised units).
    pub loss_position: f64,
    /// Mean rotation loss `Lq`.
    pub loss_rotation: f64,
    /// `sx` at the end of the epoch.
    pub sx: f64,
    /// `sq` at the end of the epoch.
    pub sq: f64,
    /// Median translation error on the test split (m), NaN without one.
    #[serde(with = "crate::checkpoint::nan_as_null")]
    pub val_median_t_m: f64,
    /// Median rotation error on the test split (°), NaN without one.
    #[serde(with = "crate::checkpoint::nan_as_null")]
    pub val_median_r_deg: f64,
}

/// Median translation and rotation errors of predictions against ground truth.
pub fn median_errors(pred: &[Pose], gt: &[Pose]) -> (f64, f64) {
    if pred.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let sorted = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        quantile_sorted(&v, 0.5)
    };
    let t = pred.iter().zip(gt).map(|(p, g)| translation_error_m(p, g));
    let r = pred.iter().zip(gt).map(|(p, g)| rotation_error_deg(p, g));
    (sorted(t.collect()), sorted(r.collect()))
}

pub(crate) fn write_history(path: &Path, history: &[EpochRecord]) -> Result<(), LearnError> {
    let mut s = String::from(
        "epoch,loss,loss_position,loss_rotation,sx,sq,val_median_t_m,val_median_r_deg\n",
    );
    for r in history {
        s.push_str(&format!(
            "{},{:.6},{:.6},{:.6},{:.4},{:.4},{:.4},{:.3}\n",
            r.epoch,
            r.loss,
            r.loss_position,
            r.loss_rotation,
            r.sx,
            r.sq,
            r.val_median_t_m,
            r.val_median_r_deg
        ));
    }
    Ok(hrapr_io::atomic::write_bytes_atomically(path, s)?)
}

/// Reads `history.csv` of a model folder.
pub fn read_history(path: &Path) -> Result<Vec<EpochRecord>, LearnError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| LearnError::file(path, format!("cannot read: {e}")))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let v: Vec<f64> = line
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| LearnError::file(path, format!("line {}: {e}", i + 1)))?;
        if v.len() != 8 {
            return Err(LearnError::file(
                path,
                format!("line {}: expected 8 fields, found {}", i + 1, v.len()),
            ));
        }
        out.push(EpochRecord {
            epoch: v[0] as usize,
            loss: v[1],
            loss_position: v[2],
            loss_rotation: v[3],
            sx: v[4],
            sq: v[5],
            val_median_t_m: v[6],
            val_median_r_deg: v[7],
        });
    }
    Ok(out)
}
