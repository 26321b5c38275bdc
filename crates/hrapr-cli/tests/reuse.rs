//! Stage reuse, stage by stage: an unchanged rerun reuses the outputs, a changed setting or a
//! changed input file recomputes them (and says why), and `--overwrite` always recomputes. One
//! tiny generated room runs through synth → train → predict → extract → db build → score →
//! gamma → field train → DFNet's train and predict → refine, with the scores of each step
//! checked by a rerun.

use std::path::{Path, PathBuf};

mod common;
use common::*;

/// Runs hrapr with `args` and returns its stderr, asserting success.
fn stderr_of(args: &[String]) -> String {
    let o = hrapr().args(args).output().unwrap();
    assert!(
        o.status.success(),
        "hrapr {args:?} failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// Checks one stage: first run computes, a rerun reuses, `change` (a flag and its new value,
/// or a switch alone) recomputes, `touch` (an input file, rewritten with the same meaning but other bytes)
/// recomputes, and `--overwrite` recomputes. Leaves the outputs as `args` makes them.
fn check_stage(args: &[String], outputs: &[PathBuf], change: &[&str], touch: Option<&Path>) {
    let what = args[..2].join(" ");
    let first = stderr_of(args);
    assert!(
        !first.contains("skipping"),
        "{what}: first run skipped\n{first}"
    );
    for o in outputs {
        assert!(o.exists(), "{what}: {} is missing", o.display());
    }
    let again = stderr_of(args);
    assert!(
        again.contains("skipping"),
        "{what}: an unchanged rerun recomputed\n{again}"
    );

    let mut changed = args.to_vec();
    match (changed.iter().position(|a| a == change[0]), change) {
        (Some(i), [_, value]) => changed[i + 1] = value.to_string(),
        _ => changed.extend(change.iter().map(|c| c.to_string())),
    }
    let e = stderr_of(&changed);
    assert!(
        e.contains("its settings differ from these; recomputing"),
        "{what}: {change:?} did not recompute\n{e}"
    );
    let back = stderr_of(args);
    assert!(
        back.contains("recomputing"),
        "{what}: going back did not recompute\n{back}"
    );

    if let Some(input) = touch {
        let text = std::fs::read_to_string(input).unwrap();
        std::fs::write(input, format!("{text}\n")).unwrap();
        let e = stderr_of(args);
        assert!(
            e.contains("changed since it was written; recomputing"),
            "{what}: a changed {} did not recompute\n{e}",
            input.display()
        );
    }
    let mut ow = args.to_vec();
    ow.push("--overwrite".into());
    let e = stderr_of(&ow);
    assert!(!e.contains("skipping"), "{what}: --overwrite skipped\n{e}");
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

fn strings(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

#[test]
fn every_stage_reuses_only_what_its_inputs_and_settings_made() {
    let tmp = tempfile::tempdir().unwrap();
    let p = |n: &str| tmp.path().join(n);
    let room = p("room");

    let mut synth = strings(&[
        "synth",
        "--scene",
        "room",
        "--train-frames",
        "16",
        "--test-frames",
        "6",
        "--size",
        "64x48",
        "--layout",
        "7scenes",
        "--out",
    ]);
    synth.push(s(&room));
    check_stage(&synth, &[room.join("scene.json")], &["--seed", "1"], None);

    let model = p("model");
    let mut train = strings(&[
        "train",
        "--weights",
        "none",
        "--epochs",
        "1",
        "--batch-size",
        "8",
        "--resize",
        "64",
        "--crop",
        "64",
        "--aug-copies",
        "0",
        "--train-from-stage",
        "8",
        "--adapt-bn",
        "--calibration-holdout",
        "last",
        "--dataset",
    ]);
    train.extend([s(&room), "--out".into(), s(&model)]);
    // A changed training pose is a changed dataset.
    let pose = std::fs::read_dir(room.join("seq-01"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|f| f.to_string_lossy().ends_with(".pose.txt"))
        .unwrap();
    check_stage(
        &train,
        &[
            model.join("config.json"),
            model.join("calibration/holdout_predictions.txt"),
        ],
        &["--epochs", "2"],
        Some(&pose),
    );

    let pred = p("pred.txt");
    let emb = p("test.npy");
    let mut predict = strings(&["predict", "--model"]);
    predict.extend([
        s(&model),
        "--dataset".into(),
        s(&room),
        "--out".into(),
        s(&pred),
        "--embeddings".into(),
        s(&emb),
    ]);
    check_stage(
        &predict,
        &[pred.clone(), emb.clone()],
        &["--split", "train"],
        None,
    );

    let train_emb = p("train.npy");
    let mut extract = strings(&["extract", "--split", "train", "--model"]);
    extract.extend([
        s(&model),
        "--dataset".into(),
        s(&room),
        "--out".into(),
        s(&train_emb),
    ]);
    check_stage(
        &extract,
        std::slice::from_ref(&train_emb),
        &["--split", "test"],
        None,
    );

    let db = p("db.safetensors");
    let mut build = strings(&["db", "build", "--model"]);
    build.extend([
        s(&model),
        "--dataset".into(),
        s(&room),
        "--out".into(),
        s(&db),
    ]);
    check_stage(&build, std::slice::from_ref(&db), &["--dtype", "f16"], None);

    let simi = p("simi.txt");
    let mut score = strings(&["score", "--dth", "0.2", "--db"]);
    score.extend([
        s(&db),
        "--predictions".into(),
        s(&pred),
        "--features".into(),
        s(&emb),
        "--out".into(),
        s(&simi),
    ]);
    check_stage(
        &score,
        std::slice::from_ref(&simi),
        &["--dth", "0.5"],
        Some(&pred),
    );

    let cal = model.join("calibration");
    let cal_db = p("cal_db.safetensors");
    let mut cal_build = strings(&["db", "build", "--poses"]);
    cal_build.extend([
        s(&cal.join("others_gt.txt")),
        "--features".into(),
        s(&cal.join("others_embeddings.npy")),
        "--out".into(),
        s(&cal_db),
    ]);
    stderr_of(&cal_build);
    let cal_simi = p("cal_simi.txt");
    let mut cal_score = strings(&["score", "--dth", "1.0", "--db"]);
    cal_score.extend([
        s(&cal_db),
        "--predictions".into(),
        s(&cal.join("holdout_predictions.txt")),
        "--features".into(),
        s(&cal.join("holdout_embeddings.npy")),
        "--out".into(),
        s(&cal_simi),
    ]);
    stderr_of(&cal_score);
    let gamma = p("gamma.json");
    let mut g = strings(&["gamma", "--gt"]);
    g.extend([
        s(&cal.join("holdout_gt.txt")),
        "--predictions".into(),
        s(&cal.join("holdout_predictions.txt")),
        "--similarity".into(),
        s(&cal_simi),
        "--out".into(),
        s(&gamma),
    ]);
    // No setting of its own: only its inputs decide.
    let first = stderr_of(&g);
    assert!(!first.contains("skipping"), "gamma: {first}");
    let again = stderr_of(&g);
    assert!(again.contains("skipping"), "gamma: {again}");
    std::fs::write(
        &cal_simi,
        std::fs::read_to_string(&cal_simi).unwrap() + "\n",
    )
    .unwrap();
    let e = stderr_of(&g);
    assert!(
        e.contains("changed since it was written; recomputing"),
        "{e}"
    );

    let field = p("field");
    let mut ft = strings(&[
        "field",
        "train",
        "--steps",
        "3",
        "--rays",
        "64",
        "--grid",
        "6x8",
        "--samples",
        "8",
        "--resolutions",
        "8,16",
        "--model",
    ]);
    ft.extend([
        s(&model),
        "--dataset".into(),
        s(&room),
        "--out".into(),
        s(&field),
    ]);
    check_stage(&ft, &[field.join("field.json")], &["--steps", "4"], None);

    // DFNet against that field: synthetic views and feature matching, then its predictions.
    let dfnet = p("dfnet");
    let mut df = strings(&[
        "train",
        "--apr",
        "dfnet",
        "--weights",
        "none",
        "--epochs",
        "1",
        "--feature-epochs",
        "1",
        "--synthetic-size",
        "12x16",
        "--resize",
        "64",
        "--crop",
        "48",
        "--batch-size",
        "8",
        "--field",
    ]);
    df.extend([
        s(&field),
        "--dataset".into(),
        s(&room),
        "--out".into(),
        s(&dfnet),
    ]);
    check_stage(
        &df,
        &[dfnet.join("config.json"), dfnet.join("dfnet.safetensors")],
        &["--feature-epochs", "2"],
        None,
    );
    let dfnet_pred = p("dfnet_test.txt");
    let mut dp = strings(&["predict", "--model"]);
    dp.extend([
        s(&dfnet),
        "--dataset".into(),
        s(&room),
        "--out".into(),
        s(&dfnet_pred),
    ]);
    check_stage(
        &dp,
        std::slice::from_ref(&dfnet_pred),
        &["--split", "train"],
        None,
    );

    let out = p("refine");
    let mut refine = strings(&["refine", "--steps", "2", "--limit", "2", "--field"]);
    refine.extend([
        s(&field),
        "--dataset".into(),
        s(&room),
        "--predictions".into(),
        s(&pred),
        "--out-dir".into(),
        s(&out),
    ]);
    check_stage(
        &refine,
        &[out.join("refine.json")],
        &["--lr-rotation", "0.01"],
        Some(&pred),
    );
}

#[test]
fn stages_over_the_authors_files_reuse_only_matching_outputs() {
    let Some(d) = dfnet() else { return };
    let tmp = tempfile::tempdir().unwrap();
    // Copies, so that a test may change an input.
    let copy = |rel: &str| {
        let to = tmp.path().join(rel.replace('/', "_"));
        std::fs::copy(d.join(rel), &to).unwrap();
        to
    };
    let gt = copy("7Scenes/fire_test_gt.txt");
    let pred = copy("7Scenes/fire_predict.txt");
    let simi = copy("simi_ranking/fire_simi_20.txt");
    let files = |v: &[&str]| {
        let mut a = strings(v);
        a.extend([
            "--gt".into(),
            s(&gt),
            "--predictions".into(),
            s(&pred),
            "--similarity".into(),
            s(&simi),
        ]);
        a
    };

    let stem = tmp.path().join("sweep");
    let mut sweep = files(&["sweep", "--gamma", "0.95"]);
    sweep.extend(["--out".into(), s(&stem)]);
    check_stage(
        &sweep,
        &[stem.with_extension("csv"), stem.with_extension("svg")],
        &["--intervals", "50"],
        Some(&simi),
    );

    let it = tmp.path().join("iterations");
    let mut iterations = files(&["iterations", "--gamma", "0.95"]);
    iterations.extend([
        "--refined".into(),
        format!("50={}", s(&pred)),
        "--out".into(),
        s(&it),
    ]);
    check_stage(
        &iterations,
        &[it.with_extension("json")],
        &["--gamma", "0.9"],
        Some(&gt),
    );

    let sub = tmp.path().join("submission.txt");
    let mut convert = strings(&["convert", "--to", "submission", "--input"]);
    convert.extend([s(&pred), "--out".into(), s(&sub)]);
    check_stage(
        &convert,
        std::slice::from_ref(&sub),
        &["--to", "cambridge"],
        Some(&pred),
    );

    let out = tmp.path().join("tables");
    let mut reproduce = strings(&["reproduce", "--apr", "DFNet", "--results"]);
    reproduce.extend([s(d.parent().unwrap()), "--out".into(), s(&out)]);
    check_stage(
        &reproduce,
        &[out.join("tables.json"), out.join("tables.md")],
        &["--figures"],
        None,
    );
}
