//! End-to-end: `hrapr sweep` and `hrapr iterations` write their CSV/JSON and PNG/SVG figures.

mod common;
use common::*;

#[test]
fn sweep_and_iterations_write_figures() {
    let Some(d) = dfnet() else { return };
    let out = tempfile::tempdir().unwrap();
    let stem = out.path().join("fire_sweep");
    let csv = run_ok(&[
        "sweep",
        "--gt",
        &f(&d, "7Scenes/fire_test_gt.txt"),
        "--predictions",
        &f(&d, "7Scenes/fire_predict.txt"),
        "--similarity",
        &f(&d, "simi_ranking/fire_simi_20.txt"),
        "--gamma",
        "0.95",
        "--out",
        stem.to_str().unwrap(),
    ]);
    let rows: Vec<Vec<String>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    assert_eq!(rows.len(), 101);
    // γ = 0 keeps everything, normalised errors are 1; γ = 0.95 keeps 20.75 %.
    assert_eq!(rows[0][1], "1.000000");
    assert_eq!(rows[0][3], "1.000000");
    let g95 = rows.iter().find(|r| r[0] == "0.9500").unwrap();
    assert_eq!(g95[1], "0.207500");
    // Retained share never grows with γ, and the normalised mean error at 0.95 is well below 1.
    let kept: Vec<f64> = rows.iter().map(|r| r[1].parse().unwrap()).collect();
    assert!(kept.windows(2).all(|w| w[1] <= w[0]));
    assert!(g95[3].parse::<f64>().unwrap() < 0.5);
    for ext in ["csv", "png", "svg"] {
        let p = stem.with_extension(ext);
        assert!(
            std::fs::metadata(&p).unwrap().len() > 1000,
            "{}",
            p.display()
        );
    }
    let png = std::fs::read(stem.with_extension("png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let svg = std::fs::read_to_string(stem.with_extension("svg")).unwrap();
    assert!(
        svg.contains("similarity threshold γ") && svg.contains("retained share of predictions")
    );

    let it = out.path().join("fire_iter");
    let json = run_ok(&[
        "iterations",
        "--gt",
        &f(&d, "7Scenes/fire_test_gt.txt"),
        "--predictions",
        &f(&d, "7Scenes/fire_predict.txt"),
        "--similarity",
        &f(&d, "simi_ranking/fire_simi_20.txt"),
        "--gamma",
        "0.95",
        "--refined",
        &format!("10={}", f(&d, "7Scenes/fire_Nefes_10.txt")),
        "--refined",
        &format!("30={}", f(&d, "7Scenes/fire_Nefes_30.txt")),
        "--refined",
        &format!("50={}", f(&d, "7Scenes/fire_Nefes_50.txt")),
        "--title",
        "DFNet · Fire",
        "--out",
        it.to_str().unwrap(),
    ]);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let (hs, ls) = (&v[0], &v[1]);
    assert_eq!(
        (hs["group"].as_str(), hs["count"].as_u64()),
        (Some("hs"), Some(415))
    );
    assert_eq!(
        (ls["group"].as_str(), ls["count"].as_u64()),
        (Some("ls"), Some(1585))
    );
    assert_eq!(hs["steps"], serde_json::json!([0, 10, 30, 50]));
    // The paper's Fig. 4 finding: unreliable queries start worse and gain more from refinement.
    let med = |g: &serde_json::Value, k: usize| g["median_t_m"][k].as_f64().unwrap();
    assert!(med(ls, 0) > med(hs, 0));
    assert!(med(ls, 0) - med(ls, 3) > med(hs, 0) - med(hs, 3));
    assert!(std::fs::metadata(it.with_extension("png")).unwrap().len() > 1000);
    let svg = std::fs::read_to_string(it.with_extension("svg")).unwrap();
    assert!(svg.contains("median translation error (m)") && svg.contains("refinement iterations"));
}

#[test]
fn report_is_one_self_contained_page() {
    let Some(root) = results_root() else { return };
    let out = tempfile::tempdir().unwrap();
    run_ok(&[
        "report",
        "--results",
        root.to_str().unwrap(),
        "--apr",
        "DFNet",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    let html = std::fs::read_to_string(out.path().join("report.html")).unwrap();
    // Tables I-III and S as a detector; 11 sweeps, 11 risk–coverage curves and 11 iteration
    // plots inline, nothing fetched from elsewhere.
    assert!(
        html.contains("Filter (paper Table I)")
            && html.contains("paper Table II")
            && html.contains("paper Table III")
    );
    assert_eq!(html.matches("<svg").count(), 33);
    assert!(
        html.contains("S as a detector")
            && html.contains("<td>Fire</td><td>2000</td><td>0.786</td>")
    );
    assert!(!html.contains("src=\"http") && !html.contains("href=\"http"));
    assert!(
        html.contains("<td>Fire</td><td>46.5/75.7/94.5</td><td>92.3/97.1/100 (20.8%)</td>"),
        "fire row"
    );
    assert!(html.contains("DFNet^hr + NeFeS^10_50"));
    assert!(
        html.matches("class=\"good\">yes").count() == 11,
        "every similarity file matches"
    );
}
