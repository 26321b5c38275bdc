//! `hrapr demo --apr mstransformer`: HR-APR over a second APR. One MS-Transformer is trained
//! over the four indoor scenes; per scene, E (the built-in PoseNet, trained on that scene as
//! the room's demo trains it) gives S, a field of that scene refines, and the scene's rows
//! join the average over scenes as in the paper's Table II.

use super::summary::{posenet_metrics, FallbackRows, MethodRow};
use super::{predict_with_e, stage, DemoPaths, DemoSummary, MsDemoPlan, SceneStages};
use crate::learn::{self, AprKind};
use crate::synth;
use anyhow::{Context, Result};
use hrapr_eval::metrics::Metrics;
use hrapr_eval::scene::FilterReport;
use hrapr_geometry::PoseError;
use hrapr_io::dataset::{open_scenes, Dataset};
use hrapr_io::pose_file::read_pose_file;
use hrapr_io::scenes::read_predicted_scenes;
use hrapr_io::similarity::read_similarity_file;
use std::path::Path;

/// Every number of `hrapr demo --apr mstransformer`: the average over scenes under the keys of
/// the room's summary, and each scene's full summary.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MultiSceneSummary {
    /// The APR (`mstransformer`).
    pub apr: AprKind,
    /// The scenes, in the dataset's order.
    pub scenes: Vec<String>,
    /// Queries evaluated over all scenes (those refined).
    pub queries: usize,
    /// The APR alone: the average over scenes (every statistic the mean of the scenes', as
    /// the paper's "Avg." rows).
    pub original: Metrics,
    /// The built-in PoseNet (E) on the same queries, averaged the same way.
    pub posenet: Metrics,
    /// The filter S ≥ γ: mean retained share, and the average metrics of the scenes where it
    /// kept something (`None` when it kept nothing anywhere).
    pub filter: Option<FilterReport>,
    /// The paper's hierarchical rule (live runs); steps per query over all scenes' queries.
    pub hierarchical: MethodRow,
    /// The escalating schedule (live runs).
    pub escalate: MethodRow,
    /// 10 steps everywhere.
    pub uniform_10: MethodRow,
    /// Up to 50 steps everywhere.
    pub uniform_50: MethodRow,
    /// The geometric step alone from the APR's poses, averaged the same way.
    pub geometric: MethodRow,
    /// The escalating schedule, then the geometric step.
    pub escalate_geometric: MethodRow,
    /// Reliable queries straight to the geometric step, the others after the escalating
    /// schedule's steps.
    pub hierarchical_geometric: MethodRow,
    /// The retrieval fallback (`--fallback`), averaged over the scenes like the rows above;
    /// `retrieved` counts the queries of every scene.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fallback: Option<FallbackRows>,
    /// Mean over scenes of S's AUROC for predictions worse than (0.25 m, 5°) (scenes where it
    /// is defined).
    pub auroc: Option<f64>,
    /// Share of all test images whose scene MS-Transformer classified right.
    pub scene_accuracy: f64,
    /// The APR and the filter over every scene's evaluated queries pooled: whether S picks out
    /// better predictions where a per-scene filter keeps too few to tell.
    pub pooled: Pooled,
    /// Each scene.
    pub per_scene: Vec<SceneSummary>,
    /// The plan.
    pub plan: MsDemoPlan,
}

/// One scene of the multi-scene demo.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SceneSummary {
    /// The scene.
    pub name: String,
    /// The built-in PoseNet (E) on the same queries as `summary.original`.
    pub posenet: Metrics,
    /// Share of the scene's test images classified as this scene.
    pub scene_accuracy: f64,
    /// Test images classified.
    pub test_images: usize,
    /// The scene's summary, as the room's (also in the scene's folder).
    #[serde(flatten)]
    pub summary: DemoSummary,
}

/// The APR alone and the filter S ≥ γ over all scenes' evaluated queries together.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Pooled {
    /// The APR alone.
    pub original: Metrics,
    /// The filter.
    pub filter: FilterReport,
}

