//! End-to-end: the paper's DFNet numbers from the authors' result files.

mod common;
use common::*;
use serde_json::Value;

/// Paper Table I: DFNet alone and DFNet^hr + Filter, (high, medium, low) %, retained %.
const TABLE_I: [(&str, [f64; 3], [f64; 3], f64); 11] = [
    ("chess", [81.1, 97.3, 100.0], [87.6, 99.6, 100.0], 75.0),
    ("fire", [46.5, 75.7, 94.5], [92.3, 97.1, 100.0], 21.0),
    ("heads", [44.8, 87.2, 98.1], [56.6, 98.4, 100.0], 44.0),
    ("office", [63.6, 89.7, 96.6], [82.7, 97.9, 99.9], 31.0),
    ("pumpkin", [51.6, 77.6, 93.1], [80.5, 99.1, 100.0], 28.0),
    ("redkitchen", [59.0, 82.1, 94.5], [77.9, 99.6, 100.0], 30.0),
    ("stairs", [32.9, 79.7, 98.5], [66.0, 100.0, 100.0], 14.0),
    ("KingsCollege", [4.1, 27.1, 96.5], [5.3, 28.9, 100.0], 55.0),
    ("OldHospital", [0.0, 1.0, 94.5], [0.0, 4.3, 100.0], 13.0),
    ("ShopFacade", [7.8, 31.1, 97.1], [19.0, 50.0, 100.0], 16.0),
    ("StMarysChurch", [0.9, 9.1, 87.9], [1.9, 14.6, 99.1], 40.0),
];

/// Paper Tables II/III, "Ours" row: DFNet^hr + NeFeS hierarchical medians (m, °).
const OURS: [(&str, f64, f64); 11] = [
    ("chess", 0.02, 0.55),
    ("fire", 0.02, 0.75),
    ("heads", 0.02, 1.45),
    ("office", 0.02, 0.64),
    ("pumpkin", 0.02, 0.62),
    ("redkitchen", 0.02, 0.67),
    ("stairs", 0.05, 1.30),
    ("KingsCollege", 0.36, 0.58),
    ("OldHospital", 0.53, 0.89),
    ("ShopFacade", 0.13, 0.51),
    ("StMarysChurch", 0.38, 1.16),
];

