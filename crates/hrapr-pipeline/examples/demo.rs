//! The room's quick demo as a library call, its rows read from the typed summary:
//! `cargo run --release -p hrapr-pipeline --example demo -- /tmp/hrapr-demo`.

use hrapr_pipeline::demo::{run, DemoOutcome, DemoSettings};

fn main() -> anyhow::Result<()> {
    let out = std::env::args().nth(1).unwrap_or("results/demo-quick".into());
    let done = run(&DemoSettings {
        out: out.into(),
        quick: true,
        ..Default::default()
    })?;
    let DemoOutcome::Room(summary) = &done.outcome else {
        anyhow::bail!("the room's demo gave another summary");
    };
    for row in summary.rows() {
        if let Some(m) = row.metrics {
            let u = summary.units.translation;
            println!("{:<30} {:.3} {u} {:.2}°", row.label, m.median_t_m, m.median_r_deg);
        }
    }
    if let Some(g) = &summary.gamma.auto {
        println!("γ chosen without test labels: {:.4}", g.gamma);
    }
    summary.warnings.iter().for_each(|w| println!("warning: {w}"));
    println!("report: {}", done.report.display());
    Ok(())
}
