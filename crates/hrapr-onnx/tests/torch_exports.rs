//! Pose regressors as PyTorch users export them (`scripts/onnx_torch_exports.py`:
//! MobileNetV3-small and a Vision Transformer under a pose head, torch's dynamo and TorchScript
//! exporters, fixed and symbolic batch, symbolic height and width, weights in external data)
//! against onnxruntime's outputs, at every batch size.

use hrapr_onnx::{OnnxConfig, OnnxModel};
use serde_json::Value;

mod common;

fn fixture(name: &str) -> std::path::PathBuf {
    common::fixture("torch").join(name)
}

fn row(v: &Value, i: usize) -> Vec<f64> {
    v[i].as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// The pose and embedding of image `i` equal onnxruntime's (q and −q alike).
fn check(name: &str, out: &hrapr_onnx::Outputs, r: &Value, first: usize, batch: usize) {
    let poses = out.poses.as_ref().unwrap();
    let emb = out.embeddings.as_ref().unwrap();
    let d = out.embedding_dim;
    let close = |a: f64, b: f64, what: &str| {
        assert!(
            (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
            "{name} at batch {batch}, {what}: {a} vs onnxruntime's {b}"
        );
    };
    for (j, pose) in poses.iter().enumerate() {
        let i = first + j;
        for (k, want) in row(&r["position"], i).into_iter().enumerate() {
            close(pose.centre[k], want, &format!("image {i} position"));
        }
        let q = row(&r["rotation"], i);
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        let sign = if pose.rotation.w * q[0] < 0.0 {
            -1.0
        } else {
            1.0
        };
        let ours = pose.rotation.quaternion().coords; // i j k w
        for (k, want) in [(3, q[0]), (0, q[1]), (1, q[2]), (2, q[3])] {
            close(sign * ours[k], want / n, &format!("image {i} quaternion"));
        }
        let e = row(&r["embedding"], i);
        assert_eq!(e.len(), d, "{name}: embedding size");
        for (k, &v) in e.iter().enumerate() {
            close(
                emb[d * j + k] as f64,
                v,
                &format!("image {i} embedding {k}"),
            );
        }
    }
}

fn config(batch: Option<usize>, input_size: Option<(u32, u32)>) -> OnnxConfig {
    OnnxConfig {
        embedding_output: Some("embedding".into()),
        position_output: Some("position".into()),
        rotation_output: Some("rotation".into()),
        batch,
        input_size,
        ..OnnxConfig::apr()
    }
}

#[test]
fn symbolic_batch_exports_run_at_any_batch_and_equal_onnxruntime() {
    let reference = common::reference("torch");
    let imgs = common::images("torch");
    for name in [
        "mnv3_dynamic",
        "mnv3_legacy",
        "vit_dynamic",
        "mnv3_dynamic_hw",
    ] {
        let r = &reference["models"][name];
        // Symbolic height and width need the size.
        let size = (r["dynamic"] == "batch+hw").then_some((48, 48));
        for batch in [1, 2, 3, 5] {
            let model = OnnxModel::load(
                &fixture(&format!("{name}.onnx")),
                &config(Some(batch), size),
            )
            .unwrap_or_else(|e| panic!("{name} at batch {batch}: {e}"));
            assert_eq!((model.batch(), model.input_size()), (batch, (48, 48)));
            let out = model.run(&imgs).unwrap();
            check(name, &out, r, 0, batch);
            let one = model.run(&imgs[2..]).unwrap();
            check(name, &one, r, 2, batch);
        }
    }
}

#[test]
fn a_fixed_batch_export_runs_at_its_own_batch() {
    let r = &common::reference("torch")["models"]["mnv3_fixed"];
    let model = OnnxModel::load(&fixture("mnv3_fixed.onnx"), &config(Some(5), None)).unwrap();
    assert_eq!(
        model.batch(),
        2,
        "a fixed batch is the graph's, whatever is asked"
    );
    let out = model.run(&common::images("torch")).unwrap();
    check("mnv3_fixed", &out, r, 0, 2);
}

#[test]
fn symbolic_size_without_input_size_is_a_clear_error() {
    let m = OnnxModel::load(&fixture("mnv3_dynamic_hw.onnx"), &config(None, None))
        .unwrap_err()
        .to_string();
    assert!(
        m.contains("mnv3_dynamic_hw.onnx") && m.contains("give --input-size WxH"),
        "{m}"
    );
}
