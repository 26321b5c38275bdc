//! Refinement alone as a library call: a demo folder's APR poses, 20 field steps, then the
//! geometric step against its map (after the demo example):
//! `cargo run --release -p hrapr-pipeline --example refine -- /tmp/hrapr-demo`.

use hrapr_pipeline::refine::{refine, RefineFiles, RefineSettings};
use hrapr_refine::{refine::PoseModeConfig, schedule::RefineSchedule};
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let arg = std::env::args().nth(1);
    let demo = PathBuf::from(arg.unwrap_or("results/demo-quick".into()));
    let uniform = RefineSchedule::Uniform { steps: 20 };
    let mut settings = RefineSettings::new(PoseModeConfig::indoor(), uniform);
    settings.steps = vec![5, 20];
    let files = RefineFiles {
        field: Some(demo.join("field")),
        dataset: demo.join("room"),
        read: Default::default(),
        predictions: demo.join("predictions.txt"),
        similarity: None,
        map: Some(demo.join("map.safetensors")),
        retrieval: None,
        out_dir: demo.join("refine_example"),
    };
    refine(&settings, &files, false)?;
    println!("refined poses in {}", files.out_dir.display());
    Ok(())
}
