//! The similarity score S: the maximum cosine similarity between a query's embedding and the
//! embeddings of database entries whose positions lie within d_th of the APR's predicted
//! position; S = 0 when nothing is retrieved (paper §III-A).

use crate::db::{Embeddings, FeatureDb};
use crate::index::{GridIndex, RadiusSearch};
use crate::DbError;
use half::f16;
use hrapr_geometry::Pose;
use rayon::prelude::*;

/// Retrieval parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoreConfig {
    /// Retrieval radius d_th in metres (0.2 indoors, 1.5 outdoors in the paper).
    pub dth_m: f64,
    /// Optional orientation gate: keep only entries whose rotation is within this many degrees
    /// of the predicted rotation. The paper uses none.
    pub max_angle_deg: Option<f64>,
}

impl ScoreConfig {
    /// The paper's setting for a radius: no orientation gate.
    pub fn with_dth(dth_m: f64) -> Self {
        Self {
            dth_m,
            max_angle_deg: None,
        }
    }
}

/// The score of one query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    /// S: max cosine similarity over the retrieved entries, 0 when none was retrieved.
    pub value: f32,
    /// Number of entries retrieved (after the orientation gate).
    pub neighbours: usize,
    /// Index of the best-matching database entry.
    pub best_match: Option<usize>,
}

impl Score {
    const NONE: Score = Score {
        value: 0.0,
        neighbours: 0,
        best_match: None,
    };
}

/// A loaded database with its spatial index, ready to score queries.
///
/// ```
/// use hrapr_uncertainty::{FeatureDb, DbMetadata, EmbeddingDtype, ScoreConfig, SimilarityScorer};
/// use hrapr_io::{npy::Matrix, pose_file::parse_pose_file};
/// let poses = parse_pose_file("a.png 0 0 0 1 0 0 0\nb.png 1 0 0 1 0 0 0\n", "train.txt".as_ref()).unwrap();
/// let feats = Matrix { rows: 2, cols: 2, data: vec![1.0, 0.0, 0.0, 1.0] };
/// let db = FeatureDb::from_poses(&poses, &feats, DbMetadata::default(), EmbeddingDtype::F32).unwrap();
/// let scorer = SimilarityScorer::new(db, ScoreConfig::with_dth(0.2));
/// let near_a = poses.get("a.png").unwrap();
/// let s = scorer.similarity_score(&[1.0, 1.0], near_a).unwrap();
/// assert!((s.value - 0.5f32.sqrt()).abs() < 1e-6);
/// assert_eq!((s.neighbours, s.best_match), (1, Some(0)));
/// ```
#[derive(Debug, Clone)]
pub struct SimilarityScorer {
    db: FeatureDb,
    index: GridIndex,
    config: ScoreConfig,
    cos_half_gate: Option<f64>,
    /// Every entry's index: the retrieved set of [`SimilarityScorer::most_similar`].
    all: Vec<u32>,
}

impl SimilarityScorer {
    /// Indexes `db` for retrieval with `config`.
    ///
    /// # Panics
    /// If `config.dth_m` is not a positive finite number.
    pub fn new(db: FeatureDb, config: ScoreConfig) -> Self {
        assert!(
            config.dth_m.is_finite() && config.dth_m > 0.0,
            "d_th must be positive"
        );
        let index = GridIndex::new(db.positions(), config.dth_m);
        let cos_half_gate = config.max_angle_deg.map(|a| (a.to_radians() / 2.0).cos());
        let all = (0..db.len() as u32).collect();
        Self {
            db,
            index,
            config,
            cos_half_gate,
            all,
        }
    }

    /// The database, giving up the index (to index it again for another radius without a
    /// copy: `SimilarityScorer::new(scorer.into_db(), other)`).
    pub fn into_db(self) -> FeatureDb {
        self.db
    }

    /// The database.
    pub fn db(&self) -> &FeatureDb {
        &self.db
    }

    /// The retrieval parameters.
    pub fn config(&self) -> &ScoreConfig {
        &self.config
    }

    /// Scores one query. Allocates a retrieval buffer; use [`FrameScorer`] in a loop.
    pub fn similarity_score(&self, query: &[f32], predicted: &Pose) -> Result<Score, DbError> {
        self.score_with(query, predicted, &mut Vec::new())
    }

