//! How well the similarity score S works as a detector of good predictions: AUROC and Spearman
//! rank correlation against the translation and rotation errors, and the risk–coverage curve
//! (median error of the queries kept by a threshold, against the share kept).
//!
//! Positives are the queries whose error is at most the scene's median error (numpy's median:
//! the mean of the two middle values for an even count); a useful score ranks positives higher.

use crate::auroc::{auroc, average_ranks};
use crate::metrics::quantile_sorted;
use hrapr_geometry::PoseError;
use serde::{Deserialize, Serialize};

/// S as a detector of good predictions, over one set of queries. Keys are the JSON interface of
/// `hrapr eval --json` (`uncertainty`) and of the demo's summary.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Number of queries.
    pub count: usize,
    /// AUROC of S for "translation error ≤ the median" (1: S ranks every such query above the
    /// others, 0.5: no better than chance; ties count one half). `None` when undefined.
    pub auroc_t: Option<f64>,
    /// The same for the rotation error.
    pub auroc_r: Option<f64>,
    /// Spearman rank correlation of S with the translation error (a useful score is negative).
    pub spearman_t: Option<f64>,
    /// The same for the rotation error.
    pub spearman_r: Option<f64>,
}

impl Detection {
    /// The detector figures of `scores` for queries with `errors` (one per score); `None` for an
    /// empty set.
    ///
    /// ```
    /// use hrapr_eval::uncertainty::Detection;
    /// use hrapr_geometry::PoseError;
    /// let e = |t, r| PoseError { translation_m: t, rotation_deg: r };
    /// let errors = [e(0.1, 1.0), e(0.2, 2.0), e(1.0, 9.0), e(2.0, 30.0)];
    /// // The two best predictions score highest: a perfect detector.
    /// let d = Detection::of(&[0.99, 0.97, 0.5, 0.0], &errors).unwrap();
    /// assert_eq!((d.auroc_t, d.auroc_r), (Some(1.0), Some(1.0)));
    /// assert_eq!(d.spearman_t, Some(-1.0));
    /// ```
    pub fn of(scores: &[f64], errors: &[PoseError]) -> Option<Self> {
        assert_eq!(scores.len(), errors.len(), "one error per score");
        if scores.is_empty() {
            return None;
        }
        let t: Vec<f64> = errors.iter().map(|e| e.translation_m).collect();
        let r: Vec<f64> = errors.iter().map(|e| e.rotation_deg).collect();
        Some(Self {
            count: scores.len(),
            auroc_t: auroc_below_median(scores, &t),
            auroc_r: auroc_below_median(scores, &r),
            spearman_t: spearman(scores, &t),
            spearman_r: spearman(scores, &r),
        })
    }

    /// [`Detection::of`] over only the queries that retrieved something (S > 0): what the
    /// embeddings add beyond retrieval coming back empty.
    pub fn of_retrieved(scores: &[f64], errors: &[PoseError]) -> Option<Self> {
        let (s, e): (Vec<f64>, Vec<PoseError>) = scores
            .iter()
            .zip(errors)
            .filter(|(s, _)| **s > 0.0)
            .map(|(s, e)| (*s, *e))
            .unzip();
        Self::of(&s, &e)
    }
}

/// AUROC of high `scores` detecting `error ≤ median(error)`.
fn auroc_below_median(scores: &[f64], error: &[f64]) -> Option<f64> {
    let mut sorted = error.to_vec();
    sorted.sort_by(f64::total_cmp);
    let median = quantile_sorted(&sorted, 0.5);
    // `auroc` measures low scores detecting its flagged items: flag the negatives.
    let negative: Vec<bool> = error.iter().map(|e| *e > median).collect();
    auroc(scores, &negative)
}

/// Spearman rank correlation: the Pearson correlation of the average ranks. `None` for fewer
/// than two items or when either side is constant.
///
/// ```
/// use hrapr_eval::uncertainty::spearman;
/// assert_eq!(spearman(&[1.0, 2.0, 3.0], &[10.0, 20.0, 300.0]), Some(1.0));
/// assert_eq!(spearman(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]), None);
/// ```
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    assert_eq!(x.len(), y.len(), "paired values");
    if x.len() < 2 {
        return None;
    }
    let (rx, ry) = (average_ranks(x), average_ranks(y));
    let n = x.len() as f64;
    let (mx, my) = (rx.iter().sum::<f64>() / n, ry.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in rx.iter().zip(&ry) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

/// One point of a risk–coverage curve: the queries with `S ≥ threshold`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CoveragePoint {
    /// The threshold (one of the scores).
    pub threshold: f64,
    /// Share of queries kept, 0..1.
    pub coverage: f64,
    /// Number kept.
    pub count: usize,
    /// Median translation error of the kept queries, metres.
    pub median_t_m: f64,
    /// Median rotation error of the kept queries, degrees.
    pub median_r_deg: f64,
}

