//! `hrapr report`: the paper's tables and figures from result files, as one HTML page.

use crate::reproduce::{default_results, load_config, results_record};

use anyhow::Result;
use clap::Args;
use hrapr_eval::reproduce::reproduce;
use std::path::PathBuf;

/// Arguments of `hrapr report`.
#[derive(Args, Debug, serde::Serialize)]
pub struct ReportArgs {
    /// Folder holding `APR/{7Scenes,Cambridge,simi_ranking}` [default: $HRAPR_SHARED/data/hr-apr-results or ../shared/data/hr-apr-results].
    #[arg(long)]
    pub results: Option<PathBuf>,
    /// APR folder name inside --results.
    #[arg(long, default_value = "DFNet")]
    pub apr: String,
    /// Settings per scene [default: the paper's].
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output folder: writes report.html (self-contained, figures inline as SVG).
    #[arg(long, default_value = "results/report")]
    pub out: PathBuf,
    /// Redo when the report exists.
    #[arg(long)]
    #[serde(skip)]
    pub overwrite: bool,
}

/// Runs `hrapr report`.
pub fn run(a: ReportArgs) -> Result<()> {
    let page = a.out.join("report.html");
    let results = a.results.clone().unwrap_or_else(default_results);
    let record = results_record(&page, "report", &a, &results, &a.apr, a.config.as_deref())?;
    if record.reuse(&[&page], a.overwrite) {
        return Ok(());
    }
    let config = load_config(a.config.as_deref())?;
    let report = reproduce(&results, &a.apr, &config)?;
    let html = hrapr_eval::report::html(&report)
        .map_err(|e| anyhow::anyhow!("drawing the figures: {e}"))?;
    hrapr_io::atomic::write_bytes_atomically(&page, html)?;
    tracing::info!("wrote {} ({} scenes)", page.display(), report.scenes.len());
    record.done()
}
