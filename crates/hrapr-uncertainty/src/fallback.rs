//! The retrieval fallback: where S < γ the APR's pose is not trusted, and the pose of the
//! training image whose embedding is most similar to the query's over the whole database
//! (image retrieval, no position prior) is where refinement starts instead. S already says
//! the APR's pose is wrong; the database it was computed from holds a better guess.

use crate::score::SimilarityScorer;
use crate::DbError;
use hrapr_geometry::Pose;

/// Where a query's refinement starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    /// The starting pose: the APR's, or the retrieved training image's.
    pub pose: Pose,
    /// The database entry whose pose replaced the APR's (`None`: the APR's pose is kept).
    pub retrieved: Option<usize>,
    /// That entry's cosine similarity with the query (the APR's S when it is kept).
    pub similarity: f32,
}

/// The starting pose of a query whose APR pose is `predicted` and score `s`: `predicted` when
/// `s ≥ gamma` (reliable, as [`crate::schedule::reliable`] decides), else the pose of the
/// database entry most similar to `query` ([`SimilarityScorer::most_similar`]); `predicted`
/// also when the database is empty.
///
/// ```
/// use hrapr_uncertainty::{FeatureDb, DbMetadata, EmbeddingDtype, ScoreConfig, SimilarityScorer};
/// use hrapr_uncertainty::fallback::start;
/// use hrapr_io::{npy::Matrix, pose_file::parse_pose_file};
/// let train = parse_pose_file("a.png 0 0 0 1 0 0 0\nb.png 9 0 0 1 0 0 0\n", "train.txt".as_ref()).unwrap();
/// let feats = Matrix { rows: 2, cols: 2, data: vec![1.0, 0.0, 0.0, 1.0] };
/// let db = FeatureDb::from_poses(&train, &feats, DbMetadata::default(), EmbeddingDtype::F32).unwrap();
/// let scorer = SimilarityScorer::new(db, ScoreConfig::with_dth(1.5));
/// let apr = parse_pose_file("q.png 4 0 0 1 0 0 0\n", "pred.txt".as_ref()).unwrap();
/// let apr = *apr.get("q.png").unwrap();
/// // Nothing within 1.5 m of the APR's position: S = 0, the most similar image's pose is used.
/// let s = scorer.similarity_score(&[0.0, 1.0], &apr).unwrap().value as f64;
/// let st = start(&scorer, &[0.0, 1.0], &apr, s, 0.95).unwrap();
/// assert_eq!((st.retrieved, st.pose.centre.x), (Some(1), 9.0));
/// // A reliable prediction keeps its pose.
/// assert_eq!(start(&scorer, &[0.0, 1.0], &apr, 0.99, 0.95).unwrap().pose, apr);
/// ```
pub fn start(
    scorer: &SimilarityScorer,
    query: &[f32],
    predicted: &Pose,
    s: f64,
    gamma: f64,
) -> Result<Start, DbError> {
    let keep = Start {
        pose: *predicted,
        retrieved: None,
        similarity: s as f32,
    };
    if crate::schedule::reliable(s, gamma) {
        return Ok(keep);
    }
    let best = scorer.most_similar(query)?;
    Ok(match best.best_match {
        Some(i) => Start {
            pose: scorer.db().pose(i),
            retrieved: Some(i),
            similarity: best.value,
        },
        None => keep,
    })
}

/// [`start`] for many queries: row `i` of `queries` (`[N, D]` row-major) belongs to
/// `predicted[i]` and `scores[i]`; the unreliable ones are retrieved together
/// ([`SimilarityScorer::most_similar_batch`]).
///
/// ```
/// use hrapr_uncertainty::{FeatureDb, DbMetadata, EmbeddingDtype, ScoreConfig, SimilarityScorer};
/// use hrapr_uncertainty::fallback::starts;
/// use hrapr_io::{npy::Matrix, pose_file::parse_pose_file};
/// let train = parse_pose_file("a.png 0 0 0 1 0 0 0\nb.png 9 0 0 1 0 0 0\n", "train.txt".as_ref()).unwrap();
/// let feats = Matrix { rows: 2, cols: 2, data: vec![1.0, 0.0, 0.0, 1.0] };
/// let db = FeatureDb::from_poses(&train, &feats, DbMetadata::default(), EmbeddingDtype::F32).unwrap();
/// let scorer = SimilarityScorer::new(db, ScoreConfig::with_dth(1.5));
/// let apr = parse_pose_file("q.png 4 0 0 1 0 0 0\nr.png 0 0 0 1 0 0 0\n", "pred.txt".as_ref()).unwrap();
/// let apr: Vec<_> = apr.iter().map(|e| e.pose).collect();
/// let st = starts(&scorer, &[0.0, 1.0, 1.0, 0.0], &apr, &[0.0, 1.0], 0.95).unwrap();
/// assert_eq!((st[0].retrieved, st[1].retrieved), (Some(1), None));
/// ```
pub fn starts(
    scorer: &SimilarityScorer,
    queries: &[f32],
    predicted: &[Pose],
    scores: &[f64],
    gamma: f64,
) -> Result<Vec<Start>, DbError> {
    let d = scorer.db().dim();
    if queries.len() != predicted.len() * d || scores.len() != predicted.len() {
        return Err(DbError::Query(format!(
            "{} query values and {} scores for {} predictions of dimension {d}",
            queries.len(),
            scores.len(),
            predicted.len()
        )));
    }
    let unreliable: Vec<usize> = (0..predicted.len())
        .filter(|&i| !crate::schedule::reliable(scores[i], gamma))
        .collect();
    // Checked here so that an error names the caller's row, not the subset's.
    let norms = unreliable
        .iter()
        .map(|&i| {
            crate::score::check_query(&queries[i * d..(i + 1) * d], d)
                .map_err(|e| DbError::Query(format!("query row {i}: {e}")))
        })
        .collect::<Result<Vec<f32>, _>>()?;
    let rows: Vec<f32> = unreliable
        .iter()
        .flat_map(|&i| queries[i * d..(i + 1) * d].iter().copied())
        .collect();
    let best = scorer.most_similar_rows(&rows, &norms);
    let mut out: Vec<Start> = predicted
        .iter()
        .zip(scores)
        .map(|(p, &s)| Start {
            pose: *p,
            retrieved: None,
            similarity: s as f32,
        })
        .collect();
    for (&i, b) in unreliable.iter().zip(&best) {
        if let Some(j) = b.best_match {
            out[i] = Start {
                pose: scorer.db().pose(j),
                retrieved: Some(j),
                similarity: b.value,
            };
        }
    }
    Ok(out)
}