impl Pooled {
    /// One sentence: the APR's median over all queries and what the filter keeps.
    pub fn describe(&self) -> String {
        format!(
            "All scenes' queries pooled: the APR's median {:.3} m / {:.2}° over {}; the filter keeps {} ({:.1} %){}",
            self.original.median_t_m,
            self.original.median_r_deg,
            self.original.count,
            self.filter.retained_count,
            100.0 * self.filter.retained,
            self.filter.metrics.map_or(String::new(), |m| format!(
                " at {:.3} m / {:.2}°",
                m.median_t_m, m.median_r_deg
            ))
        )
    }
}

/// One row of the multi-scene table: a method's median errors per scene and on average.
#[derive(Debug, Clone)]
pub struct MultiRow {
    /// The method.
    pub label: &'static str,
    /// Per scene, in order, `None` where the filter kept nothing.
    pub scenes: Vec<Option<Metrics>>,
    /// The average.
    pub average: Option<Metrics>,
    /// Steps per query over all scenes (refinement rows).
    pub avg_steps: Option<f64>,
}

impl MultiSceneSummary {
    /// The table, in the paper's Table II shape (methods × scenes and their average).
    pub fn rows(&self) -> Vec<MultiRow> {
        let per = |f: &dyn Fn(&DemoSummary) -> Option<Metrics>| -> Vec<Option<Metrics>> {
            self.per_scene.iter().map(|s| f(&s.summary)).collect()
        };
        let refined = |label, f: fn(&DemoSummary) -> MethodRow, avg: &MethodRow| MultiRow {
            label,
            scenes: per(&|s| Some(f(s).metrics)),
            average: Some(avg.metrics),
            avg_steps: Some(avg.avg_steps),
        };
        let mut rows = vec![
            MultiRow {
                label: "built-in PoseNet (E)",
                scenes: self.per_scene.iter().map(|s| Some(s.posenet)).collect(),
                average: Some(self.posenet),
                avg_steps: None,
            },
            MultiRow {
                label: "MS-Transformer",
                scenes: per(&|s| Some(s.original)),
                average: Some(self.original),
                avg_steps: None,
            },
            MultiRow {
                label: "filter S ≥ γ",
                scenes: per(&|s| s.filter.as_ref().and_then(|f| f.metrics)),
                average: self.filter.as_ref().and_then(|f| f.metrics),
                avg_steps: None,
            },
            refined("refined, 10 steps", |s| s.uniform_10, &self.uniform_10),
            refined("refined, ≤ 50 steps", |s| s.uniform_50, &self.uniform_50),
            refined(
                "hierarchical (paper's rule)",
                |s| s.hierarchical,
                &self.hierarchical,
            ),
            refined(
                "escalating (HR-APR + refiner)",
                |s| s.escalate,
                &self.escalate,
            ),
            refined(
                "geometric (matching + PnP)",
                |s| s.geometric.method(),
                &self.geometric,
            ),
            refined(
                "escalating, then geometric",
                |s| s.escalate_geometric.method(),
                &self.escalate_geometric,
            ),
            refined(
                "hierarchical + geometric",
                |s| s.hierarchical_geometric.method(),
                &self.hierarchical_geometric,
            ),
        ];
        if let Some(avg) = &self.fallback {
            let from = |s: &DemoSummary| s.fallback.expect("every scene ran the fallback");
            rows.push(MultiRow {
                label: "retrieval fallback (S < γ: the retrieved pose)",
                scenes: per(&|s| Some(from(s).starts)),
                average: Some(avg.starts),
                avg_steps: None,
            });
            let fallback = |label, f: fn(&FallbackRows) -> MethodRow, avg: &MethodRow| MultiRow {
                label,
                scenes: per(&|s| Some(f(&from(s)).metrics)),
                average: Some(avg.metrics),
                avg_steps: Some(avg.avg_steps),
            };
            rows.push(fallback(
                "fallback, ≤ 50 steps",
                |f| f.uniform_50,
                &avg.uniform_50,
            ));
            rows.push(fallback(
                "fallback + hierarchical",
                |f| f.hierarchical,
                &avg.hierarchical,
            ));
            rows.push(fallback(
                "fallback + escalating",
                |f| f.escalate,
                &avg.escalate,
            ));
        }
        rows
    }

