//! The room's quick demo as a library call, its rows read from the typed summary:
//! `cargo run --release -p hrapr-pipeline --example demo -- /tmp/hrapr-demo`.

use hrapr_pipeline::demo::{run, DemoOutcome, DemoSettings};

fn main() -> anyhow::Result<()> {
    let arg = std::env::args().nth(1);
    let settings = DemoSettings {
        out: arg.unwrap_or("results/demo-quick".into()).into(),
        quick: true,
        ..Default::default()
    };
    let done = run(&settings)?;
    let DemoOutcome::Room(s) = &done.outcome else {
        anyhow::bail!("the room's demo gave another summary");
    };
    let u = s.units.translation;
    for (row, m) in s.rows().iter().filter_map(|r| Some((r, r.metrics?))) {
        println!(
            "{:<30} {:.3} {u} {:.2}°",
            row.label, m.median_t_m, m.median_r_deg
        );
    }
    for w in &s.warnings {
        println!("warning: {w}");
    }
    println!("report: {}", done.report.display());
    Ok(())
}