/// The `k` database entries most similar to `query` by cosine similarity over the whole
/// database (hloc's global retrieval), most similar first (ties by index); fewer when the
/// database holds fewer.
///
/// ```
/// use hrapr_uncertainty::{FeatureDb, DbMetadata, EmbeddingDtype};
/// use hrapr_uncertainty::fallback::retrieve;
/// use hrapr_io::{npy::Matrix, pose_file::parse_pose_file};
/// let train = parse_pose_file("a.png 0 0 0 1 0 0 0\nb.png 9 0 0 1 0 0 0\nc.png 1 0 0 1 0 0 0\n", "t.txt".as_ref()).unwrap();
/// let feats = Matrix { rows: 3, cols: 2, data: vec![1.0, 0.0, 0.0, 1.0, 0.6, 0.8] };
/// let db = FeatureDb::from_poses(&train, &feats, DbMetadata::default(), EmbeddingDtype::F32).unwrap();
/// let top: Vec<usize> = retrieve(&db, &[0.0, 2.0], 2).iter().map(|r| r.0).collect();
/// assert_eq!(top, vec![1, 2]);
/// ```
pub fn retrieve(db: &crate::FeatureDb, query: &[f32], k: usize) -> Vec<(usize, f32)> {
    let d = db.dim();
    let qn = query.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
    // Entries are stored L2-normalised: the dot product over |q| is the cosine.
    let mut sims: Vec<(usize, f32)> = match db.embeddings() {
        crate::db::Embeddings::F32(e) => e
            .chunks_exact(d)
            .map(|row| row.iter().zip(query).map(|(a, b)| a * b).sum::<f32>())
            .enumerate()
            .collect(),
        crate::db::Embeddings::F16(e) => e
            .chunks_exact(d)
            .map(|row| {
                row.iter()
                    .zip(query)
                    .map(|(a, b)| a.to_f32() * b)
                    .sum::<f32>()
            })
            .enumerate()
            .collect(),
    };
    sims.iter_mut().for_each(|s| s.1 /= qn);
    sims.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    sims.truncate(k);
    sims
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{DbMetadata, EmbeddingDtype, FeatureDb, ScoreConfig};
    use hrapr_io::npy::Matrix;
    use hrapr_io::PoseList;
    use nalgebra::{Point3, UnitQuaternion};
    use proptest::prelude::*;

    fn db(positions: &[[f64; 3]], emb: &[Vec<f32>], dtype: EmbeddingDtype) -> FeatureDb {
        let poses = PoseList::from_entries(positions.iter().enumerate().map(|(i, p)| {
            hrapr_io::NamedPose {
                name: format!("t{i}.png"),
                pose: Pose::new(
                    Point3::new(p[0], p[1], p[2]),
                    UnitQuaternion::from_euler_angles(0.0, i as f64 * 0.1, 0.0),
                ),
            }
        }))
        .unwrap();
        let d = emb[0].len();
        let feats = Matrix {
            rows: emb.len(),
            cols: d,
            data: emb.concat(),
        };
        FeatureDb::from_poses(&poses, &feats, DbMetadata::default(), dtype).unwrap()
    }

    proptest! {
        /// Against a float64 brute force over every entry: the retrieved entry is one whose
        /// cosine similarity is the largest (ties within rounding), its pose the entry's.
        #[test]
        fn the_fallback_is_the_most_similar_entry_anywhere(
            emb in proptest::collection::vec(proptest::collection::vec(-1.0f32..1.0, 8), 1..40),
            q in proptest::collection::vec(-1.0f32..1.0, 8),
            half in any::<bool>(),
        ) {
            prop_assume!(q.iter().map(|x| x * x).sum::<f32>() > 1e-3);
            prop_assume!(emb.iter().all(|e| e.iter().map(|x| x * x).sum::<f32>() > 1e-3));
            let positions: Vec<[f64; 3]> = (0..emb.len()).map(|i| [i as f64 * 3.0, 0.0, 0.0]).collect();
            let dtype = if half { EmbeddingDtype::F16 } else { EmbeddingDtype::F32 };
            let scorer = SimilarityScorer::new(db(&positions, &emb, dtype), ScoreConfig::with_dth(0.2));
            let cos = |e: &[f32]| {
                let dot: f64 = e.iter().zip(&q).map(|(a, b)| *a as f64 * *b as f64).sum();
                let n = |v: &[f32]| v.iter().map(|a| (*a as f64).powi(2)).sum::<f64>().sqrt();
                dot / (n(e) * n(&q))
            };
            let best = emb.iter().map(|e| cos(e)).fold(f64::NEG_INFINITY, f64::max);
            // Far from every entry: S = 0, so the fallback applies.
            let apr = Pose::new(Point3::new(-100.0, 0.0, 0.0), UnitQuaternion::identity());
            let st = start(&scorer, &q, &apr, 0.0, 0.95).unwrap();
            let i = st.retrieved.expect("S = 0 < γ falls back");
            let tol = if half { 2e-3 } else { 1e-5 };
            prop_assert!(cos(&emb[i]) >= best - tol, "{} < {best}", cos(&emb[i]));
            prop_assert!((st.similarity as f64 - cos(&emb[i])).abs() < tol);
            prop_assert_eq!(st.pose, scorer.db().pose(i));
        }
    }

    proptest! {
        /// The batch (one matrix product per block of queries) picks what the one-query scan
        /// picks, up to ties within rounding, with the same similarity to rounding; reliable
        /// queries keep their pose.
        #[test]
        fn batched_starts_equal_one_query_starts(
            emb in proptest::collection::vec(proptest::collection::vec(-1.0f32..1.0, 8), 1..30),
            qs in proptest::collection::vec(proptest::collection::vec(-1.0f32..1.0, 8), 1..140),
            s in proptest::collection::vec(0.0f64..1.0, 140),
        ) {
            prop_assume!(qs.iter().chain(&emb).all(|e| e.iter().map(|x| x * x).sum::<f32>() > 1e-3));
            let positions: Vec<[f64; 3]> = (0..emb.len()).map(|i| [i as f64, 0.0, 0.0]).collect();
            let scorer = SimilarityScorer::new(db(&positions, &emb, EmbeddingDtype::F32), ScoreConfig::with_dth(0.5));
            let apr: Vec<Pose> = (0..qs.len())
                .map(|i| Pose::new(Point3::new(i as f64, 1.0, 0.0), UnitQuaternion::identity()))
                .collect();
            let scores = &s[..qs.len()];
            let batch = starts(&scorer, &qs.concat(), &apr, scores, 0.5).unwrap();
            for (i, q) in qs.iter().enumerate() {
                let one = start(&scorer, q, &apr[i], scores[i], 0.5).unwrap();
                prop_assert!((batch[i].similarity - one.similarity).abs() < 1e-5);
                prop_assert_eq!(batch[i].retrieved.is_some(), one.retrieved.is_some());
                if batch[i].retrieved.is_none() {
                    prop_assert_eq!(batch[i].pose, apr[i]);
                }
            }
        }
    }

    #[test]
    fn reliable_predictions_keep_their_pose_and_bad_queries_are_refused() {
        let emb = vec![vec![1.0, 0.0], vec![0.0, 1.0]];
        let scorer = SimilarityScorer::new(
            db(&[[0.0; 3], [5.0, 0.0, 0.0]], &emb, EmbeddingDtype::F32),
            ScoreConfig::with_dth(1.5),
        );
        let apr = Pose::new(Point3::new(0.1, 0.0, 0.0), UnitQuaternion::identity());
        // At γ exactly, reliable (S ≥ γ): kept.
        let kept = start(&scorer, &[0.0, 1.0], &apr, 0.95, 0.95).unwrap();
        assert_eq!((kept.pose, kept.retrieved), (apr, None));
        let moved = start(&scorer, &[0.0, 1.0], &apr, 0.9499, 0.95).unwrap();
        assert_eq!(moved.retrieved, Some(1));
        assert_eq!(moved.pose.centre, Point3::new(5.0, 0.0, 0.0));
        assert!(start(&scorer, &[0.0, 0.0], &apr, 0.0, 0.95).is_err());
        assert!(start(&scorer, &[1.0], &apr, 0.0, 0.95).is_err());
        // Row 0 is reliable, so only row 1 is retrieved: the error names it as the caller's.
        let err = starts(
            &scorer,
            &[1.0, 0.0, f32::NAN, 1.0],
            &[apr, apr],
            &[0.99, 0.0],
            0.95,
        );
        assert!(err.unwrap_err().to_string().contains("row 1"));
        assert!(starts(&scorer, &[1.0, 0.0], &[apr, apr], &[0.0, 0.0], 0.95).is_err());
    }
}
