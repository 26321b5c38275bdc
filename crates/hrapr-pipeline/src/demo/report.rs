//! The demo's `report.html`: one self-contained page (figures as inline SVG, images as
//! embedded PNG) that explains what was run and what is good or bad, plus PNG/SVG files of every
//! figure beside it.

use super::summary::{RowKind, SummaryRow};
use super::{DemoPaths, DemoPlan, DemoSummary};
use anyhow::Result;
use base64::Engine as _;
use hrapr_eval::iterations::GroupCurve;
use hrapr_eval::plot::{
    score_colour, IterationsFigure, RiskCoverageFigure, ScoreMapFigure, ScoredQuery, SweepFigure,
};
use hrapr_eval::sweep::SweepPoint;
use hrapr_eval::uncertainty::CoveragePoint;
use hrapr_io::dataset::{load_rgb, Dataset};
use hrapr_io::figure::{render_svg, save, Figure};
use hrapr_io::pose_file::read_pose_file;
use hrapr_io::similarity::read_similarity_file;
use hrapr_io::similarity_details::read_similarity_details;
use std::path::Path;

fn capitalised(s: &str) -> String {
    let mut c = s.chars();
    c.next()
        .map(|f| f.to_uppercase().chain(c).collect())
        .unwrap_or_default()
}

fn png_data_uri(img: &image::RgbImage, width: u32) -> Result<String> {
    let h = (img.height() as f64 * width as f64 / img.width() as f64).round() as u32;
    let small =
        image::imageops::resize(img, width, h.max(1), image::imageops::FilterType::Triangle);
    let mut bytes = std::io::Cursor::new(Vec::new());
    small.write_to(&mut bytes, image::ImageFormat::Png)?;
    Ok(format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(bytes.into_inner())
    ))
}

/// What the report calls the scene and the APR.
pub struct Labels<'a> {
    /// The scene ("synthetic room").
    pub scene: &'a str,
    /// The APR ("built-in PoseNet").
    pub apr: &'a str,
    /// How the APR was trained when it is not E (E's own setup row follows).
    pub apr_setup: Option<String>,
}

/// The demo folder at `root`.
fn paths(root: &Path) -> DemoPaths {
    DemoPaths {
        root: root.to_path_buf(),
    }
}

/// The page's template.
const TEMPLATE: &str = include_str!("../../templates/demo.html");

/// Writes `report.html` and the figures' PNG/SVG files into `root`.
#[allow(clippy::too_many_arguments)]
pub fn write(
    root: &Path,
    labels: &Labels,
    plan: &DemoPlan,
    summary: &DemoSummary,
    ds: &Dataset,
    sweep: &[SweepPoint],
    coverage: &[CoveragePoint],
    curves: &[GroupCurve],
) -> Result<()> {
    let figures = figures(root, labels, plan, ds, sweep, coverage, curves)?;
    let nf = &summary.near_far;
    let context = serde_json::json!({
        "scene": labels.scene,
        "setup": setup(labels, plan),
        "queries": summary.queries,
        "rows": result_rows(labels, plan, summary),
        "auroc": summary.auroc.map_or_else(|| "undefined".into(), |a| format!("{a:.3}")),
        "near": group(&nf.near),
        "far": group(&nf.far),
        "sequences": sequence_rows(summary),
        "fallback": summary.fallback.is_some(),
        "detector": detector_rows(summary),
        "gamma": gamma_context(&summary.gamma),
        "timing": timing(&summary.timing),
        "figures": figures,
        "strip": strip(root, ds, plan)?,
        "matches": matches_context(root, ds)?,
        "field_curves": std::fs::read_to_string(hrapr_refine::field_dir::FieldDir(paths(root).field()).curves_svg()).ok(),
        "unit": summary.units.translation,
        "warnings": summary.warnings,
    });
    let page = hrapr_eval::page::render("demo.html", TEMPLATE, context)?;
    hrapr_io::atomic::write_bytes_atomically(&paths(root).report(), page)?;
    Ok(())
}

