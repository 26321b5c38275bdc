//! The streaming scorer allocates nothing per frame once its buffer is warm.

use hrapr_geometry::Pose;
use hrapr_io::npy::Matrix;
use hrapr_io::PoseList;
use hrapr_uncertainty::synthetic::PoseEmbedder;
use hrapr_uncertainty::{DbMetadata, EmbeddingDtype, FeatureDb, ScoreConfig, SimilarityScorer};
use nalgebra::{Point3, UnitQuaternion};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn frame_scoring_does_not_allocate() {
    let e = PoseEmbedder::new(256, 0.5, 0.25, 0.1, 1);
    let mut poses = PoseList::new();
    let mut data = Vec::new();
    let mut row = Vec::new();
    for i in 0..500 {
        let p = Pose::new(
            Point3::new((i % 25) as f64 * 0.05, 0.0, (i / 25) as f64 * 0.05),
            UnitQuaternion::identity(),
        );
        e.embed(&p, i, &mut row);
        data.extend_from_slice(&row);
        poses.push(format!("{i}.png"), p).unwrap();
    }
    let db = FeatureDb::from_poses(
        &poses,
        &Matrix {
            rows: 500,
            cols: 256,
            data,
        },
        DbMetadata::default(),
        EmbeddingDtype::F32,
    )
    .unwrap();
    for config in [
        ScoreConfig::with_dth(0.2),
        ScoreConfig {
            dth_m: 0.2,
            max_angle_deg: Some(30.0),
        },
    ] {
        let scorer = SimilarityScorer::new(db.clone(), config);
        let mut frames = scorer.stream();
        let queries: Vec<(Vec<f32>, Pose)> = poses
            .iter()
            .map(|p| {
                let mut q = Vec::new();
                e.embed(&p.pose, 9999, &mut q);
                (q, p.pose)
            })
            .collect();
        // Warm the buffer to its largest retrieval.
        for (q, p) in &queries {
            frames.score(q, p).unwrap();
        }
        let before = ALLOCS.load(Ordering::Relaxed);
        let mut total = 0.0;
        for (q, p) in &queries {
            total += frames.score(q, p).unwrap().value;
        }
        let after = ALLOCS.load(Ordering::Relaxed);
        assert!(total > 0.0);
        assert_eq!(
            after - before,
            0,
            "{} allocations while scoring {} frames",
            after - before,
            queries.len()
        );
    }
}
