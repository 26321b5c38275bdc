//! Every scene of one APR from result files in the authors' layout
//! (`DIR/APR/{7Scenes,Cambridge}/{scene}_{train_gt,test_gt,predict,Nefes_N}.txt` and
//! `DIR/APR/simi_ranking/{scene}_simi_{100·d_th}.txt`), evaluated with per-scene settings from a
//! TOML file, and rendered as the paper's Tables I–III.

use crate::consistency::{check_similarity, ConsistencyReport};
use crate::iterations::{curves, GroupCurve};
use crate::scene::{errors, AlignedScene, Hierarchical, SceneInputs, SceneReport, Source};
use crate::sweep::{gamma_grid, sweep, SweepPoint};
use crate::uncertainty::{risk_coverage, CoveragePoint};
use crate::EvalError;
use hrapr_io::pose_file::read_pose_file;
use hrapr_io::similarity::read_similarity_file;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// The settings that reproduce the paper's DFNet tables.
pub const PAPER_CONFIG: &str = include_str!("../configs/dfnet-paper.toml");

/// Per-dataset defaults.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetConfig {
    /// Retrieval radius, metres.
    pub dth: f64,
    /// Steps for reliable queries.
    pub hs_steps: u32,
    /// Steps for unreliable queries.
    pub ls_steps: u32,
}

/// One scene.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SceneConfig {
    /// Dataset folder (`7Scenes`, `Cambridge`).
    pub dataset: String,
    /// Scene name as in file names.
    pub name: String,
    /// Label for tables (defaults to the name).
    pub label: Option<String>,
    /// Similarity threshold γ.
    pub gamma: f64,
    /// Similarity file name in `simi_ranking/` (defaults to `{name}_simi_{100·d_th}.txt`).
    pub similarity: Option<String>,
    /// Overrides of the dataset's d_th and steps.
    pub dth: Option<f64>,
    /// Override of hs steps.
    pub hs_steps: Option<u32>,
    /// Override of ls steps.
    pub ls_steps: Option<u32>,
}

/// A reproduce configuration.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ReproduceConfig {
    /// Defaults by dataset.
    pub datasets: BTreeMap<String, DatasetConfig>,
    /// Scenes, in table order.
    pub scene: Vec<SceneConfig>,
}

impl ReproduceConfig {
    /// Parses a TOML configuration; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, EvalError> {
        let c: Self = toml::from_str(text)
            .map_err(|e| EvalError::Input(format!("{}: {e}", path.display())))?;
        for s in &c.scene {
            if !c.datasets.contains_key(&s.dataset) {
                return Err(EvalError::Input(format!(
                    "{}: scene `{}` names dataset `{}`, which has no [datasets.{}] section",
                    path.display(),
                    s.name,
                    s.dataset,
                    s.dataset
                )));
            }
            if !(0.0..=1.0).contains(&s.gamma) {
                return Err(EvalError::Input(format!(
                    "{}: scene `{}`: gamma {} is outside 0..1",
                    path.display(),
                    s.name,
                    s.gamma
                )));
            }
        }
        Ok(c)
    }

    /// The paper's configuration.
    pub fn paper() -> Self {
        Self::parse(PAPER_CONFIG, Path::new("dfnet-paper.toml")).expect("the shipped config parses")
    }
}

/// The resolved settings of a scene.
#[derive(Debug, Clone, Serialize)]
pub struct SceneSettings {
    /// Dataset.
    pub dataset: String,
    /// Scene name.
    pub name: String,
    /// Table label.
    pub label: String,
    /// Retrieval radius.
    pub dth: f64,
    /// The schedule.
    pub schedule: Hierarchical,
}

/// One scene's full result.
#[derive(Debug, Clone, Serialize)]
pub struct SceneResult {
    /// Its settings.
    pub settings: SceneSettings,
    /// The evaluation.
    pub report: SceneReport,
    /// Whether the similarity file belongs to the predictions.
    pub consistency: Option<ConsistencyReport>,
    /// Error vs iterations for hs/ls.
    pub curves: Vec<GroupCurve>,
    /// The γ sweep.
    #[serde(skip)]
    pub sweep: Vec<SweepPoint>,
    /// The risk–coverage curve of S.
    #[serde(skip)]
    pub risk_coverage: Vec<CoveragePoint>,
}

/// All scenes of an APR.
#[derive(Debug, Clone, Serialize)]
pub struct ReproduceReport {
    /// The APR's folder name.
    pub apr: String,
    /// Scenes in configuration order.
    pub scenes: Vec<SceneResult>,
}

