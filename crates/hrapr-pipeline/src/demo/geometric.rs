//! The demo's geometric rows: the geometric step alone from the APR's poses and after the
//! escalating schedule, their time per query, and the inliers as the final pose's confidence.

use super::DemoPaths;
use crate::refine::RefineRecord;
use crate::refine_dir::LiveRun;
use anyhow::{Context, Result};
use hrapr_eval::auroc::auroc;
use hrapr_eval::metrics::Metrics;
use hrapr_eval::scene::AlignedScene;
use hrapr_geometry::PoseError;
use hrapr_io::pose_file::read_pose_file;
use std::collections::HashMap;
use std::path::Path;

/// A refined pose counts as wrong beyond this for the confidence's AUROC (m, °).
pub const CONFIDENT_WITHIN: (f64, f64) = (0.05, 5.0);

/// A run that ends with the geometric step.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct GeometricRow {
    /// Its metrics.
    #[serde(flatten)]
    pub metrics: Metrics,
    /// Field steps per query before the geometric step.
    pub avg_steps: f64,
    /// Wall time per query: the field's steps and the geometric step (ms).
    pub ms_per_query: f64,
    /// Queries whose geometric pose passed the inlier threshold.
    pub accepted: usize,
}

/// The inlier count as the confidence of the final pose.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct GeometricConfidence {
    /// AUROC of the inliers for refined poses worse than [`CONFIDENT_WITHIN`] (after the
    /// escalating schedule and the geometric step); `None` when all are good or all bad.
    pub auroc: Option<f64>,
    /// Refined poses worse than that.
    pub wrong: usize,
}

/// One query's geometric step as its CSV says.
#[derive(Debug, Clone, Copy)]
pub(super) struct GeometricQuery {
    pub(super) accepted: bool,
    pub(super) inliers: f64,
    pub(super) ms: f64,
}

/// The rows of a run's `*_geometric.csv`, by query name.
pub(super) fn read_csv(path: &Path) -> Result<HashMap<String, GeometricQuery>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = HashMap::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || anyhow::anyhow!("{}:{}: not a geometric row", path.display(), i + 1);
        if f.len() != 8 {
            return Err(bad());
        }
        let num = |s: &str| s.parse::<f64>().map_err(|_| bad());
        out.insert(
            f[0].to_string(),
            GeometricQuery {
                accepted: f[2] == "true",
                inliers: num(f[3])?,
                ms: num(f[7])?,
            },
        );
    }
    Ok(out)
}

/// The field steps each query of a live run took (its losses CSV's `steps`).
pub(super) fn steps_of(path: &Path) -> Result<HashMap<String, f64>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .skip(1)
        .map(|(i, line)| {
            let mut f = line.split(',');
            let name = f.next().unwrap_or_default().to_string();
            let steps = f
                .next()
                .and_then(|s| s.parse::<f64>().ok())
                .with_context(|| format!("{}:{}: no step count", path.display(), i + 1))?;
            Ok((name, steps))
        })
        .collect()
}

/// One run that ends with the geometric step, read for the scene's queries.
pub(super) struct GeometricRun {
    errors: Vec<hrapr_geometry::PoseError>,
    rows: HashMap<String, GeometricQuery>,
    /// Field steps per query and the field's time per step (ms), when the field ran first.
    field: Option<(HashMap<String, f64>, f64)>,
}

impl GeometricRun {
    fn read(
        scene: &AlignedScene,
        poses: &Path,
        csv: &Path,
        field: Option<(&Path, &Path)>,
    ) -> Result<Self> {
        let field = match field {
            Some((losses, record)) => Some((
                steps_of(losses)?,
                RefineRecord::read(record)?.s_per_step * 1e3,
            )),
            None => None,
        };
        Ok(GeometricRun {
            errors: errors_of(scene, poses)?,
            rows: read_csv(csv)?,
            field,
        })
    }