    /// Scores one query with a caller-owned retrieval buffer (no allocation once it is warm).
    pub fn score_with(
        &self,
        query: &[f32],
        predicted: &Pose,
        buf: &mut Vec<u32>,
    ) -> Result<Score, DbError> {
        buf.clear();
        self.index
            .within(predicted.centre.coords.into(), self.config.dth_m, buf);
        self.score_retrieved(query, predicted, buf)
    }

    /// Scores one query against entries already retrieved by any [`RadiusSearch`] (applying
    /// the orientation gate, which may shrink `retrieved`). This is the scoring half of
    /// [`SimilarityScorer::score_with`], exposed so other spatial indexes can be compared.
    pub fn score_retrieved(
        &self,
        query: &[f32],
        predicted: &Pose,
        retrieved: &mut Vec<u32>,
    ) -> Result<Score, DbError> {
        let norm2 = check_query(query, self.db.dim())?;
        if let Some(c) = self.cos_half_gate {
            let q = predicted.wxyz();
            let rots = self.db.rotations();
            retrieved.retain(|&i| {
                let r = rots[i as usize];
                // |⟨q, r⟩| = cos(θ/2) for the angle θ between the rotations.
                (q[0] * r[0] + q[1] * r[1] + q[2] * r[2] + q[3] * r[3]).abs() >= c
            });
        }
        if retrieved.is_empty() {
            return Ok(Score::NONE);
        }
        let d = self.db.dim();
        let row = |i: u32| i as usize * d..(i as usize + 1) * d;
        let (best, best_i) = match self.db.embeddings() {
            Embeddings::F32(e) => max_dot_f32(query, e, d, retrieved),
            Embeddings::F16(e) => argmax(retrieved, |i| dot_f16(query, &e[row(i)])),
        };
        Ok(Score {
            value: best / norm2.sqrt(),
            neighbours: retrieved.len(),
            best_match: Some(best_i as usize),
        })
    }

    /// The entry most similar to `query` over the whole database, with no position prior
    /// (image retrieval): its cosine similarity as `value`, every entry counted as retrieved,
    /// `best_match` its index (`None` only for an empty database). The orientation gate does
    /// not apply: there is no predicted pose.
    ///
    /// ```
    /// use hrapr_uncertainty::{FeatureDb, DbMetadata, EmbeddingDtype, ScoreConfig, SimilarityScorer};
    /// use hrapr_io::{npy::Matrix, pose_file::parse_pose_file};
    /// let poses = parse_pose_file("a.png 0 0 0 1 0 0 0\nb.png 9 0 0 1 0 0 0\n", "train.txt".as_ref()).unwrap();
    /// let feats = Matrix { rows: 2, cols: 2, data: vec![1.0, 0.0, 0.0, 1.0] };
    /// let db = FeatureDb::from_poses(&poses, &feats, DbMetadata::default(), EmbeddingDtype::F32).unwrap();
    /// let scorer = SimilarityScorer::new(db, ScoreConfig::with_dth(0.2));
    /// let s = scorer.most_similar(&[0.1, 2.0]).unwrap();
    /// assert_eq!(s.best_match, Some(1)); // b, 9 m away from a: no radius applies
    /// ```
    pub fn most_similar(&self, query: &[f32]) -> Result<Score, DbError> {
        let norm2 = check_query(query, self.db.dim())?;
        Ok(self.most_similar_checked(query, norm2))
    }

    /// [`SimilarityScorer::most_similar`] of a checked query whose squared norm is `norm2`.
    fn most_similar_checked(&self, query: &[f32], norm2: f32) -> Score {
        let ids = &self.all;
        if ids.is_empty() {
            return Score::NONE;
        }
        let d = self.db.dim();
        let (best, best_i) = match self.db.embeddings() {
            Embeddings::F32(e) => max_dot_f32(query, e, d, ids),
            Embeddings::F16(e) => argmax(ids, |i| {
                dot_f16(query, &e[i as usize * d..(i as usize + 1) * d])
            }),
        };
        Score {
            value: best / norm2.sqrt(),
            neighbours: ids.len(),
            best_match: Some(best_i as usize),
        }
    }

