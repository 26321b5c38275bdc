//! One module per subcommand.

pub mod convert;
pub mod db;
pub mod demo;
pub mod demo_report;
pub mod eval;
pub mod features;
pub mod figures;
pub mod gamma;
pub mod learn;
pub mod refine;
pub mod report;
pub mod reproduce;
pub mod score;
pub mod synth;
