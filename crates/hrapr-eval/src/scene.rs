//! One scene's evaluation: the APR alone, HR-APR's filter, each refinement budget alone and the
//! hierarchical schedule (reliable queries take the `hs` refinement, the rest the `ls` one).

use crate::metrics::Metrics;
use crate::uncertainty::Detection;
use crate::EvalError;
use hrapr_geometry::{Pose, PoseError};
use hrapr_io::{PoseList, SimilarityList};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// A pose file with the path it came from (for error messages).
#[derive(Debug, Clone)]
pub struct Source<T> {
    /// Where it was read from.
    pub path: PathBuf,
    /// The contents.
    pub data: T,
}

/// The inputs of one scene.
#[derive(Debug, Clone)]
pub struct SceneInputs {
    /// Test ground truth; its images are the queries, in its order.
    pub gt: Source<PoseList>,
    /// APR predictions.
    pub predictions: Source<PoseList>,
    /// Similarity scores S of the predictions.
    pub similarity: Option<Source<SimilarityList>>,
    /// Refined poses by number of refinement steps.
    pub refined: BTreeMap<u32, Source<PoseList>>,
}

use hrapr_uncertainty::schedule::reliable;
/// The hierarchical schedule: the one definition, beside S.
pub use hrapr_uncertainty::schedule::Hierarchical;

/// The filter's result: the retained (reliable) queries.
#[derive(Debug, Clone, Serialize)]
pub struct FilterReport {
    /// Share of queries retained, 0..1.
    pub retained: f64,
    /// Number retained.
    pub retained_count: usize,
    /// Metrics of the retained queries (`None` when none is retained).
    #[serde(flatten)]
    pub metrics: Option<Metrics>,
}

/// The hierarchical schedule's result.
#[derive(Debug, Clone, Serialize)]
pub struct HierarchicalReport {
    /// Metrics over all queries.
    #[serde(flatten)]
    pub metrics: Metrics,
    /// Average refinement steps per query.
    pub avg_steps: f64,
    /// Steps spent in all.
    pub total_steps: u64,
    /// Number of reliable queries (refined with `hs_steps`).
    pub hs_count: usize,
}

/// Everything `hrapr eval` reports for a scene.
#[derive(Debug, Clone, Serialize)]
pub struct SceneReport {
    /// Number of queries.
    pub queries: usize,
    /// The APR alone.
    pub original: Metrics,
    /// The filter (with a similarity file).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub filter: Option<FilterReport>,
    /// S as a detector of good predictions (with a similarity file).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<Detection>,
    /// The hierarchical schedule (with a similarity file and refined files).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hierarchical: Option<HierarchicalReport>,
    /// Each refined file alone, by its number of steps.
    pub refined: BTreeMap<u32, Metrics>,
    /// The schedule used.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub schedule: Option<Hierarchical>,
    /// Non-fatal findings (extra entries in a file, consistency warnings).
    pub warnings: Vec<String>,
}

/// Per-query data of a scene, aligned to the ground truth's order.
#[derive(Debug, Clone)]
pub struct AlignedScene {
    /// Query names.
    pub names: Vec<String>,
    /// Ground truth.
    pub gt: Vec<Pose>,
    /// Predictions.
    pub predictions: Vec<Pose>,
    /// Scores, when a similarity file was given.
    pub scores: Option<Vec<f64>>,
    /// Refined poses by steps.
    pub refined: BTreeMap<u32, Vec<Pose>>,
    /// Extra entries found in the other files.
    pub warnings: Vec<String>,
}

fn align_poses(
    gt: &Source<PoseList>,
    other: &Source<PoseList>,
    warnings: &mut Vec<String>,
) -> Result<Vec<Pose>, EvalError> {
    let poses = other
        .data
        .aligned_to(gt.data.iter().map(|e| e.name.as_str()))
        .map_err(|name| EvalError::Missing {
            path: other.path.clone(),
            name,
            reference: gt.path.clone(),
        })?;
    let extra = other.data.len() - gt.data.len().min(other.data.len());
    if other.data.len() != gt.data.len() {
        warnings.push(format!(
            "{}: {extra} entries are not queries of {} and are ignored",
            other.path.display(),
            gt.path.display()
        ));
    }
    Ok(poses)
}