    /// [`SimilarityScorer::most_similar`] for many queries (`[N, D]` row-major) on all cores.
    /// With f32 embeddings each block of 64 queries goes through one matrix product with the
    /// database (matrixmultiply's sgemm), which reads every entry once per block instead of
    /// once per query; the values agree with the one-query scan to rounding. The first bad row
    /// is the error.
    ///
    /// ```
    /// use hrapr_uncertainty::{FeatureDb, DbMetadata, EmbeddingDtype, ScoreConfig, SimilarityScorer};
    /// use hrapr_io::{npy::Matrix, pose_file::parse_pose_file};
    /// let poses = parse_pose_file("a.png 0 0 0 1 0 0 0\nb.png 9 0 0 1 0 0 0\n", "train.txt".as_ref()).unwrap();
    /// let feats = Matrix { rows: 2, cols: 2, data: vec![1.0, 0.0, 0.0, 1.0] };
    /// let db = FeatureDb::from_poses(&poses, &feats, DbMetadata::default(), EmbeddingDtype::F32).unwrap();
    /// let scorer = SimilarityScorer::new(db, ScoreConfig::with_dth(0.2));
    /// let best = scorer.most_similar_batch(&[0.1, 2.0, 3.0, 0.5]).unwrap();
    /// assert_eq!((best[0].best_match, best[1].best_match), (Some(1), Some(0)));
    /// ```
    pub fn most_similar_batch(&self, queries: &[f32]) -> Result<Vec<Score>, DbError> {
        let d = self.db.dim();
        if !queries.len().is_multiple_of(d) {
            return Err(DbError::Query(format!(
                "{} query values are not rows of dimension {d}",
                queries.len()
            )));
        }
        let norms = queries
            .chunks_exact(d)
            .enumerate()
            .map(|(i, q)| {
                check_query(q, d).map_err(|e| DbError::Query(format!("query row {i}: {e}")))
            })
            .collect::<Result<Vec<f32>, _>>()?;
        Ok(self.most_similar_rows(queries, &norms))
    }

    /// [`SimilarityScorer::most_similar_batch`] of checked rows whose squared norms are
    /// `norms`.
    pub(crate) fn most_similar_rows(&self, queries: &[f32], norms: &[f32]) -> Vec<Score> {
        let d = self.db.dim();
        let n = self.db.len();
        let Embeddings::F32(e) = self.db.embeddings() else {
            return queries
                .par_chunks_exact(d)
                .zip(norms.par_iter())
                .map(|(q, &n2)| self.most_similar_checked(q, n2))
                .collect();
        };
        if n == 0 {
            return vec![Score::NONE; norms.len()];
        }
        const BLOCK: usize = 64;
        let blocks: Vec<Vec<Score>> = queries
            .par_chunks(BLOCK * d)
            .zip(norms.par_chunks(BLOCK))
            .map(|(block, norms)| {
                let m = block.len() / d;
                let mut c = vec![0.0f32; m * n];
                // C [m × n] = block [m × d] · Eᵀ (E is [n × d] row-major: Eᵀ has row stride 1,
                // column stride d).
                // SAFETY: the pointers and strides describe `block`, `e` and `c` exactly.
                unsafe {
                    matrixmultiply::sgemm(
                        m,
                        d,
                        n,
                        1.0,
                        block.as_ptr(),
                        d as isize,
                        1,
                        e.as_ptr(),
                        1,
                        d as isize,
                        0.0,
                        c.as_mut_ptr(),
                        n as isize,
                        1,
                    );
                }
                c.chunks_exact(n)
                    .zip(norms)
                    .map(|(row, n2)| {
                        let (best, i) = argmax(&self.all, |i| row[i as usize]);
                        Score {
                            value: best / n2.sqrt(),
                            neighbours: n,
                            best_match: Some(i as usize),
                        }
                    })
                    .collect()
            })
            .collect();
        blocks.concat()
    }

    /// Scores many queries on all cores; row `i` of `queries` (`[N, D]` row-major) belongs
    /// to `predicted[i]`. The first bad row is the error.
    pub fn score_batch(&self, queries: &[f32], predicted: &[Pose]) -> Result<Vec<Score>, DbError> {
        let d = self.db.dim();
        if queries.len() != predicted.len() * d {
            return Err(DbError::Query(format!(
                "{} query values for {} predictions of dimension {d}",
                queries.len(),
                predicted.len()
            )));
        }
        queries
            .par_chunks_exact(d)
            .zip(predicted.par_iter())
            .enumerate()
            .map_init(Vec::new, |buf, (i, (q, p))| {
                self.score_with(q, p, buf)
                    .map_err(|e| DbError::Query(format!("query row {i}: {e}")))
            })
            .collect()
    }

