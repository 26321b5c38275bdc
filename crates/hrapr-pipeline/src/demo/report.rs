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
use hrapr_io::figure::{render_svg, save};
use hrapr_io::pose_file::read_pose_file;
use hrapr_io::similarity::read_similarity_file;
use hrapr_io::similarity_details::read_similarity_details;
use std::fmt::Write as _;
use std::path::Path;

const STYLE: &str = "body{font-family:sans-serif;max-width:1150px;margin:2em auto;color:#222;line-height:1.45}\
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:4px 8px;text-align:right}\
th{background:#eee}td:first-child,th:first-child{text-align:left}.note{background:#f6f6f6;padding:8px 12px;border-left:4px solid #888}\
.figs{display:flex;flex-wrap:wrap;gap:8px}.strip{display:flex;flex-wrap:wrap;gap:14px}.pair{border:1px solid #ccc;padding:6px;font-size:13px}\
.pair img{width:160px;image-rendering:auto;display:block}.good{color:#1a7f37}.bad{color:#b00}";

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

fn table_row(s: &mut String, name: &str, r: &SummaryRow, extra: &str) {
    let steps = r
        .avg_steps
        .map(|x| format!("{x:.1}"))
        .unwrap_or_else(|| "–".into());
    let m = r.metrics;
    let f = |v: Option<f64>, d: usize| v.map_or_else(|| "–".to_string(), |v| format!("{v:.d$}"));
    let _ = writeln!(
        s,
        "<tr><td>{name}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{steps}</td><td>{extra}</td></tr>",
        m.map_or(0, |m| m.count),
        f(m.map(|m| m.median_t_m), 3),
        f(m.map(|m| m.median_r_deg), 2),
        f(m.map(|m| 100.0 * m.acc_high), 1),
        f(m.map(|m| 100.0 * m.acc_medium), 1),
        f(m.map(|m| 100.0 * m.acc_low), 1),
    );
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
    let preds = read_pose_file(&paths(root).predictions())?;
    let simi = read_similarity_file(&paths(root).similarity())?;
    let figs = paths(root).figures();
    std::fs::create_dir_all(&figs)?;

    let sweep_fig = SweepFigure {
        title: format!(
            "{}: γ sweep of the {}",
            capitalised(labels.scene),
            labels.apr
        ),
        points: sweep,
        gamma: Some(plan.gamma),
    };
    save(&sweep_fig, &figs.join("sweep"))?;
    let coverage_fig = RiskCoverageFigure {
        title: format!("{}: risk–coverage of S", capitalised(labels.scene)),
        points: coverage,
        gamma: Some(plan.gamma),
    };
    save(&coverage_fig, &figs.join("risk_coverage"))?;
    let it_fig = IterationsFigure {
        title: format!(
            "Median error vs refinement steps, live runs (γ = {})",
            plan.gamma
        ),
        curves,
    };
    save(&it_fig, &figs.join("iterations"))?;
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
    let map_fig = ScoreMapFigure {
        title: "Top-down: training cameras and APR predictions coloured by S".into(),
        train: &train_xz,
        queries: &queries,
        gamma: plan.gamma,
    };
    save(&map_fig, &figs.join("trajectory"))?;

    let mut s = format!("<!doctype html><html><head><meta charset=\"utf-8\"><title>hrapr demo</title><style>{STYLE}</style></head><body>\n<h1>hrapr demo: HR-APR on a {}</h1>\n", labels.scene);
    s += "<p class=\"note\">An <b>absolute pose regressor</b> (APR) maps an image to a camera pose in one pass, but it is unreliable for \
          images unlike its training views. HR-APR scores each prediction: <b>S</b> is the highest cosine similarity between the \
          query's embedding and those of training images within d<sub>th</sub> of the predicted position (0 when none is that close). \
          <b>S ≥ γ</b> marks a prediction as reliable. The <b>filter</b> keeps only reliable predictions; <b>hierarchical refinement</b> \
          gives reliable ones few optimisation steps against a feature field and the rest many. \
          <b>Good</b> means: lower median errors, higher shares of accurate poses, and the hierarchical row about as accurate as 50 \
          steps everywhere while spending fewer steps.</p>\n";
    // Setup.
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
    let optimiser = if plan.stop_patience > 0 {
        format!(
            "{optimiser}; a query stops once its pose moved < 5 mm and < 0.1° over {} steps",
            plan.stop_patience
        )
    } else {
        optimiser
    };
    let trained = match (plan.train_from_stage, plan.adapt_bn) {
        (Some(8), true) => {
            "weights fixed, the head convolution's BatchNorm statistics re-estimated on the scene, the head trained".to_string()
        }
        (Some(k), true) => format!(
            "weights fixed, BatchNorm statistics of stages {k}–7 and the head convolution re-estimated on the scene, the head trained"
        ),
        (Some(8), false) => "the head convolution and the head trained, the rest fixed".to_string(),
        (Some(k), false) => format!("stages {k}–7, the head convolution and the head trained"),
        (None, _) => "backbone fixed, the head trained".to_string(),
    };
    let _ = writeln!(
        s,
        "<h2>Setup</h2><table><tr><th>item</th><th>value</th></tr>\
         <tr><td>scene</td><td>{}, {} training / {} test images at {}×{}{}</td></tr>{}\
         <tr><td>{}</td><td>PoseNet (EfficientNet-Lite0 from ImageNet, {}; 1280→1024 embedding→pose), {} epochs, input {}²</td></tr>\
         <tr><td>uncertainty</td><td>γ = {}, d<sub>th</sub> = {} m, 1024-d embeddings</td></tr>\
         <tr><td>refiner</td><td>feature field (grids {:?}, 16 features, {}×{} render, {} samples/ray), NeFeS pose mode (twist on the pose, per-channel cosine loss), {}; keep the APR pose when the loss rises</td></tr>\
         <tr><td>schedules</td><td>the paper's: {} steps when S ≥ γ, {} otherwise; escalating: a query stops at step {} when S ≥ γ and its loss is ≤ {} (converged) or its loss fell by less than {} % over the last {} steps (stalled), else goes on to {}; baseline: {} steps everywhere</td></tr>\
         <tr><td>queries evaluated</td><td>{}</td></tr></table>",
        labels.scene, plan.train_frames, plan.test_frames, plan.size.0, plan.size.1,
        if plan.dataset.is_some() { "" } else { " (hrapr synth), with depth" },
        labels.apr_setup.as_ref().map(|a| format!("<tr><td>APR</td><td>{a}</td></tr>")).unwrap_or_default(),
        if labels.apr_setup.is_some() { "extractor E" } else { "APR and extractor E" },
        trained, plan.epochs, plan.crop, plan.gamma, plan.dth,
        plan.resolutions, plan.grid.0, plan.grid.1, plan.samples, optimiser, plan.hs_steps, plan.ls_steps, plan.escalate_at, plan.escalate_loss,
        100.0 * plan.escalate_progress, plan.escalate_window, plan.ls_steps, plan.ls_steps, summary.queries
    );
    // The table.
    s += "<h2>Results</h2><p>Median errors: lower is better. Shares of queries within (0.25 m, 2°), (0.5 m, 5°), (5 m, 10°): higher is better. \
          Steps: refinement iterations per query.</p><table><tr><th>method</th><th>queries</th><th>median (m)</th><th>median (°)</th>\
          <th>≤0.25 m, 2° (%)</th><th>≤0.5 m, 5° (%)</th><th>≤5 m, 10° (%)</th><th>steps</th><th>note</th></tr>\n";
    // Steps saved, and against the ≤ 50-step run from the same starts.
    let note_of = |row: &SummaryRow, uniform: &super::summary::MethodRow| {
        let steps = row.avg_steps.unwrap_or(f64::NAN);
        let mut note = format!(
            "{:.1}% fewer steps than 50 everywhere",
            100.0 * (1.0 - steps / plan.ls_steps as f64)
        );
        if uniform.avg_steps < plan.ls_steps as f64 {
            if let Some(m) = row.metrics {
                let _ = write!(
                    note,
                    "; {:+.1}% steps, {:+.0}% / {:+.0}% median error against the ≤ 50-step row from the same starts",
                    100.0 * (steps / uniform.avg_steps - 1.0),
                    100.0 * (m.median_t_m / uniform.metrics.median_t_m - 1.0),
                    100.0 * (m.median_r_deg / uniform.metrics.median_r_deg - 1.0)
                );
            }
        }
        note
    };
    let fallback_uniform = summary
        .fallback
        .as_ref()
        .map_or(&summary.uniform_50, |f| &f.uniform_50);
    for row in summary.rows() {
        let (name, note) = match row.kind {
            RowKind::PoseNet => (
                "the built-in PoseNet (E) alone, for comparison".to_string(),
                String::new(),
            ),
            RowKind::Apr => (format!("APR alone ({})", labels.apr), String::new()),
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
                format!(
                    "hierarchical (HR-APR's rule: {} steps if S ≥ γ, else {})",
                    plan.hs_steps, plan.ls_steps
                ),
                note_of(&row, &summary.uniform_50),
            ),
            RowKind::Escalate => (
                format!(
                    "<b>escalating</b> (stop at {} steps when reliable and converged, or stalled; else {})",
                    plan.escalate_at, plan.ls_steps
                ),
                note_of(&row, &summary.uniform_50),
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
                format!(
                    "<b>fallback + hierarchical</b> ({} steps from the APR's pose if S ≥ γ, else {} from the retrieved one)",
                    plan.hs_steps, plan.ls_steps
                ),
                note_of(&row, fallback_uniform),
            ),
            RowKind::FallbackEscalate => (
                format!(
                    "<b>fallback + escalating</b> (stop at {} steps when reliable and converged, or stalled; else {})",
                    plan.escalate_at, plan.ls_steps
                ),
                note_of(&row, fallback_uniform),
            ),
        };
        table_row(&mut s, &name, &row, &note);
    }
    s += "</table>\n";
    let nf = &summary.near_far;
    let group = |g: &Option<super::summary::GroupMedians>| {
        g.map_or((f64::NAN, f64::NAN, 0), |g| {
            (g.median_t_m, g.median_r_deg, g.count)
        })
    };
    let (near, far) = (group(&nf.near), group(&nf.far));
    let _ = writeln!(
        s,
        "<p>AUROC of S for detecting predictions worse than (0.25 m, 5°): <b>{}</b> (1 = S ranks every bad prediction below every good one, 0.5 = no better than chance).<br>\
         APR median error of test images near the training views: {:.3} m / {:.2}° ({} images); far from them: {:.3} m / {:.2}° ({} images).</p>",
        summary.auroc.map(|a| format!("{a:.3}")).unwrap_or_else(|| "undefined".into()),
        near.0, near.1, near.2,
        far.0, far.1, far.2,
    );
    s += "<table><tr><th>S as a detector of errors ≤ the median</th><th>queries</th><th>AUROC t</th><th>AUROC r</th><th>Spearman(S, error) t</th><th>Spearman r</th></tr>\n";
    for (label, u) in [
        ("all test queries", &summary.uncertainty),
        (
            "only those that retrieved something (S > 0): the embeddings' part",
            &summary.uncertainty_retrieved,
        ),
    ] {
        let f = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |v| format!("{v:.3}"));
        if let Some(u) = u {
            let _ =
                writeln!(
                s,
                "<tr><td>{label}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                u.count, f(u.auroc_t), f(u.auroc_r), f(u.spearman_t), f(u.spearman_r)
            );
        }
    }
    s += "</table>\n";
    let g = &summary.gamma;
    let _ = writeln!(
        s,
        "<h3>γ without test labels</h3><p><code>--gamma auto</code>: a calibration model trained like E but without the last training sequence \
         predicts that sequence and scores it against its embeddings of the others; {}. On those {} calibration queries γ = {:.4} keeps {:.1} % \
         (J = {:.3}). <i>Hindsight</i> applies the same rule to the test queries' own errors, which a user does not have; <i>plan</i> is the demo's fixed γ, \
         chosen on the test queries. The hierarchical rows apply the paper's rule to the uniform run's poses after 10 and 50 steps (offline).</p>",
        g.rule, g.auto.count, g.auto.gamma, 100.0 * g.auto.retained, g.auto.youden_j
    );
    s += "<table><tr><th>γ</th><th>value</th><th>filter: kept</th><th>filter: median (m)</th><th>filter: median (°)</th><th>hierarchical: median (m)</th><th>hierarchical: median (°)</th><th>steps</th></tr>\n";
    for r in &g.rows {
        let f =
            |v: Option<f64>, d: usize| v.map_or_else(|| "–".to_string(), |v| format!("{v:.d$}"));
        let fm = r.filter.as_ref().and_then(|f| f.metrics);
        let h = r.hierarchical.as_ref();
        let _ = writeln!(
            s,
            "<tr><td>{}</td><td>{:.4}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            r.label,
            r.gamma,
            f(r.filter.as_ref().map(|f| 100.0 * f.retained), 1) + " %",
            f(fm.map(|m| m.median_t_m), 3),
            f(fm.map(|m| m.median_r_deg), 2),
            f(h.map(|h| h.metrics.median_t_m), 3),
            f(h.map(|h| h.metrics.median_r_deg), 2),
            f(h.map(|h| h.avg_steps), 1),
        );
    }
    s += "</table>\n";
    let t = &summary.timing;
    let _ = writeln!(
        s,
        "<p>Wall time of refinement on this machine: 50 steps everywhere {:.0} s ({:.3} s per step); the paper's rule {:.0} s for {} steps; escalating {:.0} s for {} steps.</p>",
        t.uniform.wall_s, t.uniform.s_per_step, t.hierarchical.wall_s, t.hierarchical.steps_spent,
        t.escalate.wall_s, t.escalate.steps_spent
    );
    // Figures.
    s += "<h2>Does the score tell good predictions from bad? (paper Fig. 5)</h2><p>As γ rises, fewer predictions are kept (green) and their mean errors, \
          relative to those of all predictions (blue: translation, red: rotation), fall below 1: the score keeps the good ones.</p>\n";
    s += &render_svg(&sweep_fig).map_err(|e| anyhow::anyhow!(e))?;
    s += "<p>Risk–coverage: the median error of the queries with the highest scores against the share kept. A score that ranks \
          good predictions first keeps the error low at small shares; a flat curve means S does not order them.</p>\n";
    s += &render_svg(&coverage_fig).map_err(|e| anyhow::anyhow!(e))?;
    s += "<h2>How many refinement steps do queries need? (paper Fig. 4)</h2><p>Median error after each number of steps, for reliable queries (S ≥ γ) and the others. \
          Reliable ones start closer to the truth; the hierarchical schedule stops them early, which loses little \
          where their curve has flattened and saves the steps the unreliable ones need (in the paper, reliable queries largely converge within 10 steps indoors, the others need 10 to 50; compare the table's hierarchical row with 50 steps).</p>\n";
    s += &render_svg(&it_fig).map_err(|e| anyhow::anyhow!(e))?;
    s += "<h2>Where are the predictions?</h2><p>Training cameras in grey; each APR prediction is a dot coloured by its score, joined to the true camera position. \
          Far from the training views, predictions drift and their scores drop.</p>\n";
    s += &render_svg(&map_fig).map_err(|e| anyhow::anyhow!(e))?;
    // Strip of queries and their best matches (Fig. 6).
    s += &strip(root, ds, plan)?;
    // Field curves.
    let curves_svg = paths(root).field().join("curves.svg");
    if let Ok(svg) = std::fs::read_to_string(&curves_svg) {
        s += "<h2>Feature field training</h2><p>PSNR of rendered colours (higher is better) and L1 error of rendered features (lower is better) per training batch.</p>\n";
        s += &svg;
    }
    s += "<h2>Files</h2><p>Everything above comes from files in this folder: <code>summary.json</code> (every number), <code>predictions.txt</code>, \
          <code>similarity.txt</code>, <code>refine/refined_N.txt</code>, <code>refine/hierarchical.txt</code>, and <code>figures/*.png|svg</code>. \
          Rerun <code>hrapr demo</code> to reuse them, or with <code>--overwrite</code> to redo them.</p></body></html>\n";
    let page = paths(root).report();
    hrapr_io::atomic::write_bytes_atomically(&page, s)?;
    Ok(())
}