    /// The average over scenes of their summaries.
    fn of(per_scene: Vec<SceneSummary>, pooled: Pooled, plan: &MsDemoPlan) -> Result<Self> {
        let metrics = |f: &dyn Fn(&SceneSummary) -> Metrics| -> Result<Metrics> {
            Metrics::average(&per_scene.iter().map(f).collect::<Vec<_>>())
                .context("no scene to average")
        };
        let method = |f: fn(&DemoSummary) -> MethodRow| -> Result<MethodRow> {
            average_method(&per_scene.iter().map(|s| f(&s.summary)).collect::<Vec<_>>())
        };
        let filters: Vec<&FilterReport> = per_scene
            .iter()
            .filter_map(|s| s.summary.filter.as_ref())
            .collect();
        let filter = (!filters.is_empty()).then(|| FilterReport {
            retained: filters.iter().map(|f| f.retained).sum::<f64>() / per_scene.len() as f64,
            retained_count: filters.iter().map(|f| f.retained_count).sum(),
            metrics: Metrics::average(
                &filters.iter().filter_map(|f| f.metrics).collect::<Vec<_>>(),
            ),
        });
        let aurocs: Vec<f64> = per_scene.iter().filter_map(|s| s.summary.auroc).collect();
        let tested: usize = per_scene.iter().map(|s| s.test_images).sum();
        let right: f64 = per_scene
            .iter()
            .map(|s| s.scene_accuracy * s.test_images as f64)
            .sum();
        Ok(MultiSceneSummary {
            apr: AprKind::Mstransformer,
            scenes: per_scene.iter().map(|s| s.name.clone()).collect(),
            queries: per_scene.iter().map(|s| s.summary.queries).sum(),
            original: metrics(&|s| s.summary.original)?,
            posenet: metrics(&|s| s.posenet)?,
            filter,
            hierarchical: method(|s| s.hierarchical)?,
            escalate: method(|s| s.escalate)?,
            uniform_10: method(|s| s.uniform_10)?,
            uniform_50: method(|s| s.uniform_50)?,
            geometric: method(|s| s.geometric.method())?,
            escalate_geometric: method(|s| s.escalate_geometric.method())?,
            hierarchical_geometric: method(|s| s.hierarchical_geometric.method())?,
            fallback: average_fallback(&per_scene)?,
            auroc: (!aurocs.is_empty()).then(|| aurocs.iter().sum::<f64>() / aurocs.len() as f64),
            scene_accuracy: right / tested.max(1) as f64,
            pooled,
            per_scene,
            plan: plan.clone(),
        })
    }
}

/// Scenes' rows of one refinement method as one: the mean of their metrics, and steps per
/// query over every scene's queries (the paper's Cambridge rule: total steps over total
/// queries).
fn average_method(rows: &[MethodRow]) -> Result<MethodRow> {
    let queries: usize = rows.iter().map(|r| r.metrics.count).sum();
    let steps: f64 = rows
        .iter()
        .map(|r| r.avg_steps * r.metrics.count as f64)
        .sum();
    Ok(MethodRow {
        metrics: Metrics::average(&rows.iter().map(|r| r.metrics).collect::<Vec<_>>())
            .context("no scene to average")?,
        avg_steps: steps / queries.max(1) as f64,
    })
}