impl SceneInputs {
    /// Aligns every file to the ground truth's queries; a query missing anywhere is an error.
    pub fn align(&self) -> Result<AlignedScene, EvalError> {
        let mut warnings = Vec::new();
        let names: Vec<String> = self.gt.data.iter().map(|e| e.name.clone()).collect();
        let gt: Vec<Pose> = self.gt.data.iter().map(|e| e.pose).collect();
        if gt.is_empty() {
            return Err(EvalError::Input(format!(
                "{}: no queries",
                self.gt.path.display()
            )));
        }
        let predictions = align_poses(&self.gt, &self.predictions, &mut warnings)?;
        let scores = match &self.similarity {
            None => None,
            Some(s) => {
                let mut v = Vec::with_capacity(names.len());
                for n in &names {
                    v.push(s.data.get(n).ok_or_else(|| EvalError::Missing {
                        path: s.path.clone(),
                        name: n.clone(),
                        reference: self.gt.path.clone(),
                    })?);
                }
                if s.data.len() != names.len() {
                    warnings.push(format!(
                        "{}: {} entries are not queries of {} and are ignored",
                        s.path.display(),
                        s.data.len().saturating_sub(names.len()),
                        self.gt.path.display()
                    ));
                }
                Some(v)
            }
        };
        let mut refined = BTreeMap::new();
        for (steps, src) in &self.refined {
            refined.insert(*steps, align_poses(&self.gt, src, &mut warnings)?);
        }
        Ok(AlignedScene {
            names,
            gt,
            predictions,
            scores,
            refined,
            warnings,
        })
    }
}

/// Errors of `poses` against `gt`.
pub fn errors(poses: &[Pose], gt: &[Pose]) -> Vec<PoseError> {
    poses
        .iter()
        .zip(gt)
        .map(|(p, g)| PoseError::between(p, g))
        .collect()
}

/// The sequence an image belongs to: the first folder of its name, as the datasets are
/// distributed (`seq-05` for 7Scenes' `seq-05/frame-000000.color.png`, `seq2` for Cambridge's
/// `seq2/frame00001.png`); `None` for a name without a folder.
///
/// ```
/// use hrapr_eval::scene::sequence_of;
/// assert_eq!(sequence_of("seq-05/frame-000000.color.png"), Some("seq-05"));
/// assert_eq!(sequence_of("frame00001.png"), None);
/// ```
pub fn sequence_of(name: &str) -> Option<&str> {
    name.split_once('/')
        .map(|(s, _)| s)
        .filter(|s| !s.is_empty())
}

impl AlignedScene {
    /// The queries of each sequence ([`sequence_of`]; names without a folder under `""`) as
    /// scenes of their own, in the queries' order, with every file's poses and scores for them.
    pub fn by_sequence(&self) -> BTreeMap<String, AlignedScene> {
        let mut groups: BTreeMap<String, Vec<usize>> = BTreeMap::new();
        for (i, n) in self.names.iter().enumerate() {
            groups
                .entry(sequence_of(n).unwrap_or("").to_string())
                .or_default()
                .push(i);
        }
        let pick = |v: &[Pose], idx: &[usize]| idx.iter().map(|&i| v[i]).collect::<Vec<_>>();
        groups
            .into_iter()
            .map(|(seq, idx)| {
                let scene = AlignedScene {
                    names: idx.iter().map(|&i| self.names[i].clone()).collect(),
                    gt: pick(&self.gt, &idx),
                    predictions: pick(&self.predictions, &idx),
                    scores: self
                        .scores
                        .as_ref()
                        .map(|s| idx.iter().map(|&i| s[i]).collect()),
                    refined: self
                        .refined
                        .iter()
                        .map(|(n, p)| (*n, pick(p, &idx)))
                        .collect(),
                    warnings: Vec::new(),
                };
                (seq, scene)
            })
            .collect()
    }