/// Saves the figures as PNG and SVG under `figures/` and returns them as inline SVG.
#[allow(clippy::too_many_arguments)]
fn figures(
    root: &Path,
    labels: &Labels,
    plan: &DemoPlan,
    ds: &Dataset,
    sweep: &[SweepPoint],
    coverage: &[CoveragePoint],
    curves: &[GroupCurve],
) -> Result<serde_json::Value> {
    let preds = read_pose_file(&paths(root).predictions())?;
    let simi = read_similarity_file(&paths(root).similarity())?;
    let figs = paths(root).figures();
    std::fs::create_dir_all(&figs)?;
    let scene = capitalised(labels.scene);
    let train_xz: Vec<(f64, f64)> = ds
        .train
        .iter()
        .map(|f| (f.pose.centre.x, f.pose.centre.z))
        .collect();
    let queries: Vec<ScoredQuery> = ds
        .test
        .iter()
        .filter_map(|f| {
            let p = preds.get(&f.name)?;
            Some((
                (p.centre.x, p.centre.z),
                (f.pose.centre.x, f.pose.centre.z),
                simi.get(&f.name).unwrap_or(0.0),
            ))
        })
        .collect();
    Ok(serde_json::json!({
        "sweep": saved_svg(&figs, "sweep", &SweepFigure {
            title: format!("{scene}: γ sweep of the {}", labels.apr),
            points: sweep,
            gamma: Some(plan.gamma),
        })?,
        "risk_coverage": saved_svg(&figs, "risk_coverage", &RiskCoverageFigure {
            title: format!("{scene}: risk–coverage of S"),
            points: coverage,
            gamma: Some(plan.gamma),
        })?,
        "iterations": saved_svg(&figs, "iterations", &IterationsFigure {
            title: format!("Median error vs refinement steps, live runs (γ = {})", plan.gamma),
            curves,
        })?,
        "trajectory": saved_svg(&figs, "trajectory", &ScoreMapFigure {
            title: "Top-down: training cameras and APR predictions coloured by S".into(),
            train: &train_xz,
            queries: &queries,
            gamma: plan.gamma,
        })?,
    }))
}

/// Saves `fig` as `figs/name.png|svg` and returns its SVG.
fn saved_svg<F: Figure>(figs: &Path, name: &str, fig: &F) -> Result<String> {
    save(fig, &figs.join(name))?;
    render_svg(fig).map_err(|e| anyhow::anyhow!(e))
}

/// The setup table's values.
fn setup(labels: &Labels, plan: &DemoPlan) -> serde_json::Value {
    serde_json::json!({
        "train_frames": plan.train_frames,
        "test_frames": plan.test_frames,
        "width": plan.size.0,
        "height": plan.size.1,
        "synthetic": plan.dataset.is_none(),
        "apr_setup": labels.apr_setup,
        "trained": trained(plan),
        "epochs": plan.epochs,
        "crop": plan.crop,
        "gamma": plan.gamma.to_string(),
        "dth": plan.dth.to_string(),
        "resolutions": format!("{:?}", plan.resolutions),
        "grid_w": plan.grid.0,
        "grid_h": plan.grid.1,
        "samples": plan.samples,
        "optimiser": optimiser(plan),
        "hs_steps": plan.hs_steps,
        "ls_steps": plan.ls_steps,
        "escalate_at": plan.escalate_at,
        "escalate_loss": plan.escalate_loss.to_string(),
        "escalate_progress_pct": (100.0 * plan.escalate_progress).to_string(),
        "escalate_window": plan.escalate_window,
    })
}

/// How the pose optimiser runs, in words.
fn optimiser(plan: &DemoPlan) -> String {
    let optimiser = if plan.levenberg_marquardt {
        format!(
            "Levenberg–Marquardt on the loss's least-squares form (steps ≤ 0.1 rad, 0.25 m), both maps blurred by σ = {} px at the first step, fading to none over {} steps",
            plan.blur_sigma, plan.blur_steps
        )
    } else {
        format!(
            "Adam (rotation {} rad, translation {} m per step)",
            plan.lr_rotation, plan.lr_translation
        )
    };
    if plan.stop_patience > 0 {
        format!(
            "{optimiser}; a query stops once its pose moved < 5 mm and < 0.1° over {} steps",
            plan.stop_patience
        )
    } else {
        optimiser
    }
}