    /// A scorer for a stream of frames that owns its buffer: no allocation per frame.
    pub fn stream(&self) -> FrameScorer<'_> {
        FrameScorer {
            scorer: self,
            buf: Vec::with_capacity(self.db.len().min(4096)),
        }
    }
}

/// A query embedding of the database's dimension, finite and not zero: its squared norm.
pub(crate) fn check_query(query: &[f32], dim: usize) -> Result<f32, DbError> {
    if query.len() != dim {
        return Err(DbError::Query(format!(
            "embedding has {} values, the database has dimension {dim}",
            query.len(),
        )));
    }
    let norm2: f32 = dot_f32(query, query);
    if !norm2.is_finite() || norm2 <= 0.0 {
        return Err(DbError::Query("embedding is zero or not finite".into()));
    }
    Ok(norm2)
}

/// The largest dot product of `query` with rows `ids` of the row-major `[N, d]` matrix `rows`,
/// and its row. With AVX2 and FMA (checked once at run time) rows go four at a time through a
/// small GEMM kernel that loads each query block once for four rows.
fn max_dot_f32(query: &[f32], rows: &[f32], d: usize, ids: &[u32]) -> (f32, u32) {
    let row = |i: u32| &rows[i as usize * d..(i as usize + 1) * d];
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            let mut best = (f32::NEG_INFINITY, ids[0]);
            let quads = ids.chunks_exact(4);
            let rest = quads.remainder();
            for c in quads {
                // SAFETY: the CPU supports AVX2 and FMA (checked above); rows have length d.
                let v = unsafe { dots4_fma(query, [row(c[0]), row(c[1]), row(c[2]), row(c[3])]) };
                for (k, &s) in v.iter().enumerate() {
                    if s > best.0 {
                        best = (s, c[k]);
                    }
                }
            }
            for &i in rest {
                let s = dot_f32(query, row(i));
                if s > best.0 {
                    best = (s, i);
                }
            }
            return best;
        }
    }
    argmax(ids, |i| dot_f32(query, row(i)))
}

/// Four dot products sharing the query's loads: 8 independent FMA accumulators.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dots4_fma(q: &[f32], rows: [&[f32]; 4]) -> [f32; 4] {
    use std::arch::x86_64::*;
    let n = q.len();
    debug_assert!(rows.iter().all(|r| r.len() == n));
    let mut a = [_mm256_setzero_ps(); 4];
    let mut b = [_mm256_setzero_ps(); 4];
    let mut i = 0;
    while i + 16 <= n {
        // SAFETY: i + 16 ≤ n, and every row has length n.
        unsafe {
            let q0 = _mm256_loadu_ps(q.as_ptr().add(i));
            let q1 = _mm256_loadu_ps(q.as_ptr().add(i + 8));
            for r in 0..4 {
                a[r] = _mm256_fmadd_ps(q0, _mm256_loadu_ps(rows[r].as_ptr().add(i)), a[r]);
                b[r] = _mm256_fmadd_ps(q1, _mm256_loadu_ps(rows[r].as_ptr().add(i + 8)), b[r]);
            }
        }
        i += 16;
    }
    let mut out = [0.0f32; 4];
    for r in 0..4 {
        let mut lanes = [0.0f32; 8];
        // SAFETY: `lanes` holds 8 floats.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), _mm256_add_ps(a[r], b[r])) };
        out[r] = lanes.iter().sum::<f32>()
            + q[i..]
                .iter()
                .zip(&rows[r][i..])
                .map(|(x, y)| x * y)
                .sum::<f32>();
    }
    out
}

/// The largest `value(i)` over `ids` and the id that has it (`ids` is not empty).
#[inline]
fn argmax(ids: &[u32], mut value: impl FnMut(u32) -> f32) -> (f32, u32) {
    let mut best = (f32::NEG_INFINITY, ids[0]);
    for &i in ids {
        let v = value(i);
        if v > best.0 {
            best = (v, i);
        }
    }
    best
}

