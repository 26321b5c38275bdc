//! Does a similarity file belong to a prediction file? A score is 0 exactly when no training
//! position lies within d_th of the predicted position, so the zero pattern of the scores can
//! be checked against the training poses without any image or embedding.

use hrapr_geometry::Pose;
use hrapr_uncertainty::index::{GridIndex, RadiusSearch};
use serde::Serialize;

/// Distances this close to d_th are not counted either way: the scores may have been computed
/// in float32, whose rounding at a few metres is ~1e-7 m.
pub const BOUNDARY_TOLERANCE_M: f64 = 1e-5;

/// One query whose score contradicts the training poses.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Contradiction {
    /// Query name.
    pub name: String,
    /// Its score.
    pub score: f64,
    /// Distance from its predicted position to the nearest training position within
    /// 2·d_th (`None` when there is none that close).
    pub nearest_m: Option<f64>,
}

/// The check's outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConsistencyReport {
    /// Queries checked.
    pub checked: usize,
    /// Queries with score 0 although a training position is within d_th.
    pub zero_with_neighbours: usize,
    /// Queries with a non-zero score although no training position is within d_th.
    pub nonzero_without_neighbours: usize,
    /// The first few contradictions, for the message.
    pub examples: Vec<Contradiction>,
}

impl ConsistencyReport {
    /// Whether the similarity file can belong to the predictions.
    pub fn consistent(&self) -> bool {
        self.zero_with_neighbours == 0 && self.nonzero_without_neighbours == 0
    }

    /// A one-paragraph summary for users.
    pub fn summary(&self, dth: f64) -> String {
        if self.consistent() {
            return format!(
                "similarity scores agree with the training poses at d_th = {dth} m ({} queries)",
                self.checked
            );
        }
        let ex: Vec<String> = self
            .examples
            .iter()
            .map(|c| match c.nearest_m {
                Some(d) => format!(
                    "`{}` (S = {}, nearest training pose {d:.3} m)",
                    c.name, c.score
                ),
                None => format!(
                    "`{}` (S = {}, no training pose within {:.2} m)",
                    c.name,
                    c.score,
                    2.0 * dth
                ),
            })
            .collect();
        format!(
            "the similarity file cannot belong to these predictions at d_th = {dth} m: {} of {} queries score 0 although a training pose is within d_th, {} score non-zero although none is; e.g. {}",
            self.zero_with_neighbours,
            self.checked,
            self.nonzero_without_neighbours,
            ex.join(", ")
        )
    }
}

/// Checks the zero/non-zero pattern of `scores` (aligned with `predictions`) against the
/// training positions.
pub fn check_similarity(
    train: &[Pose],
    predictions: &[Pose],
    names: &[String],
    scores: &[f64],
    dth: f64,
) -> ConsistencyReport {
    let positions: Vec<[f64; 3]> = train.iter().map(|p| p.centre.coords.into()).collect();
    let index = GridIndex::new(&positions, dth);
    let mut buf = Vec::new();
    let mut report = ConsistencyReport {
        checked: predictions.len(),
        zero_with_neighbours: 0,
        nonzero_without_neighbours: 0,
        examples: Vec::new(),
    };
    for ((p, name), &s) in predictions.iter().zip(names).zip(scores) {
        let c: [f64; 3] = p.centre.coords.into();
        buf.clear();
        index.within(c, 2.0 * dth, &mut buf);
        let nearest = buf
            .iter()
            .map(|&i| {
                let q = positions[i as usize];
                ((q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2) + (q[2] - c[2]).powi(2)).sqrt()
            })
            .min_by(f64::total_cmp);
        let clearly_inside = nearest.is_some_and(|d| d < dth - BOUNDARY_TOLERANCE_M);
        let clearly_outside = nearest.is_none_or(|d| d > dth + BOUNDARY_TOLERANCE_M);
        let bad = if s == 0.0 && clearly_inside {
            report.zero_with_neighbours += 1;
            true
        } else if s != 0.0 && clearly_outside {
            report.nonzero_without_neighbours += 1;
            true
        } else {
            false
        };
        if bad && report.examples.len() < 3 {
            report.examples.push(Contradiction {
                name: name.clone(),
                score: s,
                nearest_m: nearest,
            });
        }
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrapr_geometry::nalgebra::{Point3, UnitQuaternion};

    #[test]
    fn detects_both_kinds() {
        let at = |x: f64| Pose::new(Point3::new(x, 0.0, 0.0), UnitQuaternion::identity());
        let train = [at(0.0)];
        let preds = [at(0.1), at(1.0), at(0.1), at(1.0)];
        let names: Vec<String> = ["a", "b", "c", "d"].map(String::from).to_vec();
        let ok = check_similarity(&train, &preds, &names, &[0.9, 0.0, 0.8, 0.0], 0.2);
        assert!(ok.consistent());
        let bad = check_similarity(&train, &preds, &names, &[0.0, 0.7, 0.8, 0.0], 0.2);
        assert_eq!(
            (bad.zero_with_neighbours, bad.nonzero_without_neighbours),
            (1, 1)
        );
        assert_eq!(bad.examples[0].name, "a");
        assert!(bad.summary(0.2).contains("1 of 4 queries score 0"));
    }
}