fn source<T>(
    path: PathBuf,
    read: impl Fn(&Path) -> Result<T, hrapr_io::FormatError>,
) -> Result<Source<T>, EvalError> {
    let data = read(&path)?;
    Ok(Source { path, data })
}

/// Evaluates every scene of `config` under `results/apr`.
pub fn reproduce(
    results: &Path,
    apr: &str,
    config: &ReproduceConfig,
) -> Result<ReproduceReport, EvalError> {
    let root = results.join(apr);
    if !root.is_dir() {
        return Err(EvalError::Input(format!(
            "{}: no such results folder",
            root.display()
        )));
    }
    let mut scenes = Vec::new();
    for sc in &config.scene {
        let ds = &config.datasets[&sc.dataset];
        let dth = sc.dth.unwrap_or(ds.dth);
        let settings = SceneSettings {
            dataset: sc.dataset.clone(),
            name: sc.name.clone(),
            label: sc.label.clone().unwrap_or_else(|| sc.name.clone()),
            dth,
            schedule: Hierarchical {
                gamma: sc.gamma,
                hs_steps: sc.hs_steps.unwrap_or(ds.hs_steps),
                ls_steps: sc.ls_steps.unwrap_or(ds.ls_steps),
            },
        };
        let dir = root.join(&sc.dataset);
        let file = |suffix: &str| dir.join(format!("{}_{suffix}.txt", sc.name));
        let sim_name = sc
            .similarity
            .clone()
            .unwrap_or_else(|| format!("{}_simi_{}.txt", sc.name, (dth * 100.0).round() as u32));
        let mut refined = BTreeMap::new();
        for steps in [10u32, 30, 50] {
            let p = file(&format!("Nefes_{steps}"));
            if p.exists() {
                refined.insert(steps, source(p, read_pose_file)?);
            }
        }
        let inputs = SceneInputs {
            gt: source(file("test_gt"), read_pose_file)?,
            predictions: source(file("predict"), read_pose_file)?,
            similarity: Some(source(
                root.join("simi_ranking").join(sim_name),
                read_similarity_file,
            )?),
            refined,
        };
        let aligned: AlignedScene = inputs.align()?;
        let mut report = aligned.evaluate(Some(settings.schedule))?;
        let train_path = file("train_gt");
        let consistency = if train_path.exists() {
            let train = read_pose_file(&train_path)?;
            let train: Vec<_> = train.iter().map(|e| e.pose).collect();
            let c = check_similarity(
                &train,
                &aligned.predictions,
                &aligned.names,
                aligned.scores.as_deref().unwrap_or(&[]),
                dth,
            );
            if !c.consistent() {
                report.warnings.push(c.summary(dth));
            }
            Some(c)
        } else {
            None
        };
        scenes.push(SceneResult {
            curves: curves(&aligned, sc.gamma),
            sweep: sweep(&aligned, &gamma_grid(100)),
            risk_coverage: risk_coverage(
                aligned.scores.as_deref().unwrap_or(&[]),
                &errors(&aligned.predictions, &aligned.gt),
            ),
            settings,
            report,
            consistency,
        });
    }
    Ok(ReproduceReport {
        apr: apr.to_string(),
        scenes,
    })
}

/// A share as the paper prints it: percent with one decimal, no trailing `.0`.
pub fn pct(v: f64) -> String {
    let s = format!("{:.1}", v * 100.0);
    s.strip_suffix(".0").map(str::to_string).unwrap_or(s)
}

/// One row of a median table: a method's per-scene medians and averages.
#[derive(Debug, Clone, Serialize)]
pub struct MedianRow {
    /// Method name.
    pub method: String,
    /// `(median_t_m, median_r_deg)` per scene, in scene order.
    pub per_scene: Vec<(f64, f64)>,
    /// Mean of the scenes' median translation errors.
    pub avg_t_m: f64,
    /// Mean of the scenes' median rotation errors.
    pub avg_r_deg: f64,
    /// Mean of the medians as printed (rounded to 2 decimals), the paper's "Avg." convention.
    pub avg_t_m_printed: f64,
    /// The same for rotation.
    pub avg_r_deg_printed: f64,
    /// Refinement steps per query over all queries of the dataset (`None` for the APR alone).
    pub avg_steps: Option<f64>,
}

impl ReproduceReport {
    /// Scenes of one dataset.
    pub fn dataset(&self, name: &str) -> Vec<&SceneResult> {
        self.scenes
            .iter()
            .filter(|s| s.settings.dataset == name)
            .collect()
    }

