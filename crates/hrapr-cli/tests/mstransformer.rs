//! End-to-end: `hrapr train --apr mstransformer` on a multi-scene folder from `hrapr synth
//! --scene indoor`, then `hrapr predict` of one scene and of every scene.

mod common;
use common::*;

#[test]
fn mstransformer_trains_on_every_scene_and_predicts_poses_and_scenes() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("indoor");
    let model = dir.path().join("model");
    run_ok(&[
        "synth",
        "--scene",
        "indoor",
        "--out",
        data.to_str().unwrap(),
        "--train-frames",
        "8",
        "--test-frames",
        "6",
        "--size",
        "64x48",
    ]);
    let train = [
        "train",
        "--apr",
        "mstransformer",
        "--dataset",
        data.to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
        "--epochs",
        "2",
        "--resize",
        "64",
        "--crop",
        "64",
        "--aug-copies",
        "0",
    ];
    run_ok(&train);
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(model.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["apr"], "mstransformer");
    assert_eq!(
        config["scenes"],
        serde_json::json!(["chess", "fire", "kitchen", "stairs"])
    );
    // The authors' 7Scenes schedule unless told otherwise; the epochs were given.
    assert_eq!(config["train"]["batch_size"], 8);
    assert_eq!(config["train"]["weight_decay"], 1e-4);
    assert_eq!(config["train"]["epochs"], 2);
    let history = std::fs::read_to_string(model.join("history.csv")).unwrap();
    assert_eq!(history.lines().count(), 3, "{history}");
    let out = hrapr().args(train).output().unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("skipping"));

    // `hrapr predict` of `scene` (all with "") by the model in `model_dir` into `out`.
    let predict = |model_dir: &std::path::Path, scene: &str, out: &std::path::Path| {
        let mut args = vec![
            "predict",
            "--model",
            model_dir.to_str().unwrap(),
            "--dataset",
            data.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        if !scene.is_empty() {
            args.extend(["--scene", scene]);
        }
        hrapr().args(args).output().unwrap()
    };
    let one = dir.path().join("fire.txt");
    assert!(predict(&model, "fire", &one).status.success());
    let poses = hrapr_io::pose_file::read_pose_file(&one).unwrap();
    assert_eq!(poses.len(), 6);
    let scenes = std::fs::read_to_string(dir.path().join("fire.scenes.txt")).unwrap();
    let rows: Vec<&str> = scenes.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(rows.len(), 6);
    for row in rows {
        let f: Vec<&str> = row.split_whitespace().collect();
        assert_eq!(f.len(), 3, "{row}");
        assert!(
            ["chess", "fire", "kitchen", "stairs"].contains(&f[1]),
            "{row}"
        );
        // The most probable of 4 scenes has a probability of at least 1/4.
        let lp: f64 = f[2].parse().unwrap();
        assert!(lp <= 1e-6 && lp >= -(4f64.ln()) - 1e-5, "{row}");
    }

    let all = dir.path().join("all");
    assert!(predict(&model, "", &all).status.success());
    for name in ["chess", "fire", "kitchen", "stairs"] {
        assert!(all.join(format!("{name}.txt")).is_file(), "{name}");
        assert!(all.join(format!("{name}.scenes.txt")).is_file(), "{name}");
    }
    // The same scene predicted alone and among all gives the same poses.
    assert_eq!(
        std::fs::read_to_string(all.join("fire.txt")).unwrap(),
        std::fs::read_to_string(&one).unwrap()
    );

    // The trained weights are in the authors' layout: imported as their checkpoint would be,
    // they predict the same poses.
    let checkpoint = model.join("mstransformer.safetensors");
    // `hrapr import` of the trained weights with `heads` into `out`.
    let import = |heads: &str, out: &std::path::Path| {
        hrapr()
            .args([
                "import",
                "--apr",
                "mstransformer",
                "--checkpoint",
                checkpoint.to_str().unwrap(),
                "--scenes",
                "chess,fire,kitchen,stairs",
                "--heads",
                heads,
                "--backbone",
                "lite0",
                "--resize",
                "64",
                "--crop",
                "64",
                "--out",
                out.to_str().unwrap(),
            ])
            .output()
            .unwrap()
    };
    let imported = dir.path().join("imported");
    assert!(import("per-scene", &imported).status.success());
    let again = dir.path().join("fire-imported.txt");
    assert!(predict(&imported, "fire", &again).status.success());
    assert_eq!(
        std::fs::read_to_string(&again).unwrap(),
        std::fs::read_to_string(&one).unwrap()
    );
    // The wrong head layout is refused with the tensors named.
    let out = import("shared", &dir.path().join("bad"));
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no place for") && err.contains("regressor_head_rot.1."),
        "{err}"
    );

    let out = predict(&model, "office", &one);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("chess, fire, kitchen, stairs"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
