//! Scoring a live stream of frames: load a database once, then score each frame as it comes,
//! with no allocation per frame.
//!
//! The example builds a small database (a 4 m × 3 m room walked along a lawnmower path, 1024-d
//! pose-dependent embeddings from `PoseEmbedder`), saves and reloads it as a deployed system
//! would, then plays 10 frames: the first five with good APR predictions (5 cm off), the last
//! five with predictions that drifted 0.5 m. It prints, per frame, the score S, the number of
//! retrieved entries, the best-matching database image and whether S ≥ γ = 0.95, then the mean
//! time per frame.
//!
//! Run: `cargo run --release -p hrapr-uncertainty --example stream`

use hrapr_geometry::Pose;
use hrapr_io::npy::Matrix;
use hrapr_io::PoseList;
use hrapr_uncertainty::synthetic::PoseEmbedder;
use hrapr_uncertainty::{DbMetadata, EmbeddingDtype, FeatureDb, ScoreConfig, SimilarityScorer};
use nalgebra::{Point3, UnitQuaternion, Vector3};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let embedder = PoseEmbedder::new(1024, 0.5, 0.25, 0.15, 7);
    let look = |yaw: f64| UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw);
    // Training views: rows 0.1 m apart, the camera turning slowly as it walks.
    let mut train = PoseList::new();
    let mut data = Vec::new();
    let mut row = Vec::new();
    for i in 0..40 {
        for j in 0..30 {
            let pose = Pose::new(
                Point3::new(i as f64 * 0.1, 1.5, j as f64 * 0.1),
                look(0.01 * (i + j) as f64),
            );
            embedder.embed(&pose, (i * 30 + j) as u64, &mut row);
            data.extend_from_slice(&row);
            train
                .push(format!("seq-01/frame-{:06}.color.png", i * 30 + j), pose)
                .map_err(|_| "duplicate name")?;
        }
    }
    let feats = Matrix {
        rows: train.len(),
        cols: 1024,
        data,
    };
    let db = FeatureDb::from_poses(
        &train,
        &feats,
        DbMetadata {
            scene: "room".into(),
            ..Default::default()
        },
        EmbeddingDtype::F32,
    )?;
    let dir = std::env::temp_dir().join(format!("hrapr-stream-{}", std::process::id()));
    let path = dir.join("room.hrdb");
    db.save(&path)?;

    // Deployment: load once, build the index once.
    let scorer = SimilarityScorer::new(FeatureDb::load(&path)?, ScoreConfig::with_dth(0.2));
    let mut frames = scorer.stream();
    let gamma = 0.95;
    let mut embedding = Vec::with_capacity(1024);
    let mut total = std::time::Duration::ZERO;
    println!("frame  S       retrieved  best match                      S ≥ γ={gamma}");
    for k in 0..10 {
        let truth = Pose::new(
            Point3::new(1.0 + 0.03 * k as f64, 1.5, 1.2),
            look(0.01 * (10 + 12 + k) as f64),
        );
        embedder.embed(&truth, 10_000 + k as u64, &mut embedding);
        let drift = if k < 5 { 0.05 } else { 0.5 };
        let predicted = Pose::new(truth.centre + Vector3::new(drift, 0.0, 0.0), truth.rotation);
        let t = std::time::Instant::now();
        let s = frames.score(&embedding, &predicted)?;
        total += t.elapsed();
        let best = s
            .best_match
            .map(|i| scorer.db().names()[i].as_str())
            .unwrap_or("–");
        println!(
            "{k:>5}  {:.4}  {:>9}  {best:<30}  {}",
            s.value,
            s.neighbours,
            if s.value >= gamma as f32 {
                "reliable"
            } else {
                "unreliable"
            }
        );
    }
    println!(
        "mean scoring time per frame: {:.1} µs",
        total.as_secs_f64() * 1e6 / 10.0
    );
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}