    /// Dataset names in first-seen order.
    pub fn datasets(&self) -> Vec<String> {
        let mut v: Vec<String> = Vec::new();
        for s in &self.scenes {
            if !v.contains(&s.settings.dataset) {
                v.push(s.settings.dataset.clone());
            }
        }
        v
    }

    /// The rows of a dataset's median table (paper Tables II/III).
    pub fn median_rows(&self, dataset: &str) -> Vec<MedianRow> {
        let scenes = self.dataset(dataset);
        if scenes.is_empty() {
            return Vec::new();
        }
        let mut rows = Vec::new();
        let mut push = |method: String, ms: Vec<Option<(f64, f64)>>, steps: Option<f64>| {
            if ms.iter().any(Option::is_none) {
                return;
            }
            let per_scene: Vec<(f64, f64)> = ms.into_iter().flatten().collect();
            let n = per_scene.len() as f64;
            let r2 = |v: f64| (v * 100.0).round() / 100.0;
            rows.push(MedianRow {
                method,
                avg_t_m: per_scene.iter().map(|p| p.0).sum::<f64>() / n,
                avg_r_deg: per_scene.iter().map(|p| p.1).sum::<f64>() / n,
                avg_t_m_printed: per_scene.iter().map(|p| r2(p.0)).sum::<f64>() / n,
                avg_r_deg_printed: per_scene.iter().map(|p| r2(p.1)).sum::<f64>() / n,
                per_scene,
                avg_steps: steps,
            });
        };
        let apr = &self.apr;
        push(
            apr.clone(),
            scenes
                .iter()
                .map(|s| Some((s.report.original.median_t_m, s.report.original.median_r_deg)))
                .collect(),
            None,
        );
        let mut steps: Vec<u32> = scenes
            .iter()
            .flat_map(|s| [s.settings.schedule.hs_steps, s.settings.schedule.ls_steps])
            .collect();
        steps.sort_unstable();
        steps.dedup();
        for st in steps {
            push(
                format!("{apr} + NeFeS{st}"),
                scenes
                    .iter()
                    .map(|s| {
                        s.report
                            .refined
                            .get(&st)
                            .map(|m| (m.median_t_m, m.median_r_deg))
                    })
                    .collect(),
                Some(st as f64),
            );
        }
        let hier: Vec<_> = scenes
            .iter()
            .map(|s| s.report.hierarchical.as_ref())
            .collect();
        if hier.iter().all(Option::is_some) {
            let h: Vec<_> = hier.into_iter().flatten().collect();
            // Steps per query image over the whole dataset (reproduces the paper's 42.4 on
            // Cambridge; a mean of per-scene averages would give 43.8).
            let queries: usize = scenes.iter().map(|s| s.report.queries).sum();
            let avg_steps = h.iter().map(|h| h.total_steps).sum::<u64>() as f64 / queries as f64;
            let s0 = scenes[0].settings.schedule;
            push(
                format!("{apr}^hr + NeFeS^{}_{}", s0.hs_steps, s0.ls_steps),
                h.iter()
                    .map(|h| Some((h.metrics.median_t_m, h.metrics.median_r_deg)))
                    .collect(),
                Some(avg_steps),
            );
        }
        rows
    }

