//! Scoring on a redkitchen-sized case: 7000 database entries and 5000 queries at the shared
//! redkitchen positions (DFNet's predictions, ground-truth views for the embeddings), D = 1024,
//! d_th = 0.2 m. Compares the grid index with a brute-force scan and a kiddo KD-tree in one run,
//! single-threaded per query and batched on all cores, the retrieval fallback's scan of every
//! entry, and times database loading. Before the
//! timings it prints what f16 storage and the orientation gate change.
//!
//! Run: `cargo bench -p hrapr-uncertainty --bench scoring` (HRAPR_SHARED points at shared/).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use hrapr_geometry::Pose;
use hrapr_io::npy::Matrix;
use hrapr_io::pose_file::read_pose_file;
use hrapr_uncertainty::index::{BruteForce, GridIndex, RadiusSearch};
use hrapr_uncertainty::synthetic::PoseEmbedder;
use hrapr_uncertainty::{DbMetadata, EmbeddingDtype, FeatureDb, ScoreConfig, SimilarityScorer};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use std::path::PathBuf;

const D: usize = 1024;
const DTH: f64 = 0.2;

struct Case {
    scorer: SimilarityScorer,
    queries: Vec<f32>,
    predicted: Vec<Pose>,
    db_path: PathBuf,
    _dir: tempfile::TempDir,
}

fn shared() -> PathBuf {
    std::env::var_os("HRAPR_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared"))
        .join("data/hr-apr-results/DFNet/7Scenes")
}

fn case() -> Case {
    let dir = shared();
    let (train, test, pred) = (
        read_pose_file(&dir.join("redkitchen_train_gt.txt")),
        read_pose_file(&dir.join("redkitchen_test_gt.txt")),
        read_pose_file(&dir.join("redkitchen_predict.txt")),
    );
    let (train, test, pred) = match (train, test, pred) {
        (Ok(a), Ok(b), Ok(c)) => (a, b, c),
        _ => panic!(
            "the benchmark needs the shared redkitchen files at {} (set HRAPR_SHARED)",
            dir.display()
        ),
    };
    let emb = PoseEmbedder::new(D, 0.5, 0.25, 0.15, 42);
    let mut row = Vec::new();
    let mut data = Vec::with_capacity(train.len() * D);
    for (i, e) in train.iter().enumerate() {
        emb.embed(&e.pose, i as u64, &mut row);
        data.extend_from_slice(&row);
    }
    let feats = Matrix {
        rows: train.len(),
        cols: D,
        data,
    };
    let db = FeatureDb::from_poses(
        &train,
        &feats,
        DbMetadata {
            scene: "redkitchen".into(),
            ..Default::default()
        },
        EmbeddingDtype::F32,
    )
    .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let db_path = tmp.path().join("redkitchen.hrdb");
    db.save(&db_path).unwrap();
    // The query image is taken at the true pose; retrieval uses the APR's prediction.
    let mut queries = Vec::with_capacity(test.len() * D);
    for (i, e) in test.iter().enumerate() {
        emb.embed(&e.pose, 1_000_000 + i as u64, &mut row);
        queries.extend_from_slice(&row);
    }
    let predicted = test
        .iter()
        .map(|e| *pred.get(&e.name).expect("prediction for every query"))
        .collect();
    Case {
        scorer: SimilarityScorer::new(db, ScoreConfig::with_dth(DTH)),
        queries,
        predicted,
        db_path,
        _dir: tmp,
    }
}

fn report(c: &Case) {
    let s = c.scorer.score_batch(&c.queries, &c.predicted).unwrap();
    let mut n: Vec<usize> = s.iter().map(|s| s.neighbours).collect();
    n.sort_unstable();
    println!(
        "case: {} entries, {} queries, D = {D}, d_th = {DTH} m; neighbours median {} p90 {} max {}; {} queries retrieve nothing",
        c.scorer.db().len(),
        s.len(),
        n[n.len() / 2],
        n[n.len() * 9 / 10],
        n[n.len() - 1],
        n.iter().filter(|v| **v == 0).count()
    );
    let half = SimilarityScorer::new(
        c.scorer.db().with_dtype(EmbeddingDtype::F16),
        ScoreConfig::with_dth(DTH),
    );
    let h = half.score_batch(&c.queries, &c.predicted).unwrap();
    let max_diff = s
        .iter()
        .zip(&h)
        .map(|(a, b)| (a.value - b.value).abs())
        .fold(0.0f32, f32::max);
    for gamma in [0.95f32, 0.96, 0.97, 0.98] {
        let flips = s
            .iter()
            .zip(&h)
            .filter(|(a, b)| (a.value >= gamma) != (b.value >= gamma))
            .count();
        let reliable = s.iter().filter(|a| a.value >= gamma).count();
        println!("f16: γ = {gamma}: {flips} of {} decisions change ({reliable} reliable with f32); max |ΔS| = {max_diff:.2e}", s.len());
    }
    for deg in [30.0, 60.0, 90.0] {
        let gated = SimilarityScorer::new(
            c.scorer.db().clone(),
            ScoreConfig {
                dth_m: DTH,
                max_angle_deg: Some(deg),
            },
        );
        let g = gated.score_batch(&c.queries, &c.predicted).unwrap();
        let changed = s.iter().zip(&g).filter(|(a, b)| a.value != b.value).count();
        let flips = s
            .iter()
            .zip(&g)
            .filter(|(a, b)| (a.value >= 0.95) != (b.value >= 0.95))
            .count();
        println!("orientation gate {deg}°: {changed} of {} scores change, {flips} γ=0.95 decisions change", s.len());
    }
}

