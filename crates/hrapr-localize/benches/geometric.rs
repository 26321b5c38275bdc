//! The geometric step on the generated room at the demo's 320 × 240 and at 640 × 480: a map
//! of 12 rendered training views (3D points from their depth), a query 0.3 m / ~5° from its
//! start. Times the query's SIFT keypoints, the whole step (keypoints, matching against 8
//! references, PnP in RANSAC + LM) and the solve alone on the step's correspondences; then,
//! when Python has OpenCV, `scripts/bench_geometric_opencv.py` times OpenCV's SIFT and
//! `solvePnPRansac` (the same USAC settings) on the same image and correspondences in the same
//! run.
//!
//! Run: `cargo bench -p hrapr-localize --bench geometric`.

use criterion::{criterion_group, criterion_main, Criterion};
use hrapr_geometry::{look_at, Intrinsics, Pose};
use hrapr_io::dataset::DepthMap;
use hrapr_io::map::{Map, PointSource};
use hrapr_localize::features::{detect, DIM};
use hrapr_localize::mapping::{header, lift_all, map_image};
use hrapr_localize::pnp::solve;
use hrapr_localize::{GeometricRefiner, GeometricSettings};
use hrapr_synth::render::{finish, render, Nuisance, RenderOptions};
use hrapr_synth::scene::{Scene, SceneKind};
use image::RgbImage;
use nalgebra::Point3;
use std::io::Write;
use std::path::PathBuf;

struct Case {
    label: String,
    refiner: GeometricRefiner,
    query: RgbImage,
    start: Pose,
}

/// A view from the room's middle, turned by `yaw` about the axis of most texture.
fn view(yaw: f64, shift: f64) -> Pose {
    let a = 2.36 + yaw;
    let eye = Point3::new(2.0 + shift, 1.4, 1.7 - 0.5 * shift);
    look_at(
        eye,
        Point3::new(eye.x + 2.0 * a.cos(), 1.1, eye.z + 2.0 * a.sin()),
        0.0,
    )
}

fn case(scene: &Scene, w: u32, h: u32) -> Case {
    let k = Intrinsics::seven_scenes_like(w, h);
    let s = GeometricSettings::default();
    let images = (0..12)
        .map(|i| {
            let pose = view(-0.5 + i as f64 / 11.0, 0.15 * ((i % 3) as f64 - 1.0));
            let r = render(scene, &pose, &k, RenderOptions::default());
            let img = finish(&r, &Nuisance::NONE);
            let d = DepthMap {
                width: w,
                height: h,
                metres: r.depth.clone(),
            };
            let f = detect(&img, &s.sift).unwrap();
            map_image(
                &format!("train-{i}"),
                pose,
                &f,
                &lift_all(&f, &d, &k, &pose, 0.02),
            )
        })
        .collect();
    let header = header(k, PointSource::Depth, serde_json::json!({}));
    let map = Map::new(header, images, DIM).unwrap();
    let truth = view(0.05, 0.05);
    let query = finish(
        &render(scene, &truth, &k, RenderOptions::default()),
        &Nuisance::NONE,
    );
    Case {
        label: format!("{w}x{h}"),
        refiner: GeometricRefiner::new(map, s).unwrap(),
        query,
        start: view(0.14, 0.35),
    }
}

/// The query image and its correspondences, for the OpenCV script.
fn dump(c: &Case, dir: &std::path::Path) -> PathBuf {
    let q = detect(&c.query, &c.refiner.settings().sift).unwrap();
    let refs = c.refiner.references(&c.start);
    let corr = c.refiner.correspondences(&q, &refs);
    let k = c.refiner.map().header().intrinsics;
    let path = dir.join(format!("correspondences_{}.txt", c.label));
    let mut f = std::fs::File::create(&path).unwrap();
    writeln!(
        f,
        "{} {} {} {} {} {}",
        k.width, k.height, k.fx, k.fy, k.cx, k.cy
    )
    .unwrap();
    for (p, w) in corr.pixels.iter().zip(&corr.world) {
        writeln!(f, "{} {} {} {} {}", p[0], p[1], w[0], w[1], w[2]).unwrap();
    }
    c.query
        .save(dir.join(format!("query_{}.png", c.label)))
        .unwrap();
    path
}

fn bench(cr: &mut Criterion) {
    let scene = Scene::build(SceneKind::Room, 3);
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target/geometric-bench");
    std::fs::create_dir_all(&dir).unwrap();
    for (w, h) in [(320, 240), (640, 480)] {
        let c = case(&scene, w, h);
        let once = c.refiner.refine(&c.query, &c.start).unwrap();
        println!(
            "{}: {} map points; the step: {} of {} correspondences inliers, accepted {}",
            c.label,
            c.refiner.map().total_points(),
            once.inliers,
            once.correspondences,
            once.accepted
        );
        let corr_path = dump(&c, &dir);
        let q = detect(&c.query, &c.refiner.settings().sift).unwrap();
        let corr = c
            .refiner
            .correspondences(&q, &c.refiner.references(&c.start));
        let k = c.refiner.map().header().intrinsics;
        let mut g = cr.benchmark_group(format!("geometric/{}", c.label));
        g.sample_size(20);
        g.bench_function("sift keypoints", |b| {
            b.iter(|| detect(&c.query, &c.refiner.settings().sift).unwrap())
        });
        g.bench_function("whole step", |b| {
            b.iter(|| c.refiner.refine(&c.query, &c.start).unwrap())
        });
        g.bench_function("pnp ransac + lm", |b| {
            b.iter(|| solve(&corr.world, &corr.pixels, &k, &c.refiner.settings().pnp).unwrap())
        });
        g.finish();
        opencv_python(&corr_path, &dir.join(format!("query_{}.png", c.label)));
    }
}

/// OpenCV's own timings on the same inputs, when Python has cv2.
fn opencv_python(corr: &std::path::Path, query: &std::path::Path) {
    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../scripts/bench_geometric_opencv.py");
    match std::process::Command::new("python3")
        .arg(&script)
        .arg(corr)
        .arg(query)
        .output()
    {
        Ok(o) if o.status.success() => print!("{}", String::from_utf8_lossy(&o.stdout)),
        Ok(o) => println!(
            "OpenCV (Python) skipped: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Err(e) => println!("OpenCV (Python) skipped: {e}"),
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
