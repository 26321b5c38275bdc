//! The demo from a library: the same stages as `hrapr demo --quick`, into a folder of your
//! choice, and the numbers read from the typed summary rather than from `summary.json`.
//!
//! ```sh
//! cargo run --release -p hrapr-pipeline --example demo -- /tmp/hrapr-demo
//! ```

use hrapr_pipeline::demo::{run, DemoArgs, DemoOutcome};

fn main() -> anyhow::Result<()> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "results/demo-quick".into());
    let done = run(DemoArgs {
        out: out.into(),
        quick: true,
        overwrite: false,
        gpu: false,
        grid: None,
        samples: None,
        apr: Default::default(),
        scene: "room".into(),
        fallback: false,
        dataset: None,
        read: Default::default(),
        train_seed: 0,
        train_frames: None,
        test_frames: None,
        epochs: None,
    })?;
    let DemoOutcome::Room(summary) = &done.outcome else {
        anyhow::bail!("the room's demo gave another summary");
    };
    for row in summary.rows() {
        match row.metrics {
            Some(m) => println!(
                "{:<30} {:.3} m {:.2}° ({} queries)",
                row.label, m.median_t_m, m.median_r_deg, m.count
            ),
            None => println!("{:<30} kept nothing", row.label),
        }
    }
    match &summary.gamma.auto {
        Some(g) => println!("γ chosen without test labels: {:.4}", g.gamma),
        None => println!("γ not calibrated: {}", summary.warnings.join("; ")),
    }
    println!("report: {}", done.report.display());
    Ok(())
}