    /// Its row over the queries `idx` of `scene`.
    fn row(&self, scene: &AlignedScene, idx: &[usize]) -> Result<GeometricRow> {
        let picked: Vec<_> = idx.iter().map(|&i| self.errors[i]).collect();
        let (mut ms, mut steps, mut accepted) = (0.0, 0.0, 0);
        for &i in idx {
            let n = &scene.names[i];
            let q = self
                .rows
                .get(n)
                .with_context(|| format!("no geometric row for `{n}`"))?;
            let (s, per_step) = self.field.as_ref().map_or((0.0, 0.0), |(by, ms)| {
                (by.get(n).copied().unwrap_or(0.0), *ms)
            });
            ms += q.ms + s * per_step;
            steps += s;
            accepted += q.accepted as usize;
        }
        let k = idx.len().max(1) as f64;
        Ok(GeometricRow {
            metrics: Metrics::from_errors(&picked).context("no query")?,
            avg_steps: steps / k,
            ms_per_query: ms / k,
            accepted,
        })
    }
}

/// The demo's three runs that end with the geometric step.
pub(super) struct GeometricRuns {
    alone: GeometricRun,
    escalate: GeometricRun,
    hierarchical: GeometricRun,
}

/// The rows of [`GeometricRuns`] over some queries.
#[derive(Debug, Clone, Copy)]
pub(super) struct GeometricRows {
    pub(super) alone: GeometricRow,
    pub(super) escalate: GeometricRow,
    pub(super) hierarchical: GeometricRow,
}

impl GeometricRuns {
    pub(super) fn read(d: &DemoPaths, scene: &AlignedScene) -> Result<Self> {
        let (g, e, h, r) = (
            d.refine_geometric(),
            d.refine_escalate_geometric(),
            d.refine_hierarchical_geometric(),
            d.refine(),
        );
        let esc = LiveRun::Escalate;
        Ok(GeometricRuns {
            alone: GeometricRun::read(scene, &g.uniform(0), &g.geometric(&g.uniform(0)), None)?,
            escalate: GeometricRun::read(
                scene,
                &e.uniform(0),
                &e.geometric(&e.uniform(0)),
                Some((&r.live_losses(esc), &r.live_record(esc))),
            )?,
            hierarchical: GeometricRun::read(
                scene,
                &h.live(esc),
                &h.geometric(&h.live(esc)),
                Some((&h.live_losses(esc), &h.live_record(esc))),
            )?,
        })
    }

    /// The rows over the queries `idx` of `scene`.
    pub(super) fn rows(&self, scene: &AlignedScene, idx: &[usize]) -> Result<GeometricRows> {
        Ok(GeometricRows {
            alone: self.alone.row(scene, idx)?,
            escalate: self.escalate.row(scene, idx)?,
            hierarchical: self.hierarchical.row(scene, idx)?,
        })
    }

    /// The inliers after the escalating schedule as a detector of wrong final poses.
    pub(super) fn confidence(&self, scene: &AlignedScene) -> Result<GeometricConfidence> {
        let (errs, csv) = (&self.escalate.errors, &self.escalate.rows);
        let mut scores = Vec::with_capacity(errs.len());
        for n in &scene.names {
            scores.push(
                csv.get(n)
                    .with_context(|| format!("no geometric row for `{n}`"))?
                    .inliers,
            );
        }
        let (t, r) = CONFIDENT_WITHIN;
        let bad: Vec<bool> = errs.iter().map(|e| !e.within(t, r)).collect();
        Ok(GeometricConfidence {
            auroc: auroc(&scores, &bad),
            wrong: bad.iter().filter(|b| **b).count(),
        })
    }
}
/// The errors of a pose file's poses for `scene`'s queries, in its order.
pub(super) fn errors_of(scene: &AlignedScene, path: &Path) -> Result<Vec<PoseError>> {
    let poses = read_pose_file(path)?;
    scene
        .names
        .iter()
        .zip(&scene.gt)
        .map(|(n, g)| {
            let p = poses
                .get(n)
                .with_context(|| format!("{} has no pose for `{n}`", path.display()))?;
            Ok(PoseError::between(p, g))
        })
        .collect()
}
