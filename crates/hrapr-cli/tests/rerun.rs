//! A seeded rerun of every learned stage gives the same files, at one thread or two; another
//! seed gives other weights. The chain: a generated multi-scene folder, the built-in PoseNet
//! (E and the APR, with its calibration model) on one scene, its feature field, DFNet against
//! the field, refinement, and MS-Transformer over the four scenes, each at the smallest size
//! that still trains.
//!
//! Outputs are compared as `scripts/kill_harness.py` compares them: bytes, except
//! safetensors (by their tensors: burn writes the metadata in hash order) and JSON (timings
//! left out); records and locks are not outputs.

mod common;
use common::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The stages, run from inside the chain's folder with relative paths so that every file
/// names the same paths in each run.
fn stages(seed: &str) -> Vec<Vec<&str>> {
    let train_base = [
        "--weights",
        "none",
        "--epochs",
        "1",
        "--batch-size",
        "8",
        "--resize",
        "64",
        "--seed",
        seed,
    ];
    let mut posenet = vec!["train", "--dataset", "indoor/chess", "--out", "model"];
    posenet.extend(train_base);
    posenet.extend([
        "--crop",
        "64",
        "--aug-copies",
        "1",
        "--train-from-stage",
        "6",
        "--calibration-holdout",
        "last",
    ]);
    let mut dfnet = vec!["train", "--apr", "dfnet", "--field", "field"];
    dfnet.extend(train_base);
    dfnet.extend([
        "--crop",
        "48",
        "--feature-epochs",
        "1",
        "--synthetic-size",
        "12x16",
        "--dataset",
        "indoor/chess",
        "--out",
        "dfnet",
    ]);
    vec![
        vec![
            "synth",
            "--scene",
            "indoor",
            "--train-frames",
            "16",
            "--test-frames",
            "6",
            "--size",
            "64x48",
            "--out",
            "indoor",
        ],
        posenet,
        vec![
            "predict",
            "--model",
            "model",
            "--dataset",
            "indoor/chess",
            "--out",
            "pred.txt",
        ],
        vec![
            "field",
            "train",
            "--steps",
            "6",
            "--rays",
            "64",
            "--grid",
            "6x8",
            "--samples",
            "8",
            "--resolutions",
            "8,16",
            "--seed",
            seed,
            "--model",
            "model",
            "--dataset",
            "indoor/chess",
            "--out",
            "field",
        ],
        dfnet,
        vec![
            "refine",
            "--steps",
            "3",
            "--limit",
            "3",
            "--field",
            "field",
            "--dataset",
            "indoor/chess",
            "--predictions",
            "pred.txt",
            "--out-dir",
            "refine",
        ],
        vec![
            "train",
            "--apr",
            "mstransformer",
            "--dataset",
            "indoor",
            "--out",
            "ms",
            "--epochs",
            "1",
            "--resize",
            "64",
            "--crop",
            "64",
            "--aug-copies",
            "0",
            "--seed",
            seed,
        ],
    ]
}

