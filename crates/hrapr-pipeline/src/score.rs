//! `hrapr score`: the similarity score S of every prediction.

use crate::util::{given, Record};
use anyhow::{bail, Result};
use clap::Args;
use hrapr_io::features::read_features;
use hrapr_io::pose_file::{read_pose_file, write_pose_file};
use hrapr_io::similarity::write_similarity_file;
use hrapr_io::similarity_details::{write_similarity_details, SimilarityDetail};
use hrapr_io::{PoseList, SimilarityList};
use hrapr_uncertainty::{fallback, FeatureDb, ScoreConfig, SimilarityScorer};
use std::path::PathBuf;

/// Arguments of `hrapr score`.
#[derive(Args, Debug, serde::Serialize)]
pub struct ScoreArgs {
    /// The feature database (`hrapr db build`).
    #[arg(long)]
    pub db: PathBuf,
    /// APR predictions (HR-APR pose file).
    #[arg(long)]
    pub predictions: PathBuf,
    /// Query embeddings, `[N, D]` float32 .npy; row i belongs to line i of --predictions.
    #[arg(long)]
    pub features: Option<PathBuf>,
    /// Folder with one .npy per query image (DIR/<name with .png → .npy>).
    #[arg(long)]
    pub features_dir: Option<PathBuf>,
    /// Retrieval radius d_th in metres (paper: 0.2 indoors, 1.5 outdoors).
    #[arg(long)]
    pub dth: f64,
    /// Keep only database entries whose rotation is within DEG of the predicted one.
    #[arg(long, value_name = "DEG")]
    pub max_angle: Option<f64>,
    /// Output similarity file (`name score`).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write a CSV with the neighbour count and best-matching database image per query.
    #[arg(long)]
    pub details: Option<PathBuf>,
    /// Also write the retrieval fallback's starting poses to this pose file: the APR's pose
    /// where S ≥ --fallback-gamma, else the pose of the training image whose embedding is the
    /// most similar to the query's over the whole database (no radius).
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fallback: Option<PathBuf>,
    /// γ of --fallback [default: 0.95].
    #[arg(long, requires = "fallback")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fallback_gamma: Option<f64>,
    /// Redo outputs that already exist.
    #[arg(long)]
    #[serde(skip)]
    pub overwrite: bool,
}

/// γ of `--fallback` when `--fallback-gamma` is not given: the low end of the paper's range.
pub const FALLBACK_GAMMA: f64 = 0.95;

/// The retrieval settings of `--dth` and `--max-angle`, checked (shared with `hrapr serve`).
pub fn score_config(dth: f64, max_angle: Option<f64>) -> Result<ScoreConfig> {
    if !(dth.is_finite() && dth > 0.0) {
        bail!("--dth must be a positive number of metres, got {dth}");
    }
    if let Some(m) = max_angle {
        if !(m.is_finite() && m > 0.0) {
            bail!("--max-angle must be a positive number of degrees, got {m}");
        }
    }
    Ok(ScoreConfig {
        dth_m: dth,
        max_angle_deg: max_angle,
    })
}

/// Runs `hrapr score`.
pub fn run(mut a: ScoreArgs) -> Result<()> {
    let config = score_config(a.dth, a.max_angle)?;
    let fallback_gamma = a.fallback_gamma.unwrap_or(FALLBACK_GAMMA);
    if !fallback_gamma.is_finite() {
        bail!("--fallback-gamma must be a number, got {fallback_gamma}");
    }
    // The record holds the γ used, so that a changed default recomputes.
    if a.fallback.is_some() {
        a.fallback_gamma = Some(fallback_gamma);
    }
    let mut outputs = vec![a.out.as_path()];
    if let Some(d) = &a.details {
        outputs.push(d);
    }
    if let Some(f) = &a.fallback {
        outputs.push(f);
    }
    let record = Record::beside(
        &a.out,
        "score",
        &a,
        &given(&[
            ("the database", Some(&a.db)),
            ("the predictions", Some(&a.predictions)),
            ("the query embeddings", a.features.as_deref()),
            ("the query embeddings folder", a.features_dir.as_deref()),
        ]),
    )?;
    if record.reuse(&outputs, a.overwrite) {
        return Ok(());
    }
    let db = FeatureDb::load(&a.db)?;
    let preds = read_pose_file(&a.predictions)?;
    let feats = read_features(
        a.features.as_deref(),
        a.features_dir.as_deref(),
        &preds,
        &a.predictions,
    )?;
    if feats.cols != db.dim() {
        bail!(
            "query embeddings have dimension {}, the database {} has {}",
            feats.cols,
            a.db.display(),
            db.dim()
        );
    }
    let scorer = SimilarityScorer::new(db, config);
    let poses: Vec<_> = preds.iter().map(|e| e.pose).collect();
    let t = std::time::Instant::now();
    let scores = scorer.score_batch(&feats.data, &poses).map_err(|e| {
        // Name the query rather than the row number alone.
        anyhow::anyhow!("{e} (rows follow the lines of {})", a.predictions.display())
    })?;
    let elapsed = t.elapsed();
    let mut list = SimilarityList::new();
    for (e, s) in preds.iter().zip(&scores) {
        // Names are unique: the pose file reader rejects duplicates.
        let _ = list.push(e.name.clone(), s.value as f64);
    }
    write_similarity_file(&a.out, &list)?;
    if let Some(d) = &a.details {
        let names = scorer.db().names();
        let rows: Vec<SimilarityDetail> = preds
            .iter()
            .zip(&scores)
            .map(|(e, s)| SimilarityDetail {
                name: e.name.clone(),
                score: s.value as f64,
                neighbours: s.neighbours,
                best_match: s.best_match.map(|i| names[i].clone()),
            })
            .collect();
        write_similarity_details(d, &rows)?;
    }
    if let Some(path) = &a.fallback {
        let s: Vec<f64> = scores.iter().map(|s| s.value as f64).collect();
        let st =
            fallback::starts(&scorer, &feats.data, &poses, &s, fallback_gamma).map_err(|e| {
                anyhow::anyhow!("{e} (rows follow the lines of {})", a.predictions.display())
            })?;
        let mut starts = PoseList::new();
        let mut moved = 0;
        for (e, st) in preds.iter().zip(&st) {
            moved += st.retrieved.is_some() as usize;
            // Names are unique: the pose file reader rejects duplicates.
            let _ = starts.push(e.name.clone(), st.pose);
        }
        write_pose_file(path, &starts)?;
        tracing::info!(
            "retrieval fallback: {moved} of {} queries (S < {fallback_gamma}) start from the most similar training image's pose; wrote {}",
            preds.len(),
            path.display()
        );
    }
    let none = scores.iter().filter(|s| s.neighbours == 0).count();
    tracing::info!(
        "scored {} queries in {:.1} ms ({:.2} µs/query); {} retrieved nothing (S = 0); wrote {}",
        scores.len(),
        elapsed.as_secs_f64() * 1e3,
        elapsed.as_secs_f64() * 1e6 / scores.len().max(1) as f64,
        none,
        a.out.display()
    );
    record.done()
}
