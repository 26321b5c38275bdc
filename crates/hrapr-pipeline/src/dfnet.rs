//! `hrapr train --apr dfnet` and `hrapr predict` with a DFNet model: DFNet trained against the
//! scene's feature field — synthetic views rendered by the field at perturbed training poses,
//! and direct feature matching of the predicted poses against it, on the training images and
//! optionally on unlabelled queries.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use hrapr_geometry::Pose;
use hrapr_io::dataset::{frames_with_poses, load_rgb, Dataset, DatasetFrame};
use hrapr_io::pose_file::write_pose_file;
use hrapr_learn::dfnet::train::{train_dfnet, DfModel, DfTrainConfig, DfTrainData};
use hrapr_learn::efficientnet::EfficientNetKind;
use hrapr_learn::train::{median_errors, Progress};
use hrapr_refine::field_dir::LoadedField;
use hrapr_refine::matching::{render_image, FieldMatcher};
use hrapr_refine::refine::PoseModeConfig;
use image::RgbImage;
use nalgebra::{UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::predict_job::PredictJob;
use crate::train_settings::{DfnetSettings, Synthesis, TrainJob};
use crate::util::{progress, Record};

/// `pose` moved by a uniform draw in `±translation` metres per world axis and turned by a
/// uniform draw in `±rotation_deg` about each camera axis (the authors' random view synthesis).
///
/// ```
/// use hrapr_geometry::{Pose, PoseError};
/// use rand::SeedableRng;
/// let p = Pose::from_centre_wxyz([1.0, 2.0, 3.0], [0.9, 0.1, 0.3, -0.2]).unwrap();
/// let mut rng = rand::rngs::StdRng::seed_from_u64(1);
/// let q = hrapr_pipeline::dfnet::perturb_view(&p, 0.2, 10.0, &mut rng);
/// let e = PoseError::between(&q, &p);
/// assert!(e.translation_m <= 0.2 * 3f64.sqrt() && e.rotation_deg <= 10.0 * 3f64.sqrt());
/// ```
pub fn perturb_view(pose: &Pose, translation: f64, rotation_deg: f64, rng: &mut StdRng) -> Pose {
    let mut u = || rng.random_range(-1.0..=1.0f64);
    let shift = Vector3::new(u(), u(), u()) * translation;
    let turn = Vector3::new(u(), u(), u()) * rotation_deg.to_radians();
    Pose::new(
        pose.centre + shift,
        pose.rotation * UnitQuaternion::from_scaled_axis(turn),
    )
}

/// DFNet's training settings as hrapr-learn takes them.
fn train_config(s: &DfnetSettings, seed: u64) -> DfTrainConfig {
    let o = &s.optimisation;
    DfTrainConfig {
        from_stage: s.from_stage.into(),
        adapt_bn: s.adapt_bn,
        epochs: o.epochs,
        feature_epochs: s.matching.epochs,
        batch_size: o.batch_size,
        lr: o.lr,
        feature_lr: s.matching.lr,
        weight_decay: o.weight_decay,
        feature_weight: s.matching.weight,
        feature_blur: s.matching.blur,
        aug_copies: s.aug_copies,
        seed,
    }
}

/// `hrapr train --apr dfnet`: DFNet with `settings` (validated by [`crate::learn::train`])
/// against the feature field in `field_dir`.
pub(crate) fn run_train(
    a: &TrainJob,
    field_dir: &Path,
    settings: &DfnetSettings,
    overwrite: bool,
) -> Result<()> {
    let cfg = train_config(settings, a.seed);
    let record = Record::inside(&a.out, "train", a, &a.inputs())?;
    let outputs = hrapr_learn::dfnet::train::DfModelDir(a.out.clone()).files();
    if record.reuse(
        &outputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
        overwrite,
    ) {
        return Ok(());
    }
    for f in &outputs {
        let _ = std::fs::remove_file(f);
    }
    let ds = crate::dataset::open_dataset(&a.dataset, &a.read)?;
    let weights = settings.weights.resolve(EfficientNetKind::Lite0)?;
    let device = hrapr_learn::device::select(a.gpu)?;
    let field = LoadedField::load(field_dir, &device)?;
    field.check_dataset(&ds)?;
    let synthetic = synthetic_views(&field, &ds, &settings.synthesis, a.seed);
    let d = &settings.matching;

    // Direct feature matching: G's maps of the matched images against the field.
    let unlabelled: &[DatasetFrame] = match d.unlabelled {
        Some(s) => ds.frames(s),
        None => &ds.train[..0],
    };
    if !d.match_train && unlabelled.is_empty() {
        bail!(
            "{}: feature matching without the training images has no unlabelled images to match",
            a.dataset.display()
        );
    }
    let mut matched: Vec<DatasetFrame> = Vec::new();
    if cfg.feature_epochs > 0 {
        if d.match_train {
            matched.extend(ds.train.iter().cloned());
        }
        matched.extend(unlabelled.iter().cloned());
    }
    let refiner = field.refiner(PoseModeConfig::indoor());
    let matcher = field_matcher(&refiner, &matched)?;
    let data = DfTrainData {
        train: &ds.train,
        synthetic: &synthetic,
        matched: &matched,
        matched_unlabelled: if cfg.feature_epochs > 0 {
            unlabelled.len()
        } else {
            0
        },
        matcher: matcher
            .as_ref()
            .map(|m| m as &dyn hrapr_learn::dfnet::train::FeatureMatcher),
        validation: &ds.test,
        inputs_key: &record.key(),
    };
    let transform = settings.transform;
    tracing::info!(
        "training DFNet (Lite0 from stage {}{}) on {} training images, {} synthetic views, matching {} images ({} unlabelled) for {} epochs",
        cfg.from_stage,
        if cfg.adapt_bn { ", BatchNorm adapted" } else { "" },
        ds.train.len(),
        synthetic.len(),
        matched.len(),
        data.matched_unlabelled,
        cfg.feature_epochs,
    );
    let report = train_dfnet(
        &data,
        &cfg,
        transform,
        weights.as_deref(),
        &a.dataset.display().to_string(),
        &a.out,
        &device,
        Progress::Bars,
    )?;
    let last = report.history.last().context("no epoch ran")?;
    tracing::info!(
        "trained in {:.0} s (backbone pass {:.0} s); test median {:.3} m / {:.2}°; wrote {}",
        report.train_secs + report.cache_secs,
        report.cache_secs,
        last.val_median_t_m,
        last.val_median_r_deg,
        a.out.display()
    );
    record.done()
}

/// Random view synthesis: the field renders each training image's perturbed poses.
fn synthetic_views(
    field: &LoadedField,
    ds: &Dataset,
    s: &Synthesis,
    seed: u64,
) -> Vec<(RgbImage, Pose)> {
    let size = s.size.unwrap_or((
        (field.meta.intrinsics.height as usize / 2).max(8),
        (field.meta.intrinsics.width as usize / 2).max(8),
    ));
    let mut rng = StdRng::seed_from_u64(seed ^ 0x5157);
    let poses: Vec<Pose> = (0..s.views)
        .flat_map(|_| ds.train.iter().map(|f| f.pose).collect::<Vec<_>>())
        .map(|p| perturb_view(&p, s.translation, s.rotation_deg, &mut rng))
        .collect();
    if poses.is_empty() {
        return Vec::new();
    }
    let t = Instant::now();
    let frozen = field.frozen_at(size.0, size.1);
    let pb = progress(poses.len() as u64, "synthetic views");
    let out: Vec<(RgbImage, Pose)> = poses
        .iter()
        .map(|p| {
            pb.inc(1);
            (render_image(&frozen, p), *p)
        })
        .collect();
    pb.finish_and_clear();
    tracing::info!(
        "rendered {} synthetic views at {}x{} in {:.1} s",
        out.len(),
        size.0,
        size.1,
        t.elapsed().as_secs_f64()
    );
    out
}

/// The scene model of direct feature matching: G's maps of `matched` against the field
/// (`None` with nothing to match).
fn field_matcher(
    refiner: &hrapr_refine::refine::FieldRefiner,
    matched: &[DatasetFrame],
) -> Result<Option<FieldMatcher>> {
    if matched.is_empty() {
        return Ok(None);
    }
    let t = Instant::now();
    let pb = progress(matched.len() as u64, "G maps");
    let images: Vec<RgbImage> = matched
        .par_iter()
        .map(|f| {
            pb.inc(1);
            load_rgb(f)
        })
        .collect::<Result<_, _>>()?;
    let m = FieldMatcher::new(refiner, &images);
    pb.finish_and_clear();
    tracing::info!(
        "G maps of {} images to match in {:.1} s",
        matched.len(),
        t.elapsed().as_secs_f64()
    );
    Ok(Some(m))
}

/// `hrapr predict --model DFNET`.
pub fn run_predict(a: &PredictJob, model: &Path, overwrite: bool) -> Result<()> {
    if a.embeddings.is_some() || a.scene.is_some() {
        bail!("a DFNet gives poses only: embeddings and scenes are other models'");
    }
    let record = a.record("predict")?;
    if record.reuse(&[a.out.as_path()], overwrite) {
        return Ok(());
    }
    let device = hrapr_learn::device::select(a.gpu)?;
    let net = DfModel::load(model, &device)?;
    let ds = crate::dataset::open_dataset(&a.dataset, &a.read)?;
    let frames = ds.frames(a.split);
    let poses = net.predict(frames, Progress::Bars)?;
    let list = frames_with_poses(frames, Some(&poses))?;
    write_pose_file(&a.out, &list)?;
    let gt: Vec<Pose> = frames.iter().map(|f| f.pose).collect();
    let (t, r) = median_errors(&poses, &gt);
    tracing::info!(
        "wrote {} ({} poses; median {t:.3} m / {r:.2}° against the dataset's poses)",
        a.out.display(),
        list.len()
    );
    record.done()
}
