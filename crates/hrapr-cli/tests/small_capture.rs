//! A capture as people bring one: twenty photographs in a COLMAP folder (flat image names,
//! one sequence, arbitrary units). `hrapr demo --dataset` finishes on it, says in a warning
//! that γ cannot be calibrated on so few images and keeps the plan's, and its summary and
//! report speak of units, not metres; `--metres-per-unit` makes them metres.

mod common;

use common::hrapr;
use hrapr_io::colmap::{write_model_txt, ColmapImage, ColmapModel};
use std::path::Path;

/// A generated room of 20 training and 5 test images written as a COLMAP text folder:
/// `images/0000.png` …, `sparse/0`, and `test.txt` naming the test images.
fn colmap_capture(root: &Path) {
    let synth = root.join("synth");
    hrapr()
        .args(["synth", "--scene", "room", "--size", "80x60"])
        .args(["--train-frames", "20", "--test-frames", "5"])
        .arg("--out")
        .arg(&synth)
        .assert()
        .success();
    let ds = hrapr_io::dataset::Dataset::open(&synth).unwrap();
    assert_eq!((ds.train.len(), ds.test.len()), (20, 5));
    let out = root.join("capture");
    std::fs::create_dir_all(out.join("images")).unwrap();
    let mut cameras = std::collections::BTreeMap::new();
    cameras.insert(1, hrapr_geometry::Camera::pinhole(ds.intrinsics));
    let (mut images, mut test) = (Vec::new(), String::new());
    for (i, f) in ds.train.iter().chain(&ds.test).enumerate() {
        let name = format!("{i:04}.png");
        std::fs::copy(&f.image, out.join("images").join(&name)).unwrap();
        if i >= ds.train.len() {
            test += &format!("{name}\n");
        }
        images.push(ColmapImage {
            name,
            camera_id: 1,
            pose: f.pose,
            id: i as u32 + 1,
        });
    }
    std::fs::write(out.join("test.txt"), test).unwrap();
    let model = ColmapModel {
        cameras,
        images,
        points: Vec::new(),
    };
    write_model_txt(&out.join("sparse/0"), &model).unwrap();
}

#[test]
fn demo_on_twenty_photographs_finishes_with_its_warning_in_units() {
    let tmp = tempfile::tempdir().unwrap();
    colmap_capture(tmp.path());
    let capture = tmp.path().join("capture");
    let info = |extra: &[&str]| -> serde_json::Value {
        let out = hrapr()
            .args(["dataset", "info", "--dataset"])
            .arg(&capture)
            .args(extra)
            .assert()
            .success();
        serde_json::from_slice(&out.get_output().stdout).unwrap()
    };
    let plain = info(&[]);
    assert_eq!(
        (plain["units"].as_str(), plain["train"].as_u64()),
        (Some("units"), Some(20))
    );
    assert_eq!(plain["extent"]["source"], "cameras");
    let scaled = info(&["--scale-from", "0000.png,0019.png,3.0"]);
    assert_eq!(scaled["units"], "m");
    assert!(scaled["metres_per_unit"].as_f64().unwrap() > 0.0);

    let demo = tmp.path().join("demo");
    let run = hrapr()
        .args(["demo", "--quick", "--grid", "9x12", "--samples", "12"])
        .arg("--dataset")
        .arg(&capture)
        .arg("--out")
        .arg(&demo)
        .assert()
        .success();
    let stderr = String::from_utf8_lossy(&run.get_output().stderr).into_owned();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(demo.join("summary.json")).unwrap()).unwrap();
    let warnings: Vec<&str> = summary["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|w| w.as_str())
        .collect();
    // 20 training images hold out 5 for calibration: too few to choose γ.
    let gamma = warnings
        .iter()
        .find(|w| w.starts_with("γ is not calibrated"))
        .unwrap_or_else(|| panic!("no γ warning in {warnings:?}"));
    assert!(gamma.contains("the plan's γ"), "{gamma}");
    assert!(
        stderr.contains(gamma),
        "the warning is not in the terminal: {stderr}"
    );
    assert!(summary["gamma"]["auto"].is_null());
    assert_eq!(summary["units"]["translation"], "units");
    assert!(summary["original"]["median_t_m"]
        .as_f64()
        .unwrap()
        .is_finite());
    let html = std::fs::read_to_string(demo.join("report.html")).unwrap();
    assert!(html.contains("Warnings") && html.contains("median (units)"));
    assert!(!html.contains("median (m)"));
}