fn scene<'a>(tables: &'a Value, name: &str) -> &'a Value {
    tables["scenes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["settings"]["name"] == name)
        .unwrap()
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

#[test]
fn reproduce_matches_the_paper_tables() {
    let Some(root) = results_root() else { return };
    let out = tempfile::tempdir().unwrap();
    let md = run_ok(&[
        "reproduce",
        "--results",
        root.to_str().unwrap(),
        "--apr",
        "DFNet",
        "--out",
        out.path().to_str().unwrap(),
        "--strict",
    ]);
    assert!(
        md.contains("| 7Scenes | Fire | 0.95 | 46.5/75.7/94.5 | 92.3/97.1/100 (20.8%) |"),
        "{md}"
    );
    let tables: Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("tables.json")).unwrap())
            .unwrap();
    for (name, apr, filt, retained) in TABLE_I {
        let s = &scene(&tables, name)["report"];
        let o = &s["original"];
        let fl = &s["filter"];
        // Within the paper's rounding: one unit of its last printed digit (it rounds .x5 up,
        // and prints some shares without a decimal, e.g. Shop's 18.75 % as "19").
        let tol = |paper: f64| {
            if paper.fract() == 0.0 {
                0.5
            } else {
                0.1 + 1e-9
            }
        };
        let got_apr = [
            num(&o["acc_high"]),
            num(&o["acc_medium"]),
            num(&o["acc_low"]),
        ]
        .map(|v| v * 100.0);
        let got_f = [
            num(&fl["acc_high"]),
            num(&fl["acc_medium"]),
            num(&fl["acc_low"]),
        ]
        .map(|v| v * 100.0);
        for k in 0..3 {
            assert!(
                (got_apr[k] - apr[k]).abs() <= tol(apr[k]),
                "{name} APR level {k}: {} vs paper {}",
                got_apr[k],
                apr[k]
            );
            assert!(
                (got_f[k] - filt[k]).abs() <= tol(filt[k]),
                "{name} filter level {k}: {} vs paper {}",
                got_f[k],
                filt[k]
            );
        }
        // The paper prints the retained share as an integer percentage.
        let r = num(&fl["retained"]) * 100.0;
        assert!(
            (r - retained).abs() <= 0.6,
            "{name} retained {r} vs paper {retained}"
        );
    }
    for (name, t, r) in OURS {
        let h = &scene(&tables, name)["report"]["hierarchical"];
        let (gt, gr) = (num(&h["median_t_m"]), num(&h["median_r_deg"]));
        assert!(
            (gt - t).abs() <= 0.0051,
            "{name} hierarchical t {gt} vs paper {t}"
        );
        assert!(
            (gr - r).abs() <= 0.0101,
            "{name} hierarchical r {gr} vs paper {r}"
        );
    }
    // Averages and steps (paper: 0.02/0.85 at 36.3 steps on 7Scenes, 0.35/0.78 at 42.4 on Cambridge).
    let rows = &tables["median_tables"];
    let ours = |ds: &str| {
        rows[ds]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["method"].as_str().unwrap().contains("^hr"))
            .unwrap()
            .clone()
    };
    let s7 = ours("7Scenes");
    assert!((num(&s7["avg_t_m_printed"]) - 0.02).abs() < 0.005);
    // Office's median is 0.6451° (printed 0.65; the paper has 0.64), so the mean of printed
    // values is 0.856 against the paper's 0.85: one unit of the last digit.
    assert!(
        (num(&s7["avg_r_deg_printed"]) - 0.85).abs() < 0.0101,
        "{}",
        s7["avg_r_deg_printed"]
    );
    assert!(
        (num(&s7["avg_steps"]) - 36.3).abs() < 0.15,
        "{}",
        s7["avg_steps"]
    );
    let cam = ours("Cambridge");
    assert!((num(&cam["avg_t_m_printed"]) - 0.35).abs() < 0.005);
    assert!((num(&cam["avg_r_deg_printed"]) - 0.78).abs() < 0.015);
    assert!(
        (num(&cam["avg_steps"]) - 42.4).abs() < 0.05,
        "{}",
        cam["avg_steps"]
    );
    // The CSV tables are written too, one line per scene.
    let csv = std::fs::read_to_string(out.path().join("table_filter.csv")).unwrap();
    assert_eq!(csv.lines().count(), 12);
    // Skip-if-done: a second run reuses the outputs.
    let again = run_ok(&[
        "reproduce",
        "--results",
        root.to_str().unwrap(),
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert_eq!(again, md);
}

#[test]
fn fire_eval_json_has_the_documented_keys_and_figures() {
    let Some(d) = dfnet() else { return };
    let out = run_ok(&[
        "eval",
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
        &format!("50={}", f(&d, "7Scenes/fire_Nefes_50.txt")),
        "--hs-steps",
        "10",
        "--ls-steps",
        "50",
        "--json",
        "--by-sequence",
    ]);
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["queries"], 2000);
    // Fire's two test sequences on their own: the steps add up to the whole, and each APR
    // median matches one computed straight from the files.
    let by = &v["by_sequence"];
    assert_eq!(by["seq-03"]["queries"], 1000);
    assert_eq!(by["seq-04"]["queries"], 1000);
    let steps = |s: &Value| num(&s["hierarchical"]["total_steps"]);
    assert_eq!(steps(&by["seq-03"]) + steps(&by["seq-04"]), steps(&v));
    let gt = read_raw(&d.join("7Scenes/fire_test_gt.txt"));
    let pred = read_raw(&d.join("7Scenes/fire_predict.txt"));
    let mut t: Vec<f64> = gt
        .iter()
        .filter(|(n, _)| n.starts_with("seq-04/"))
        .map(|(n, g)| {
            let p = pred[n];
            ((p[0] - g[0]).powi(2) + (p[1] - g[1]).powi(2) + (p[2] - g[2]).powi(2)).sqrt()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    let median = (t[499] + t[500]) / 2.0;
    assert!((num(&by["seq-04"]["original"]["median_t_m"]) - median).abs() < 1e-9);
    for obj in ["original", "filter", "hierarchical"] {
        for k in [
            "median_t_m",
            "median_r_deg",
            "mean_t_m",
            "mean_r_deg",
            "acc_high",
            "acc_medium",
            "acc_low",
        ] {
            assert!(v[obj][k].is_number(), "{obj}.{k} missing in {out}");
        }
    }
    // The data README's figures for fire at γ = 0.95.
    assert!((num(&v["filter"]["retained"]) - 0.2075).abs() < 1e-12);
    assert!((num(&v["original"]["acc_high"]) - 0.465).abs() < 5e-4);
    assert!((num(&v["original"]["acc_medium"]) - 0.757).abs() < 5e-4);
    assert!((num(&v["original"]["acc_low"]) - 0.945).abs() < 5e-4);
    assert!((num(&v["filter"]["acc_high"]) - 0.923).abs() < 5e-4);
    assert!((num(&v["filter"]["acc_medium"]) - 0.971).abs() < 5e-4);
    assert_eq!(num(&v["filter"]["acc_low"]), 1.0);
    assert!((num(&v["hierarchical"]["median_t_m"]) - 0.020).abs() < 5e-4);
    assert!((num(&v["hierarchical"]["median_r_deg"]) - 0.750).abs() < 5e-4);
    assert!((num(&v["hierarchical"]["avg_steps"]) - 41.7).abs() < 1e-9);
    // Without --json: a readable table.
    let table = run_ok(&[
        "eval",
        "--gt",
        &f(&d, "7Scenes/fire_test_gt.txt"),
        "--predictions",
        &f(&d, "7Scenes/fire_predict.txt"),
        "--similarity",
        &f(&d, "simi_ranking/fire_simi_20.txt"),
    ]);
    assert!(table.contains("filter S≥0.95 (20.8% kept)"), "{table}");
}

// --- An independent computation of the upstream formula, straight from the files. ---

fn read_raw(path: &std::path::Path) -> std::collections::HashMap<String, [f64; 7]> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<&str> = l.split_whitespace().collect();
            let n: Vec<f64> = v[1..8].iter().map(|s| s.parse().unwrap()).collect();
            (v[0].to_string(), [n[0], n[1], n[2], n[3], n[4], n[5], n[6]])
        })
        .collect()
}

