//! `hrapr reproduce`: the paper's tables for every scene of one APR.

use crate::util::{given, Record};
use anyhow::{bail, Context, Result};
use clap::Args;
use hrapr_eval::plot::{save, IterationsFigure, SweepFigure};
use hrapr_eval::reproduce::{reproduce, ReproduceConfig};
use hrapr_eval::sweep::to_csv;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Where the authors' result files are by default: `$HRAPR_SHARED/data/hr-apr-results`, or
/// `../shared/data/hr-apr-results` beside the project.
pub fn default_results() -> PathBuf {
    std::env::var_os("HRAPR_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("../shared"))
        .join("data/hr-apr-results")
}

/// Arguments of `hrapr reproduce`.
#[derive(Args, Debug, serde::Serialize)]
pub struct ReproduceArgs {
    /// Folder holding `APR/{7Scenes,Cambridge,simi_ranking}` [default: $HRAPR_SHARED/data/hr-apr-results or ../shared/data/hr-apr-results].
    #[arg(long)]
    pub results: Option<PathBuf>,
    /// APR folder name inside --results.
    #[arg(long, default_value = "DFNet")]
    pub apr: String,
    /// Settings per scene (γ, d_th, steps) [default: the paper's, shipped with hrapr].
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Write tables.md, tables.json, table_filter.csv, table_medians.csv and, with --figures,
    /// per-scene sweep and iteration plots into this folder.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also draw the figures (γ sweep and error vs iterations, per scene).
    #[arg(long)]
    pub figures: bool,
    /// Fail when a similarity file cannot belong to its predictions.
    #[arg(long)]
    pub strict: bool,
    /// Redo outputs that already exist.
    #[arg(long)]
    #[serde(skip)]
    pub overwrite: bool,
}

/// The scenes' settings: the file given, or the paper's.
pub(crate) fn load_config(path: Option<&Path>) -> Result<ReproduceConfig> {
    Ok(match path {
        Some(p) => ReproduceConfig::parse(
            &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            p,
        )?,
        None => ReproduceConfig::paper(),
    })
}

/// The record of a stage over an APR's result files (and the configuration, when given).
pub(crate) fn results_record<S: serde::Serialize>(
    out: &Path,
    stage: &str,
    settings: &S,
    results: &Path,
    apr: &str,
    config: Option<&Path>,
) -> Result<Record> {
    Record::beside(
        out,
        stage,
        settings,
        &given(&[
            ("the results", Some(&results.join(apr))),
            ("the configuration", config),
        ]),
    )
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
}

/// Runs `hrapr reproduce`.
pub fn run(args: ReproduceArgs) -> Result<String> {
    let mut stdout = String::new();
    let results = args.results.clone().unwrap_or_else(default_results);
    let config = load_config(args.config.as_deref())?;
    let record = match &args.out {
        Some(out) => {
            let json = ReproduceDir(out).tables_json();
            let record = results_record(
                &json,
                "reproduce",
                &args,
                &results,
                &args.apr,
                args.config.as_deref(),
            )?;
            let md = ReproduceDir(out).tables_md();
            if record.reuse(&[&json, &md], args.overwrite) {
                let _ = write!(stdout, "{}", std::fs::read_to_string(md)?);
                return Ok(stdout);
            }
            Some(record)
        }
        None => None,
    };
    let report = reproduce(&results, &args.apr, &config)?;
    let mut bad = Vec::new();
    for s in &report.scenes {
        for w in &s.report.warnings {
            tracing::warn!("{}: {w}", s.settings.name);
        }
        if s.consistency.as_ref().is_some_and(|c| !c.consistent()) {
            bad.push(s.settings.name.clone());
        }
    }
    if args.strict && !bad.is_empty() {
        bail!(
            "similarity files inconsistent with their predictions: {}",
            bad.join(", ")
        );
    }
    let md = report.markdown();
    let _ = write!(stdout, "{md}");
    if let Some(out) = &args.out {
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
        if args.figures {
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
                    &out.join(format!("{}_iterations", s.settings.name)),
                )?;
            }
        }
        tracing::info!(
            "wrote tables{} to {}",
            if args.figures { " and figures" } else { "" },
            out.display()
        );
    }
    if let Some(r) = record {
        r.done()?;
    }
    Ok(stdout)
}
