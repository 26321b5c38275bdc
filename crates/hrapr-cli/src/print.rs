//! What the command prints: the tables of a finished run.

use hrapr_pipeline::demo::summary::RowKind;
use hrapr_pipeline::demo::{DemoOutcome, DemoRun, DemoSummary, MultiSceneSummary};
use hrapr_pipeline::eval::detection_line;

/// The demo's table, the γ rows and the detector lines, then where the report is.
pub fn demo(run: &DemoRun) {
    match &run.outcome {
        DemoOutcome::Room(s) => print_summary(s),
        DemoOutcome::Scenes(s) => print_scenes(s),
    }
    eprintln!("\ndone in {:.0} s: open {}", run.secs, run.report.display());
}

fn print_summary(s: &DemoSummary) {
    let u = s.units.translation;
    eprintln!(
        "\n{:<30} {:>7} {:>9} {:>9} {:>20} {:>7}",
        "method",
        "queries",
        format!("median {u}"),
        "median °",
        format!("(0.25{u},2°)/(0.5{u},5°)"),
        "steps"
    );
    let f = |v: Option<f64>, d: usize| v.map_or_else(|| "–".to_string(), |v| format!("{v:.d$}"));
    for row in s.rows() {
        let label = match (row.kind, &s.filter) {
            (RowKind::Filter, Some(f)) => format!("filter S ≥ γ (kept {:.0}%)", 100.0 * f.retained),
            _ => row.label.to_string(),
        };
        let m = row.metrics;
        eprintln!(
            "{:<30} {:>7} {:>9} {:>9} {:>9}/{:<10} {:>7}",
            label,
            m.map_or(0, |m| m.count),
            f(m.map(|m| m.median_t_m), 3),
            f(m.map(|m| m.median_r_deg), 2),
            f(m.map(|m| 100.0 * m.acc_high), 1),
            f(m.map(|m| 100.0 * m.acc_medium), 1),
            f(row.avg_steps, 1),
        );
    }
    print_sequences(s);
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
            "γ {:<9} {:.4}: filter keeps {:>5.1} % at {:.3} {u}; hierarchical (offline) {:.3} {u} at {:.1} steps",
            r.label,
            r.gamma,
            100.0 * kept,
            med,
            hm,
            hs
        );
    }
    if let Some(a) = s.auroc {
        eprintln!("AUROC of S for predictions worse than (0.25 {u}, 5°): {a:.3}");
    }
    for w in &s.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(u) = &s.uncertainty {
        eprintln!("{}", detection_line(u));
    }
    if let Some(u) = &s.uncertainty_retrieved {
        eprintln!("only queries with S > 0: {}", detection_line(u));
    }
}

/// The rows per test sequence, median m / ° of each run over its refined queries.
fn print_sequences(s: &DemoSummary) {
    if s.sequences.is_empty() {
        return;
    }
    let fallback = s.fallback.is_some();
    let mut head = format!(
        "\n{:<14} {:>7} {:>14} {:>14} {:>14}",
        "sequence (m/°)", "queries", "APR", "50 steps", "escalating"
    );
    if fallback {
        head += &format!(" {:>14} {:>14}", "fallback", "50 from it");
    }
    eprintln!("{head}");
    let cell = |t: f64, r: f64| format!("{t:.3}/{r:.1}");
    for r in &s.sequences {
        let mut line = format!(
            "{:<14} {:>7} {:>14} {:>14} {:>14}",
            r.sequence,
            r.queries,
            cell(r.original.median_t_m, r.original.median_r_deg),
            cell(r.uniform_50.median_t_m, r.uniform_50.median_r_deg),
            cell(r.escalate.median_t_m, r.escalate.median_r_deg)
        );
        if let (Some(a), Some(b)) = (&r.fallback_starts, &r.fallback_uniform_50) {
            line += &format!(
                " {:>14} {:>14}",
                cell(a.median_t_m, a.median_r_deg),
                cell(b.median_t_m, b.median_r_deg)
            );
        }
        eprintln!("{line}");
    }
}

/// The multi-scene demo's table: median errors per scene and their average (Table II).
fn print_scenes(s: &MultiSceneSummary) {
    let mut head = format!("\n{:<30}", "median m / °");
    for n in &s.scenes {
        head += &format!(" {n:>14}");
    }
    eprintln!("{head} {:>14} {:>6}", "average", "steps");
    let cell = |m: Option<(f64, f64)>| {
        m.map_or_else(|| "–".to_string(), |(t, r)| format!("{t:.3}/{r:.1}"))
    };
    for r in s.rows() {
        let mut line = format!("{:<30}", r.label);
        for m in &r.scenes {
            line += &format!(" {:>14}", cell(m.map(|m| (m.median_t_m, m.median_r_deg))));
        }
        eprintln!(
            "{line} {:>14} {:>6}",
            cell(r.average.map(|m| (m.median_t_m, m.median_r_deg))),
            r.avg_steps.map_or("–".into(), |v| format!("{v:.1}"))
        );
    }
    let kept = s.filter.as_ref().map_or(0.0, |f| f.retained);
    eprintln!(
        "filter kept {:.1} % of the queries on average; scene classified right for {:.1} % of the test images",
        100.0 * kept,
        100.0 * s.scene_accuracy
    );
    eprintln!("{}", s.pooled.describe());
    if let Some(a) = s.auroc {
        eprintln!("AUROC of S for predictions worse than (0.25 m, 5°), mean over scenes: {a:.3}");
    }
}