/// Rotation matrix of a normalised (w, x, y, z) quaternion.
fn rotmat(q: &[f64]) -> [[f64; 3]; 3] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let (w, x, y, z) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

fn upstream_medians(gt: &std::path::Path, pred: &std::path::Path) -> (f64, f64) {
    let (g, p) = (read_raw(gt), read_raw(pred));
    let (mut t, mut r) = (Vec::new(), Vec::new());
    for (name, a) in &g {
        let b = &p[name];
        t.push(((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt());
        let (ra, rb) = (rotmat(&b[3..]), rotmat(&a[3..]));
        // trace(R_estᵀ R_gt) = Σ_ij R_est[i][j] R_gt[i][j]
        let tr: f64 = (0..3)
            .flat_map(|i| (0..3).map(move |j| (i, j)))
            .map(|(i, j)| ra[i][j] * rb[i][j])
            .sum();
        r.push(((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees());
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        }
    };
    (med(&mut t), med(&mut r))
}

#[test]
fn medians_equal_the_upstream_formula_on_both_datasets() {
    let Some(d) = dfnet() else { return };
    for (ds, scene, file) in [
        ("7Scenes", "fire", "predict"),
        ("7Scenes", "chess", "Nefes_50"),
        ("7Scenes", "stairs", "Nefes_10"),
        ("Cambridge", "KingsCollege", "predict"),
        ("Cambridge", "ShopFacade", "Nefes_30"),
        ("Cambridge", "StMarysChurch", "Nefes_50"),
    ] {
        let gt = d.join(format!("{ds}/{scene}_test_gt.txt"));
        let pred = d.join(format!("{ds}/{scene}_{file}.txt"));
        let v: Value = serde_json::from_str(&run_ok(&[
            "eval",
            "--gt",
            gt.to_str().unwrap(),
            "--predictions",
            pred.to_str().unwrap(),
            "--json",
        ]))
        .unwrap();
        let (t, r) = upstream_medians(&gt, &pred);
        assert!(
            (num(&v["original"]["median_t_m"]) - t).abs() < 1e-9,
            "{scene} {file}: t"
        );
        assert!(
            (num(&v["original"]["median_r_deg"]) - r).abs() < 1e-5,
            "{scene} {file}: r {} vs {r}",
            v["original"]["median_r_deg"]
        );
    }
}

#[test]
fn consistency_check_catches_the_mixed_up_kitchen_file() {
    let Some(d) = dfnet() else { return };
    let args = |sim: &str| {
        vec![
            "eval".to_string(),
            "--gt".into(),
            f(&d, "7Scenes/redkitchen_test_gt.txt"),
            "--predictions".into(),
            f(&d, "7Scenes/redkitchen_predict.txt"),
            "--similarity".into(),
            f(&d, &format!("simi_ranking/{sim}")),
            "--gamma".into(),
            "0.98".into(),
            "--train-gt".into(),
            f(&d, "7Scenes/redkitchen_train_gt.txt"),
            "--dth".into(),
            "0.2".into(),
            "--strict".into(),
        ]
    };
    let a: Vec<String> = args("redkitchen_simi_20.txt");
    let err = run_err(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(err.contains("cannot belong to these predictions"), "{err}");
    assert!(
        err.contains("score 0 although a training pose is within d_th"),
        "{err}"
    );
    let a: Vec<String> = args("kitchen_simi_20.txt");
    run_ok(&a.iter().map(String::as_str).collect::<Vec<_>>());
    // Without --strict the mismatch is a warning and the evaluation goes on.
    let mut a: Vec<String> = args("redkitchen_simi_20.txt");
    a.pop();
    let out = hrapr().args(&a).output().unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("WARN"));
}

#[test]
fn bad_inputs_name_file_line_and_field() {
    let Some(d) = dfnet() else { return };
    let dir = tempfile::tempdir().unwrap();
    let gt = f(&d, "7Scenes/heads_test_gt.txt");
    let text = std::fs::read_to_string(d.join("7Scenes/heads_predict.txt")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let write = |name: &str, body: String| {
        let p = dir.path().join(name);
        std::fs::write(&p, body).unwrap();
        p.display().to_string()
    };
    // A query missing from the predictions.
    let missing = write("missing.txt", lines[1..].join("\n"));
    let first = lines[0].split_whitespace().next().unwrap();
    let e = run_err(&["eval", "--gt", &gt, "--predictions", &missing]);
    assert!(
        e.contains(&format!("missing.txt: image `{first}` of"))
            && e.contains("heads_test_gt.txt is missing"),
        "{e}"
    );
    // A short line, a non-number, a NaN, a zero quaternion: line 3 replaced, the error names
    // the file, the line and the field.
    let t: Vec<&str> = lines[2].split_whitespace().collect();
    let cases = [
        (
            "short.txt",
            t[..7].join(" "),
            "short.txt:3: expected 8 fields `name x y z qw qx qy qz`, found 7",
        ),
        (
            "text.txt",
            format!("{} {} zz {}", t[0], t[1], t[3..].join(" ")),
            "text.txt:3: field `y` is not a number: `zz`",
        ),
        (
            "nan.txt",
            format!("{} NaN {}", t[..4].join(" "), t[5..].join(" ")),
            "nan.txt:3: field `qw` is not finite: `NaN`",
        ),
        (
            "zero.txt",
            format!("{} 0 0 0 0", t[..4].join(" ")),
            "zero.txt:3: field `qw qx qy qz`: quaternion has zero or non-finite norm",
        ),
    ];
    for (name, line, expected) in cases {
        let mut v = lines.clone();
        v[2] = &line;
        let e = run_err(&[
            "eval",
            "--gt",
            &gt,
            "--predictions",
            &write(name, v.join("\n")),
        ]);
        assert!(e.contains(expected), "{name}: {e}");
    }
    let mut v = lines.clone();
    v.push(lines[0]);
    let e = run_err(&[
        "eval",
        "--gt",
        &gt,
        "--predictions",
        &write("dup.txt", v.join("\n")),
    ]);
    assert!(
        e.contains(&format!(
            "dup.txt:{}: duplicate image name `{first}` (first on line 1)",
            lines.len() + 1
        )),
        "{e}"
    );
    // A similarity file that lacks a query.
    let sim = std::fs::read_to_string(d.join("simi_ranking/heads_simi_20.txt")).unwrap();
    let sim_lines: Vec<&str> = sim.lines().collect();
    let dropped = sim_lines[0].split_whitespace().next().unwrap();
    let e = run_err(&[
        "eval",
        "--gt",
        &gt,
        "--predictions",
        &f(&d, "7Scenes/heads_predict.txt"),
        "--similarity",
        &write("sim.txt", sim_lines[1..].join("\n")),
    ]);
    assert!(e.contains(&format!("sim.txt: image `{dropped}` of")), "{e}");
}

#[test]
fn convert_round_trips_through_world_to_camera_formats() {
    let Some(d) = dfnet() else { return };
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).display().to_string();
    let pred = f(&d, "Cambridge/ShopFacade_predict.txt");
    run_ok(&[
        "convert",
        "--input",
        &pred,
        "--to",
        "submission",
        "--out",
        &p("sub.txt"),
    ]);
    run_ok(&[
        "convert",
        "--input",
        &p("sub.txt"),
        "--from",
        "submission",
        "--to",
        "cambridge",
        "--out",
        &p("cam.txt"),
    ]);
    run_ok(&[
        "convert",
        "--input",
        &p("cam.txt"),
        "--from",
        "cambridge",
        "--to",
        "hrapr",
        "--out",
        &p("back.txt"),
    ]);
    // Through two world-to-camera formats and back: zero error against the original.
    let v: Value = serde_json::from_str(&run_ok(&[
        "eval",
        "--gt",
        &pred,
        "--predictions",
        &p("back.txt"),
        "--json",
    ]))
    .unwrap();
    assert!(
        num(&v["original"]["mean_t_m"]) < 1e-9 && num(&v["original"]["mean_r_deg"]) < 1e-5,
        "{v}"
    );
    // The submission's translation is −R·c, not the centre.
    let sub = std::fs::read_to_string(dir.path().join("sub.txt")).unwrap();
    let first: Vec<f64> = sub
        .lines()
        .next()
        .unwrap()
        .split_whitespace()
        .skip(1)
        .map(|s| s.parse().unwrap())
        .collect();
    let orig: Vec<f64> = std::fs::read_to_string(&pred)
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .split_whitespace()
        .skip(1)
        .map(|s| s.parse().unwrap())
        .collect();
    assert!(
        (first[4] - orig[0]).abs() > 1e-3,
        "translation must not be the centre"
    );
    let e = run_err(&[
        "convert",
        "--input",
        &pred,
        "--to",
        "sfm-pgt",
        "--out",
        &p("x.txt"),
    ]);
    assert!(e.contains("input format only"), "{e}");
}

/// Every pose format of `hrapr convert` on real predictions: DFNet's fire poses through the
/// NeFeS/DFNet matrices, a DSAC* `poses/` folder, kapture and a map-free submission come back
/// with zero error, and the map-free confidence column is S.
#[test]
fn convert_round_trips_through_every_format_and_keeps_s_as_confidence() {
    let Some(d) = dfnet() else { return };
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).display().to_string();
    let pred = f(&d, "7Scenes/fire_predict.txt");
    let convert = |from: &str, input: &str, to: &str, out: &str, extra: &[&str]| {
        let mut args = vec![
            "convert", "--from", from, "--input", input, "--to", to, "--out", out,
        ];
        args.extend(extra);
        run_ok(&args)
    };
    let zero_error = |a: &str, b: &str| {
        let v: Value =
            serde_json::from_str(&run_ok(&["eval", "--gt", a, "--predictions", b, "--json"]))
                .unwrap();
        assert!(
            num(&v["original"]["mean_t_m"]) < 1e-9 && num(&v["original"]["mean_r_deg"]) < 1e-5,
            "{b}: {v}"
        );
    };
    convert("hrapr", &pred, "nefes", &p("nefes.txt"), &[]);
    // kapture's sensors declare a camera: refused without one, else 7-Scenes' colour camera.
    let e = run_err(&[
        "convert",
        "--from",
        "nefes",
        "--input",
        &p("nefes.txt"),
        "--to",
        "kapture",
        "--out",
        &p("kapture"),
    ]);
    assert!(e.contains("--image-size"), "{e}");
    let camera = ["--image-size", "640x480", "--intrinsics", "525,525,320,240"];
    convert("nefes", &p("nefes.txt"), "kapture", &p("kapture"), &camera);
    let sensors = std::fs::read_to_string(dir.path().join("kapture/sensors/sensors.txt")).unwrap();
    assert!(
        sensors.contains("\ncam0, hrapr, camera, SIMPLE_PINHOLE, 640, 480, 525, 320, 240\n"),
        "{sensors}"
    );
    convert("kapture", &p("kapture"), "hrapr", &p("back.txt"), &[]);
    zero_error(&pred, &p("back.txt"));
    // DSAC* names frames by flattened stems: compare against the ground truth renamed alike.
    convert("hrapr", &pred, "dsac", &p("poses"), &[]);
    convert("dsac", &p("poses"), "hrapr", &p("dsac.txt"), &[]);
    let renamed = |src: &str, dst: &str, rename: &dyn Fn(usize, &str) -> String| {
        let text: Vec<String> = std::fs::read_to_string(src)
            .unwrap()
            .lines()
            .enumerate()
            .map(|(i, l)| {
                let (name, rest) = l.split_once(' ').unwrap();
                format!("{} {rest}", rename(i, name))
            })
            .collect();
        std::fs::write(dst, text.join("\n") + "\n").unwrap();
    };
    let stem = |_: usize, n: &str| {
        n.replace('/', "-")
            .trim_end_matches(".color.png")
            .to_string()
    };
    renamed(&pred, &p("pred_stems.txt"), &stem);
    zero_error(&p("pred_stems.txt"), &p("dsac.txt"));
    // Map-free wants `seq1/frame_00000.jpg`-style frames; 7Scenes names are refused by name.
    let sim = f(&d, "simi_ranking/fire_simi_20.txt");
    let e = run_err(&[
        "convert",
        "--input",
        &pred,
        "--to",
        "mapfree",
        "--similarity",
        &sim,
        "--out",
        &p("x.zip"),
    ]);
    assert!(
        e.contains("frame number") && e.contains("seq-03/frame-000000.color.png"),
        "{e}"
    );
    assert!(!dir.path().join("x.zip").exists());
    // --rename-frames numbers them in name order and writes the mapping.
    convert(
        "hrapr",
        &pred,
        "mapfree",
        &p("renamed.zip"),
        &[
            "--similarity",
            &sim,
            "--scene",
            "fire",
            "--rename-frames",
            &p("frames.txt"),
        ],
    );
    convert(
        "mapfree",
        &p("renamed.zip"),
        "hrapr",
        &p("renamed.txt"),
        &[],
    );
    let map: std::collections::HashMap<String, String> = std::fs::read_to_string(p("frames.txt"))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| {
            let (new, old) = l.split_once(' ').unwrap();
            (format!("fire/{new}"), old.to_string())
        })
        .collect();
    renamed(&p("renamed.txt"), &p("renamed_back.txt"), &|_, n| {
        map[n].clone()
    });
    zero_error(&pred, &p("renamed_back.txt"));
    let names: Vec<String> = std::fs::read_to_string(&pred)
        .unwrap()
        .lines()
        .map(|l| l.split_whitespace().next().unwrap().to_string())
        .collect();
    let index: std::collections::HashMap<&str, usize> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), i))
        .collect();
    let mapfree_name = |n: &str| format!("fire/seq1/frame_{:05}.jpg", index[n]);
    renamed(&pred, &p("pred_mf.txt"), &|_, n| mapfree_name(n));
    renamed(&sim, &p("sim_mf.txt"), &|_, n| mapfree_name(n));
    convert(
        "hrapr",
        &p("pred_mf.txt"),
        "mapfree",
        &p("sub.zip"),
        &["--similarity", &p("sim_mf.txt")],
    );
    convert(
        "mapfree",
        &p("sub.zip"),
        "hrapr",
        &p("mf.txt"),
        &["--confidence-out", &p("conf.txt")],
    );
    zero_error(&p("pred_mf.txt"), &p("mf.txt"));
    let scores = |path: &str| -> std::collections::BTreeMap<String, f64> {
        std::fs::read_to_string(path)
            .unwrap()
            .lines()
            .map(|l| {
                let (n, v) = l.split_once(' ').unwrap();
                (n.to_string(), v.trim().parse().unwrap())
            })
            .collect()
    };
    assert_eq!(scores(&p("conf.txt")), scores(&p("sim_mf.txt")));
    assert_eq!(scores(&p("conf.txt")).len(), names.len());
}