/// Scores frames one at a time with a reused retrieval buffer.
#[derive(Debug)]
pub struct FrameScorer<'a> {
    scorer: &'a SimilarityScorer,
    buf: Vec<u32>,
}

impl FrameScorer<'_> {
    /// Scores one frame.
    pub fn score(&mut self, query: &[f32], predicted: &Pose) -> Result<Score, DbError> {
        self.scorer.score_with(query, predicted, &mut self.buf)
    }
}

/// Lanes of independent accumulators: lets the compiler keep them in vector registers
/// without reassociating (no fast-math needed); 32 lanes are 4 AVX registers, enough to hide
/// the latency of the additions.
const LANES: usize = 32;

#[inline(always)]
fn dot_lanes(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..LANES {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// The same loop compiled for AVX2 (8 floats per instruction instead of SSE2's 4).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    dot_lanes(a, b)
}

/// Dot product over contiguous f32, vectorised: AVX2 when the CPU has it (checked once),
/// otherwise the baseline SIMD of the target.
#[inline]
pub fn dot_f32(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(
        a.len(),
        b.len(),
        "dot product of slices of different lengths"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { dot_avx2(a, b) };
        }
    }
    dot_lanes(a, b)
}

/// Dot product of f32 with f16: with F16C and AVX2 (checked once at run time) the halves are
/// widened in registers, so the f16 database is read at half the bytes; otherwise blocks of
/// the f16 side are converted on the stack.
#[inline]
pub fn dot_f16(a: &[f32], b: &[f16]) -> f32 {
    assert_eq!(
        a.len(),
        b.len(),
        "dot product of slices of different lengths"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("f16c")
            && std::arch::is_x86_feature_detected!("avx2")
        {
            // SAFETY: the CPU supports F16C and AVX2, checked just above.
            return unsafe { dot_f16_f16c(a, b) };
        }
    }
    dot_f16_portable(a, b)
}

