//! A self-contained HTML report of a [`ReproduceReport`]: the setup, the paper's tables and,
//! per scene, the γ sweep and the error-versus-iterations figures as inline SVG.

use crate::metrics::Metrics;
use crate::plot::{IterationsFigure, RiskCoverageFigure, SweepFigure};
use crate::reproduce::{pct, ReproduceReport};
use hrapr_io::figure::render_svg;
use std::fmt::Write;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn acc3(m: &Metrics) -> String {
    format!(
        "{}/{}/{}",
        pct(m.acc_high),
        pct(m.acc_medium),
        pct(m.acc_low)
    )
}

const STYLE: &str = "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222;line-height:1.45}\
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:4px 8px;text-align:right}\
th{background:#eee}td:first-child,th:first-child{text-align:left}.bad{color:#b00}.good{color:#070}\
.figs{display:flex;flex-wrap:wrap;gap:8px}.note{background:#f6f6f6;padding:8px 12px;border-left:4px solid #888}";

/// Renders the report as one HTML page.
pub fn html(report: &ReproduceReport) -> Result<String, String> {
    let apr = esc(&report.apr);
    let mut s = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>HR-APR results: {apr}</title><style>{STYLE}</style></head><body>\n<h1>HR-APR results for {apr}</h1>\n"
    );
    s += "<p class=\"note\">For every query image, the APR predicts a pose and the uncertainty module scores it: S is the \
          highest cosine similarity between the query's embedding and those of training images within d<sub>th</sub> of the \
          predicted position (0 when there are none). Predictions with S ≥ γ are <b>reliable</b>. The <b>filter</b> keeps only \
          those; the <b>hierarchical</b> schedule refines reliable ones with few steps and the rest with many. \
          <b>Good</b>: higher accuracy shares, lower median errors, and the hierarchical row matching the 50-step row with fewer steps.</p>\n";
    // Setup.
    s += "<h2>Setup</h2><table><tr><th>scene</th><th>dataset</th><th>queries</th><th>γ</th><th>d<sub>th</sub> (m)</th><th>steps reliable / other</th><th>similarity file matches predictions</th></tr>\n";
    for sc in &report.scenes {
        let st = &sc.settings;
        let cons = match &sc.consistency {
            Some(c) if c.consistent() => "<span class=\"good\">yes</span>".to_string(),
            Some(c) => format!(
                "<span class=\"bad\">no: {} zero scores with a training pose within d<sub>th</sub>, {} non-zero without</span>",
                c.zero_with_neighbours, c.nonzero_without_neighbours
            ),
            None => "not checked (no training poses)".into(),
        };
        let _ = writeln!(
            s,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{} / {}</td><td>{cons}</td></tr>",
            esc(&st.label),
            esc(&st.dataset),
            sc.report.queries,
            st.schedule.gamma,
            st.dth,
            st.schedule.hs_steps,
            st.schedule.ls_steps
        );
    }
    s += "</table>\n";
    // Table I.
    s += &format!(
        "<h2>Filter (paper Table I)</h2><p>Share of queries within (0.25 m, 2°) / (0.5 m, 5°) / (5 m, 10°), in %; higher is better. \
         The filter keeps the reliable predictions (retained share in brackets).</p>\
         <table><tr><th>scene</th><th>{apr}</th><th>{apr}<sup>hr</sup> + filter</th></tr>\n"
    );
    for sc in &report.scenes {
        let f = sc.report.filter.as_ref();
        let filt = match f.and_then(|f| f.metrics.map(|m| (m, f.retained))) {
            Some((m, r)) => format!("{} ({}%)", acc3(&m), pct(r)),
            None => "nothing retained".into(),
        };
        let _ = writeln!(
            s,
            "<tr><td>{}</td><td>{}</td><td>{filt}</td></tr>",
            esc(&sc.settings.label),
            acc3(&sc.report.original)
        );
    }
    s += "</table>\n";
    // Tables II/III.
    for (k, ds) in report.datasets().iter().enumerate() {
        let scenes = report.dataset(ds);
        let _ = write!(
            s,
            "<h2>{} — median errors (paper Table {})</h2><p>Median translation (m) / rotation (°); lower is better. \
             Avg. is the mean of the printed medians; steps are refinement iterations per query.</p><table><tr><th>method</th>",
            esc(ds),
            if k == 0 { "II" } else { "III" }
        );
        for sc in &scenes {
            let _ = write!(s, "<th>{}</th>", esc(&sc.settings.label));
        }
        s += "<th>Avg.</th><th>steps</th></tr>\n";
        for row in report.median_rows(ds) {
            let _ = write!(s, "<tr><td>{}</td>", esc(&row.method));
            for (t, r) in &row.per_scene {
                let _ = write!(s, "<td>{t:.2}/{r:.2}</td>");
            }
            let steps = row
                .avg_steps
                .map(|v| format!("{v:.1}"))
                .unwrap_or_else(|| "–".into());
            let _ = writeln!(
                s,
                "<td>{:.2}/{:.2}</td><td>{steps}</td></tr>",
                row.avg_t_m_printed, row.avg_r_deg_printed
            );
        }
        s += "</table>\n";
    }
    // S as a detector.
    s += "<h2>S as a detector</h2><p>Positives: queries whose error is at most the scene's median. AUROC: the chance that a \
          random positive scores higher than a random negative (0.5: no better than chance; higher is better). Spearman: rank \
          correlation of S with the error (a useful score is negative).</p>\
          <table><tr><th>dataset</th><th>scene</th><th>queries</th><th>AUROC t</th><th>AUROC r</th><th>Spearman t</th><th>Spearman r</th></tr>\n";
    for row in report.uncertainty_rows() {
        s += "<tr>";
        for cell in row {
            let _ = write!(s, "<td>{}</td>", esc(&cell));
        }
        s += "</tr>\n";
    }
    s += "</table>\n";
    // Figures.
    s += "<h2>Per scene</h2><p>Left: as γ grows, fewer predictions are kept (green) and their mean errors, relative to \
          all predictions, fall (blue, red) — the score ranks good predictions first. Right: reliable queries (blue) start \
          accurate and converge in few refinement steps; unreliable ones (red) need many.</p>\n";
    for sc in &report.scenes {
        let st = &sc.settings;
        let sweep = render_svg(&SweepFigure {
            title: format!("{} · {}: γ sweep", report.apr, st.label),
            points: &sc.sweep,
            gamma: Some(st.schedule.gamma),
        })?;
        let _ = write!(s, "<h3>{}</h3><div class=\"figs\">{sweep}", esc(&st.label));
        s += &render_svg(&RiskCoverageFigure {
            title: format!("{} · {}: risk–coverage of S", report.apr, st.label),
            points: &sc.risk_coverage,
            gamma: Some(st.schedule.gamma),
        })?;
        if !sc.curves.is_empty() {
            s += &render_svg(&IterationsFigure {
                title: format!(
                    "{} · {}: median error vs iterations (γ = {})",
                    report.apr, st.label, st.schedule.gamma
                ),
                curves: &sc.curves,
            })?;
        }
        s += "</div>\n";
    }
    let _ = writeln!(
        s,
        "<p><small>Generated by hrapr {}.</small></p></body></html>",
        env!("CARGO_PKG_VERSION")
    );
    Ok(s)
}