/// The fallback's rows averaged over the scenes, when every scene ran it.
fn average_fallback(per_scene: &[SceneSummary]) -> Result<Option<FallbackRows>> {
    let Some(rows) = per_scene
        .iter()
        .map(|s| s.summary.fallback)
        .collect::<Option<Vec<FallbackRows>>>()
    else {
        return Ok(None);
    };
    let method =
        |f: fn(&FallbackRows) -> MethodRow| average_method(&rows.iter().map(f).collect::<Vec<_>>());
    Ok(Some(FallbackRows {
        retrieved: rows.iter().map(|r| r.retrieved).sum(),
        starts: Metrics::average(&rows.iter().map(|r| r.starts).collect::<Vec<_>>())
            .context("no scene to average")?,
        uniform_50: method(|r| r.uniform_50)?,
        hierarchical: method(|r| r.hierarchical)?,
        escalate: method(|r| r.escalate)?,
    }))
}

/// Runs the multi-scene demo into `d`.
pub(crate) fn run(
    d: &DemoPaths,
    plan: &MsDemoPlan,
    gpu: bool,
    ow: bool,
) -> Result<MultiSceneSummary> {
    let total = 4;
    let data = d.scenes();
    stage(
        1,
        total,
        "generating the indoor scenes (chess, fire, kitchen, stairs)",
    );
    let (scenes, settings) = plan.synth();
    synth::synthesize(&scenes, &settings, &data, ow)?;
    let scenes = open_scenes(&data)?;

    stage(
        2,
        total,
        "training E (the built-in PoseNet) on each scene, its poses and the query embeddings",
    );
    for (name, _) in &scenes {
        tracing::info!("{name}: E");
        let sd = DemoPaths { root: d.sub(name) };
        let model = sd.model();
        learn::train(&plan.scene.train(data.join(name), model.clone(), gpu), ow)?;
        predict_with_e(
            &data.join(name),
            &plan.scene,
            &model,
            &sd.posenet_predictions(),
            &sd,
            gpu,
            ow,
        )?;
    }

    // MS-Transformer's training keeps about one of the two cores busy, but nothing runs beside
    // it: E's training on burn gives other numbers when it shares the cores (its parallel
    // sums split differently), and the demo's tables must repeat.
    stage(
        3,
        total,
        "training MS-Transformer over every scene, and its poses of each scene's test images",
    );
    let ms = d.mstransformer_model();
    learn::train(&plan.train(data.clone(), ms.clone(), gpu), ow)?;
    for (name, _) in &scenes {
        let job = learn::PredictJob {
            gpu,
            scene: Some(name.clone()),
            ..learn::PredictJob::new(
                ms.clone(),
                data.clone(),
                d.sub(name).join("predictions.txt"),
            )
        };
        learn::predict(&job, ow)?;
    }

    stage(
        4,
        total,
        "per scene: S, the field, refinement, evaluation and report",
    );
    let apr_setup = format!(
        "MS-Transformer over all {} scenes (EfficientNet-Lite0 from ImageNet, fixed; its two maps cached for {} view(s) per image), {} epochs, batch {}, Adam {} (× 0.1 every {} epochs), input {}²",
        scenes.len(),
        plan.ms_aug_copies + 1,
        plan.ms_epochs,
        plan.ms_batch,
        plan.ms_lr,
        plan.ms_lr_step,
        plan.ms_crop
    );
    let mut per_scene = Vec::with_capacity(scenes.len());
    for (i, (name, ds)) in scenes.iter().enumerate() {
        tracing::info!("scene {}/{}: {name}", i + 1, scenes.len());
        let sd = DemoPaths { root: d.sub(name) };
        let dataset = data.join(name);
        let label = format!("synthetic {name} scene");
        let stages = SceneStages {
            dir: &sd,
            dataset: &dataset,
            scene: name,
            dataset_label: &label,
            model: &sd.model(),
            apr_kind: AprKind::Mstransformer,
            apr: "MS-Transformer",
            apr_setup: Some(apr_setup.clone()),
            gpu,
        };
        let summary = stages.run(&plan.scene, ds, (1, 8), ow)?.summary;
        let posenet = posenet_metrics(&sd)?;
        let (scene_accuracy, test_images) = scene_accuracy(&sd.predicted_scenes(), name)?;
        per_scene.push(SceneSummary {
            name: name.clone(),
            posenet,
            scene_accuracy,
            test_images,
            summary,
        });
    }
    let pooled = pooled(d, &scenes, plan.scene.gamma)?;
    let summary = MultiSceneSummary::of(per_scene, pooled, plan)?;
    hrapr_io::atomic::write_bytes_atomically(
        &d.summary(),
        serde_json::to_string_pretty(&summary)?,
    )?;
    write_report(&d.report(), &summary)?;
    Ok(summary)
}

