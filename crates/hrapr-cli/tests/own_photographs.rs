//! Real photographs through the pipeline as a user runs it on their own folder: the shared
//! 7-Scenes stairs frames (`data/real/7scenes-stairs`) as distributed, and the same frames as
//! a COLMAP folder whose camera has lens distortion. `dataset gt` → `field train` →
//! `perturb` → `refine`, and `demo --dataset`, at test sizes (too few frames for accuracy:
//! docs/own-photographs.md measures that on a real phone capture).

mod common;

use common::{hrapr, stairs};
use hrapr_io::pose_file::read_pose_file;
use std::path::Path;

/// `field train` at test sizes, G from the pretrained Lite0 (fetched once into the user's
/// cache); remapped images go to `cache`.
fn field_train(dataset: &Path, out: &Path, cache: &Path, extra: &[&str]) {
    let weights = hrapr_learn::weights::fetch_lite0(&hrapr_learn::weights::cache_dir()).unwrap();
    hrapr()
        .env("HRAPR_CACHE", cache)
        .args(["field", "train", "--steps", "40"])
        .arg("--weights")
        .arg(weights)
        .args(["--rays", "256", "--samples", "12", "--resolutions", "8,16"])
        .args(["--grid", "9x12", "--feature-dim", "8"])
        .args(extra)
        .arg("--dataset")
        .arg(dataset)
        .arg("--out")
        .arg(out)
        .assert()
        .success();
}

#[test]
fn stairs_gt_field_perturb_refine() {
    let Some(stairs) = stairs() else { return };
    let data = stairs.join("7scenes");
    let tmp = tempfile::tempdir().unwrap();
    let gt = tmp.path().join("gt.txt");
    hrapr()
        .args(["dataset", "gt", "--split", "test"])
        .arg("--dataset")
        .arg(&data)
        .arg("--out")
        .arg(&gt)
        .assert()
        .success();
    let gt_poses = read_pose_file(&gt).unwrap();
    assert_eq!(gt_poses.len(), 6);
    let field = tmp.path().join("field");
    field_train(&data, &field, &tmp.path().join("cache"), &[]);
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(field.join("field.json")).unwrap()).unwrap();
    // The colour camera's intrinsics, not the depth camera's.
    assert_eq!(meta["intrinsics"]["fx"], 525.0);
    let start = tmp.path().join("perturbed.txt");
    hrapr()
        .args(["perturb", "--translation", "0.3", "--rotation", "5"])
        .arg("--poses")
        .arg(&gt)
        .arg("--out")
        .arg(&start)
        .assert()
        .success();
    let out = tmp.path().join("refine");
    hrapr()
        .args(["refine", "--steps", "3,6", "--optimizer", "lm"])
        .args(["--blur-sigma", "2", "--blur-steps", "3"])
        .arg("--field")
        .arg(&field)
        .arg("--dataset")
        .arg(&data)
        .arg("--predictions")
        .arg(&start)
        .arg("--out-dir")
        .arg(&out)
        .assert()
        .success();
    let refined = read_pose_file(&out.join("refined_6.txt")).unwrap();
    assert_eq!(refined.len(), 6);
    for e in refined.iter() {
        let g = gt_poses.get(&e.name).expect("a test frame");
        assert!(e.pose.centre.coords.iter().all(|v| v.is_finite()));
        // LM steps are clipped (0.25 m each): six steps stay within reach of the start.
        assert!((e.pose.centre - g.centre).norm() < 2.0);
    }
}

/// The stairs frames as a COLMAP text folder whose camera claims a distorted lens: every
/// image is remapped into the undistorted pinhole camera before the field sees it.
#[test]
fn distorted_colmap_folder_is_undistorted_for_the_field() {
    let Some(stairs) = stairs() else { return };
    let ds = hrapr_io::dataset::Dataset::open(&stairs.join("7scenes")).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("stairs_colmap");
    let mut cameras = std::collections::BTreeMap::new();
    let k = ds.intrinsics;
    cameras.insert(
        1,
        hrapr_geometry::Camera {
            intrinsics: k,
            distortion: hrapr_geometry::Distortion {
                k1: 0.05,
                k2: -0.02,
                ..Default::default()
            },
        },
    );
    let mut images = Vec::new();
    for f in ds.train.iter().chain(&ds.test) {
        let file = f.image.file_name().unwrap().to_string_lossy();
        let name = format!("{}_{file}", hrapr_learn::calibration::sequence_of(&f.name));
        let to = root.join("images").join(&name);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::copy(&f.image, &to).unwrap();
        images.push(hrapr_io::colmap::ColmapImage {
            name,
            camera_id: 1,
            pose: f.pose,
            id: images.len() as u32 + 1,
        });
    }
    hrapr_io::colmap::write_model_txt(
        &root.join("sparse/0"),
        &hrapr_io::colmap::ColmapModel {
            cameras,
            images,
            points: Vec::new(),
        },
    )
    .unwrap();
    let info = hrapr()
        .args(["dataset", "info", "--holdout-every", "4"])
        .arg("--dataset")
        .arg(&root)
        .assert()
        .success();
    let info: serde_json::Value = serde_json::from_slice(&info.get_output().stdout).unwrap();
    assert_eq!(info["layout"], "colmap");
    assert_eq!(
        (info["train"].as_u64(), info["test"].as_u64()),
        (Some(9), Some(3))
    );
    assert_eq!(info["frames_to_remap"], 12);
    let cache = tmp.path().join("cache");
    let field = tmp.path().join("field");
    field_train(&root, &field, &cache, &["--holdout-every", "4"]);
    let remapped: Vec<_> = std::fs::read_dir(cache.join("undistorted"))
        .unwrap()
        .flatten()
        .collect();
    assert_eq!(remapped.len(), 1, "one remapped folder");
    let pngs = std::fs::read_dir(remapped[0].path())
        .unwrap()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "png"))
        .count();
    assert_eq!(pngs, 12);
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(field.join("field.json")).unwrap()).unwrap();
    // The working camera: undistorted, so zoomed in a little from 525 px.
    let fx = meta["intrinsics"]["fx"].as_f64().unwrap();
    assert!(fx > 525.0 && fx < 600.0, "{fx}");
}

#[test]
fn demo_on_a_users_dataset_writes_its_summary_and_report() {
    let Some(stairs) = stairs() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    hrapr()
        .args(["demo", "--quick", "--grid", "9x12", "--samples", "12"])
        .arg("--dataset")
        .arg(stairs.join("7scenes"))
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["scene"], "7scenes");
    assert!(out.join("report.html").is_file());
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("your dataset"));
    // No synthetic scene was generated.
    assert!(!out.join("room").exists());
}
