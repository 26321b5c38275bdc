//! Refinement alone as a library call: a demo folder's APR poses refined by its feature field
//! for 20 steps, each ending with the geometric step against its map (run the demo example
//! first): `cargo run --release -p hrapr-pipeline --example refine -- /tmp/hrapr-demo`.

use hrapr_pipeline::refine::{refine, RefineFiles, RefineSettings};
use hrapr_refine::refine::PoseModeConfig;
use hrapr_refine::schedule::RefineSchedule;
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let demo = PathBuf::from(std::env::args().nth(1).unwrap_or("results/demo-quick".into()));
    let mut settings =
        RefineSettings::new(PoseModeConfig::indoor(), RefineSchedule::Uniform { steps: 20 });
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
    let refined = hrapr_io::pose_file::read_pose_file(&files.out_dir.join("refined_20.txt"))?;
    println!("{} poses refined into {}", refined.len(), files.out_dir.display());
    Ok(())
}
