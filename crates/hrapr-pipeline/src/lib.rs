//! HR-APR's pipeline: one module per stage — generate a scene, train E / the APR, predict and
//! extract, build the feature database, score, choose γ, train the feature field, refine,
//! evaluate, reproduce the paper's tables, report — and the demo, which runs them in order.
//!
//! Every stage reads and writes files, and reuses its finished outputs only when the record
//! written beside them ([`util::Record`]: the stage, its settings, hrapr's version and a
//! fingerprint of every input file) matches the run asked for; `overwrite` redoes. A stage is a
//! library call on its settings and files (`refine(RefineSettings, RefineFiles)`,
//! `train_field(FieldTrainConfig, FieldFiles)`, `demo::run(DemoSettings)`, …) whose settings
//! own their defaults and check themselves; flags live in hrapr-cli alone, which turns them
//! into these settings:
//!
//! ```no_run
//! use hrapr_pipeline::demo::{run, DemoSettings};
//! run(&DemoSettings { quick: true, ..Default::default() }).unwrap();
//! ```
//!
//! This is the application layer: its functions return `anyhow` errors that carry the file and
//! the stage in their context; the libraries below it use typed errors.
#![deny(missing_docs)]

pub mod convert;
pub mod dataset;
pub mod db;
pub mod demo;
pub mod dfnet;
pub mod eval;
pub mod figures;
pub mod gamma;
pub mod learn;
pub mod map;
pub mod memory;
pub mod mstransformer;
pub mod onnx;
pub mod output_lock;
pub mod perturb;
pub mod predict_job;
pub mod refine;
pub mod refine_dir;
pub mod reproduce;
pub mod score;
pub mod synth;
pub mod train_settings;
pub mod util;
