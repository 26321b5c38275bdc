//! `hrapr reproduce` and `hrapr report`: the paper's tables and its report page from result
//! files in the authors' layout.

use clap::Args;
use hrapr_pipeline::reproduce::{default_results, report, run, ReproduceSettings, ResultFiles};
use std::path::PathBuf;

/// Which result files (both commands).
#[derive(Args, Debug)]
pub struct ResultArgs {
    /// Folder holding `APR/{7Scenes,Cambridge,simi_ranking}` [default: $HRAPR_SHARED/data/hr-apr-results or ../shared/data/hr-apr-results].
    #[arg(long)]
    pub results: Option<PathBuf>,
    /// APR folder name inside --results.
    #[arg(long, default_value_t = ResultFiles::default().apr)]
    pub apr: String,
    /// Settings per scene (γ, d_th, steps) [default: the paper's, shipped with hrapr].
    #[arg(long)]
    pub config: Option<PathBuf>,
}

impl ResultArgs {
    fn files(self) -> ResultFiles {
        ResultFiles {
            results: self.results.unwrap_or_else(default_results),
            apr: self.apr,
            config: self.config,
        }
    }
}

/// Arguments of `hrapr reproduce`.
#[derive(Args, Debug)]
pub struct ReproduceArgs {
    /// The result files.
    #[command(flatten)]
    pub files: ResultArgs,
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
    pub overwrite: bool,
}

/// Runs `hrapr reproduce`; returns the tables it prints.
pub fn reproduce(a: ReproduceArgs) -> anyhow::Result<String> {
    let settings = ReproduceSettings {
        figures: a.figures,
        strict: a.strict,
    };
    run(&a.files.files(), &settings, a.out.as_deref(), a.overwrite)
}

/// Arguments of `hrapr report`.
#[derive(Args, Debug)]
pub struct ReportArgs {
    /// The result files.
    #[command(flatten)]
    pub files: ResultArgs,
    /// Output folder: writes report.html (self-contained, figures inline as SVG).
    #[arg(long, default_value = "results/report")]
    pub out: PathBuf,
    /// Redo when the report exists.
    #[arg(long)]
    pub overwrite: bool,
}

/// Runs `hrapr report`.
pub fn page(a: ReportArgs) -> anyhow::Result<()> {
    report(&a.files.files(), &a.out, a.overwrite).map(|_| ())
}