    /// Whether query `i` is reliable (`S ≥ γ`); all are unreliable without scores.
    pub fn reliable(&self, gamma: f64) -> Vec<bool> {
        match &self.scores {
            Some(s) => s.iter().map(|&v| reliable(v, gamma)).collect(),
            None => vec![false; self.names.len()],
        }
    }

    /// Evaluates the scene under `schedule` (used where scores/refinements are present).
    pub fn evaluate(&self, schedule: Option<Hierarchical>) -> Result<SceneReport, EvalError> {
        let original_err = errors(&self.predictions, &self.gt);
        let original = Metrics::from_errors(&original_err).expect("queries are not empty");
        let mut report = SceneReport {
            queries: self.names.len(),
            original,
            filter: None,
            uncertainty: self
                .scores
                .as_ref()
                .and_then(|s| Detection::of(s, &original_err)),
            hierarchical: None,
            refined: self
                .refined
                .iter()
                .map(|(s, p)| {
                    (
                        *s,
                        Metrics::from_errors(&errors(p, &self.gt)).expect("not empty"),
                    )
                })
                .collect(),
            schedule,
            warnings: self.warnings.clone(),
        };
        let (Some(sched), Some(_)) = (schedule, &self.scores) else {
            return Ok(report);
        };
        let reliable = self.reliable(sched.gamma);
        let kept: Vec<PoseError> = original_err
            .iter()
            .zip(&reliable)
            .filter(|(_, r)| **r)
            .map(|(e, _)| *e)
            .collect();
        report.filter = Some(FilterReport {
            retained: kept.len() as f64 / self.names.len() as f64,
            retained_count: kept.len(),
            metrics: Metrics::from_errors(&kept),
        });
        if self.refined.is_empty() {
            return Ok(report);
        }
        let need = |steps: u32| {
            self.refined.get(&steps).ok_or_else(|| {
                EvalError::Input(format!(
                    "the hierarchical schedule needs refined poses after {steps} steps (`--refined {steps}=FILE`)"
                ))
            })
        };
        let (hs, ls) = (need(sched.hs_steps)?, need(sched.ls_steps)?);
        let poses: Vec<Pose> = reliable
            .iter()
            .enumerate()
            .map(|(i, &r)| if r { hs[i] } else { ls[i] })
            .collect();
        let hs_count = reliable.iter().filter(|r| **r).count();
        let total_steps = hs_count as u64 * sched.hs_steps as u64
            + (self.names.len() - hs_count) as u64 * sched.ls_steps as u64;
        report.hierarchical = Some(HierarchicalReport {
            metrics: Metrics::from_errors(&errors(&poses, &self.gt)).expect("not empty"),
            avg_steps: total_steps as f64 / self.names.len() as f64,
            total_steps,
            hs_count,
        });
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrapr_io::pose_file::parse_pose_file;
    use hrapr_io::similarity::parse_similarity_file;
    use std::path::Path;

    fn src<T>(p: &str, data: T) -> Source<T> {
        Source {
            path: PathBuf::from(p),
            data,
        }
    }

    fn poses(text: &str) -> PoseList {
        parse_pose_file(text, Path::new("x")).unwrap()
    }

    #[test]
    fn hierarchical_picks_by_score() {
        let gt = poses("a 0 0 0 1 0 0 0\nb 0 0 0 1 0 0 0\n");
        let pred = poses("a 1 0 0 1 0 0 0\nb 2 0 0 1 0 0 0\n");
        let r10 = poses("a 0.1 0 0 1 0 0 0\nb 0.2 0 0 1 0 0 0\n");
        let r50 = poses("a 0.01 0 0 1 0 0 0\nb 0.02 0 0 1 0 0 0\n");
        let sim = parse_similarity_file("a 0.97\nb 0.5\n", Path::new("s")).unwrap();
        let inputs = SceneInputs {
            gt: src("gt", gt),
            predictions: src("pred", pred),
            similarity: Some(src("s", sim)),
            refined: [(10, src("r10", r10)), (50, src("r50", r50))]
                .into_iter()
                .collect(),
        };
        let rep = inputs
            .align()
            .unwrap()
            .evaluate(Some(Hierarchical {
                gamma: 0.97,
                hs_steps: 10,
                ls_steps: 50,
            }))
            .unwrap();
        let f = rep.filter.unwrap();
        assert_eq!((f.retained, f.retained_count), (0.5, 1));
        assert_eq!(f.metrics.unwrap().median_t_m, 1.0);
        let h = rep.hierarchical.unwrap();
        // a (reliable) takes r10: 0.1; b takes r50: 0.02.
        assert!((h.metrics.median_t_m - 0.06).abs() < 1e-12);
        assert_eq!((h.avg_steps, h.total_steps, h.hs_count), (30.0, 60, 1));
        assert_eq!(rep.original.median_t_m, 1.5);
    }

    #[test]
    fn each_sequence_is_evaluated_on_its_own_queries() {
        let gt = poses("s1/a 0 0 0 1 0 0 0\ns2/b 0 0 0 1 0 0 0\ns1/c 0 0 0 1 0 0 0\n");
        let pred = poses("s1/a 1 0 0 1 0 0 0\ns2/b 4 0 0 1 0 0 0\ns1/c 3 0 0 1 0 0 0\n");
        let r10 = poses("s1/a 0.1 0 0 1 0 0 0\ns2/b 0.4 0 0 1 0 0 0\ns1/c 0.3 0 0 1 0 0 0\n");
        let sim = parse_similarity_file("s1/a 0.99\ns2/b 0.2\ns1/c 0.5\n", Path::new("s")).unwrap();
        let scene = SceneInputs {
            gt: src("gt", gt),
            predictions: src("pred", pred),
            similarity: Some(src("s", sim)),
            refined: [(10, src("r10", r10))].into_iter().collect(),
        }
        .align()
        .unwrap();
        let by = scene.by_sequence();
        assert_eq!(by.keys().collect::<Vec<_>>(), ["s1", "s2"]);
        let s1 = &by["s1"];
        assert_eq!(s1.names, ["s1/a", "s1/c"]);
        assert_eq!(s1.scores.as_deref(), Some(&[0.99, 0.5][..]));
        let rep = s1.evaluate(None).unwrap();
        assert_eq!(rep.original.median_t_m, 2.0); // 1 and 3 m
        assert!((rep.refined[&10].median_t_m - 0.2).abs() < 1e-12);
        let rep2 = by["s2"].evaluate(None).unwrap();
        assert_eq!((rep2.queries, rep2.original.median_t_m), (1, 4.0));
    }

    #[test]
    fn hierarchical_needs_both_refinements() {
        let p = || poses("a 0 0 0 1 0 0 0\n");
        let inputs = SceneInputs {
            gt: src("gt", p()),
            predictions: src("pred", p()),
            similarity: Some(src(
                "s",
                parse_similarity_file("a 0.99\n", Path::new("s")).unwrap(),
            )),
            refined: [(10, src("r10", p()))].into_iter().collect(),
        };
        let e = inputs
            .align()
            .unwrap()
            .evaluate(Some(Hierarchical {
                gamma: 0.9,
                hs_steps: 10,
                ls_steps: 50,
            }))
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "the hierarchical schedule needs refined poses after 50 steps (`--refined 50=FILE`)"
        );
    }

    #[test]
    fn missing_query_is_an_error_naming_both_files() {
        let inputs = SceneInputs {
            gt: src("test_gt.txt", poses("a 0 0 0 1 0 0 0\nb 0 0 0 1 0 0 0\n")),
            predictions: src("predict.txt", poses("a 0 0 0 1 0 0 0\nc 0 0 0 1 0 0 0\n")),
            similarity: None,
            refined: BTreeMap::new(),
        };
        assert_eq!(
            inputs.align().unwrap_err().to_string(),
            "predict.txt: image `b` of test_gt.txt is missing"
        );
    }
}
