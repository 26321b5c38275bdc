//! Descriptor matching: mutual nearest neighbours that pass Lowe's ratio test, from one
//! product of the two descriptor matrices.

use crate::features::DIM;

/// A match between a query keypoint and a reference keypoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Index of the query keypoint.
    pub query: usize,
    /// Index of the reference keypoint.
    pub reference: usize,
    /// Euclidean distance between their (unit) descriptors.
    pub distance: f32,
}

/// The mutual nearest neighbours between unit descriptors `query` (`n × DIM`) and `reference`
/// (`m × DIM`) whose nearest distance is below `ratio` × the second nearest (for the query).
pub fn mutual_matches(query: &[f32], reference: &[f32], ratio: f32) -> Vec<Match> {
    let (n, m) = (query.len() / DIM, reference.len() / DIM);
    if n == 0 || m == 0 {
        return Vec::new();
    }
    let mut sim = vec![0f32; n * m];
    // sim = query · referenceᵀ, row-major n × m.
    unsafe {
        matrixmultiply::sgemm(
            n,
            DIM,
            m,
            1.0,
            query.as_ptr(),
            DIM as isize,
            1,
            reference.as_ptr(),
            1,
            DIM as isize,
            0.0,
            sim.as_mut_ptr(),
            m as isize,
            1,
        );
    }
    let mut col_best = vec![(f32::NEG_INFINITY, usize::MAX); m];
    let mut rows = Vec::with_capacity(n);
    for (i, row) in sim.chunks_exact(m).enumerate() {
        let (mut b1, mut b2, mut j1) = (f32::NEG_INFINITY, f32::NEG_INFINITY, 0);
        for (j, &s) in row.iter().enumerate() {
            if s > b1 {
                (b2, b1, j1) = (b1, s, j);
            } else if s > b2 {
                b2 = s;
            }
            if s > col_best[j].0 {
                col_best[j] = (s, i);
            }
        }
        rows.push((j1, b1, b2));
    }
    // Unit vectors: |a − b|² = 2 − 2 a·b.
    let dist = |s: f32| (2.0 - 2.0 * s).max(0.0).sqrt();
    rows.into_iter()
        .enumerate()
        .filter_map(|(i, (j, b1, b2))| {
            let (d1, d2) = (dist(b1), dist(b2));
            let passes = m == 1 || d1 < ratio * d2;
            (passes && col_best[j].1 == i).then_some(Match {
                query: i,
                reference: j,
                distance: d1,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn unit(seed: u64) -> Vec<f32> {
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut v: Vec<f32> = (0..DIM)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x % 1000) as f32
            })
            .collect();
        let n = v.iter().map(|a| a * a).sum::<f32>().sqrt();
        v.iter_mut().for_each(|a| *a /= n);
        v
    }

    /// The definition, pair by pair, in f64; also whether any decision lies within float
    /// rounding of its threshold (a near tie or a ratio at the bound), where f32 may go
    /// either way.
    fn brute(q: &[f32], r: &[f32], ratio: f64) -> (Vec<(usize, usize)>, bool) {
        let d = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        let (n, m) = (q.len() / DIM, r.len() / DIM);
        let nearest = |a: &[f32], set: &[f32], k: usize| {
            let mut ds: Vec<(f64, usize)> = (0..k)
                .map(|j| (d(a, &set[j * DIM..(j + 1) * DIM]), j))
                .collect();
            ds.sort_by(|x, y| x.partial_cmp(y).unwrap());
            ds
        };
        let close = |a: f64, b: f64| (a - b).abs() < 1e-4;
        let mut ambiguous = false;
        let pairs = (0..n)
            .filter_map(|i| {
                let ds = nearest(&q[i * DIM..(i + 1) * DIM], r, m);
                let j = ds[0].1;
                let back = nearest(&r[j * DIM..(j + 1) * DIM], q, n);
                if m > 1 {
                    ambiguous |= close(ds[0].0, ds[1].0) || close(ds[0].0, ratio * ds[1].0);
                }
                if n > 1 {
                    ambiguous |= close(back[0].0, back[1].0);
                }
                (back[0].1 == i && (m == 1 || ds[0].0 < ratio * ds[1].0)).then_some((i, j))
            })
            .collect();
        (pairs, ambiguous)
    }

    proptest! {
        #[test]
        fn matches_equal_the_pairwise_definition(n in 1usize..20, m in 1usize..20, seed in 0u64..1000) {
            let q: Vec<f32> = (0..n).flat_map(|i| unit(seed * 100 + i as u64)).collect();
            // Half of the reference rows are near-copies of query rows.
            let r: Vec<f32> = (0..m).flat_map(|j| {
                let mut v = if j % 2 == 0 && j / 2 < n { unit(seed * 100 + (j / 2) as u64) } else { unit(seed * 7919 + 5000 + j as u64) };
                // Perturbed, then unit again: the function's premise.
                v[j % DIM] += 0.01;
                let norm = v.iter().map(|a| a * a).sum::<f32>().sqrt();
                v.iter_mut().for_each(|a| *a /= norm);
                v
            }).collect();
            let (want, ambiguous) = brute(&q, &r, 0.8);
            prop_assume!(!ambiguous);
            let got: Vec<(usize, usize)> = mutual_matches(&q, &r, 0.8).iter().map(|m| (m.query, m.reference)).collect();
            prop_assert_eq!(got, want);
        }
    }

    #[test]
    fn copies_match_and_the_distance_is_euclidean() {
        let q: Vec<f32> = (0..5).flat_map(unit).collect();
        let r: Vec<f32> = [3u64, 1, 4].into_iter().flat_map(unit).collect();
        let got = mutual_matches(&q, &r, 0.8);
        let pairs: Vec<(usize, usize)> = got.iter().map(|m| (m.query, m.reference)).collect();
        assert_eq!(pairs, vec![(1, 1), (3, 0), (4, 2)]);
        assert!(got.iter().all(|m| m.distance < 1e-3));
    }
}