/// `hrapr eval --json`'s `uncertainty` on every DFNet scene equals the figures that numpy and
/// scipy compute from the same files (`scripts/uncertainty_reference.py`: Mann–Whitney U and
/// `spearmanr`, errors by the upstream formulas), and `reproduce` carries the same per scene.
#[test]
fn uncertainty_matches_an_independent_computation_on_every_scene() {
    let Some(d) = dfnet() else { return };
    let reference: Value = serde_json::from_str(include_str!("fixtures/dfnet_uncertainty.json"))
        .expect("fixture parses");
    let scenes = [
        ("7Scenes", "chess", "chess_simi_20.txt"),
        ("7Scenes", "fire", "fire_simi_20.txt"),
        ("7Scenes", "heads", "heads_simi_20.txt"),
        ("7Scenes", "office", "office_simi_20.txt"),
        ("7Scenes", "pumpkin", "pumpkin_simi_20.txt"),
        ("7Scenes", "redkitchen", "kitchen_simi_20.txt"),
        ("7Scenes", "stairs", "stairs_simi_20.txt"),
        ("Cambridge", "KingsCollege", "KingsCollege_simi_150.txt"),
        ("Cambridge", "OldHospital", "OldHospital_simi_150.txt"),
        ("Cambridge", "ShopFacade", "ShopFacade_simi_150.txt"),
        ("Cambridge", "StMarysChurch", "StMarysChurch_simi_150.txt"),
    ];
    let check = |scene: &str, u: &Value| {
        let want = &reference[scene];
        assert_eq!(u["count"], want["count"], "{scene}");
        for k in ["auroc_t", "auroc_r", "spearman_t", "spearman_r"] {
            let (got, exp) = (num(&u[k]), num(&want[k]));
            assert!(
                (got - exp).abs() < 1e-9,
                "{scene} {k}: {got} vs numpy/scipy {exp}"
            );
        }
    };
    for (ds, scene, simi) in scenes {
        let out = run_ok(&[
            "eval",
            "--gt",
            &f(&d, &format!("{ds}/{scene}_test_gt.txt")),
            "--predictions",
            &f(&d, &format!("{ds}/{scene}_predict.txt")),
            "--similarity",
            &f(&d, &format!("simi_ranking/{simi}")),
            "--json",
        ]);
        let v: Value = serde_json::from_str(&out).unwrap();
        check(scene, &v["uncertainty"]);
    }
    let out = tempfile::tempdir().unwrap();
    let md = run_ok(&[
        "reproduce",
        "--results",
        d.parent().unwrap().to_str().unwrap(),
        "--apr",
        "DFNet",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert!(md.contains("S as a detector"), "{md}");
    let tables: Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("tables.json")).unwrap())
            .unwrap();
    for (_, name, _) in scenes {
        check(name, &scene(&tables, name)["report"]["uncertainty"]);
    }
}

