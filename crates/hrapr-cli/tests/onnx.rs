//! `hrapr predict --onnx` and `hrapr extract --onnx` end to end: the graph of
//! `scripts/onnx_reference.py` on a dataset folder of its three images gives onnxruntime's poses
//! and embeddings, and bad input is refused with a message that names it.

mod common;

use common::*;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../hrapr-onnx/tests/fixtures")
}

/// A 7Scenes-layout folder: the three fixture images as seq-02's test frames.
fn dataset(root: &Path) {
    dataset_of(root, &fixtures())
}

/// [`dataset`] with the images of `images`.
fn dataset_of(root: &Path, images: &Path) {
    for (seq, n) in [(1, 1), (2, 3)] {
        let dir = root.join(format!("seq-{seq:02}"));
        std::fs::create_dir_all(&dir).unwrap();
        for i in 0..n {
            let stem = dir.join(format!("frame-{i:06}"));
            std::fs::copy(
                images.join(format!("img{i}.png")),
                stem.with_extension("color.png"),
            )
            .unwrap();
            std::fs::write(
                stem.with_extension("pose.txt"),
                "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n",
            )
            .unwrap();
        }
    }
    std::fs::write(root.join("TrainSplit.txt"), "sequence1\n").unwrap();
    std::fs::write(root.join("TestSplit.txt"), "sequence2\n").unwrap();
}

fn reference() -> Value {
    serde_json::from_str(&std::fs::read_to_string(fixtures().join("reference.json")).unwrap())
        .unwrap()
}

/// A MobileNetV3 APR as torch's exporter writes it (a symbolic batch axis, weights in external
/// data; `scripts/onnx_torch_exports.py`) predicts onnxruntime's poses at a batch of 2.
#[test]
fn a_pytorch_export_with_a_dynamic_batch_predicts_onnxruntimes_poses() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let torch = fixtures().join("torch");
    dataset_of(&data, &torch);
    let out = dir.path().join("pred.txt");
    let model = torch.join("mnv3_dynamic.onnx");
    run_ok(&[
        "predict",
        "--onnx",
        &model.display().to_string(),
        "--dataset",
        &data.display().to_string(),
        "--split",
        "test",
        "--batch",
        "2",
        "--out",
        &out.display().to_string(),
    ]);
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(torch.join("reference.json")).unwrap())
            .unwrap();
    let r = &r["models"]["mnv3_dynamic"];
    let text = std::fs::read_to_string(&out).unwrap();
    assert_eq!(text.lines().count(), 3);
    for (i, l) in text.lines().enumerate() {
        let v: Vec<f64> = l
            .split_whitespace()
            .skip(1)
            .map(|v| v.parse().unwrap())
            .collect();
        let q: Vec<f64> = (0..4)
            .map(|k| r["rotation"][i][k].as_f64().unwrap())
            .collect();
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
        for k in 0..3 {
            let want = r["position"][i][k].as_f64().unwrap();
            assert!((v[k] - want).abs() < 1e-4, "position {i}: {l}");
        }
        for k in 0..4 {
            assert!(
                (v[3 + k] - sign * q[k] / n).abs() < 1e-4,
                "quaternion {i}: {l}"
            );
        }
    }
}

#[test]
fn predict_and_extract_match_onnxruntime() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    dataset(&data);
    let p = |n: &str| dir.path().join(n).display().to_string();
    let model = fixtures().join("tiny_apr.onnx").display().to_string();
    let d = data.display().to_string();
    run_ok(&[
        "predict",
        "--onnx",
        &model,
        "--dataset",
        &d,
        "--split",
        "test",
        "--out",
        &p("pred.txt"),
        "--embeddings",
        &p("emb.npy"),
        "--embedding-output",
        "embedding",
    ]);
    let r = &reference()["imagenet"];
    let text = std::fs::read_to_string(p("pred.txt")).unwrap();
    let lines: Vec<Vec<f64>> = text
        .lines()
        .map(|l| {
            l.split_whitespace()
                .skip(1)
                .map(|v| v.parse().unwrap())
                .collect()
        })
        .collect();
    assert_eq!(lines.len(), 3);
    assert!(text.starts_with("seq-02/frame-000000.color.png "));
    for (i, l) in lines.iter().enumerate() {
        let pos = &r["position"][i];
        let q = &r["rotation"][i];
        let q: Vec<f64> = (0..4).map(|k| q[k].as_f64().unwrap()).collect();
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
        for k in 0..3 {
            assert!(
                (l[k] - pos[k].as_f64().unwrap()).abs() < 1e-4,
                "position {i}: {l:?}"
            );
        }
        for k in 0..4 {
            assert!(
                (l[3 + k] - sign * q[k] / n).abs() < 1e-4,
                "quaternion {i}: {l:?}"
            );
        }
    }
    // The embeddings, and extract --onnx with normalisation by 255 only.
    let emb = npy_rows(&p("emb.npy"));
    assert_eq!(emb.len(), 3);
    assert_eq!(emb[0].len(), 16);
    for (i, row) in emb.iter().enumerate() {
        for (k, v) in row.iter().enumerate() {
            assert!((*v as f64 - r["embedding"][i][k].as_f64().unwrap()).abs() < 1e-4);
        }
    }
    run_ok(&[
        "extract",
        "--onnx",
        &model,
        "--dataset",
        &d,
        "--split",
        "test",
        "--out",
        &p("unit.npy"),
        "--embedding-output",
        "embedding",
        "--normalize",
        "unit",
    ]);
    let unit = npy_rows(&p("unit.npy"));
    let ru = &reference()["unit"]["embedding"];
    for (i, row) in unit.iter().enumerate() {
        for (k, v) in row.iter().enumerate() {
            assert!((*v as f64 - ru[i][k].as_f64().unwrap()).abs() < 1e-4);
        }
    }
    assert_eq!(
        std::fs::read_to_string(p("unit.names.txt"))
            .unwrap()
            .lines()
            .count(),
        3
    );
}

#[test]
fn bad_models_and_flags_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    dataset(&data);
    let d = data.display().to_string();
    let out = dir.path().join("pred.txt").display().to_string();
    let bad = fixtures().join("bad_rank.onnx").display().to_string();
    let e = run_err(&["predict", "--onnx", &bad, "--dataset", &d, "--out", &out]);
    assert!(e.contains("bad_rank.onnx") && e.contains("rank 3"), "{e}");
    let model = fixtures().join("tiny_apr.onnx").display().to_string();
    let e = run_err(&[
        "predict",
        "--onnx",
        &model,
        "--dataset",
        &d,
        "--out",
        &out,
        "--rotation-output",
        "quat",
    ]);
    assert!(
        e.contains("no output `quat`") && e.contains("`pose12` (12 values an image)"),
        "{e}"
    );
    let e = run_err(&[
        "predict",
        "--onnx",
        &model,
        "--dataset",
        &d,
        "--out",
        &out,
        "--embeddings",
        &out,
    ]);
    assert!(e.contains("needs --embedding-output"), "{e}");
    let e = run_err(&[
        "predict",
        "--dataset",
        &d,
        "--out",
        &out,
        "--normalize",
        "unit",
    ]);
    assert!(e.contains("--onnx"), "{e}");
    assert!(!dir.path().join("pred.txt").exists());
}

fn npy_rows(path: &str) -> Vec<Vec<f32>> {
    let m = hrapr_io::npy::read_npy_matrix(path.as_ref()).unwrap();
    (0..m.rows).map(|i| m.row(i).to_vec()).collect()
}
