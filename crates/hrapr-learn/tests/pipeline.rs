//! A tiny end-to-end run on a generated dataset: train (frozen backbone) → extract → feature
//! database → similarity scores. Random backbone weights keep it offline and fast; the point is
//! that every stage connects and that training lowers the loss.

use burn::tensor::Device;
use hrapr_io::dataset::Dataset;
use hrapr_io::npy::Matrix;
use hrapr_io::pose_file::{NamedPose, PoseList};
use hrapr_learn::data::{ImageTransform, PoseNormalizer};
use hrapr_learn::efficientnet::EfficientNetKind;
use hrapr_learn::model::{ModelConfig, ModelDir, TrainMode, TrainedModel};
use hrapr_learn::posenet::EMBED_DIM;
use hrapr_learn::train::{read_history, train, train_with, Progress};
use hrapr_synth::generate::{generate, SynthConfig};
use hrapr_synth::scene::SceneKind;
use hrapr_uncertainty::{DbMetadata, EmbeddingDtype, FeatureDb, ScoreConfig, SimilarityScorer};
use std::ops::ControlFlow;

/// One test at a time: burn's RNG is one per process, and a training that starts while another
/// test's run is between its stop and its resume would shift the draws they compare.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn config(epochs: usize) -> ModelConfig {
    ModelConfig {
        format: ModelConfig::FORMAT,
        backbone: EfficientNetKind::Lite0,
        weights: "none".into(),
        mode: TrainMode::Frozen,
        transform: ImageTransform {
            resize_short: 64,
            crop: 64,
            jitter: 0.2,
        },
        normalizer: PoseNormalizer {
            mean: [0.0; 3],
            scale: 1.0,
        },
        epochs,
        batch_size: 16,
        lr: 1e-3,
        weight_decay: 5e-4,
        learn_weights: true,
        sx: 0.0,
        sq: -3.0,
        aug_copies: 1,
        seed: 7,
        dataset: "tiny".into(),
        calibration_holdout: None,
    }
}

/// A generated room of `train` + `test` frames at `size`, in a temporary folder.
fn tiny_room(
    train: usize,
    test: usize,
    seed: u64,
    size: (u32, u32),
) -> (tempfile::TempDir, Dataset) {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("room");
    let mut synth = SynthConfig::new(SceneKind::Room, train, test, seed);
    (synth.width, synth.height) = size;
    generate(&synth, &data, &|| {}).unwrap();
    let ds = Dataset::open(&data).unwrap();
    (tmp, ds)
}

#[test]
fn train_extract_build_db_and_score() {
    let _one_at_a_time = serial();
    let (tmp, ds) = tiny_room(48, 12, 3, (80, 64));
    let device = Device::flex();

    let out = tmp.path().join("model");
    let report = train(&ds, config(40), &out, &device, Progress::Quiet).unwrap();
    assert!(ModelDir(out.clone()).is_complete());
    let h = &report.history;
    assert_eq!(h.len(), 40);
    let first = h[..3].iter().map(|r| r.loss).sum::<f64>() / 3.0;
    let last = h[h.len() - 3..].iter().map(|r| r.loss).sum::<f64>() / 3.0;
    assert!(
        last < first - 0.5,
        "loss did not fall: {first:.3} → {last:.3}"
    );
    assert!(h.last().unwrap().loss_position < h[0].loss_position);
    assert_eq!(
        read_history(&ModelDir(out.clone()).history())
            .unwrap()
            .len(),
        40
    );

    // Extraction from the saved folder gives the embeddings and poses of every frame.
    let model = TrainedModel::load(&out, &device).unwrap();
    let train_inf = model.infer(&ds.train, 8, None).unwrap();
    let test_inf = model.infer(&ds.test, 8, None).unwrap();
    assert_eq!(train_inf.embeddings.len(), ds.train.len() * EMBED_DIM);
    assert!(test_inf.embeddings.iter().all(|v| v.is_finite()));
    // The saved model reproduces itself.
    let again = model.infer(&ds.test[..2], 2, None).unwrap();
    for (a, b) in again.embeddings.iter().zip(&test_inf.embeddings) {
        assert!((a - b).abs() < 1e-4);
    }

    let poses = PoseList::from_entries(ds.train.iter().map(|f| NamedPose {
        name: f.name.clone(),
        pose: f.pose,
    }))
    .unwrap();
    let feats = Matrix {
        rows: ds.train.len(),
        cols: EMBED_DIM,
        data: train_inf.embeddings.clone(),
    };
    let db =
        FeatureDb::from_poses(&poses, &feats, DbMetadata::default(), EmbeddingDtype::F32).unwrap();
    let scorer = SimilarityScorer::new(db, ScoreConfig::with_dth(0.3));
    // A training image queried at its own pose finds itself: S = 1.
    let s = scorer
        .similarity_score(&train_inf.embeddings[..EMBED_DIM], &ds.train[0].pose)
        .unwrap();
    assert!((s.value - 1.0).abs() < 1e-4, "{}", s.value);
    let scores = scorer
        .score_batch(&test_inf.embeddings, &test_inf.poses)
        .unwrap();
    assert_eq!(scores.len(), ds.test.len());
    assert!(scores.iter().all(|s| (0.0..=1.0 + 1e-5).contains(&s.value)));
}