/// Queries beside their best-matching database images: the three highest and three lowest
/// non-zero scores.
fn strip(root: &Path, ds: &Dataset, plan: &DemoPlan) -> Result<String> {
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
    let mut s = String::from("<h2>Queries and their best database matches (paper Fig. 6)</h2><p>Each pair: the query image (left) and the training image \
        with the highest similarity among those within d<sub>th</sub> of the predicted position (right). A high S means the prediction lands \
        where the scene looks like the query.</p><div class=\"strip\">\n");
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
        let verdict = if *score >= plan.gamma {
            "<span class=\"good\">reliable</span>"
        } else {
            "<span class=\"bad\">unreliable</span>"
        };
        let _ = writeln!(
            s,
            "<div class=\"pair\"><div style=\"display:flex;gap:4px\"><img src=\"{}\" alt=\"query\"><img src=\"{}\" alt=\"best match\"></div>\
             <div><span style=\"color:rgb({},{},{})\">■</span> S = {score:.3} ({verdict}); APR error {}</div><div>{name} ↔ {best}</div></div>",
            png_data_uri(&load_rgb(q)?, 160)?,
            png_data_uri(&load_rgb(b)?, 160)?,
            c.0, c.1, c.2,
            err.map(|e| format!("{:.2} m / {:.1}°", e.translation_m, e.rotation_deg)).unwrap_or_default(),
        );
    }
    s += "</div>\n";
    Ok(s)
}
