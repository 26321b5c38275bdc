//! `hrapr`: the command line over `hrapr-pipeline`. It parses each subcommand's flags into its
//! stage's settings and runs the stage; stages reuse finished outputs only when their record
//! matches, and `--overwrite` redoes.

use clap::{Parser, Subcommand};
use hrapr_pipeline as cmd;

mod arg_enums;
mod convert;
mod dataset;
mod db;
mod demo;
mod eval;
mod figures;
mod gamma;
mod import;
mod learn;
mod map;
mod parse;
mod print;
mod refine;
mod reproduce;
mod score;
mod serve;
mod synth;

/// HR-APR: tell which absolute-pose-regressor predictions to trust, and spend refinement
/// compute where it is needed.
#[derive(Parser)]
#[command(name = "hrapr", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The whole pipeline on an embedded default scene: synthetic room → PoseNet → scores →
    /// filter → feature field → hierarchical refinement → report.html and summary.json
    /// (`--scene street`: outdoors; `--apr mstransformer`: four indoor scenes, one MS-Transformer).
    Demo(demo::DemoArgs),
    /// Evaluate one scene: the APR alone, the filter, each refinement and the hierarchical schedule.
    Eval(eval::EvalArgs),
    /// Reproduce the paper's Tables I-III from result files in the authors' layout.
    Reproduce(reproduce::ReproduceArgs),
    /// The paper's tables and figures from result files, as one self-contained HTML page.
    Report(reproduce::ReportArgs),
    /// Sweep γ from 0 to 1: retained share and normalised mean errors (paper Fig. 5).
    Sweep(figures::SweepArgs),
    /// Plot median error against refinement iterations for reliable and unreliable queries (Fig. 4).
    Iterations(figures::IterationsArgs),
    /// Build or inspect a feature database.
    #[command(subcommand)]
    Db(db::DbCommand),
    /// Choose γ on calibration queries (no test labels): Youden's J of S ≥ γ for good predictions.
    Gamma(gamma::GammaArgs),
    /// Score APR predictions against a feature database: S per query.
    Score(score::ScoreArgs),
    /// Generate a procedural relocalisation dataset (room, street, or several indoor scenes) in a
    /// real layout.
    Synth(synth::SynthArgs),
    /// Train the built-in PoseNet (feature extractor E and APR) on a dataset's training split,
    /// MS-Transformer on every scene of a multi-scene dataset (`--apr mstransformer`), or DFNet
    /// against the scene's feature field (`--apr dfnet --field FIELD`).
    Train(learn::TrainArgs),
    /// Embeddings of a dataset split from a trained model, as an [N, 1024] .npy.
    Extract(learn::InferArgs),
    /// Poses of a dataset split from a trained model (the built-in APR, DFNet, or
    /// MS-Transformer on a multi-scene dataset), in HR-APR's format.
    Predict(learn::InferArgs),
    /// A model folder from an APR's published checkpoint (MS-Transformer's, in its authors'
    /// layout), for `hrapr predict`.
    Import(import::ImportArgs),
    /// Train a feature field for test-time refinement.
    #[command(subcommand)]
    Field(refine::FieldCommand),
    /// The geometric refiner's map of a dataset's training images (keypoints, descriptors,
    /// 3D points), for `hrapr refine --map`.
    #[command(subcommand)]
    Map(map::MapCommand),
    /// Refine APR poses against a feature field: uniformly, or live with HR-APR's schedule;
    /// with `--map`, each query ends with the geometric step (matching + PnP).
    Refine(refine::RefineArgs),
    /// Move and turn every pose by a fixed error in random directions: starting points to measure
    /// a refiner's reach apart from any APR.
    Perturb(score::PerturbArgs),
    /// Read a dataset folder as the stages do (7Scenes, Cambridge, COLMAP, instant-ngp /
    /// nerfstudio transforms, kapture): `info` says what it holds, `gt` writes a split's poses.
    #[command(subcommand)]
    Dataset(dataset::DatasetCommand),
    /// Relocalisation as a service: each image POSTed gets its pose, S, reliable and on request
    /// the refined pose (`POST /v1/localize`, `POST /v1/score`, `GET /health`, `GET /metrics`).
    Serve(serve::ServeArgs),
    /// Convert pose files between conventions (HR-APR, Cambridge, SfM pseudo-GT, visuallocalization.net, map-free, NeFeS, DSAC*, ACE, kapture).
    Convert(convert::ConvertArgs),
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("HRAPR_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_target(false)
        .without_time()
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(a) => cmd::demo::run(&a.into()).map(|r| print::demo(&r)),
        Command::Eval(a) => eval::run(a).map(|out| print!("{out}")),
        Command::Reproduce(a) => reproduce::reproduce(a).map(|out| print!("{out}")),
        Command::Report(a) => reproduce::page(a),
        Command::Sweep(a) => figures::sweep(a).map(|out| print!("{out}")),
        Command::Iterations(a) => figures::iterations(a).map(|out| print!("{out}")),
        Command::Dataset(c) => dataset::run(c).map(|out| print!("{out}")),
        Command::Db(c) => db::run(c).map(|out| print!("{out}")),
        Command::Score(a) => score::run_score(a),
        Command::Gamma(a) => gamma::run(a).map(|out| print!("{out}")),
        Command::Synth(a) => synth::run(a),
        Command::Convert(a) => convert::run(a),
        Command::Serve(a) => serve::run(a),
        Command::Perturb(a) => score::run_perturb(a),
        Command::Train(a) => learn::train(a),
        Command::Field(c) => refine::run_field(c),
        Command::Map(c) => map::run(c).map(|out| print!("{out}")),
        Command::Refine(a) => refine::run_refine(a),
        Command::Extract(a) => learn::extract(a),
        Command::Predict(a) => learn::predict(a),
        Command::Import(a) => import::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
