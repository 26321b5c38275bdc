//! The demo's rows per test sequence: the refined queries' medians for each sequence they come
//! from (`seq-02/…`), so that a report shows where refinement pays (a sequence near the
//! training views) and where no start lies within the field's reach (one that leaves them).

use super::geometric::{errors_of, GeometricRow, GeometricRuns};
use anyhow::Result;
use hrapr_eval::metrics::Metrics;
use hrapr_eval::scene::{errors, sequence_of, AlignedScene};
use hrapr_geometry::PoseError;
use std::collections::BTreeMap;
use std::path::Path;

/// One test sequence's rows, over the refined queries from it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SequenceRow {
    /// The sequence (the first folder of its images' names).
    pub sequence: String,
    /// Its refined queries.
    pub queries: usize,
    /// The APR alone.
    pub original: Metrics,
    /// Up to 50 steps everywhere.
    pub uniform_50: Metrics,
    /// The escalating schedule.
    pub escalate: Metrics,
    /// The retrieval fallback's starts (with `--fallback`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fallback_starts: Option<Metrics>,
    /// Up to 50 steps from the fallback's starts.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fallback_uniform_50: Option<Metrics>,
    /// The geometric step alone from the APR's poses.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub geometric: Option<GeometricRow>,
    /// The escalating schedule, then the geometric step.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub escalate_geometric: Option<GeometricRow>,
    /// Reliable queries: the geometric step alone; the others: the escalating schedule, then it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hierarchical_geometric: Option<GeometricRow>,
}

/// The pose files of the runs a row holds, each with a pose for every query of the scene.
pub(super) struct SequenceRuns<'a> {
    /// Up to 50 steps everywhere.
    pub uniform_50: &'a Path,
    /// The escalating schedule.
    pub escalate: &'a Path,
    /// The fallback's starts and 50 steps from them.
    pub fallback: Option<(&'a Path, &'a Path)>,
    /// The runs that end with the geometric step.
    pub geometric: Option<&'a GeometricRuns>,
}

/// A row per test sequence of `scene`'s queries, in name order; none when the queries come
/// from a single sequence (or have no folder), where the demo's table already is that row.
pub(super) fn sequence_rows(scene: &AlignedScene, runs: &SequenceRuns) -> Result<Vec<SequenceRow>> {
    let mut groups: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, n) in scene.names.iter().enumerate() {
        groups
            .entry(sequence_of(n).unwrap_or(""))
            .or_default()
            .push(i);
    }
    if groups.len() < 2 || groups.contains_key("") {
        return Ok(Vec::new());
    }
    let original = errors(&scene.predictions, &scene.gt);
    let uniform = errors_of(scene, runs.uniform_50)?;
    let escalate = errors_of(scene, runs.escalate)?;
    let fallback = match runs.fallback {
        Some((starts, refined)) => Some((errors_of(scene, starts)?, errors_of(scene, refined)?)),
        None => None,
    };
    let pick = |all: &[PoseError], idx: &[usize]| -> Metrics {
        let some: Vec<PoseError> = idx.iter().map(|&i| all[i]).collect();
        Metrics::from_errors(&some).expect("a group holds a query")
    };
    groups
        .into_iter()
        .map(|(seq, idx)| {
            let geo = runs.geometric.map(|g| g.rows(scene, &idx)).transpose()?;
            Ok(SequenceRow {
                sequence: seq.to_string(),
                queries: idx.len(),
                original: pick(&original, &idx),
                uniform_50: pick(&uniform, &idx),
                escalate: pick(&escalate, &idx),
                fallback_starts: fallback.as_ref().map(|(s, _)| pick(s, &idx)),
                fallback_uniform_50: fallback.as_ref().map(|(_, r)| pick(r, &idx)),
                geometric: geo.map(|g| g.alone),
                escalate_geometric: geo.map(|g| g.escalate),
                hierarchical_geometric: geo.map(|g| g.hierarchical),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrapr_geometry::Pose;
    use hrapr_io::pose_file::{write_pose_file, NamedPose, PoseList};
    use nalgebra::{Point3, UnitQuaternion};

    fn at(x: f64) -> Pose {
        Pose::new(Point3::new(x, 0.0, 0.0), UnitQuaternion::identity())
    }

    fn write(path: &Path, names: &[String], xs: &[f64]) {
        let list = PoseList::from_entries(names.iter().zip(xs).map(|(n, &x)| NamedPose {
            name: n.clone(),
            pose: at(x),
        }))
        .unwrap();
        write_pose_file(path, &list).unwrap();
    }

    /// Two sequences, the runs' translation errors chosen per query: each row's medians are
    /// those of its own queries.
    #[test]
    fn each_sequence_gets_the_medians_of_its_queries() {
        let dir = tempfile::tempdir().unwrap();
        let names: Vec<String> = ["seq-02/a", "seq-01/b", "seq-02/c", "seq-01/d", "seq-02/e"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let scene = AlignedScene {
            names: names.clone(),
            gt: vec![at(0.0); 5],
            predictions: [1.0, 2.0, 3.0, 8.0, 5.0].map(at).to_vec(),
            scores: None,
            refined: Default::default(),
            warnings: Vec::new(),
        };
        let (uni, esc) = (dir.path().join("u.txt"), dir.path().join("e.txt"));
        write(&uni, &names, &[0.1, 0.2, 0.3, 0.6, 0.5]);
        write(&esc, &names, &[0.5, 0.4, 0.3, 0.0, 0.1]);
        let runs = SequenceRuns {
            uniform_50: &uni,
            escalate: &esc,
            fallback: None,
            geometric: None,
        };
        let rows = sequence_rows(&scene, &runs).unwrap();
        let seqs: Vec<&str> = rows.iter().map(|r| r.sequence.as_str()).collect();
        assert_eq!(seqs, ["seq-01", "seq-02"]);
        assert_eq!((rows[0].queries, rows[1].queries), (2, 3));
        // seq-01 holds b and d (the middle two's mean), seq-02 a, c and e.
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(rows[0].original.median_t_m, 5.0));
        assert!(close(rows[1].original.median_t_m, 3.0));
        assert!(close(rows[1].original.mean_t_m, 3.0));
        assert!(close(rows[0].uniform_50.median_t_m, 0.4));
        assert!(close(rows[1].uniform_50.median_t_m, 0.3));
        assert!(close(rows[0].escalate.median_t_m, 0.2));
        assert!(close(rows[1].escalate.median_t_m, 0.3));
        assert!(rows[0].fallback_starts.is_none());
        // One sequence: no rows; a pose missing from a run: an error naming it.
        let one = AlignedScene {
            names: vec!["seq-01/a".into()],
            gt: vec![at(0.0)],
            predictions: vec![at(1.0)],
            ..scene.clone()
        };
        assert!(sequence_rows(&one, &runs).unwrap().is_empty());
        write(&esc, &names[..4], &[0.5, 0.4, 0.3, 0.2]);
        let err = sequence_rows(&scene, &runs).unwrap_err().to_string();
        assert!(err.contains("e.txt") && err.contains("seq-02/e"), "{err}");
    }
}
