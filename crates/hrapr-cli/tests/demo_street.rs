//! `hrapr demo --scene street --quick` end to end: the street in the Cambridge layout with
//! Cambridge-like test walks, the paper's outdoor settings in the summary, a field of
//! near-cubic voxels, the rows a refinement run gives, and the retrieval fallback's starts
//! checked against the scores and the training poses. Needs the pretrained Lite0 weights
//! (fetched from PyPI into the cache on first use).

use assert_cmd::Command;
use hrapr_geometry::{rotation_error_deg, translation_error_m, Pose};
use hrapr_io::pose_file::read_pose_file;
use hrapr_io::similarity::read_similarity_file;

#[test]
fn quick_street_demo_runs_with_the_outdoor_plan() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    Command::cargo_bin("hrapr")
        .unwrap()
        .args(["demo", "--scene", "street", "--quick", "--out"])
        .arg(&out)
        .assert()
        .success();
    assert!(out.join("street").join("dataset_train.txt").is_file());
    // Cambridge-like test walks: two along the training walks, one leaving them.
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("street").join("scene.json")).unwrap(),
    )
    .unwrap();
    let tests: Vec<&str> = meta["sequences"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["number"].as_u64().unwrap() >= 5)
        .map(|s| s["coverage"].as_str().unwrap())
        .collect();
    assert_eq!(tests, ["near", "near", "leaving"]);
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["scene"], "street");
    assert_eq!(s["apr"], "posenet");
    let plan = &s["plan"];
    assert_eq!(plan["dth"], 1.5);
    assert_eq!(plan["hs_steps"], 30);
    assert_eq!(plan["ls_steps"], 50);
    // The field is made of near-cubic voxels over the street's long box, with the sky as a
    // direction-only background.
    let field: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("field").join("field.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(field["field"]["isotropic"], true);
    assert_eq!(field["field"]["background"], true);
    for key in ["original", "uniform_50", "hierarchical", "escalate"] {
        let v = s[key]["median_t_m"].as_f64().unwrap();
        assert!(v.is_finite() && v >= 0.0, "{key}: {v}");
    }
    // The retrieval fallback: a query with S < γ starts from a training image's pose, the
    // others from the APR's; the summary counts the moved ones among the evaluated queries.
    let gamma = plan["gamma"].as_f64().unwrap();
    let simi = read_similarity_file(&out.join("similarity.txt")).unwrap();
    let starts = read_pose_file(&out.join("fallback.txt")).unwrap();
    let apr = read_pose_file(&out.join("predictions.txt")).unwrap();
    let train = read_pose_file(&out.join("train_gt.txt")).unwrap();
    let same =
        |a: &Pose, b: &Pose| translation_error_m(a, b) < 1e-6 && rotation_error_deg(a, b) < 1e-4;
    let mut moved = 0;
    for e in read_pose_file(&out.join("eval_gt.txt")).unwrap().iter() {
        let start = starts.get(&e.name).unwrap();
        if simi.get(&e.name).unwrap() >= gamma {
            assert!(same(start, apr.get(&e.name).unwrap()), "{}", e.name);
        } else {
            moved += 1;
            assert!(train.iter().any(|t| same(start, &t.pose)), "{}", e.name);
        }
    }
    assert!(moved > 0, "no query fell back");
    assert_eq!(s["fallback"]["retrieved"].as_u64(), Some(moved));
    for key in ["starts", "uniform_50", "hierarchical", "escalate"] {
        let v = s["fallback"][key]["median_t_m"].as_f64().unwrap();
        assert!(v.is_finite() && v >= 0.0, "fallback {key}: {v}");
    }
    let hier = s["hierarchical"]["avg_steps"].as_f64().unwrap();
    let uni = s["uniform_50"]["avg_steps"].as_f64().unwrap();
    assert!(hier <= uni && uni <= 50.0, "{hier} vs {uni}");
}
