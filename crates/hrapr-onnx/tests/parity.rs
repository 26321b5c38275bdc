//! hrapr's ONNX path against onnxruntime: the graph of `scripts/onnx_reference.py` (convolutions,
//! pooling, FC heads, random weights) on its three PNG images, both normalisations.

use hrapr_onnx::{Normalize, OnnxConfig, OnnxModel, RotationFormat};
use nalgebra::Matrix3;
use serde_json::Value;

mod common;
use common::fixture;

fn reference() -> Value {
    common::reference("")
}

fn images() -> Vec<image::RgbImage> {
    common::images("")
}

fn rows(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect()
}

fn close(a: f64, b: f64, what: &str) {
    assert!((a - b).abs() <= 1e-4, "{what}: {a} vs onnxruntime's {b}");
}

#[test]
fn poses_and_embeddings_match_onnxruntime() {
    let reference = reference();
    let imgs = images();
    for (norm, key) in [(Normalize::Imagenet, "imagenet"), (Normalize::Unit, "unit")] {
        let r = &reference[key];
        let config = OnnxConfig {
            normalize: norm,
            embedding_output: Some("embedding".into()),
            ..OnnxConfig::apr()
        };
        let model = OnnxModel::load(&fixture("tiny_apr.onnx"), &config).unwrap();
        assert_eq!(model.input_size(), (40, 32));
        let out = model.run(&imgs).unwrap();
        let poses = out.poses.unwrap();
        let emb = out.embeddings.unwrap();
        assert_eq!((poses.len(), out.embedding_dim), (3, 16));
        for (i, (p, q)) in rows(&r["position"])
            .iter()
            .zip(rows(&r["rotation"]))
            .enumerate()
        {
            for k in 0..3 {
                close(
                    p.iter().copied().nth(k).unwrap(),
                    poses[i].centre[k],
                    &format!("{key} position {i}"),
                );
            }
            let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            let sign = if poses[i].rotation.w * q[0] < 0.0 {
                -1.0
            } else {
                1.0
            };
            let ours = poses[i].rotation.quaternion().coords; // i j k w
            for (k, want) in [(3, q[0]), (0, q[1]), (1, q[2]), (2, q[3])] {
                close(sign * ours[k], want / n, &format!("{key} quaternion {i}"));
            }
        }
        for (i, row) in rows(&r["embedding"]).iter().enumerate() {
            for (k, &v) in row.iter().enumerate() {
                close(
                    emb[16 * i + k] as f64,
                    v,
                    &format!("{key} embedding {i}.{k}"),
                );
            }
        }
    }
}

#[test]
fn matrix_poses_are_the_nearest_rotation_of_the_graph_output() {
    let r = &reference()["imagenet"];
    let config = OnnxConfig {
        position_output: Some("pose12".into()),
        rotation_output: Some("pose12".into()),
        rotation_format: RotationFormat::Matrix,
        ..OnnxConfig::apr()
    };
    let model = OnnxModel::load(&fixture("tiny_apr.onnx"), &config).unwrap();
    let poses = model.run(&images()).unwrap().poses.unwrap();
    for (i, m) in rows(&r["pose12"]).iter().enumerate() {
        for (k, c) in [3, 7, 11].into_iter().enumerate() {
            close(poses[i].centre[k], m[c], &format!("matrix centre {i}"));
        }
        // R is the polar factor of M = R S: RᵀM is symmetric positive definite.
        let raw = Matrix3::from_fn(|a, b| m[4 * a + b]);
        let rt_m = poses[i]
            .rotation
            .to_rotation_matrix()
            .into_inner()
            .transpose()
            * raw;
        assert!((rt_m - rt_m.transpose()).abs().max() < 1e-4, "{rt_m}");
        assert!(rt_m.symmetric_eigenvalues().min() > 0.0, "{rt_m}");
    }
}

#[test]
fn a_resized_input_and_the_batch_padding_change_nothing() {
    let imgs = images();
    let model = OnnxModel::load(&fixture("tiny_apr.onnx"), &OnnxConfig::apr()).unwrap();
    let all = model.run(&imgs).unwrap().poses.unwrap();
    let one = model.run(&imgs[1..2]).unwrap().poses.unwrap();
    assert_eq!(one[0], all[1], "a padded batch of one gives the same pose");
    // Another size is resized bilinearly (the stated filter) to the graph's.
    let big: Vec<_> = imgs
        .iter()
        .map(|i| image::imageops::resize(i, 80, 64, image::imageops::FilterType::Nearest))
        .collect();
    let by_hand: Vec<_> = big
        .iter()
        .map(|i| image::imageops::resize(i, 40, 32, image::imageops::FilterType::Triangle))
        .collect();
    assert_eq!(
        model.run(&big).unwrap().poses,
        model.run(&by_hand).unwrap().poses
    );
}

#[test]
fn bad_graphs_and_outputs_get_clear_errors() {
    let e = OnnxModel::load(&fixture("bad_rank.onnx"), &OnnxConfig::apr()).unwrap_err();
    let m = e.to_string();
    assert!(
        m.contains("bad_rank.onnx") && m.contains("rank 3") && m.contains("[1, 32, 40]"),
        "{m}"
    );
    let config = OnnxConfig {
        rotation_output: Some("quat".into()),
        ..OnnxConfig::apr()
    };
    let m = OnnxModel::load(&fixture("tiny_apr.onnx"), &config)
        .unwrap_err()
        .to_string();
    assert!(
        m.contains("--rotation-output: the graph has no output `quat`")
            && m.contains("`rotation` (4 values an image)")
            && m.contains("`embedding` (16 values an image)"),
        "{m}"
    );
    let config = OnnxConfig {
        rotation_output: Some("embedding".into()),
        ..OnnxConfig::apr()
    };
    let m = OnnxModel::load(&fixture("tiny_apr.onnx"), &config)
        .unwrap_err()
        .to_string();
    assert!(m.contains("do not fit"), "{m}");
    let config = OnnxConfig {
        input_size: Some((64, 64)),
        ..OnnxConfig::apr()
    };
    let m = OnnxModel::load(&fixture("tiny_apr.onnx"), &config)
        .unwrap_err()
        .to_string();
    assert!(m.contains("input `image` is fixed at 40×32"), "{m}");
    let m = OnnxModel::load(&fixture("missing.onnx"), &OnnxConfig::apr())
        .unwrap_err()
        .to_string();
    assert!(m.contains("missing.onnx"), "{m}");
    let m = OnnxModel::load(&fixture("img0.png"), &OnnxConfig::apr())
        .unwrap_err()
        .to_string();
    assert!(m.contains("img0.png"), "{m}");
    let extractor = OnnxConfig::default();
    let m = OnnxModel::load(&fixture("tiny_apr.onnx"), &extractor)
        .unwrap_err()
        .to_string();
    assert!(m.contains("needs --embedding-output"), "{m}");
}

/// A graph that fuzzing found to make tract panic (a node naming a value nothing defines) is an
/// error naming the file.
#[test]
fn a_graph_that_makes_tract_panic_is_an_error() {
    let e = OnnxModel::load(&fixture("fuzz_tract_panic.onnx"), &OnnxConfig::apr()).unwrap_err();
    let m = e.to_string();
    assert!(
        m.contains("fuzz_tract_panic.onnx") && m.contains("tract stopped on it"),
        "{m}"
    );
}
