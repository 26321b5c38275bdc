//! γ without test labels: the threshold of S picked on calibration queries — queries whose
//! APR errors are known, such as a training sequence held out of the APR's and E's training and
//! scored against a database of the other sequences.
//!
//! The rule ([`GammaRule::Youden`]): a calibration query is good when its translation error is
//! at most the calibration queries' median (numpy's median); γ is the value of S that maximises
//! Youden's J = TPR − FPR of "S ≥ γ" for "good", over every S the calibration queries take
//! (ties of J go to the lower γ, which keeps more queries). The same rule on the test queries
//! gives the best γ in hindsight.

use crate::metrics::quantile_sorted;
use hrapr_geometry::PoseError;
use serde::{Deserialize, Serialize};

/// How γ is chosen from calibration queries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GammaRule {
    /// Maximise Youden's J of "S ≥ γ" for "translation error ≤ the median".
    Youden,
}

impl GammaRule {
    /// The rule in words, as reports print it.
    pub fn describe(self) -> &'static str {
        match self {
            GammaRule::Youden => {
                "γ maximises Youden's J = TPR − FPR of \"S ≥ γ\" for \"translation error ≤ the median\""
            }
        }
    }
}

/// A γ chosen by a [`GammaRule`], with what it achieves on the queries it was chosen on. Keys are
/// the JSON interface of `hrapr gamma`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GammaChoice {
    /// The rule.
    pub rule: GammaRule,
    /// The threshold: S ≥ γ is reliable.
    pub gamma: f64,
    /// Youden's J at γ.
    pub youden_j: f64,
    /// Share of the good queries with S ≥ γ.
    pub tpr: f64,
    /// Share of the other queries with S ≥ γ.
    pub fpr: f64,
    /// Share of all queries with S ≥ γ.
    pub retained: f64,
    /// Queries it was chosen on.
    pub count: usize,
    /// The median translation error that separates good from bad (m).
    pub median_t_m: f64,
}