#[test]
fn an_interrupted_run_resumes_where_it_stopped_and_repeats_the_straight_run() {
    let _one_at_a_time = serial();
    let (tmp, ds) = tiny_room(16, 4, 5, (64, 48));
    let device = Device::flex();
    let mut cfg = config(8);
    cfg.aug_copies = 0;
    let straight = train(
        &ds,
        cfg.clone(),
        &tmp.path().join("straight"),
        &device,
        Progress::Quiet,
    )
    .unwrap();
    assert!(straight.finished);

    let resumed = stop_then_resume(&ds, cfg, &tmp.path().join("model"), 3, &straight);
    assert_eq!(resumed.history.len(), 8);
}

/// Trains `cfg` into `out`, stopping after epoch `stop`, checks that nothing was saved, resumes,
/// and checks that the resumed run repeats `straight`'s losses.
fn stop_then_resume(
    ds: &Dataset,
    cfg: ModelConfig,
    out: &std::path::Path,
    stop: usize,
    straight: &hrapr_learn::train::TrainReport,
) -> hrapr_learn::train::TrainReport {
    let device = Device::flex();
    let stopped = train_with(ds, cfg.clone(), out, &device, Progress::Quiet, &mut |r| {
        if r.epoch == stop {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })
    .unwrap();
    assert!(!stopped.finished);
    assert!(!ModelDir(out.to_path_buf()).is_complete());
    let resumed = train(ds, cfg, out, &device, Progress::Quiet).unwrap();
    assert_eq!(resumed.resumed_from, stop + 1);
    assert!(resumed.finished);
    for (a, b) in resumed.history.iter().zip(&straight.history) {
        assert!(
            (a.loss - b.loss).abs() < 1e-5 * b.loss.abs().max(1.0),
            "epoch {}: {} vs {}",
            a.epoch,
            a.loss,
            b.loss
        );
    }
    resumed
}

/// Partial fine-tuning trains the stages from K on and leaves the ones before untouched: the
/// input of stage 7 is the same as in a frozen run of the same seed, the pooled features are
/// not, and an interrupted partial run resumes to the straight one's losses.
#[test]
fn partial_fine_tuning_trains_only_the_later_stages_and_resumes() {
    let _one_at_a_time = serial();
    let (tmp, ds) = tiny_room(16, 4, 9, (64, 48));
    let device = Device::flex();
    let mut frozen = config(6);
    frozen.aug_copies = 0;
    let mut partial = frozen.clone();
    partial.mode = TrainMode::Partial { from_stage: 7 };
    train(&ds, frozen, &tmp.path().join("f"), &device, Progress::Quiet).unwrap();
    let straight = train(
        &ds,
        partial.clone(),
        &tmp.path().join("p"),
        &device,
        Progress::Quiet,
    )
    .unwrap();
    let first = straight.history[0].loss;
    let last = straight.history.last().unwrap().loss;
    assert!(last < first, "loss did not fall: {first:.3} → {last:.3}");

    let f = TrainedModel::load(&tmp.path().join("f"), &device)
        .unwrap()
        .into_backbone();
    let p = TrainedModel::load(&tmp.path().join("p"), &device)
        .unwrap()
        .into_backbone();
    let x = burn::tensor::Tensor::<4>::random(
        [2, 3, 64, 64],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &device,
    );
    let early = |n: &hrapr_learn::efficientnet::EfficientNet| {
        hrapr_learn::data::to_vec(n.early_features(x.clone(), 15))
    };
    assert_eq!(early(&f), early(&p), "a fixed stage changed");
    let pooled = |n: &hrapr_learn::efficientnet::EfficientNet| {
        hrapr_learn::data::to_vec(n.pooled(x.clone()))
    };
    let diff: f32 = pooled(&f)
        .iter()
        .zip(pooled(&p))
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(diff > 1e-4, "the trained stages did not change ({diff})");

    stop_then_resume(&ds, partial, &tmp.path().join("resumed"), 2, &straight);
}

#[test]
fn a_calibration_model_holds_out_one_sequence_and_its_files_match_a_fresh_inference() {
    use hrapr_io::npy::read_npy_matrix;
    use hrapr_io::pose_file::read_pose_file;
    use hrapr_learn::calibration::{sequence_of, CalibrationDir};
    let _one_at_a_time = serial();
    let (tmp, ds) = tiny_room(20, 4, 11, (64, 48));
    let device = Device::flex();
    let mut cfg = config(4);
    cfg.aug_copies = 1;
    cfg.mode = TrainMode::Adapted { from_stage: 8 };
    cfg.calibration_holdout = Some("last".into());
    let out = tmp.path().join("model");
    train(&ds, cfg, &out, &device, Progress::Quiet).unwrap();
    let cal = CalibrationDir::of(&out);
    for f in cal.files() {
        assert!(f.is_file(), "{} is missing", f.display());
    }
    let last_seq = sequence_of(&ds.train.last().unwrap().name);
    let (held, others): (Vec<_>, Vec<_>) = ds
        .train
        .iter()
        .cloned()
        .partition(|f| sequence_of(&f.name) == last_seq);
    assert!(!held.is_empty() && !others.is_empty());

    // The files are the calibration model's own inference on the centred views.
    let model = TrainedModel::load(&cal.model().0, &device).unwrap();
    let inf = model.infer(&held, 8, None).unwrap();
    let preds = read_pose_file(&cal.holdout_predictions()).unwrap();
    assert_eq!(preds.len(), held.len());
    for (f, p) in held.iter().zip(&inf.poses) {
        let q = preds.get(&f.name).unwrap();
        let d = (q.centre - p.centre).norm();
        assert!(d < 1e-4, "{}: positions {d} m apart", f.name);
    }
    let emb = read_npy_matrix(&cal.holdout_embeddings()).unwrap();
    assert_eq!((emb.rows, emb.cols), (held.len(), EMBED_DIM));
    let worst = emb
        .data
        .iter()
        .zip(&inf.embeddings)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-3, "embeddings differ by {worst}");
    let db = read_npy_matrix(&cal.others_embeddings()).unwrap();
    assert_eq!(db.rows, others.len());
    let gt = read_pose_file(&cal.others_gt()).unwrap();
    assert!(others
        .iter()
        .all(|f| (gt.get(&f.name).unwrap().centre - f.pose.centre).norm() < 1e-6));
    assert!(held.iter().all(|f| gt.get(&f.name).is_none()));

    // It differs from the main model (trained without the held-out frames).
    let main = TrainedModel::load(&out, &device).unwrap();
    let m = main.infer(&held, 8, None).unwrap();
    let moved = m
        .embeddings
        .iter()
        .zip(&inf.embeddings)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(moved > 1e-4, "the calibration model is the main model");

    // A held-out sequence that is not there fails before training.
    let mut bad = config(1);
    bad.calibration_holdout = Some("seq-99".into());
    let e = train(&ds, bad, &tmp.path().join("bad"), &device, Progress::Quiet).unwrap_err();
    assert!(e.to_string().contains("seq-99"), "{e}");
}

#[test]
fn full_fine_tuning_trains_the_stem_too() {
    let _one_at_a_time = serial();
    let (tmp, ds) = tiny_room(16, 4, 13, (64, 48));
    let device = Device::flex();
    let mut frozen = config(2);
    frozen.aug_copies = 0;
    let mut full = frozen.clone();
    full.mode = TrainMode::Full;
    train(&ds, frozen, &tmp.path().join("f"), &device, Progress::Quiet).unwrap();
    let report = train(&ds, full, &tmp.path().join("u"), &device, Progress::Quiet).unwrap();
    assert!(report.finished && report.history.len() == 2);
    // Both start from the same seeded initialisation; only full training changes the stem's
    // weights (its BatchNorm statistics would move in training mode even with frozen weights).
    let stem = |dir: &str| {
        let bytes = std::fs::read(tmp.path().join(dir).join("backbone.safetensors")).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        st.tensor("_conv_stem.weight").unwrap().data().to_vec()
    };
    let (f, u) = (stem("f"), stem("u"));
    assert_eq!(f.len(), u.len());
    assert_ne!(
        f, u,
        "full fine-tuning left the stem's weights as they were"
    );
}