/// What of E was trained, in words.
fn trained(plan: &DemoPlan) -> String {
    match (plan.train_from_stage, plan.adapt_bn) {
        (Some(8), true) => {
            "weights fixed, the head convolution's BatchNorm statistics re-estimated on the scene, the head trained".to_string()
        }
        (Some(k), true) => format!(
            "weights fixed, BatchNorm statistics of stages {k}–7 and the head convolution re-estimated on the scene, the head trained"
        ),
        (Some(8), false) => "the head convolution and the head trained, the rest fixed".to_string(),
        (Some(k), false) => format!("stages {k}–7, the head convolution and the head trained"),
        (None, _) => "backbone fixed, the head trained".to_string(),
    }
}

/// A value with `d` decimals, or "–".
fn fixed(v: Option<f64>, d: usize) -> String {
    v.map_or_else(|| "–".to_string(), |v| format!("{v:.d$}"))
}

/// One row of the results table: the method's name (markup), figures and note.
fn result_row(name: String, r: &SummaryRow, note: String) -> serde_json::Value {
    let m = r.metrics;
    serde_json::json!({
        "name": name,
        "count": m.map_or(0, |m| m.count),
        "median_t": fixed(m.map(|m| m.median_t_m), 3),
        "median_r": fixed(m.map(|m| m.median_r_deg), 2),
        "high": fixed(m.map(|m| 100.0 * m.acc_high), 1),
        "medium": fixed(m.map(|m| 100.0 * m.acc_medium), 1),
        "low": fixed(m.map(|m| 100.0 * m.acc_low), 1),
        "steps": fixed(r.avg_steps, 1),
        "note": note,
    })
}

/// Steps saved against 50 everywhere, and against the ≤ 50-step row from the same starts.
fn steps_note(plan: &DemoPlan, row: &SummaryRow, uniform: &super::summary::MethodRow) -> String {
    let steps = row.avg_steps.unwrap_or(f64::NAN);
    let mut note = format!(
        "{:.1}% fewer steps than 50 everywhere",
        100.0 * (1.0 - steps / plan.ls_steps as f64)
    );
    if uniform.avg_steps < plan.ls_steps as f64 {
        if let Some(m) = row.metrics {
            note += &format!(
                "; {:+.1}% steps, {:+.0}% / {:+.0}% median error against the ≤ 50-step row from the same starts",
                100.0 * (steps / uniform.avg_steps - 1.0),
                100.0 * (m.median_t_m / uniform.metrics.median_t_m - 1.0),
                100.0 * (m.median_r_deg / uniform.metrics.median_r_deg - 1.0)
            );
        }
    }
    note
}