fn dot_f16_portable(a: &[f32], b: &[f16]) -> f32 {
    use half::slice::HalfFloatSliceExt;
    const BLOCK: usize = 256;
    let mut tmp = [0.0f32; BLOCK];
    let mut s = 0.0;
    for (x, y) in a.chunks(BLOCK).zip(b.chunks(BLOCK)) {
        let t = &mut tmp[..y.len()];
        y.convert_to_f32_slice(t);
        s += dot_lanes(x, t);
    }
    s
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,f16c")]
unsafe fn dot_f16_f16c(a: &[f32], b: &[f16]) -> f32 {
    use std::arch::x86_64::*;
    let n = a.len();
    let mut acc = [_mm256_setzero_ps(); 4];
    let mut i = 0;
    while i + 32 <= n {
        for (k, acc) in acc.iter_mut().enumerate() {
            let j = i + 8 * k;
            // SAFETY: j + 8 ≤ n for both slices (equal lengths, checked by the caller).
            let (x, h) = unsafe {
                (
                    _mm256_loadu_ps(a.as_ptr().add(j)),
                    _mm_loadu_si128(b.as_ptr().add(j) as *const __m128i),
                )
            };
            *acc = _mm256_add_ps(*acc, _mm256_mul_ps(x, _mm256_cvtph_ps(h)));
        }
        i += 32;
    }
    let sum = _mm256_add_ps(_mm256_add_ps(acc[0], acc[1]), _mm256_add_ps(acc[2], acc[3]));
    let mut lanes = [0.0f32; 8];
    // SAFETY: `lanes` holds 8 floats.
    unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), sum) };
    let mut s: f32 = lanes.iter().sum();
    for j in i..n {
        s += a[j] * b[j].to_f32();
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{DbMetadata, EmbeddingDtype};
    use hrapr_io::npy::Matrix;
    use hrapr_io::PoseList;
    use nalgebra::{Point3, UnitQuaternion};
    use proptest::prelude::*;

    /// Straightforward float64 reference: every entry, explicit norms.
    fn reference(
        db_pos: &[[f64; 3]],
        db_emb: &[Vec<f32>],
        q: &[f32],
        p: [f64; 3],
        dth: f64,
    ) -> (f64, usize) {
        let mut best = None::<f64>;
        let mut n = 0;
        for (x, e) in db_pos.iter().zip(db_emb) {
            let d = ((x[0] - p[0]).powi(2) + (x[1] - p[1]).powi(2) + (x[2] - p[2]).powi(2)).sqrt();
            if d <= dth {
                n += 1;
                let dot: f64 = e.iter().zip(q).map(|(a, b)| *a as f64 * *b as f64).sum();
                let na: f64 = e.iter().map(|a| (*a as f64).powi(2)).sum::<f64>().sqrt();
                let nb: f64 = q.iter().map(|a| (*a as f64).powi(2)).sum::<f64>().sqrt();
                let c = dot / (na * nb);
                best = Some(best.map_or(c, |b| b.max(c)));
            }
        }
        (best.unwrap_or(0.0), n)
    }

    fn build(pos: &[[f64; 3]], emb: &[Vec<f32>]) -> FeatureDb {
        let mut poses = PoseList::new();
        for (i, p) in pos.iter().enumerate() {
            poses
                .push(
                    format!("{i}.png"),
                    Pose::new(Point3::from(*p), UnitQuaternion::identity()),
                )
                .unwrap();
        }
        let m = Matrix {
            rows: emb.len(),
            cols: emb[0].len(),
            data: emb.concat(),
        };
        FeatureDb::from_poses(&poses, &m, DbMetadata::default(), EmbeddingDtype::F32).unwrap()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn matches_float64_reference(
            pos in prop::collection::vec(prop::array::uniform3(-1.0f64..1.0), 1..60),
            seed in prop::collection::vec(-1.0f32..1.0, 37),
            queries in prop::collection::vec((prop::array::uniform3(-1.2f64..1.2), prop::collection::vec(-1.0f32..1.0, 37)), 1..10),
        ) {
            // Embeddings: varied but deterministic from the seed row.
            let emb: Vec<Vec<f32>> = (0..pos.len())
                .map(|i| seed.iter().enumerate().map(|(k, v)| v + ((i * 7 + k) % 5) as f32 * 0.3 + 0.01).collect())
                .collect();
            let scorer = SimilarityScorer::new(build(&pos, &emb), ScoreConfig::with_dth(0.4));
            let mut frames = scorer.stream();
            for (p, q) in &queries {
                prop_assume!(q.iter().any(|v| v.abs() > 1e-3));
                let pose = Pose::new(Point3::from(*p), UnitQuaternion::identity());
                let s = frames.score(q, &pose).unwrap();
                let (r, n) = reference(&pos, &emb, q, *p, 0.4);
                prop_assert!((s.value as f64 - r).abs() < 1e-5, "{} vs {}", s.value, r);
                prop_assert_eq!(s.neighbours, n);
                prop_assert_eq!(s.best_match.is_none(), n == 0);
                if let Some(b) = s.best_match {
                    let (rb, _) = reference(&pos[b..b + 1], &emb[b..b + 1], q, pos[b], 0.0);
                    prop_assert!((rb - r).abs() < 1e-5);
                }
            }
        }
    }

    #[test]
    fn dot_products_agree_across_paths() {
        for n in [1usize, 7, 31, 32, 33, 100, 1024, 1031] {
            let a: Vec<f32> = (0..n)
                .map(|i| ((i * 37 % 101) as f32 - 50.0) / 50.0)
                .collect();
            let b: Vec<f32> = (0..n)
                .map(|i| ((i * 53 % 97) as f32 - 48.0) / 48.0)
                .collect();
            let h: Vec<f16> = b.iter().map(|&v| f16::from_f32(v)).collect();
            let exact: f64 = a.iter().zip(&b).map(|(x, y)| *x as f64 * *y as f64).sum();
            let exact_h: f64 = a
                .iter()
                .zip(&h)
                .map(|(x, y)| *x as f64 * y.to_f32() as f64)
                .sum();
            assert!(
                (dot_f32(&a, &b) as f64 - exact).abs() < 1e-4 * n as f64,
                "{n}"
            );
            assert!(
                (dot_lanes(&a, &b) as f64 - exact).abs() < 1e-4 * n as f64,
                "{n}"
            );
            assert!(
                (dot_f16(&a, &h) as f64 - exact_h).abs() < 1e-4 * n as f64,
                "{n}"
            );
            assert!(
                (dot_f16_portable(&a, &h) as f64 - exact_h).abs() < 1e-4 * n as f64,
                "{n}"
            );
        }
    }

    #[test]
    fn empty_retrieval_is_zero_and_boundary_is_included() {
        let scorer = SimilarityScorer::new(
            build(&[[0.0, 0.0, 0.0]], &[vec![1.0, 2.0]]),
            ScoreConfig::with_dth(0.2),
        );
        let at = |x: f64| Pose::new(Point3::new(x, 0.0, 0.0), UnitQuaternion::identity());
        let s = scorer.similarity_score(&[1.0, 2.0], &at(0.25)).unwrap();
        assert_eq!(
            s,
            Score {
                value: 0.0,
                neighbours: 0,
                best_match: None
            }
        );
        let s = scorer.similarity_score(&[1.0, 2.0], &at(0.2)).unwrap();
        assert_eq!((s.neighbours, s.best_match), (1, Some(0)));
        assert!((s.value - 1.0).abs() < 1e-6);
    }

    #[test]
    fn orientation_gate() {
        let mut poses = PoseList::new();
        poses
            .push(
                "a".into(),
                Pose::new(Point3::origin(), UnitQuaternion::identity()),
            )
            .unwrap();
        poses
            .push(
                "b".into(),
                Pose::new(
                    Point3::origin(),
                    UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5),
                ),
            )
            .unwrap();
        let m = Matrix {
            rows: 2,
            cols: 2,
            data: vec![0.0, 1.0, 1.0, 0.0],
        };
        let db =
            FeatureDb::from_poses(&poses, &m, DbMetadata::default(), EmbeddingDtype::F32).unwrap();
        let q = [1.0, 0.0];
        let pred = Pose::new(Point3::origin(), UnitQuaternion::identity());
        let open = SimilarityScorer::new(db.clone(), ScoreConfig::with_dth(0.2));
        assert_eq!(
            open.similarity_score(&q, &pred).unwrap().best_match,
            Some(1)
        );
        // b is 28.6° away: a 20° gate leaves only a, whose cosine is 0.
        let gated = SimilarityScorer::new(
            db,
            ScoreConfig {
                dth_m: 0.2,
                max_angle_deg: Some(20.0),
            },
        );
        let s = gated.similarity_score(&q, &pred).unwrap();
        assert_eq!((s.neighbours, s.best_match, s.value), (1, Some(0), 0.0));
    }

    #[test]
    fn batch_equals_single_and_f16_is_close() {
        let pos: Vec<[f64; 3]> = (0..200)
            .map(|i| [(i % 10) as f64 * 0.1, (i / 10) as f64 * 0.1, 0.0])
            .collect();
        let emb: Vec<Vec<f32>> = (0..200)
            .map(|i| {
                (0..64)
                    .map(|k| ((i * 31 + k * 17) % 23) as f32 - 11.0)
                    .collect()
            })
            .collect();
        let db = build(&pos, &emb);
        let scorer = SimilarityScorer::new(db.clone(), ScoreConfig::with_dth(0.15));
        let half = SimilarityScorer::new(
            db.with_dtype(EmbeddingDtype::F16),
            ScoreConfig::with_dth(0.15),
        );
        let preds: Vec<Pose> = pos
            .iter()
            .map(|p| {
                Pose::new(
                    Point3::new(p[0] + 0.03, p[1], 0.0),
                    UnitQuaternion::identity(),
                )
            })
            .collect();
        let queries: Vec<f32> = emb.iter().rev().flatten().copied().collect();
        let batch = scorer.score_batch(&queries, &preds).unwrap();
        let halves = half.score_batch(&queries, &preds).unwrap();
        for (i, (b, h)) in batch.iter().zip(&halves).enumerate() {
            let single = scorer
                .similarity_score(&queries[i * 64..(i + 1) * 64], &preds[i])
                .unwrap();
            assert_eq!(*b, single);
            assert!((b.value - h.value).abs() < 2e-3);
        }
        let e = scorer
            .score_batch(&queries[..64 * 199], &preds)
            .unwrap_err()
            .to_string();
        assert!(e.contains("12736 query values for 200 predictions"), "{e}");
        let e = scorer
            .similarity_score(&[0.0; 64], &preds[0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("zero"), "{e}");
    }
}
