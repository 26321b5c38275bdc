//! A self-contained HTML report of a [`ReproduceReport`]: the setup, the paper's tables and,
//! per scene, the γ sweep and the error-versus-iterations figures as inline SVG.

use crate::metrics::Metrics;
use crate::plot::{IterationsFigure, RiskCoverageFigure, SweepFigure};
use crate::reproduce::{pct, ReproduceReport};
use hrapr_io::figure::render_svg;
use serde::Serialize;

/// A scene's setup row.
#[derive(Serialize)]
struct SetupRow<'a> {
    label: &'a str,
    dataset: &'a str,
    queries: usize,
    gamma: f64,
    dth: f64,
    hs_steps: u32,
    ls_steps: u32,
    consistency: Option<Consistency>,
}

/// Whether the similarity file agrees with the predictions and the training poses.
#[derive(Serialize)]
struct Consistency {
    consistent: bool,
    zero_with_neighbours: usize,
    nonzero_without_neighbours: usize,
}

/// A median table (paper Table II or III) of one dataset.
#[derive(Serialize)]
struct MedianTable {
    dataset: String,
    table: &'static str,
    scenes: Vec<String>,
    rows: Vec<MedianRowCells>,
}

#[derive(Serialize)]
struct MedianRowCells {
    method: String,
    cells: Vec<String>,
    average: String,
    steps: String,
}

/// A scene's figures, as inline SVG.
#[derive(Serialize)]
struct SceneFigures<'a> {
    label: &'a str,
    svgs: Vec<String>,
}

fn acc3(m: &Metrics) -> String {
    format!(
        "{}/{}/{}",
        pct(m.acc_high),
        pct(m.acc_medium),
        pct(m.acc_low)
    )
}

/// Renders the report as one HTML page.
pub fn html(report: &ReproduceReport) -> Result<String, String> {
    let setup: Vec<SetupRow> = report
        .scenes
        .iter()
        .map(|sc| SetupRow {
            label: &sc.settings.label,
            dataset: &sc.settings.dataset,
            queries: sc.report.queries,
            gamma: sc.settings.schedule.gamma,
            dth: sc.settings.dth,
            hs_steps: sc.settings.schedule.hs_steps,
            ls_steps: sc.settings.schedule.ls_steps,
            consistency: sc.consistency.as_ref().map(|c| Consistency {
                consistent: c.consistent(),
                zero_with_neighbours: c.zero_with_neighbours,
                nonzero_without_neighbours: c.nonzero_without_neighbours,
            }),
        })
        .collect();
    let filter: Vec<serde_json::Value> = report
        .scenes
        .iter()
        .map(|sc| {
            let f = sc.report.filter.as_ref();
            let filter = match f.and_then(|f| f.metrics.map(|m| (m, f.retained))) {
                Some((m, r)) => format!("{} ({}%)", acc3(&m), pct(r)),
                None => "nothing retained".into(),
            };
            serde_json::json!({
                "label": sc.settings.label,
                "original": acc3(&sc.report.original),
                "filter": filter,
            })
        })
        .collect();
    let context = serde_json::json!({
        "apr": report.apr,
        "setup": setup,
        "filter": filter,
        "medians": median_tables(report),
        "uncertainty": report.uncertainty_rows(),
        "figures": figures(report)?,
    });
    crate::page::render("reproduce.html", TEMPLATE, context).map_err(|e| e.to_string())
}

const TEMPLATE: &str = include_str!("../templates/reproduce.html");

/// Paper Tables II and III: one per dataset.
fn median_tables(report: &ReproduceReport) -> Vec<MedianTable> {
    let datasets = report.datasets();
    datasets
        .iter()
        .enumerate()
        .map(|(k, ds)| MedianTable {
            dataset: ds.to_string(),
            table: if k == 0 { "II" } else { "III" },
            scenes: report
                .dataset(ds)
                .iter()
                .map(|sc| sc.settings.label.clone())
                .collect(),
            rows: report
                .median_rows(ds)
                .into_iter()
                .map(|row| MedianRowCells {
                    cells: row
                        .per_scene
                        .iter()
                        .map(|(t, r)| format!("{t:.2}/{r:.2}"))
                        .collect(),
                    average: format!("{:.2}/{:.2}", row.avg_t_m_printed, row.avg_r_deg_printed),
                    steps: row
                        .avg_steps
                        .map_or_else(|| "–".into(), |v| format!("{v:.1}")),
                    method: row.method,
                })
                .collect(),
        })
        .collect()
}

/// Each scene's γ sweep, risk–coverage and (with curves) error-versus-iterations figures.
fn figures(report: &ReproduceReport) -> Result<Vec<SceneFigures<'_>>, String> {
    report
        .scenes
        .iter()
        .map(|sc| {
            let st = &sc.settings;
            let mut svgs = vec![
                render_svg(&SweepFigure {
                    title: format!("{} · {}: γ sweep", report.apr, st.label),
                    points: &sc.sweep,
                    gamma: Some(st.schedule.gamma),
                })?,
                render_svg(&RiskCoverageFigure {
                    title: format!("{} · {}: risk–coverage of S", report.apr, st.label),
                    points: &sc.risk_coverage,
                    gamma: Some(st.schedule.gamma),
                })?,
            ];
            if !sc.curves.is_empty() {
                svgs.push(render_svg(&IterationsFigure {
                    title: format!(
                        "{} · {}: median error vs iterations (γ = {})",
                        report.apr, st.label, st.schedule.gamma
                    ),
                    curves: &sc.curves,
                })?);
            }
            Ok(SceneFigures {
                label: &st.label,
                svgs,
            })
        })
        .collect()
}