/// The results table: a row per method of the summary.
fn result_rows(labels: &Labels, plan: &DemoPlan, summary: &DemoSummary) -> Vec<serde_json::Value> {
    let fallback_uniform = summary
        .fallback
        .as_ref()
        .map_or(&summary.uniform_50, |f| &f.uniform_50);
    let (hs, ls, at) = (plan.hs_steps, plan.ls_steps, plan.escalate_at);
    summary
        .rows()
        .into_iter()
        .map(|row| {
            let (name, note) = match row.kind {
                RowKind::PoseNet => (
                    "the built-in PoseNet (E) alone, for comparison".to_string(),
                    String::new(),
                ),
                RowKind::Apr => (
                    format!("APR alone ({})", hrapr_eval::page::escaped(labels.apr)),
                    String::new(),
                ),
                RowKind::Filter => (
                    "filter: keep S ≥ γ".to_string(),
                    summary
                        .filter
                        .as_ref()
                        .map(|f| format!("retained {:.1}% of queries", 100.0 * f.retained))
                        .unwrap_or_default(),
                ),
                RowKind::Uniform10 => ("refined, 10 steps everywhere".to_string(), String::new()),
                RowKind::Uniform50 => (
                    "refined, 50 steps everywhere".to_string(),
                    if plan.stop_patience > 0 {
                        format!(
                            "at most: a query stops once its pose is still (< 5 mm, < 0.1° over {} steps)",
                            plan.stop_patience
                        )
                    } else {
                        String::new()
                    },
                ),
                RowKind::Hierarchical => (
                    format!("hierarchical (HR-APR's rule: {hs} steps if S ≥ γ, else {ls})"),
                    steps_note(plan, &row, &summary.uniform_50),
                ),
                RowKind::Escalate => (
                    format!("<b>escalating</b> (stop at {at} steps when reliable and converged, or stalled; else {ls})"),
                    steps_note(plan, &row, &summary.uniform_50),
                ),
                RowKind::Fallback => (
                    "retrieval fallback: where S < γ, the pose of the most similar training image".to_string(),
                    summary
                        .fallback
                        .as_ref()
                        .map(|f| format!("{} of {} queries moved", f.retrieved, summary.queries))
                        .unwrap_or_default(),
                ),
                RowKind::FallbackUniform50 => (
                    "refined from the fallback's starts, 50 steps everywhere".to_string(),
                    String::new(),
                ),
                RowKind::FallbackHierarchical => (
                    format!("<b>fallback + hierarchical</b> ({hs} steps from the APR's pose if S ≥ γ, else {ls} from the retrieved one)"),
                    steps_note(plan, &row, fallback_uniform),
                ),
                RowKind::FallbackEscalate => (
                    format!("<b>fallback + escalating</b> (stop at {at} steps when reliable and converged, or stalled; else {ls})"),
                    steps_note(plan, &row, fallback_uniform),
                ),
                RowKind::Geometric => (
                    "<b>geometric</b>: SIFT keypoints matched to the map's training images nearest the APR's pose, PnP in RANSAC".to_string(),
                    geometric_note(&summary.geometric, summary.queries),
                ),
                RowKind::EscalateGeometric => (
                    "<b>escalating, then geometric</b>".to_string(),
                    geometric_note(&summary.escalate_geometric, summary.queries),
                ),
                RowKind::HierarchicalGeometric => (
                    "<b>hierarchical + geometric</b>: S ≥ γ straight to matching, else the escalating schedule's steps, then matching".to_string(),
                    geometric_note(&summary.hierarchical_geometric, summary.queries),
                ),
            };
            result_row(name, &row, note)
        })
        .collect()
}

/// How many geometric poses passed the inlier threshold, and the time a query took.
fn geometric_note(g: &super::geometric::GeometricRow, queries: usize) -> String {
    format!(
        "{} of {queries} accepted; {:.0} ms a query",
        g.accepted, g.ms_per_query
    )
}

/// The APR's median errors of a group of test images (near or far from the training views).
fn group(g: &Option<super::summary::GroupMedians>) -> serde_json::Value {
    let (t, r, count) = g.map_or((f64::NAN, f64::NAN, 0), |g| {
        (g.median_t_m, g.median_r_deg, g.count)
    });
    serde_json::json!({"t": format!("{t:.3}"), "r": format!("{r:.2}"), "count": count})
}

/// The rows per test sequence: each run's medians as `t / r` cells.
fn sequence_rows(summary: &DemoSummary) -> Vec<serde_json::Value> {
    let cell = |m: Option<&hrapr_eval::metrics::Metrics>| {
        m.map_or_else(String::new, |m| {
            format!("{:.3} / {:.2}", m.median_t_m, m.median_r_deg)
        })
    };
    summary
        .sequences
        .iter()
        .map(|r| {
            serde_json::json!({
                "sequence": r.sequence,
                "count": r.queries,
                "cells": [
                    cell(Some(&r.original)),
                    cell(Some(&r.uniform_50)),
                    cell(Some(&r.escalate)),
                    cell(r.fallback_starts.as_ref()),
                    cell(r.fallback_uniform_50.as_ref()),
                ],
            })
        })
        .collect()
}

/// S as a detector: over all queries, and over those that retrieved something.
fn detector_rows(summary: &DemoSummary) -> Vec<serde_json::Value> {
    [
        ("all test queries", &summary.uncertainty),
        (
            "only those that retrieved something (S > 0): the embeddings' part",
            &summary.uncertainty_retrieved,
        ),
    ]
    .into_iter()
    .filter_map(|(label, u)| {
        u.as_ref().map(|u| {
            serde_json::json!({
                "label": label,
                "count": u.count,
                "auroc_t": fixed(u.auroc_t, 3),
                "auroc_r": fixed(u.auroc_r, 3),
                "spearman_t": fixed(u.spearman_t, 3),
                "spearman_r": fixed(u.spearman_r, 3),
            })
        })
    })
    .collect()
}

