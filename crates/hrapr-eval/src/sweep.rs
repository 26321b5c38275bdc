//! The γ sweep of the paper's Fig. 5: as γ grows, the share of retained predictions falls and
//! their mean errors, normalised by the unfiltered means, should fall with it.

use crate::metrics::Metrics;
use crate::scene::{errors, AlignedScene};
use hrapr_geometry::PoseError;
use serde::Serialize;
use std::fmt::Write;

/// One γ of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SweepPoint {
    /// The threshold.
    pub gamma: f64,
    /// Share of queries with S ≥ γ.
    pub retained: f64,
    /// Number of them.
    pub retained_count: usize,
    /// Mean translation error of the retained queries over that of all queries (`None` when
    /// none is retained).
    pub norm_mean_t: Option<f64>,
    /// The same for rotation.
    pub norm_mean_r: Option<f64>,
    /// Median translation error of the retained queries, metres.
    pub median_t_m: Option<f64>,
    /// Median rotation error of the retained queries, degrees.
    pub median_r_deg: Option<f64>,
}

/// Sweeps γ over `gammas` for the APR predictions of `scene` (which must have scores).
pub fn sweep(scene: &AlignedScene, gammas: &[f64]) -> Vec<SweepPoint> {
    let err = errors(&scene.predictions, &scene.gt);
    let all = Metrics::from_errors(&err).expect("scene has queries");
    let scores = scene.scores.as_deref().unwrap_or(&[]);
    gammas
        .iter()
        .map(|&g| {
            let kept: Vec<PoseError> = err
                .iter()
                .zip(scores)
                .filter(|(_, s)| **s >= g)
                .map(|(e, _)| *e)
                .collect();
            let m = Metrics::from_errors(&kept);
            SweepPoint {
                gamma: g,
                retained: kept.len() as f64 / err.len() as f64,
                retained_count: kept.len(),
                norm_mean_t: m.map(|m| m.mean_t_m / all.mean_t_m),
                norm_mean_r: m.map(|m| m.mean_r_deg / all.mean_r_deg),
                median_t_m: m.map(|m| m.median_t_m),
                median_r_deg: m.map(|m| m.median_r_deg),
            }
        })
        .collect()
}

/// `n + 1` evenly spaced thresholds from 0 to 1.
pub fn gamma_grid(n: usize) -> Vec<f64> {
    (0..=n).map(|i| i as f64 / n as f64).collect()
}

/// The sweep as CSV (empty cells where nothing is retained).
pub fn to_csv(points: &[SweepPoint]) -> String {
    let mut s = String::from(
        "gamma,retained,retained_count,norm_mean_t,norm_mean_r,median_t_m,median_r_deg\n",
    );
    let o = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
    for p in points {
        let _ = writeln!(
            s,
            "{:.4},{:.6},{},{},{},{},{}",
            p.gamma,
            p.retained,
            p.retained_count,
            o(p.norm_mean_t),
            o(p.norm_mean_r),
            o(p.median_t_m),
            o(p.median_r_deg)
        );
    }
    s
}
