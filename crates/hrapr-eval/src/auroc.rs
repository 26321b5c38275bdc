//! How well the similarity score detects bad predictions: the area under the ROC curve of
//! "S is low" as a detector of "the prediction is worse than (0.25 m, 5°)" — the probability
//! that a random bad prediction scores lower than a random good one (ties count half).

/// AUROC of low `scores` detecting `bad` items (Mann–Whitney U with mid-ranks for ties).
/// `None` when there is no bad or no good item.
///
/// ```
/// // Bad predictions all score below good ones: a perfect detector.
/// let s = [0.1, 0.2, 0.9, 0.95];
/// let bad = [true, true, false, false];
/// assert_eq!(hrapr_eval::auroc::auroc(&s, &bad), Some(1.0));
/// ```
pub fn auroc(scores: &[f64], bad: &[bool]) -> Option<f64> {
    assert_eq!(scores.len(), bad.len(), "one flag per score");
    let n_bad = bad.iter().filter(|b| **b).count();
    let n_good = bad.len() - n_bad;
    if n_bad == 0 || n_good == 0 {
        return None;
    }
    // Sum of the good items' mid-ranks (1-based) in ascending score order.
    let rank_sum_good: f64 = average_ranks(scores)
        .iter()
        .zip(bad)
        .filter(|(_, b)| !**b)
        .map(|(r, _)| r)
        .sum();
    // U counts (good, bad) pairs where the good item scores higher.
    let u = rank_sum_good - (n_good * (n_good + 1)) as f64 / 2.0;
    Some(u / (n_good as f64 * n_bad as f64))
}

/// Average (1-based) ranks in ascending order, ties sharing the mean of their ranks.
pub(crate) fn average_ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut ranks = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        let mid = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            ranks[k] = mid;
        }
        i = j + 1;
    }
    ranks
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn pairs(scores: &[f64], bad: &[bool]) -> f64 {
        let (mut num, mut den) = (0.0, 0.0);
        for (i, &bi) in bad.iter().enumerate() {
            for (j, &bj) in bad.iter().enumerate() {
                if bi && !bj {
                    den += 1.0;
                    num += if scores[i] < scores[j] {
                        1.0
                    } else if scores[i] == scores[j] {
                        0.5
                    } else {
                        0.0
                    };
                }
            }
        }
        num / den
    }

    proptest! {
        #[test]
        fn equals_the_pairwise_definition(v in proptest::collection::vec((0u8..6, any::<bool>()), 2..60)) {
            // Few distinct scores, so ties are common.
            let scores: Vec<f64> = v.iter().map(|(s, _)| *s as f64 / 5.0).collect();
            let bad: Vec<bool> = v.iter().map(|(_, b)| *b).collect();
            match auroc(&scores, &bad) {
                Some(a) => prop_assert!((a - pairs(&scores, &bad)).abs() < 1e-12),
                None => prop_assert!(bad.iter().all(|b| *b) || bad.iter().all(|b| !*b)),
            }
        }
    }

    #[test]
    fn reversed_and_uninformative_detectors() {
        assert_eq!(
            auroc(&[0.9, 0.8, 0.1, 0.2], &[true, true, false, false]),
            Some(0.0)
        );
        assert_eq!(
            auroc(&[0.5, 0.5, 0.5, 0.5], &[true, false, true, false]),
            Some(0.5)
        );
        assert_eq!(auroc(&[0.5, 0.6], &[false, false]), None);
    }
}
