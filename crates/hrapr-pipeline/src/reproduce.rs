//! The paper's tables, figures and report for every scene of one APR, from result files in the
//! authors' layout (`hrapr reproduce`, `hrapr report`).

use crate::util::{given, Record};
use anyhow::{bail, Context, Result};
use hrapr_eval::plot::{save, IterationsFigure, SweepFigure};
use hrapr_eval::reproduce::{reproduce, ReproduceConfig, ReproduceReport};
use hrapr_eval::sweep::to_csv;
use std::path::{Path, PathBuf};

/// Where the authors' result files are by default: `$HRAPR_SHARED/data/hr-apr-results`, or
/// `../shared/data/hr-apr-results` beside the project.
pub fn default_results() -> PathBuf {
    std::env::var_os("HRAPR_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("../shared"))
        .join("data/hr-apr-results")
}

/// Which result files: an APR's folder in the authors' layout, and the scenes' settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ResultFiles {
    /// Folder holding `APR/{7Scenes,Cambridge,simi_ranking}`.
    pub results: PathBuf,
    /// The APR's folder name inside `results`.
    pub apr: String,
    /// Settings per scene (γ, d_th, steps); `None`: the paper's, shipped with hrapr.
    pub config: Option<PathBuf>,
}

impl Default for ResultFiles {
    /// DFNet's files under [`default_results`], the paper's settings.
    fn default() -> Self {
        Self {
            results: default_results(),
            apr: "DFNet".into(),
            config: None,
        }
    }
}

impl ResultFiles {
    /// The record beside `out` of a stage over these files.
    fn record<S: serde::Serialize>(&self, out: &Path, stage: &str, settings: &S) -> Result<Record> {
        #[derive(serde::Serialize)]
        struct Inputs<'a, S> {
            #[serde(flatten)]
            files: &'a ResultFiles,
            #[serde(flatten)]
            settings: &'a S,
        }
        Record::beside(
            out,
            stage,
            &Inputs {
                files: self,
                settings,
            },
            &given(&[
                ("the results", Some(&self.results.join(&self.apr))),
                ("the configuration", self.config.as_deref()),
            ]),
        )
    }

    /// The scenes' settings: the file given, or the paper's.
    fn load_config(&self) -> Result<ReproduceConfig> {
        Ok(match &self.config {
            Some(p) => ReproduceConfig::parse(
                &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
                p,
            )?,
            None => ReproduceConfig::paper(),
        })
    }

    /// Every scene's tables and figures, as the paper computes them.
    pub fn reproduce(&self) -> Result<ReproduceReport> {
        Ok(reproduce(&self.results, &self.apr, &self.load_config()?)?)
    }
}

/// What `reproduce` writes besides the tables.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct ReproduceSettings {
    /// Also draw each scene's γ sweep and error against iterations.
    pub figures: bool,
    /// Fail when a similarity file cannot belong to its predictions.
    pub strict: bool,
}

/// The files `hrapr reproduce --out` writes, their names defined here once.
pub struct ReproduceDir<'a>(pub &'a Path);

impl ReproduceDir<'_> {
    /// The tables as Markdown, as the command prints them.
    pub fn tables_md(&self) -> std::path::PathBuf {
        self.0.join("tables.md")
    }
    /// Every figure of the report as JSON (the record sits beside it).
    pub fn tables_json(&self) -> std::path::PathBuf {
        self.0.join("tables.json")
    }
    /// Table I as CSV.
    pub fn table_filter_csv(&self) -> std::path::PathBuf {
        self.0.join("table_filter.csv")
    }
    /// Tables II and III as CSV.
    pub fn table_medians_csv(&self) -> std::path::PathBuf {
        self.0.join("table_medians.csv")
    }
    /// A scene's γ sweep, without its extension (`.csv`, `.png`, `.svg`).
    pub fn sweep(&self, scene: &str) -> std::path::PathBuf {
        self.0.join(format!("{scene}_sweep"))
    }
    /// A scene's error against iterations, without its extension (`.png`, `.svg`).
    pub fn iterations(&self, scene: &str) -> std::path::PathBuf {
        self.0.join(format!("{scene}_iterations"))
    }
}

