//! Renders the first N frames of a room dataset plan without writing files and prints the
//! time per frame (for profiling the ray caster, e.g. under `valgrind --tool=callgrind`).
//!
//! Run: `cargo run --release -p hrapr-synth --example render_frames -- 20`

use hrapr_synth::generate::{plan, SynthConfig};
use hrapr_synth::render::{render, RenderOptions};
use hrapr_synth::scene::{Scene, SceneKind};

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(20);
    let cfg = SynthConfig::new(SceneKind::Room, 400, 100, 0);
    let scene = Scene::build(SceneKind::Room, 0);
    let poses: Vec<_> = plan(&cfg, &scene)
        .into_iter()
        .flat_map(|s| s.poses)
        .step_by(25)
        .take(n)
        .collect();
    let opts = RenderOptions {
        antialias: false,
        parallel_rows: false,
    };
    let t = std::time::Instant::now();
    let mut checksum = 0.0f64;
    for p in &poses {
        checksum += render(&scene, p, &cfg.intrinsics(), opts)
            .depth
            .iter()
            .map(|&d| d as f64)
            .sum::<f64>();
    }
    println!(
        "{} frames, {:.1} ms/frame on one thread (depth sum {checksum:.1})",
        poses.len(),
        t.elapsed().as_secs_f64() * 1e3 / poses.len() as f64
    );
}
