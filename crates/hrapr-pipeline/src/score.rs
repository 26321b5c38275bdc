//! The similarity score S of every prediction against a feature database (`hrapr score`).

use crate::db::Embeddings;
use crate::util::{given, Record};
use anyhow::{bail, Result};
use hrapr_io::features::read_features;
use hrapr_io::pose_file::{read_pose_file, write_pose_file};
use hrapr_io::similarity::write_similarity_file;
use hrapr_io::similarity_details::{write_similarity_details, SimilarityDetail};
use hrapr_io::{PoseList, SimilarityList};
use hrapr_uncertainty::{fallback, FeatureDb, ScoreConfig, SimilarityScorer};
use std::path::PathBuf;

/// γ of the retrieval fallback when none is given: the low end of the paper's range.
pub const FALLBACK_GAMMA: f64 = 0.95;

/// The retrieval settings d_th and the viewing-angle limit, checked (shared with `hrapr serve`).
pub fn score_config(dth: f64, max_angle: Option<f64>) -> Result<ScoreConfig> {
    if !(dth.is_finite() && dth > 0.0) {
        bail!("the retrieval radius d_th must be a positive distance, got {dth}");
    }
    if let Some(m) = max_angle {
        if !(m.is_finite() && m > 0.0) {
            bail!("the viewing-angle limit must be a positive number of degrees, got {m}");
        }
    }
    Ok(ScoreConfig {
        dth_m: dth,
        max_angle_deg: max_angle,
    })
}

/// What `hrapr score` reads and writes.
#[derive(Debug, Clone)]
pub struct ScoreFiles {
    /// The feature database (`hrapr db build`).
    pub db: PathBuf,
    /// APR predictions (HR-APR pose format).
    pub predictions: PathBuf,
    /// The queries' embeddings, in the predictions' order.
    pub embeddings: Embeddings,
    /// Output similarity file.
    pub out: PathBuf,
    /// Per-query details (neighbours, best match), when given.
    pub details: Option<PathBuf>,
    /// The retrieval fallback's starts, when given.
    pub fallback: Option<PathBuf>,
}

/// How S is computed, and the fallback's γ.
#[derive(Debug, Clone, Copy)]
pub struct ScoreSettings {
    /// d_th and the optional viewing-angle limit.
    pub config: ScoreConfig,
    /// With a fallback file: queries with S below this start from the retrieved pose.
    pub fallback_gamma: f64,
}

impl Default for ScoreSettings {
    /// The paper's indoor d_th (0.2 m), no angle limit, the fallback's γ [`FALLBACK_GAMMA`].
    fn default() -> Self {
        Self {
            config: ScoreConfig {
                dth_m: 0.2,
                max_angle_deg: None,
            },
            fallback_gamma: FALLBACK_GAMMA,
        }
    }
}

impl ScoreSettings {
    /// d_th (and the angle limit) as [`score_config`] checks them, γ of the fallback within 0..1.
    pub fn validate(&self) -> Result<()> {
        score_config(self.config.dth_m, self.config.max_angle_deg)?;
        if !(0.0..=1.0).contains(&self.fallback_gamma) {
            bail!(
                "the retrieval fallback's γ must be within 0..1, got {}",
                self.fallback_gamma
            );
        }
        Ok(())
    }
}

/// The record's settings: the files and settings as `hrapr score`'s flags name them (the γ
/// used, so that a changed default recomputes).
fn record_settings(s: &ScoreSettings, f: &ScoreFiles) -> serde_json::Value {
    let (features, features_dir) = match &f.embeddings {
        Embeddings::Matrix(m) => (Some(m), None),
        Embeddings::Folder(d) => (None, Some(d)),
    };
    let mut v = serde_json::json!({
        "db": f.db,
        "predictions": f.predictions,
        "features": features,
        "features_dir": features_dir,
        "dth": s.config.dth_m,
        "max_angle": s.config.max_angle_deg,
        "out": f.out,
        "details": f.details,
    });
    if let Some(fallback) = &f.fallback {
        v["fallback"] = serde_json::json!(fallback);
        v["fallback_gamma"] = serde_json::json!(s.fallback_gamma);
    }
    v
}

/// Scores `files.predictions` against the database into `files.out` (and the details and
/// fallback files); finished outputs of the same inputs and settings are reused unless
/// `overwrite`.
pub fn score(s: &ScoreSettings, f: &ScoreFiles, overwrite: bool) -> Result<()> {
    s.validate()?;
    let fallback_gamma = s.fallback_gamma;
    let mut outputs = vec![f.out.as_path()];
    outputs.extend(f.details.as_deref());
    outputs.extend(f.fallback.as_deref());
    let record = Record::beside(
        &f.out,
        "score",
        &record_settings(s, f),
        &given(&[
            ("the database", Some(&f.db)),
            ("the predictions", Some(&f.predictions)),
            ("the query embeddings", Some(f.embeddings.path())),
        ]),
    )?;
    if record.reuse(&outputs, overwrite) {
        return Ok(());
    }
    let db = FeatureDb::load(&f.db)?;
    let preds = read_pose_file(&f.predictions)?;
    let (matrix, folder) = f.embeddings.parts();
    let feats = read_features(matrix, folder, &preds, &f.predictions)?;
    if feats.cols != db.dim() {
        bail!(
            "query embeddings have dimension {}, the database {} has {}",
            feats.cols,
            f.db.display(),
            db.dim()
        );
    }
    let scorer = SimilarityScorer::new(db, s.config);
    let poses: Vec<_> = preds.iter().map(|e| e.pose).collect();
    let t = std::time::Instant::now();
    let scores = scorer.score_batch(&feats.data, &poses).map_err(|e| {
        // Name the query rather than the row number alone.
        anyhow::anyhow!("{e} (rows follow the lines of {})", f.predictions.display())
    })?;
    let elapsed = t.elapsed();
    let mut list = SimilarityList::new();
    for (e, s) in preds.iter().zip(&scores) {
        // Names are unique: the pose file reader rejects duplicates.
        let _ = list.push(e.name.clone(), s.value as f64);
    }
    write_similarity_file(&f.out, &list)?;
    if let Some(d) = &f.details {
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
    if let Some(path) = &f.fallback {
        let values: Vec<f64> = scores.iter().map(|s| s.value as f64).collect();
        write_fallback(
            &scorer,
            &feats.data,
            &preds,
            &values,
            fallback_gamma,
            f,
            path,
        )?;
    }
    let none = scores.iter().filter(|s| s.neighbours == 0).count();
    tracing::info!(
        "scored {} queries in {:.1} ms ({:.2} µs/query); {} retrieved nothing (S = 0); wrote {}",
        scores.len(),
        elapsed.as_secs_f64() * 1e3,
        elapsed.as_secs_f64() * 1e6 / scores.len().max(1) as f64,
        none,
        f.out.display()
    );
    record.done()
}

/// The retrieval fallback's starts: the most similar training image's pose where S < γ.
fn write_fallback(
    scorer: &SimilarityScorer,
    embeddings: &[f32],
    preds: &PoseList,
    scores: &[f64],
    gamma: f64,
    f: &ScoreFiles,
    path: &std::path::Path,
) -> Result<()> {
    let poses: Vec<_> = preds.iter().map(|e| e.pose).collect();
    let st = fallback::starts(scorer, embeddings, &poses, scores, gamma).map_err(|e| {
        anyhow::anyhow!("{e} (rows follow the lines of {})", f.predictions.display())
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
        "retrieval fallback: {moved} of {} queries (S < {gamma}) start from the most similar training image's pose; wrote {}",
        preds.len(),
        path.display()
    );
    Ok(())
}
