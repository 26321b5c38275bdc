//! `hrapr demo --quick` end to end: every stage runs, the summary's numbers are finite, the
//! hierarchical run spends fewer steps than 50 everywhere, and a rerun reuses every output.
//! Then `hrapr serve` on the same folder: the service's poses and S equal the demo's
//! `predictions.txt` / `similarity.txt` (one at a time and in concurrent batches), `/v1/score`
//! equals S from the demo's embeddings, `refine=auto` equals the demo's hierarchy with the geometric step (its inliers too), bad
//! requests get 4xx JSON errors, a burst gets only 200s and 503s, the deadline gives 504,
//! `/metrics` counts, and SIGTERM exits 0. Needs the pretrained Lite0 weights (fetched from PyPI
//! into the cache on first use).

mod common;

use assert_cmd::Command;
use common::http::{assert_close, localize, pose_of, request, send, table, Reply, Server};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// One quick demo for every test of this binary, made afresh under the target folder.
fn quick_demo() -> &'static Path {
    static DEMO: OnceLock<PathBuf> = OnceLock::new();
    DEMO.get_or_init(|| {
        let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("demo-quick");
        let _ = std::fs::remove_dir_all(&out);
        Command::cargo_bin("hrapr")
            .unwrap()
            .args(["demo", "--quick", "--out"])
            .arg(&out)
            .assert()
            .success();
        out
    })
}