/// Runs the chain in `dir` with `seed` (at `threads` threads, or rayon's default).
fn chain(dir: &Path, seed: &str, threads: Option<usize>) {
    std::fs::create_dir_all(dir).unwrap();
    for args in stages(seed) {
        let mut cmd = hrapr();
        cmd.current_dir(dir).args(&args);
        if let Some(n) = threads {
            cmd.env("RAYON_NUM_THREADS", n.to_string());
        }
        let out = cmd.output().unwrap();
        assert!(
            out.status.success(),
            "hrapr {args:?} failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// A file's content as compared: safetensors by name → (dtype, shape, bytes), JSON without
/// timings, anything else its bytes.
#[derive(Debug, PartialEq)]
enum Content {
    Tensors(BTreeMap<String, (String, Vec<usize>, Vec<u8>)>),
    Json(serde_json::Value),
    Bytes(Vec<u8>),
}

fn is_timing(key: &str) -> bool {
    let k = key.to_lowercase();
    ["secs", "seconds", "elapsed", "wall", "timing", "_ms", "_s"]
        .iter()
        .any(|w| k.contains(w))
}

fn strip_timings(v: serde_json::Value) -> serde_json::Value {
    match v {
        serde_json::Value::Object(m) => m
            .into_iter()
            .filter(|(k, _)| !is_timing(k))
            .map(|(k, v)| (k, strip_timings(v)))
            .collect(),
        serde_json::Value::Array(a) => a.into_iter().map(strip_timings).collect(),
        v => v,
    }
}

fn content(path: &Path) -> Content {
    let bytes = std::fs::read(path).unwrap();
    match path.extension().and_then(|e| e.to_str()) {
        Some("safetensors") => {
            let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
            Content::Tensors(
                st.tensors()
                    .into_iter()
                    .map(|(name, t)| {
                        let value = (
                            format!("{:?}", t.dtype()),
                            t.shape().to_vec(),
                            t.data().to_vec(),
                        );
                        (name, value)
                    })
                    .collect(),
            )
        }
        Some("json") => Content::Json(strip_timings(serde_json::from_slice(&bytes).unwrap())),
        _ => Content::Bytes(bytes),
    }
}

/// Every output under `dir`, by its path relative to `dir`.
fn outputs(dir: &Path) -> BTreeMap<PathBuf, PathBuf> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if p.is_dir() {
                if name != "checkpoint" {
                    walk(root, &p, out);
                }
            } else if !name.ends_with(".record.json") && !name.ends_with(".record.lock") {
                out.insert(p.strip_prefix(root).unwrap().to_path_buf(), p);
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// The outputs whose content differs between two chains (or that only one has).
fn differences(a: &Path, b: &Path) -> Vec<PathBuf> {
    let (a, b) = (outputs(a), outputs(b));
    let mut diff: Vec<PathBuf> = a
        .keys()
        .filter(|k| !b.contains_key(*k))
        .chain(b.keys().filter(|k| !a.contains_key(*k)))
        .cloned()
        .collect();
    diff.extend(
        a.iter()
            .filter(|(k, p)| b.get(*k).is_some_and(|q| content(p) != content(q)))
            .map(|(k, _)| k.clone()),
    );
    diff.sort();
    diff
}

#[test]
fn a_seeded_rerun_of_every_learned_stage_is_identical_at_any_thread_count() {
    let tmp = tempfile::tempdir().unwrap();
    let (two, one, other) = (
        tmp.path().join("two"),
        tmp.path().join("one"),
        tmp.path().join("other"),
    );
    chain(&two, "3", Some(2));
    chain(&one, "3", Some(1));
    assert_eq!(
        differences(&two, &one),
        Vec::<PathBuf>::new(),
        "a rerun with the same seed at one thread differs"
    );

    chain(&other, "4", Some(2));
    let diff = differences(&two, &other);
    let learned = [
        "model/head.safetensors",
        "model/backbone.safetensors",
        "model/calibration/head.safetensors",
        "model/calibration/holdout_predictions.txt",
        "pred.txt",
        "field/field.safetensors",
        "dfnet/dfnet.safetensors",
        "ms/mstransformer.safetensors",
        "refine/refined_3.txt",
    ];
    for name in learned {
        assert!(
            outputs(&two).contains_key(Path::new(name)),
            "{name} is not an output; the others are {:?}",
            outputs(&two)
                .keys()
                .filter(|k| !k.starts_with("indoor"))
                .collect::<Vec<_>>()
        );
        assert!(
            diff.contains(&PathBuf::from(name)),
            "{name} is the same with another seed: the seed does not reach it"
        );
    }
    // The generated scene does not follow the learning seed.
    assert!(
        !diff.iter().any(|d| d.starts_with("indoor")),
        "the scene changed with the learning seed: {diff:?}"
    );
}