    /// The paper's Table I (accuracy levels, APR alone and with the filter) as Markdown.
    pub fn table_filter_markdown(&self) -> String {
        let mut s = format!(
            "| Dataset | Scene | γ | {a} (0.25 m,2°)/(0.5 m,5°)/(5 m,10°) % | {a}^hr + Filter % (retained) |\n|---|---|---|---|---|\n",
            a = self.apr
        );
        for sc in &self.scenes {
            let o = &sc.report.original;
            let f = sc.report.filter.as_ref();
            let filt = match f.and_then(|f| f.metrics.map(|m| (m, f.retained))) {
                Some((m, r)) => format!(
                    "{}/{}/{} ({}%)",
                    pct(m.acc_high),
                    pct(m.acc_medium),
                    pct(m.acc_low),
                    pct(r)
                ),
                None => "– (0%)".into(),
            };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {}/{}/{} | {} |",
                sc.settings.dataset,
                sc.settings.label,
                sc.settings.schedule.gamma,
                pct(o.acc_high),
                pct(o.acc_medium),
                pct(o.acc_low),
                filt
            );
        }
        s
    }

    /// A dataset's median table (paper Table II for 7Scenes, III for Cambridge) as Markdown.
    pub fn table_medians_markdown(&self, dataset: &str) -> String {
        let scenes = self.dataset(dataset);
        let mut s = String::from("| Method |");
        for sc in &scenes {
            let _ = write!(s, " {} |", sc.settings.label);
        }
        // As in the paper, "Avg." is the mean of the printed (2-decimal) per-scene medians.
        s.push_str(" Avg. [m/°] | Avg. steps |\n|---|");
        s.push_str(&"---|".repeat(scenes.len() + 2));
        s.push('\n');
        for row in self.median_rows(dataset) {
            let _ = write!(s, "| {} |", row.method);
            for (t, r) in &row.per_scene {
                let _ = write!(s, " {t:.2}/{r:.2} |");
            }
            let steps = row
                .avg_steps
                .map(|v| format!("{v:.1}"))
                .unwrap_or_else(|| "–".into());
            let _ = writeln!(
                s,
                " {:.2}/{:.2} | {steps} |",
                row.avg_t_m_printed, row.avg_r_deg_printed
            );
        }
        s
    }

    /// S as a detector of good predictions, per scene, as Markdown rows of [`Self::uncertainty_rows`].
    pub fn table_uncertainty_markdown(&self) -> String {
        let mut s = String::from(
            "| Dataset | Scene | queries | AUROC t | AUROC r | Spearman t | Spearman r |\n|---|---|---|---|---|---|---|\n",
        );
        for row in self.uncertainty_rows() {
            let _ = writeln!(s, "| {} |", row.join(" | "));
        }
        s
    }

    /// Per scene: dataset, label, queries and S's AUROC (positives: error ≤ the scene's median)
    /// and Spearman correlation with the translation and rotation errors, as printed cells.
    pub fn uncertainty_rows(&self) -> Vec<Vec<String>> {
        let f = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |v| format!("{v:.3}"));
        self.scenes
            .iter()
            .filter_map(|sc| {
                let u = sc.report.uncertainty?;
                Some(vec![
                    sc.settings.dataset.clone(),
                    sc.settings.label.clone(),
                    u.count.to_string(),
                    f(u.auroc_t),
                    f(u.auroc_r),
                    f(u.spearman_t),
                    f(u.spearman_r),
                ])
            })
            .collect()
    }

    /// All tables as one Markdown document.
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "## {} — filter (paper Table I)\n\n{}\n",
            self.apr,
            self.table_filter_markdown()
        );
        for (k, ds) in self.datasets().iter().enumerate() {
            let _ = write!(
                s,
                "## {} — {ds}, median errors (paper Table {})\n\n{}\n",
                self.apr,
                if k == 0 { "II" } else { "III" },
                self.table_medians_markdown(ds)
            );
        }
        let _ = write!(
            s,
            "## {} — S as a detector of predictions with errors ≤ the scene's median\n\n{}\n",
            self.apr,
            self.table_uncertainty_markdown()
        );
        s
    }

    /// Table I as CSV.
    pub fn table_filter_csv(&self) -> String {
        let mut s = String::from("dataset,scene,gamma,queries,apr_high,apr_medium,apr_low,retained,filter_high,filter_medium,filter_low\n");
        for sc in &self.scenes {
            let o = &sc.report.original;
            let f = sc.report.filter.as_ref();
            let fm = f.and_then(|f| f.metrics);
            let o3 = |m: Option<crate::metrics::Metrics>| match m {
                Some(m) => format!("{:.6},{:.6},{:.6}", m.acc_high, m.acc_medium, m.acc_low),
                None => ",,".into(),
            };
            let _ = writeln!(
                s,
                "{},{},{},{},{:.6},{:.6},{:.6},{:.6},{}",
                sc.settings.dataset,
                sc.settings.name,
                sc.settings.schedule.gamma,
                sc.report.queries,
                o.acc_high,
                o.acc_medium,
                o.acc_low,
                f.map_or(0.0, |f| f.retained),
                o3(fm)
            );
        }
        s
    }

    /// Tables II/III as one long CSV: dataset, scene, method, avg steps, medians.
    pub fn table_medians_csv(&self) -> String {
        let mut s = String::from("dataset,scene,method,avg_steps,median_t_m,median_r_deg\n");
        for ds in self.datasets() {
            let scenes = self.dataset(&ds);
            for row in self.median_rows(&ds) {
                for (sc, (t, r)) in scenes.iter().zip(&row.per_scene) {
                    let steps = if row.method.contains("^hr") {
                        sc.report
                            .hierarchical
                            .as_ref()
                            .map(|h| format!("{:.4}", h.avg_steps))
                            .unwrap_or_default()
                    } else {
                        row.avg_steps.map(|v| format!("{v}")).unwrap_or_default()
                    };
                    let _ = writeln!(
                        s,
                        "{ds},{},{},{steps},{t:.6},{r:.6}",
                        sc.settings.name, row.method
                    );
                }
            }
        }
        s
    }
}