/// The paper's tables for every scene of one APR, as Markdown; with `out`, also written there
/// as [`ReproduceDir`] names them (reused when made from the same files and settings, unless
/// `overwrite`).
pub fn run(
    files: &ResultFiles,
    s: &ReproduceSettings,
    out: Option<&Path>,
    overwrite: bool,
) -> Result<String> {
    let record = match out {
        Some(out) => {
            let dir = ReproduceDir(out);
            let (json, md) = (dir.tables_json(), dir.tables_md());
            let record = files.record(&json, "reproduce", s)?;
            if record.reuse(&[&json, &md], overwrite) {
                return std::fs::read_to_string(&md)
                    .with_context(|| format!("reading {}", md.display()));
            }
            Some(record)
        }
        None => None,
    };
    let report = files.reproduce()?;
    let mut bad = Vec::new();
    for s in &report.scenes {
        for w in &s.report.warnings {
            tracing::warn!("{}: {w}", s.settings.name);
        }
        if s.consistency.as_ref().is_some_and(|c| !c.consistent()) {
            bad.push(s.settings.name.clone());
        }
    }
    if s.strict && !bad.is_empty() {
        bail!(
            "similarity files inconsistent with their predictions: {}",
            bad.join(", ")
        );
    }
    let md = report.markdown();
    if let Some(out) = out {
        let dir = ReproduceDir(out);
        let w = |path: std::path::PathBuf, text: &str| -> Result<()> {
            hrapr_io::atomic::write_bytes_atomically(&path, text)?;
            Ok(())
        };
        w(dir.tables_md(), &md)?;
        w(dir.table_filter_csv(), &report.table_filter_csv())?;
        w(dir.table_medians_csv(), &report.table_medians_csv())?;
        let mut json = serde_json::to_value(&report)?;
        let rows: serde_json::Map<String, serde_json::Value> = report
            .datasets()
            .iter()
            .map(|d| Ok((d.clone(), serde_json::to_value(report.median_rows(d))?)))
            .collect::<Result<_>>()?;
        json["median_tables"] = serde_json::Value::Object(rows);
        w(dir.tables_json(), &serde_json::to_string_pretty(&json)?)?;
        if s.figures {
            for s in &report.scenes {
                let stem = dir.sweep(&s.settings.name);
                w(stem.with_extension("csv"), &to_csv(&s.sweep))?;
                save(
                    &SweepFigure {
                        title: format!(
                            "{} · {}: γ sweep (d_th {} m)",
                            report.apr, s.settings.label, s.settings.dth
                        ),
                        points: &s.sweep,
                        gamma: Some(s.settings.schedule.gamma),
                    },
                    &stem,
                )?;
                let title = format!(
                    "{} · {}: median error vs refinement iterations (γ = {})",
                    report.apr, s.settings.label, s.settings.schedule.gamma
                );
                save(
                    &IterationsFigure {
                        title,
                        curves: &s.curves,
                    },
                    &dir.iterations(&s.settings.name),
                )?;
            }
        }
        tracing::info!(
            "wrote tables{} to {}",
            if s.figures { " and figures" } else { "" },
            out.display()
        );
    }
    if let Some(r) = record {
        r.done()?;
    }
    Ok(md)
}

/// The paper's tables and figures from `files` as one self-contained page, `out/report.html`
/// (reused as `run`'s tables are); returns the page.
pub fn report(files: &ResultFiles, out: &Path, overwrite: bool) -> Result<PathBuf> {
    let page = out.join("report.html");
    let record = files.record(&page, "report", &())?;
    if record.reuse(&[&page], overwrite) {
        return Ok(page);
    }
    let report = files.reproduce()?;
    let html = hrapr_eval::report::html(&report)
        .map_err(|e| anyhow::anyhow!("drawing the figures: {e}"))?;
    hrapr_io::atomic::write_bytes_atomically(&page, html)?;
    tracing::info!("wrote {} ({} scenes)", page.display(), report.scenes.len());
    record.done()?;
    Ok(page)
}
