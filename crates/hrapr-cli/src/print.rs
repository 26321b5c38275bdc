//! What the command prints: the tables of a finished run.

use hrapr_pipeline::demo::{DemoRun, DemoSummary};
use hrapr_pipeline::eval::detection_line;

/// The demo's table, the γ rows and the detector lines, then where the report is.
pub fn demo(run: &DemoRun) {
    print_summary(&run.summary);
    eprintln!("\ndone in {:.0} s: open {}", run.secs, run.report.display());
}

fn print_summary(s: &DemoSummary) {
    let get = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    eprintln!(
        "\n{:<28} {:>7} {:>9} {:>9} {:>20} {:>7}",
        "method", "queries", "median m", "median °", "(0.25m,2°)/(0.5m,5°)", "steps"
    );
    let row = |name: &str, v: &serde_json::Value| {
        eprintln!(
            "{:<28} {:>7} {:>9.3} {:>9.2} {:>9.1}/{:<10.1} {:>7}",
            name,
            v["count"].as_u64().unwrap_or(0),
            get(v, "median_t_m"),
            get(v, "median_r_deg"),
            100.0 * get(v, "acc_high"),
            100.0 * get(v, "acc_medium"),
            v["avg_steps"]
                .as_f64()
                .map(|x| format!("{x:.1}"))
                .unwrap_or_else(|| "–".into())
        )
    };
    row(
        "APR (built-in PoseNet)",
        &serde_json::to_value(s.original).unwrap_or_default(),
    );
    row(
        &format!(
            "filter S ≥ γ (kept {:.0}%)",
            100.0 * get(&s.filter, "retained")
        ),
        &s.filter,
    );
    row("refined, 10 steps", &s.uniform_10);
    row("refined, 50 steps", &s.uniform_50);
    row("hierarchical (paper's rule)", &s.hierarchical);
    row("escalating (HR-APR + refiner)", &s.escalate);
    for r in &s.gamma.rows {
        let (kept, med) = r
            .filter
            .as_ref()
            .map(|f| {
                (
                    f.retained,
                    f.metrics.map(|m| m.median_t_m).unwrap_or(f64::NAN),
                )
            })
            .unwrap_or((f64::NAN, f64::NAN));
        let (hm, hs) = r
            .hierarchical
            .as_ref()
            .map(|h| (h.metrics.median_t_m, h.avg_steps))
            .unwrap_or((f64::NAN, f64::NAN));
        eprintln!(
            "γ {:<9} {:.4}: filter keeps {:>5.1} % at {:.3} m; hierarchical (offline) {:.3} m at {:.1} steps",
            r.label,
            r.gamma,
            100.0 * kept,
            med,
            hm,
            hs
        );
    }
    if let Some(a) = s.auroc {
        eprintln!("AUROC of S for predictions worse than (0.25 m, 5°): {a:.3}");
    }
    if let Some(u) = &s.uncertainty {
        eprintln!("{}", detection_line(u));
    }
    if let Some(u) = &s.uncertainty_retrieved {
        eprintln!("only queries with S > 0: {}", detection_line(u));
    }
}
