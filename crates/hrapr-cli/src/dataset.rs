//! `hrapr dataset info|gt`: a dataset folder as the stages read it.

use clap::{Args, Subcommand};
use hrapr_pipeline::dataset::{info, write_gt, DatasetArgs, SplitArg};
use std::path::PathBuf;

/// `hrapr dataset …`
#[derive(Subcommand, Debug)]
pub enum DatasetCommand {
    /// What a dataset folder holds, as hrapr reads it: layout, split sizes, cameras, warnings.
    Info(DatasetInfoArgs),
    /// A split's ground-truth poses as an HR-APR pose file (camera-to-world, OpenCV axes).
    Gt(DatasetGtArgs),
}

/// Arguments of `hrapr dataset info`.
#[derive(Args, Debug)]
pub struct DatasetInfoArgs {
    /// Dataset folder.
    #[arg(long)]
    pub dataset: PathBuf,
    /// How to read it.
    #[command(flatten)]
    pub read: DatasetArgs,
}

/// Arguments of `hrapr dataset gt`.
#[derive(Args, Debug)]
pub struct DatasetGtArgs {
    /// Dataset folder.
    #[arg(long)]
    pub dataset: PathBuf,
    /// How to read it.
    #[command(flatten)]
    pub read: DatasetArgs,
    /// Which split.
    #[arg(long, value_enum, default_value = "test")]
    pub split: SplitArg,
    /// Output pose file.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs a `dataset` subcommand; returns what it prints.
pub fn run(c: DatasetCommand) -> anyhow::Result<String> {
    match c {
        DatasetCommand::Info(a) => {
            let info = info(&a.dataset, &a.read.options())?;
            Ok(format!("{}\n", serde_json::to_string_pretty(&info)?))
        }
        DatasetCommand::Gt(a) => {
            write_gt(&a.dataset, &a.read.options(), a.split.into(), &a.out)?;
            Ok(String::new())
        }
    }
}