/// The risk–coverage curve of `scores`: one point per distinct score, from the highest (fewest
/// queries kept) to the lowest (all kept). A useful score gives a median error that grows with
/// the coverage.
///
/// ```
/// use hrapr_eval::uncertainty::risk_coverage;
/// use hrapr_geometry::PoseError;
/// let e = |t| PoseError { translation_m: t, rotation_deg: 10.0 * t };
/// let c = risk_coverage(&[0.9, 0.9, 0.5, 0.0], &[e(0.25), e(0.75), e(1.0), e(2.0)]);
/// assert_eq!(c.len(), 3); // ties are kept or dropped together
/// assert_eq!((c[0].count, c[0].median_t_m), (2, 0.5));
/// assert_eq!((c[2].coverage, c[2].median_t_m), (1.0, 0.875));
/// ```
pub fn risk_coverage(scores: &[f64], errors: &[PoseError]) -> Vec<CoveragePoint> {
    assert_eq!(scores.len(), errors.len(), "one error per score");
    let mut idx: Vec<usize> = (0..scores.len()).collect();
    idx.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let n = scores.len() as f64;
    let mut out = Vec::new();
    let (mut t, mut r) = (Vec::new(), Vec::new());
    let mut i = 0;
    while i < idx.len() {
        let s = scores[idx[i]];
        while i < idx.len() && scores[idx[i]] == s {
            let e = errors[idx[i]];
            let at = t.partition_point(|v: &f64| *v < e.translation_m);
            t.insert(at, e.translation_m);
            let at = r.partition_point(|v: &f64| *v < e.rotation_deg);
            r.insert(at, e.rotation_deg);
            i += 1;
        }
        out.push(CoveragePoint {
            threshold: s,
            coverage: t.len() as f64 / n,
            count: t.len(),
            median_t_m: quantile_sorted(&t, 0.5),
            median_r_deg: quantile_sorted(&r, 0.5),
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn err(t: f64, r: f64) -> PoseError {
        PoseError {
            translation_m: t,
            rotation_deg: r,
        }
    }

    /// Spearman's textbook formula 1 − 6Σd²/(n(n²−1)), valid without ties.
    fn spearman_no_ties(x: &[f64], y: &[f64]) -> f64 {
        let rank = |v: &[f64]| -> Vec<f64> {
            v.iter()
                .map(|a| 1.0 + v.iter().filter(|b| *b < a).count() as f64)
                .collect()
        };
        let (rx, ry) = (rank(x), rank(y));
        let n = x.len() as f64;
        let d2: f64 = rx.iter().zip(&ry).map(|(a, b)| (a - b) * (a - b)).sum();
        1.0 - 6.0 * d2 / (n * (n * n - 1.0))
    }

    proptest! {
        #[test]
        fn spearman_matches_the_textbook_formula(v in prop::collection::vec((0u32..1_000_000, 0u32..1_000_000), 3..60)) {
            let mut x: Vec<f64> = v.iter().map(|p| p.0 as f64).collect();
            let mut y: Vec<f64> = v.iter().map(|p| p.1 as f64).collect();
            // Make the values distinct (the textbook formula assumes no ties).
            for (i, a) in x.iter_mut().enumerate() { *a += i as f64 * 1e-7; }
            for (i, a) in y.iter_mut().enumerate() { *a -= i as f64 * 1e-7; }
            let s = spearman(&x, &y).unwrap();
            prop_assert!((s - spearman_no_ties(&x, &y)).abs() < 1e-9);
        }

        #[test]
        fn risk_coverage_ends_at_all_queries(v in prop::collection::vec((0u8..5, 0.0f64..3.0), 1..50)) {
            let scores: Vec<f64> = v.iter().map(|p| p.0 as f64 / 4.0).collect();
            let errors: Vec<PoseError> = v.iter().map(|p| err(p.1, 2.0 * p.1)).collect();
            let c = risk_coverage(&scores, &errors);
            let last = c.last().unwrap();
            prop_assert_eq!(last.count, v.len());
            let mut t: Vec<f64> = errors.iter().map(|e| e.translation_m).collect();
            t.sort_by(f64::total_cmp);
            prop_assert!((last.median_t_m - quantile_sorted(&t, 0.5)).abs() < 1e-12);
            // Each point is exactly the set S ≥ threshold.
            for p in &c {
                prop_assert_eq!(p.count, scores.iter().filter(|s| **s >= p.threshold).count());
            }
        }
    }

    #[test]
    fn auroc_uses_the_median_as_the_cut_and_counts_ties_half() {
        // Even count: median of 1, 2, 3, 4 is 2.5; positives are the errors 1 and 2.
        let errors = [err(1.0, 1.0), err(2.0, 4.0), err(3.0, 2.0), err(4.0, 3.0)];
        let d = Detection::of(&[0.9, 0.8, 0.7, 0.6], &errors).unwrap();
        assert_eq!(d.auroc_t, Some(1.0));
        // Rotation: positives 1° (S 0.9) and 2° (S 0.7); negatives 3° (0.6), 4° (0.8):
        // pairs won (0.9>0.6, 0.9>0.8, 0.7>0.6) = 3 of 4.
        assert_eq!(d.auroc_r, Some(0.75));
        // All scores equal: chance, not undefined.
        let d = Detection::of(&[0.5; 4], &errors).unwrap();
        assert_eq!(d.auroc_t, Some(0.5));
        assert_eq!(d.spearman_t, None);
    }

    #[test]
    fn retrieved_drops_zero_scores() {
        let errors = [err(1.0, 1.0), err(2.0, 2.0), err(3.0, 3.0)];
        let d = Detection::of_retrieved(&[0.0, 0.9, 0.8], &errors).unwrap();
        assert_eq!(d.count, 2);
        assert_eq!(d.auroc_t, Some(1.0));
        assert!(Detection::of_retrieved(&[0.0, 0.0], &errors[..2]).is_none());
    }
}