fn benches(cr: &mut Criterion) {
    let c = case();
    report(&c);
    let positions = c.scorer.db().positions().to_vec();
    let n = c.predicted.len() as u64;
    let d = c.scorer.db().dim();
    let grid = GridIndex::new(&positions, DTH);
    let brute = BruteForce::new(&positions);
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&positions).unwrap();
    let centres: Vec<[f64; 3]> = c.predicted.iter().map(|p| p.centre.coords.into()).collect();

    let mut g = cr.benchmark_group("retrieval");
    g.throughput(Throughput::Elements(n));
    g.sample_size(20);
    g.bench_function("grid", |b| {
        let mut buf = Vec::new();
        b.iter(|| {
            centres
                .iter()
                .map(|q| {
                    buf.clear();
                    grid.within(*q, DTH, &mut buf);
                    buf.len()
                })
                .sum::<usize>()
        })
    });
    g.bench_function("kdtree_kiddo", |b| {
        b.iter(|| {
            centres
                .iter()
                .map(|q| {
                    tree.query(q)
                        .within::<SquaredEuclidean<f64>>(DTH * DTH)
                        .unsorted()
                        .execute()
                        .len()
                })
                .sum::<usize>()
        })
    });
    g.bench_function("brute_force", |b| {
        let mut buf = Vec::new();
        b.iter(|| {
            centres
                .iter()
                .map(|q| {
                    buf.clear();
                    brute.within(*q, DTH, &mut buf);
                    buf.len()
                })
                .sum::<usize>()
        })
    });
    g.finish();

    // Retrieval + similarity, one query at a time on one thread: per-query latency.
    let mut g = cr.benchmark_group("score_single_thread");
    g.throughput(Throughput::Elements(n));
    g.sample_size(10);
    g.bench_function(BenchmarkId::new("grid", "f32"), |b| {
        let mut frames = c.scorer.stream();
        b.iter(|| {
            c.queries
                .chunks_exact(d)
                .zip(&c.predicted)
                .map(|(q, p)| frames.score(q, p).unwrap().value)
                .sum::<f32>()
        })
    });
    let half = SimilarityScorer::new(
        c.scorer.db().with_dtype(EmbeddingDtype::F16),
        ScoreConfig::with_dth(DTH),
    );
    g.bench_function(BenchmarkId::new("grid", "f16"), |b| {
        let mut frames = half.stream();
        b.iter(|| {
            c.queries
                .chunks_exact(d)
                .zip(&c.predicted)
                .map(|(q, p)| frames.score(q, p).unwrap().value)
                .sum::<f32>()
        })
    });
    g.bench_function(BenchmarkId::new("kdtree_kiddo", "f32"), |b| {
        let mut buf = Vec::new();
        b.iter(|| {
            c.queries
                .chunks_exact(d)
                .zip(&c.predicted)
                .zip(&centres)
                .map(|((q, p), x)| {
                    buf.clear();
                    buf.extend(
                        tree.query(x)
                            .within::<SquaredEuclidean<f64>>(DTH * DTH)
                            .unsorted()
                            .execute()
                            .iter()
                            .map(|r| r.item),
                    );
                    c.scorer.score_retrieved(q, p, &mut buf).unwrap().value
                })
                .sum::<f32>()
        })
    });
    g.bench_function(BenchmarkId::new("brute_force", "f32"), |b| {
        let mut buf = Vec::new();
        b.iter(|| {
            c.queries
                .chunks_exact(d)
                .zip(&c.predicted)
                .map(|(q, p)| {
                    buf.clear();
                    brute.within(p.centre.coords.into(), DTH, &mut buf);
                    c.scorer.score_retrieved(q, p, &mut buf).unwrap().value
                })
                .sum::<f32>()
        })
    });
    g.finish();

    let mut g = cr.benchmark_group("score_batch_all_cores");
    g.throughput(Throughput::Elements(n));
    g.sample_size(10);
    g.bench_function(
        BenchmarkId::new("grid_rayon", rayon::current_num_threads()),
        |b| {
            b.iter(|| {
                c.scorer
                    .score_batch(&c.queries, &c.predicted)
                    .unwrap()
                    .len()
            })
        },
    );
    g.finish();

    // The retrieval fallback's global retrieval: every entry scanned for each query (the
    // first 500 queries, one thread).
    let mut g = cr.benchmark_group("most_similar_single_thread");
    let m = 500.min(c.predicted.len());
    g.throughput(Throughput::Elements(m as u64));
    g.sample_size(10);
    g.bench_function(BenchmarkId::new("all_entries", "f32"), |b| {
        b.iter(|| {
            c.queries
                .chunks_exact(d)
                .take(m)
                .map(|q| c.scorer.most_similar(q).unwrap().value)
                .sum::<f32>()
        })
    });
    g.finish();
    // The same queries together: one matrix product per block of 64, on all cores.
    let mut g = cr.benchmark_group("most_similar_batch");
    g.throughput(Throughput::Elements(m as u64));
    g.sample_size(10);
    g.bench_function(BenchmarkId::new("sgemm_blocks", "f32"), |b| {
        b.iter(|| {
            c.scorer
                .most_similar_batch(&c.queries[..m * d])
                .unwrap()
                .iter()
                .map(|s| s.value)
                .sum::<f32>()
        })
    });
    g.finish();

    let mut g = cr.benchmark_group("db_load");
    g.sample_size(20);
    g.bench_function("7000x1024_f32", |b| {
        b.iter(|| FeatureDb::load(&c.db_path).unwrap().len())
    });
    g.bench_function("7000x1024_f32_load_and_index", |b| {
        b.iter(|| {
            SimilarityScorer::new(
                FeatureDb::load(&c.db_path).unwrap(),
                ScoreConfig::with_dth(DTH),
            )
            .db()
            .len()
        })
    });
    g.finish();
}

criterion_group!(scoring, benches);
criterion_main!(scoring);