/// γ by [`GammaRule::Youden`] for queries with `scores` and `errors` (one per score); `None`
/// when the queries are not all finite, or when no threshold separates anything (fewer than
/// two queries, or every query on one side of the median).
///
/// ```
/// use hrapr_eval::gamma::choose_gamma;
/// use hrapr_geometry::PoseError;
/// let e = |t| PoseError { translation_m: t, rotation_deg: 1.0 };
/// let errors = [e(0.1), e(0.2), e(1.0), e(2.0)];
/// // The two good predictions score 0.97 and above: γ = 0.97 keeps exactly them.
/// let c = choose_gamma(&[0.99, 0.97, 0.96, 0.0], &errors).unwrap();
/// assert_eq!((c.gamma, c.tpr, c.fpr), (0.97, 1.0, 0.0));
/// ```
pub fn choose_gamma(scores: &[f64], errors: &[PoseError]) -> Option<GammaChoice> {
    assert_eq!(scores.len(), errors.len(), "one error per score");
    let t: Vec<f64> = errors.iter().map(|e| e.translation_m).collect();
    if scores.len() < 2 || !scores.iter().chain(&t).all(|x| x.is_finite()) {
        return None;
    }
    let mut sorted = t.clone();
    sorted.sort_by(f64::total_cmp);
    let median = quantile_sorted(&sorted, 0.5);
    let good: Vec<bool> = t.iter().map(|e| *e <= median).collect();
    let positives = good.iter().filter(|g| **g).count();
    let negatives = good.len() - positives;
    if positives == 0 || negatives == 0 {
        return None;
    }
    // Descending S: after the last query of a run of equal scores, the counts above are those
    // of "S ≥ that score".
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let (mut tp, mut fp) = (0usize, 0usize);
    // J·positives·negatives, exact: ties of J are ties, not float rounding.
    let mut best: Option<(i128, f64, usize, usize)> = None;
    for (k, &i) in order.iter().enumerate() {
        if good[i] {
            tp += 1;
        } else {
            fp += 1;
        }
        let run_ends = order.get(k + 1).is_none_or(|&n| scores[n] != scores[i]);
        if !run_ends {
            continue;
        }
        let j = tp as i128 * negatives as i128 - fp as i128 * positives as i128;
        // `>=`: the scan runs towards lower γ, so ties of J end at the lowest γ.
        if best.is_none_or(|(bj, ..)| j >= bj) {
            best = Some((j, scores[i], tp, fp));
        }
    }
    let (_, gamma, tp, fp) = best?;
    Some(GammaChoice {
        rule: GammaRule::Youden,
        gamma,
        youden_j: tp as f64 / positives as f64 - fp as f64 / negatives as f64,
        tpr: tp as f64 / positives as f64,
        fpr: fp as f64 / negatives as f64,
        retained: (tp + fp) as f64 / scores.len() as f64,
        count: scores.len(),
        median_t_m: median,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn errs(t: &[f64]) -> Vec<PoseError> {
        t.iter()
            .map(|&t| PoseError {
                translation_m: t,
                rotation_deg: 0.0,
            })
            .collect()
    }

    /// Every candidate γ tried in turn, counted from scratch.
    fn brute_force(scores: &[f64], t: &[f64]) -> Option<(f64, f64)> {
        let mut sorted = t.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let median = if n % 2 == 1 {
            sorted[n / 2]
        } else {
            0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
        };
        let pos = t.iter().filter(|e| **e <= median).count() as i64;
        let neg = n as i64 - pos;
        if pos == 0 || neg == 0 {
            return None;
        }
        // J scaled by pos·neg, to compare ties exactly.
        let mut best: Option<(i64, f64)> = None;
        for &g in scores {
            let tp = (0..n).filter(|&i| scores[i] >= g && t[i] <= median).count() as i64;
            let fp = (0..n).filter(|&i| scores[i] >= g && t[i] > median).count() as i64;
            let j = tp * neg - fp * pos;
            let better = match best {
                None => true,
                Some((bj, bg)) => j > bj || (j == bj && g < bg),
            };
            if better {
                best = Some((j, g));
            }
        }
        best.map(|(j, g)| (j as f64 / (pos * neg) as f64, g))
    }

    #[test]
    fn ties_of_j_go_to_the_lower_gamma() {
        // γ = 0.9 and γ = 0.5 both keep every good query and no bad one.
        let c = choose_gamma(&[0.95, 0.9, 0.5, 0.4], &errs(&[0.1, 0.2, 5.0, 6.0])).unwrap();
        assert_eq!(c.gamma, 0.9);
        assert_eq!(c.youden_j, 1.0);
        assert_eq!(c.retained, 0.5);
        assert_eq!(c.median_t_m, 0.5 * (0.2 + 5.0));
    }

    #[test]
    fn no_separation_no_gamma() {
        assert!(choose_gamma(&[0.9], &errs(&[0.1])).is_none());
        // Every error equal: all are good, none bad.
        assert!(choose_gamma(&[0.9, 0.8, 0.1], &errs(&[1.0, 1.0, 1.0])).is_none());
        assert!(choose_gamma(&[0.9, f64::NAN], &errs(&[1.0, 2.0])).is_none());
    }

    proptest! {
        #[test]
        fn matches_the_brute_force(
            pairs in prop::collection::vec((0u8..12, 0u8..20), 2..60)
        ) {
            // Coarse values, so that ties of S and of the error happen often.
            let scores: Vec<f64> = pairs.iter().map(|p| p.0 as f64 / 11.0).collect();
            let t: Vec<f64> = pairs.iter().map(|p| p.1 as f64 / 4.0).collect();
            let fast = choose_gamma(&scores, &errs(&t));
            let slow = brute_force(&scores, &t);
            prop_assert_eq!(fast.is_some(), slow.is_some());
            if let (Some(f), Some((j, g))) = (fast, slow) {
                prop_assert!((f.youden_j - j).abs() < 1e-12, "{} vs {}", f.youden_j, j);
                prop_assert_eq!(f.gamma, g);
                prop_assert!((f.tpr - f.fpr - j).abs() < 1e-12);
            }
        }
    }
}
