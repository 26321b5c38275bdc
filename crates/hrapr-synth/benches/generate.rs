//! Generation speed: a 1000-frame dataset (750 train + 250 test) at 320×240 for each scene,
//! written to a temporary folder, on all cores. Prints seconds and frames per second.
//!
//! Run: `cargo bench -p hrapr-synth --bench generate` (`-- --quick` for 200 frames).

use hrapr_synth::generate::{generate, SynthConfig};
use hrapr_synth::scene::SceneKind;
use std::time::Instant;

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let (train, test) = if quick { (150, 50) } else { (750, 250) };
    println!("threads: {}", rayon::current_num_threads());
    for scene in [SceneKind::Room, SceneKind::Street] {
        for antialias in [false, true] {
            if antialias && !quick {
                continue;
            }
            let dir = tempfile::tempdir().expect("temporary folder");
            let mut cfg = SynthConfig::new(scene, train, test, 0);
            cfg.antialias = antialias;
            let t = Instant::now();
            generate(&cfg, dir.path(), &|| {}).expect("generation");
            let s = t.elapsed().as_secs_f64();
            let n = (train + test) as f64;
            println!(
                "{scene:?} {}x{} {} frames{}: {s:.1} s, {:.1} frames/s, {:.1} ms/frame",
                cfg.width,
                cfg.height,
                n,
                if antialias {
                    " (2×2 antialiasing)"
                } else {
                    ""
                },
                n / s,
                1e3 * s / n
            );
        }
    }
}