/// The APR's errors on every scene's evaluated queries, and those with S ≥ γ.
fn pooled(d: &DemoPaths, scenes: &[(String, Dataset)], gamma: f64) -> Result<Pooled> {
    let (mut all, mut kept) = (Vec::new(), Vec::new());
    for (name, _) in scenes {
        let sd = DemoPaths { root: d.sub(name) };
        let poses = read_pose_file(&sd.predictions())?;
        let scores = read_similarity_file(&sd.similarity())?;
        for g in read_pose_file(&sd.eval_gt())?.iter() {
            let p = poses.get(&g.name).with_context(|| {
                format!(
                    "{} has no pose for `{}`",
                    sd.predictions().display(),
                    g.name
                )
            })?;
            let e = PoseError::between(p, &g.pose);
            all.push(e);
            if scores.get(&g.name).unwrap_or(0.0) >= gamma {
                kept.push(e);
            }
        }
    }
    Ok(Pooled {
        original: Metrics::from_errors(&all).context("no query evaluated")?,
        filter: FilterReport {
            retained: kept.len() as f64 / all.len() as f64,
            retained_count: kept.len(),
            metrics: Metrics::from_errors(&kept),
        },
    })
}

/// The share of a scene's test images classified as `scene`, and their number.
fn scene_accuracy(path: &Path, scene: &str) -> Result<(f64, usize)> {
    let predicted = read_predicted_scenes(path)?;
    anyhow::ensure!(!predicted.is_empty(), "{} is empty", path.display());
    let right = predicted.iter().filter(|p| p.scene == scene).count();
    Ok((right as f64 / predicted.len() as f64, predicted.len()))
}

/// The top-level `report.html`: the Table II-shaped results, links to each scene's report.
fn write_report(path: &Path, s: &MultiSceneSummary) -> Result<()> {
    let cell = |m: &Option<Metrics>| {
        m.map_or_else(
            || "–".to_string(),
            |m| format!("{:.3} / {:.2}", m.median_t_m, m.median_r_deg),
        )
    };
    let rows: Vec<serde_json::Value> = s
        .rows()
        .iter()
        .map(|r| {
            serde_json::json!({
                "label": r.label,
                "cells": r.scenes.iter().map(cell).collect::<Vec<_>>(),
                "average": cell(&r.average),
                "steps": r.avg_steps.map_or("–".into(), |v| format!("{v:.1}")),
            })
        })
        .collect();
    let per_scene: Vec<serde_json::Value> = s
        .per_scene
        .iter()
        .map(|p| serde_json::json!({"name": p.name, "accuracy": format!("{:.1}", 100.0 * p.scene_accuracy)}))
        .collect();
    let context = serde_json::json!({
        "scenes": s.scenes,
        "rows": rows,
        "accuracy": format!("{:.1}", 100.0 * s.scene_accuracy),
        "per_scene": per_scene,
        "pooled": s.pooled.describe(),
    });
    let page = hrapr_eval::page::render("multi.html", TEMPLATE, context)?;
    hrapr_io::atomic::write_bytes_atomically(path, page)?;
    Ok(())
}

/// The top-level page's template.
const TEMPLATE: &str = include_str!("../../templates/multi.html");