#[test]
fn gamma_matches_an_independent_computation_and_auto_reads_it_back() {
    let Some(d) = dfnet() else { return };
    let reference: Value =
        serde_json::from_str(include_str!("fixtures/dfnet_gamma.json")).expect("fixture parses");
    let tmp = tempfile::tempdir().unwrap();
    for (ds, scene, simi) in [
        ("7Scenes", "chess", "chess_simi_20.txt"),
        ("7Scenes", "fire", "fire_simi_20.txt"),
        ("7Scenes", "stairs", "stairs_simi_20.txt"),
        ("Cambridge", "KingsCollege", "KingsCollege_simi_150.txt"),
        ("Cambridge", "ShopFacade", "ShopFacade_simi_150.txt"),
    ] {
        let gt = f(&d, &format!("{ds}/{scene}_test_gt.txt"));
        let pred = f(&d, &format!("{ds}/{scene}_predict.txt"));
        let sim = f(&d, &format!("simi_ranking/{simi}"));
        let out = tmp.path().join(format!("{scene}_gamma.json"));
        let files = ["--gt", &gt, "--predictions", &pred, "--similarity", &sim];
        let mut args = vec!["gamma"];
        args.extend(files);
        args.extend(["--out", out.to_str().unwrap()]);
        run_ok(&args);
        let got: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        let want = &reference[scene];
        assert_eq!(got["rule"], "youden", "{scene}");
        assert_eq!(num(&got["gamma"]), num(&want["gamma"]), "{scene}");
        for k in ["youden_j", "retained", "median_t_m"] {
            let (g, w) = (num(&got[k]), num(&want[k]));
            assert!((g - w).abs() < 1e-12, "{scene} {k}: {g} vs numpy {w}");
        }

        // `--gamma auto` is that γ: eval gives the same report as with the number.
        let mut auto = vec!["eval"];
        auto.extend(files);
        auto.extend([
            "--json",
            "--gamma",
            "auto",
            "--calibration",
            out.to_str().unwrap(),
        ]);
        let by_number = format!("{}", num(&got["gamma"]));
        let mut fixed = vec!["eval"];
        fixed.extend(files);
        fixed.extend(["--json", "--gamma", &by_number]);
        let (a, b): (Value, Value) = (
            serde_json::from_str(&run_ok(&auto)).unwrap(),
            serde_json::from_str(&run_ok(&fixed)).unwrap(),
        );
        assert_eq!(a["filter"], b["filter"], "{scene}");
        assert!(
            (num(&a["filter"]["retained"]) - num(&want["retained"])).abs() < 1e-12,
            "{scene}: the filter keeps what the choice said"
        );
    }
    // `auto` without its file, or a file that is not a choice, is a clear error.
    let gt = f(&d, "7Scenes/fire_test_gt.txt");
    let pred = f(&d, "7Scenes/fire_predict.txt");
    let e = run_err(&[
        "eval",
        "--gt",
        &gt,
        "--predictions",
        &pred,
        "--gamma",
        "auto",
    ]);
    assert!(e.contains("--calibration"), "{e}");
    let e = run_err(&[
        "eval",
        "--gt",
        &gt,
        "--predictions",
        &pred,
        "--gamma",
        "auto",
        "--calibration",
        &gt,
    ]);
    assert!(
        e.contains("fire_test_gt.txt") && e.contains("not a γ choice"),
        "{e}"
    );
}