/// The γ chosen without test labels and the rows of each γ.
fn gamma_context(g: &super::summary::GammaComparison) -> serde_json::Value {
    let rows: Vec<Vec<String>> = g
        .rows
        .iter()
        .map(|r| {
            let fm = r.filter.as_ref().and_then(|f| f.metrics);
            let h = r.hierarchical.as_ref();
            vec![
                r.label.to_string(),
                format!("{:.4}", r.gamma),
                fixed(r.filter.as_ref().map(|f| 100.0 * f.retained), 1) + " %",
                fixed(fm.map(|m| m.median_t_m), 3),
                fixed(fm.map(|m| m.median_r_deg), 2),
                fixed(h.map(|h| h.metrics.median_t_m), 3),
                fixed(h.map(|h| h.metrics.median_r_deg), 2),
                fixed(h.map(|h| h.avg_steps), 1),
            ]
        })
        .collect();
    serde_json::json!({
        "rule": g.rule,
        "calibrated": g.auto.is_some(),
        "count": g.auto.as_ref().map(|a| a.count),
        "gamma": g.auto.as_ref().map(|a| format!("{:.4}", a.gamma)),
        "retained": g.auto.as_ref().map(|a| format!("{:.1}", 100.0 * a.retained)),
        "youden_j": g.auto.as_ref().map(|a| format!("{:.3}", a.youden_j)),
        "rows": rows,
    })
}

/// Refinement's wall times.
fn timing(t: &super::summary::Timing) -> serde_json::Value {
    serde_json::json!({
        "uniform_s": format!("{:.0}", t.uniform.wall_s),
        "uniform_s_per_step": format!("{:.3}", t.uniform.s_per_step),
        "hierarchical_s": format!("{:.0}", t.hierarchical.wall_s),
        "hierarchical_steps": t.hierarchical.steps_spent,
        "escalate_s": format!("{:.0}", t.escalate.wall_s),
        "escalate_steps": t.escalate.steps_spent,
    })
}

/// One query's matches against the training image nearest its geometric pose.
fn matches_context(root: &Path, ds: &Dataset) -> Result<Option<serde_json::Value>> {
    let Some(m) = super::matches::picture(&paths(root), ds)? else {
        return Ok(None);
    };
    Ok(Some(serde_json::json!({
        "png": png_data_uri(&m.image, m.image.width().min(960))?,
        "query": m.query,
        "reference": m.reference,
        "inliers": m.inliers,
        "matches": m.matches,
    })))
}

/// Queries beside their best-matching database images: the three highest and three lowest
/// non-zero scores.
fn strip(root: &Path, ds: &Dataset, plan: &DemoPlan) -> Result<Vec<serde_json::Value>> {
    let mut rows: Vec<(String, f64, String)> =
        read_similarity_details(&paths(root).similarity_details())?
            .into_iter()
            .filter_map(|d| d.best_match.map(|b| (d.name, d.score, b)))
            .collect();
    rows.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut pick: Vec<&(String, f64, String)> = rows.iter().take(3).collect();
    pick.extend(rows.iter().rev().take(3).rev());
    pick.dedup_by(|a, b| a.0 == b.0);
    let preds = read_pose_file(&paths(root).predictions())?;
    let mut out = Vec::new();
    for (name, score, best) in pick {
        let (Some(q), Some(b)) = (
            ds.test.iter().find(|f| &f.name == name),
            ds.train.iter().find(|f| &f.name == best),
        ) else {
            continue;
        };
        let err = preds
            .get(name)
            .map(|p| hrapr_geometry::PoseError::between(p, &q.pose));
        let c = score_colour(*score, plan.gamma);
        out.push(serde_json::json!({
            "query_png": png_data_uri(&load_rgb(q)?, 160)?,
            "match_png": png_data_uri(&load_rgb(b)?, 160)?,
            "colour": format!("{},{},{}", c.0, c.1, c.2),
            "score": format!("{score:.3}"),
            "reliable": *score >= plan.gamma,
            "error": err
                .map(|e| format!("{:.2} {} / {:.1}°", e.translation_m, ds.units.label(), e.rotation_deg))
                .unwrap_or_default(),
            "name": name,
            "best": best,
        }));
    }
    Ok(out)
}