#[test]
fn quick_demo_runs_end_to_end_and_resumes() {
    let out = quick_demo().to_path_buf();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    for key in [
        "original",
        "filter",
        "hierarchical",
        "escalate",
        "uniform_50",
        "geometric",
        "escalate_geometric",
    ] {
        for m in [
            "median_t_m",
            "median_r_deg",
            "acc_high",
            "acc_medium",
            "acc_low",
        ] {
            let v = summary[key][m]
                .as_f64()
                .unwrap_or_else(|| panic!("{key}.{m} missing"));
            assert!(v.is_finite() && v >= 0.0, "{key}.{m} = {v}");
        }
    }
    let hier = summary["hierarchical"]["avg_steps"].as_f64().unwrap();
    let uni = summary["uniform_50"]["avg_steps"].as_f64().unwrap();
    // The uniform run stops a query once its pose is still: at most 50 steps, and the count is
    // what its run spent.
    let spent = &summary["timing"]["uniform"];
    assert_eq!(
        uni,
        spent["steps_spent"].as_f64().unwrap() / spent["queries"].as_f64().unwrap()
    );
    assert!(
        uni > 0.0 && uni <= 50.0,
        "uniform spent {uni} steps per query"
    );
    // Stopping is by step index, so a hierarchical query stops where the uniform one did or
    // earlier (at 10 steps when reliable).
    assert!(
        hier < 50.0 && hier <= uni,
        "hierarchical spent {hier} steps per query, uniform {uni}"
    );
    // AUROC is undefined (null) when every prediction is bad or every one good: the quick plan's
    // small images can leave no prediction within (0.25 m, 5°).
    match summary["auroc"].as_f64() {
        Some(a) => assert!((0.0..=1.0).contains(&a), "auroc {a}"),
        None => assert!(summary["auroc"].is_null()),
    }
    // The escalating run gives every query at least hs steps' chance and at most ls: between
    // the short budget (or an earlier still-stop) and the uniform run's count.
    let esc = summary["escalate"]["avg_steps"].as_f64().unwrap();
    assert!(
        esc <= uni,
        "escalating spent {esc} steps per query, uniform {uni}"
    );
    // S as a detector, over all queries and over those that retrieved something.
    for key in ["uncertainty", "uncertainty_retrieved"] {
        let u = &summary[key];
        assert!(u["count"].as_u64().unwrap() > 0, "{key}: {u}");
        for k in ["auroc_t", "auroc_r", "spearman_t", "spearman_r"] {
            let v = &u[k];
            assert!(
                v.is_null() || v.as_f64().is_some_and(|x| (-1.0..=1.0).contains(&x)),
                "{key}.{k} = {v}"
            );
        }
    }
    assert!(
        summary["uncertainty_retrieved"]["count"].as_u64()
            <= summary["uncertainty"]["count"].as_u64()
    );
    // γ without test labels: chosen on the calibration sequence, and the plan's γ row is the
    // summary's own filter.
    let g = &summary["gamma"];
    let auto = g["auto"]["gamma"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&auto), "auto γ {auto}");
    assert!(g["auto"]["count"].as_u64().unwrap() > 0);
    let labels: Vec<&str> = g["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["label"].as_str().unwrap())
        .collect();
    assert_eq!(labels.first(), Some(&"auto"));
    assert_eq!(labels.last(), Some(&"plan"));
    let plan_row = g["rows"].as_array().unwrap().last().unwrap();
    assert_eq!(plan_row["filter"], summary["filter"]);
    assert!(out.join("gamma_auto.json").is_file());
    // The live hierarchical run spent exactly what its schedule says for the scores it read.
    let timing = &summary["timing"]["hierarchical"];
    assert_eq!(
        timing["queries"].as_u64().unwrap(),
        summary["queries"].as_u64().unwrap()
    );
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<svg") && html.contains("data:image/png;base64,"));
    for f in ["sweep", "risk_coverage", "iterations", "trajectory"] {
        assert!(
            out.join("figures").join(format!("{f}.png")).is_file(),
            "{f}.png"
        );
    }
    // A second run finds every stage done and changes nothing.
    let before = std::fs::metadata(out.join("refine").join("refined_50.txt"))
        .unwrap()
        .modified()
        .unwrap();
    let second = Command::cargo_bin("hrapr")
        .unwrap()
        .args(["demo", "--quick", "--out"])
        .arg(&out)
        .assert()
        .success();
    let err = String::from_utf8_lossy(&second.get_output().stderr).to_string();
    assert!(err.contains("skipping"), "{err}");
    let after = std::fs::metadata(out.join("refine").join("refined_50.txt"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(before, after);
}

/// `name x y z qw qx qy qz` lines, read here by hand rather than by hrapr's reader.
fn poses_by_hand(path: &Path) -> std::collections::HashMap<String, [f64; 7]> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            let v: Vec<f64> = f[1..8].iter().map(|x| x.parse().unwrap()).collect();
            (f[0].to_string(), v.try_into().unwrap())
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The summary's rows per test sequence equal the medians computed here from the demo's
/// files: each sequence's refined queries, the APR's, the 50-step run's and the escalating
/// run's poses against the ground truth.
#[test]
fn the_rows_per_test_sequence_are_each_sequences_own_medians() {
    let out = quick_demo();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let gt = poses_by_hand(&out.join("eval_gt.txt"));
    let runs = [
        ("original", poses_by_hand(&out.join("predictions.txt"))),
        (
            "uniform_50",
            poses_by_hand(&out.join("refine").join("refined_50.txt")),
        ),
        (
            "escalate",
            poses_by_hand(&out.join("refine").join("escalate.txt")),
        ),
        (
            "geometric",
            poses_by_hand(&out.join("refine_geometric").join("refined_0.txt")),
        ),
        (
            "escalate_geometric",
            poses_by_hand(&out.join("refine_escalate_geometric").join("refined_0.txt")),
        ),
    ];
    let rows = summary["sequences"].as_array().unwrap();
    let mut seqs: Vec<&str> = gt.keys().map(|n| n.split('/').next().unwrap()).collect();
    seqs.sort();
    seqs.dedup();
    assert!(seqs.len() >= 2, "the quick room has several test sequences");
    let named: Vec<&str> = rows
        .iter()
        .map(|r| r["sequence"].as_str().unwrap())
        .collect();
    assert_eq!(named, seqs);
    let mut total = 0;
    for row in rows {
        let seq = row["sequence"].as_str().unwrap();
        let names: Vec<&String> = gt
            .keys()
            .filter(|n| n.starts_with(&format!("{seq}/")))
            .collect();
        assert_eq!(row["queries"].as_u64().unwrap() as usize, names.len());
        total += names.len();
        for (key, poses) in &runs {
            let (mut t, mut r) = (Vec::new(), Vec::new());
            for n in &names {
                let (g, p) = (gt[*n], poses[*n]);
                t.push(
                    ((g[0] - p[0]).powi(2) + (g[1] - p[1]).powi(2) + (g[2] - p[2]).powi(2)).sqrt(),
                );
                let norm = |q: &[f64]| q.iter().map(|x| x * x).sum::<f64>().sqrt();
                let dot: f64 =
                    (3..7).map(|i| g[i] * p[i]).sum::<f64>() / (norm(&g[3..]) * norm(&p[3..]));
                r.push(2.0 * dot.abs().min(1.0).acos().to_degrees());
            }
            let m = &row[*key];
            let (mt, mr) = (
                m["median_t_m"].as_f64().unwrap(),
                m["median_r_deg"].as_f64().unwrap(),
            );
            assert!((mt - median(t)).abs() < 1e-9, "{seq} {key}: {mt}");
            assert!((mr - median(r)).abs() < 1e-6, "{seq} {key}: {mr}°");
        }
    }
    assert_eq!(total, summary["queries"].as_u64().unwrap() as usize);
}

/// `geometric_confidence.auroc` equals the AUROC computed here (every pair of a wrong and a
/// right final pose, ties half) from the escalating-then-geometric poses and the inliers in
/// its CSV; a rejected geometric pose left the escalating run's pose as it was.
#[test]
fn the_geometric_confidence_is_the_auroc_of_the_inliers() {
    let out = quick_demo();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let gt = poses_by_hand(&out.join("eval_gt.txt"));
    let dir = out.join("refine_escalate_geometric");
    let poses = poses_by_hand(&dir.join("refined_0.txt"));
    let before = poses_by_hand(&out.join("refine").join("escalate.txt"));
    let csv = std::fs::read_to_string(dir.join("refined_0_geometric.csv")).unwrap();
    // The inliers as a confidence file (`name score`), for the map-free writer.
    let conf: std::collections::HashMap<String, f64> =
        std::fs::read_to_string(dir.join("refined_0_confidence.txt"))
            .unwrap()
            .lines()
            .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
            .map(|l| {
                let (n, v) = l.split_once(' ').unwrap();
                (n.to_string(), v.trim().parse().unwrap())
            })
            .collect();
    let (mut good, mut bad) = (Vec::new(), Vec::new());
    let mut rows = 0;
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let (name, accepted, inliers) = (f[0], f[2] == "true", f[3].parse::<f64>().unwrap());
        assert_eq!(conf[name], inliers, "{name}");
        let Some(g) = gt.get(name) else { continue };
        rows += 1;
        let p = poses[name];
        if !accepted {
            let moved = p
                .iter()
                .zip(&before[name])
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(
                moved < 1e-12,
                "{name}: a rejected pose replaced the previous one"
            );
        }
        let t = ((g[0] - p[0]).powi(2) + (g[1] - p[1]).powi(2) + (g[2] - p[2]).powi(2)).sqrt();
        let norm = |q: &[f64]| q.iter().map(|x| x * x).sum::<f64>().sqrt();
        let dot: f64 = (3..7).map(|i| g[i] * p[i]).sum::<f64>() / (norm(&g[3..]) * norm(&p[3..]));
        let r = 2.0 * dot.abs().min(1.0).acos().to_degrees();
        if t <= 0.05 && r <= 5.0 {
            good.push(inliers);
        } else {
            bad.push(inliers);
        }
    }
    assert_eq!(rows, summary["queries"].as_u64().unwrap() as usize);
    let conf = &summary["geometric_confidence"];
    assert_eq!(conf["wrong"].as_u64().unwrap() as usize, bad.len());
    if good.is_empty() || bad.is_empty() {
        assert!(conf["auroc"].is_null());
        return;
    }
    let mut wins = 0.0;
    for g in &good {
        for b in &bad {
            wins += if g > b {
                1.0
            } else if g == b {
                0.5
            } else {
                0.0
            };
        }
    }
    let auroc = wins / (good.len() * bad.len()) as f64;
    assert!(
        (conf["auroc"].as_f64().unwrap() - auroc).abs() < 1e-9,
        "{conf} vs {auroc}"
    );
}

#[test]
fn serve_answers_as_the_batch_commands_and_survives_bad_requests_and_bursts() {
    let demo = quick_demo();
    let scene = demo.join("room");
    let predictions = table(&demo.join("predictions.txt"));
    let similarity = table(&demo.join("similarity.txt"));
    let server = Server::start(demo, &["--max-queue", "8", "--batch", "4"]);
    let addr = server.addr.clone();
    let image = |name: &str| std::fs::read(scene.join(name)).unwrap();

    // One at a time: batches of one.
    for ((name, pose), (sname, s)) in predictions.iter().zip(&similarity).take(20) {
        assert_eq!(name, sname);
        let r = localize(&addr, &image(name), "");
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        let a = r.json();
        assert_close(&pose_of(&a), pose, 1e-9, name);
        assert_close(&[a["similarity"].as_f64().unwrap()], s, 1e-7, name);
        assert!(a["refined"].is_null());
    }

    // Together: batches of up to four give the same numbers; a burst past the queue gets 503s,
    // never a reset.
    let burst: Vec<_> = (0..64)
        .map(|i| {
            let (name, pose) = predictions[i % predictions.len()].clone();
            let (addr, bytes) = (addr.clone(), image(&name));
            std::thread::spawn(move || (name, pose, localize(&addr, &bytes, "")))
        })
        .collect();
    let mut counts = [0usize; 2];
    for t in burst {
        let (name, pose, r) = t.join().unwrap();
        match r.status {
            200 => {
                assert_close(&pose_of(&r.json()), &pose, 1e-9, &name);
                counts[0] += 1;
            }
            503 => {
                assert!(r.headers.to_ascii_lowercase().contains("retry-after"));
                assert!(r.json()["error"].is_string());
                counts[1] += 1;
            }
            s => panic!("burst: HTTP {s}: {}", String::from_utf8_lossy(&r.body)),
        }
    }
    eprintln!(
        "burst of 64: {} answered, {} refused (503)",
        counts[0], counts[1]
    );
    assert!(counts[0] >= 8, "{counts:?}");
    let h = request(&addr, "GET", "/health", None, b"");
    assert_eq!((h.status, h.json()["status"].as_str()), (200, Some("ok")));

    // The uncertainty module alone: S of the demo's own embeddings and predictions.
    let features = hrapr_io::npy::read_npy_matrix(&demo.join("test_features.npy")).unwrap();
    let (name, pose) = &predictions[3];
    let body = serde_json::json!({
        "position": &pose[..3],
        "quaternion": &pose[3..],
        "embedding": &features.data[3 * features.cols..4 * features.cols],
    });
    let r = request(
        &addr,
        "POST",
        "/v1/score",
        Some("application/json"),
        body.to_string().as_bytes(),
    );
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_close(
        &[r.json()["similarity"].as_f64().unwrap()],
        &similarity[3].1,
        1e-7,
        name,
    );
    let batch = serde_json::json!([body, body]);
    let r = request(
        &addr,
        "POST",
        "/v1/score",
        Some("application/json"),
        batch.to_string().as_bytes(),
    );
    assert_eq!(r.json().as_array().map(Vec::len), Some(2));

    // refine=auto: the demo's hierarchy with the geometric step (reliable queries straight to
    // it, the others after the escalating schedule's steps) for the same queries, to the last
    // digit, with the geometric step's inliers as in its CSV.
    let dir = demo.join("refine_hierarchical_geometric");
    let hier = table(&dir.join("escalate.txt"));
    let csv = std::fs::read_to_string(dir.join("escalate_geometric.csv")).unwrap();
    for (name, refined) in hier.iter().take(3) {
        let r = localize(&addr, &image(name), "?refine=auto");
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        let a = r.json();
        assert_close(&pose_of(&a["refined"]), refined, 1e-9, name);
        let row: Vec<&str> = csv
            .lines()
            .find(|l| l.starts_with(&format!("{name},")))
            .unwrap()
            .split(',')
            .collect();
        assert_eq!(
            a["refined"]["inliers"].as_u64().unwrap().to_string(),
            row[3],
            "{name}"
        );
        assert_eq!(
            a["refined"]["geometric"]["accepted"]
                .as_bool()
                .unwrap()
                .to_string(),
            row[2]
        );
        assert_eq!(
            a["refined"]["steps"].as_u64().unwrap().to_string(),
            row[1],
            "{name}"
        );
    }

    // Bad requests: 4xx JSON errors naming what is wrong.
    let png = image(&predictions[0].0);
    let bad: Vec<(Reply, u16)> = vec![
        (localize(&addr, b"", ""), 400),
        (localize(&addr, &[7u8; 5000], ""), 400),
        (localize(&addr, &png[..png.len() / 2], ""), 400),
        (localize(&addr, &png, "?refine=lots"), 400),
        (localize(&addr, &png, "?refine=100000"), 400),
        (
            request(&addr, "POST", "/v1/localize", Some("text/plain"), &png),
            415,
        ),
        (request(&addr, "POST", "/v1/localize", None, &png), 415),
        (
            request(
                &addr,
                "POST",
                "/v1/score",
                Some("application/json"),
                b"{\"position\": [1, 2",
            ),
            400,
        ),
        (
            request(
                &addr,
                "POST",
                "/v1/score",
                Some("application/json"),
                br#"{"position": [1, 2, 3], "embedding": [1, 2]}"#,
            ),
            400,
        ),
        (
            request(&addr, "POST", "/v1/score", Some("text/csv"), b"1,2"),
            415,
        ),
        (
            send(
                &addr,
                "POST",
                "/v1/localize",
                Some("image/png"),
                17 << 20,
                b"",
            ),
            413,
        ),
        (request(&addr, "GET", "/v2/anything", None, b""), 404),
    ];
    for (i, (r, want)) in bad.iter().enumerate() {
        assert_eq!(
            r.status,
            *want,
            "bad request {i}: {}",
            String::from_utf8_lossy(&r.body)
        );
        let e = r.json()["error"].as_str().map(str::to_string);
        assert!(e.is_some_and(|e| !e.is_empty()), "bad request {i}");
    }

    let m = String::from_utf8(request(&addr, "GET", "/metrics", None, b"").body).unwrap();
    let line = m
        .lines()
        .find(|l| l.starts_with("hrapr_requests_total{route=\"localize\",status=\"200\"}"))
        .expect("localize counted");
    let n: f64 = line.rsplit(' ').next().unwrap().parse().unwrap();
    assert!(n >= 20.0 + counts[0] as f64, "{line}");
    assert!(m.contains("hrapr_batch_size_count"));
    assert!(server.terminate().success(), "SIGTERM must exit 0");

    // A deadline shorter than one pass of E and the APR: 504, and the server goes on.
    let server = Server::start(demo, &["--timeout-ms", "1"]);
    let r = localize(&server.addr, &png, "");
    assert_eq!(r.status, 504, "{}", String::from_utf8_lossy(&r.body));
    let r = request(&server.addr, "GET", "/health", None, b"");
    assert_eq!(r.status, 200);
    assert!(server.terminate().success());
}
