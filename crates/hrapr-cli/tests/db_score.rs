//! End-to-end: `hrapr db build`, `db info` and `score`, on the authors' poses.

mod common;
use common::*;
use hrapr_io::npy::{write_npy_matrix, Matrix};
use std::path::Path;

/// Deterministic pseudo-random embeddings (positive, so a cosine is never exactly 0).
fn embeddings(rows: usize, cols: usize, seed: u64) -> Matrix {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let data = (0..rows * cols)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f32 / (1u64 << 31) as f32) + 0.01
        })
        .collect();
    Matrix { rows, cols, data }
}

fn lines(p: &Path) -> usize {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .count()
}

fn zero_pattern(p: &Path) -> std::collections::BTreeMap<String, bool> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .filter_map(|l| {
            let mut it = l.split_whitespace();
            Some((
                it.next()?.to_string(),
                it.next()?.parse::<f64>().unwrap() == 0.0,
            ))
        })
        .collect()
}

#[test]
fn zero_pattern_equals_the_authors_files_for_every_scene() {
    let Some(d) = dfnet() else { return };
    let dir = tempfile::tempdir().unwrap();
    for (ds, scene, sim, dth) in [
        ("7Scenes", "chess", "chess_simi_20.txt", "0.2"),
        ("7Scenes", "fire", "fire_simi_20.txt", "0.2"),
        ("7Scenes", "heads", "heads_simi_20.txt", "0.2"),
        ("7Scenes", "office", "office_simi_20.txt", "0.2"),
        ("7Scenes", "pumpkin", "pumpkin_simi_20.txt", "0.2"),
        ("7Scenes", "redkitchen", "kitchen_simi_20.txt", "0.2"),
        ("7Scenes", "stairs", "stairs_simi_20.txt", "0.2"),
        (
            "Cambridge",
            "KingsCollege",
            "KingsCollege_simi_150.txt",
            "1.5",
        ),
        (
            "Cambridge",
            "OldHospital",
            "OldHospital_simi_150.txt",
            "1.5",
        ),
        ("Cambridge", "ShopFacade", "ShopFacade_simi_150.txt", "1.5"),
        (
            "Cambridge",
            "StMarysChurch",
            "StMarysChurch_simi_150.txt",
            "1.5",
        ),
    ] {
        let train = d.join(format!("{ds}/{scene}_train_gt.txt"));
        let pred = d.join(format!("{ds}/{scene}_predict.txt"));
        let (tf, qf) = (
            dir.path().join(format!("{scene}_train.npy")),
            dir.path().join(format!("{scene}_query.npy")),
        );
        write_npy_matrix(&tf, &embeddings(lines(&train), 16, 1)).unwrap();
        write_npy_matrix(&qf, &embeddings(lines(&pred), 16, 2)).unwrap();
        let db = dir.path().join(format!("{scene}.hrdb"));
        let out = dir.path().join(format!("{scene}_simi.txt"));
        run_ok(&[
            "db",
            "build",
            "--poses",
            train.to_str().unwrap(),
            "--features",
            tf.to_str().unwrap(),
            "--out",
            db.to_str().unwrap(),
        ]);
        run_ok(&[
            "score",
            "--db",
            db.to_str().unwrap(),
            "--predictions",
            pred.to_str().unwrap(),
            "--features",
            qf.to_str().unwrap(),
            "--dth",
            dth,
            "--out",
            out.to_str().unwrap(),
        ]);
        let ours = zero_pattern(&out);
        let theirs = zero_pattern(&d.join(format!("simi_ranking/{sim}")));
        assert_eq!(ours.len(), theirs.len(), "{scene}");
        let differ: Vec<_> = ours
            .iter()
            .filter(|(k, v)| theirs[*k] != **v)
            .map(|(k, _)| k.clone())
            .collect();
        assert!(
            differ.is_empty(),
            "{scene}: {} queries differ in zero/non-zero, e.g. {:?}",
            differ.len(),
            &differ[..differ.len().min(3)]
        );
        assert!(
            ours.values().any(|z| *z) || scene != "fire",
            "fire has queries with nothing retrieved"
        );
    }
}

#[test]
fn build_info_score_details_and_skip() {
    let Some(d) = dfnet() else { return };
    let dir = tempfile::tempdir().unwrap();
    let train = d.join("7Scenes/heads_train_gt.txt");
    let pred = d.join("7Scenes/heads_predict.txt");
    // --features-dir layout: DIR/<name with .png → .npy>, arrays of shape [D] and [1, D].
    let fdir = dir.path().join("feats");
    let text = std::fs::read_to_string(&train).unwrap();
    let names: Vec<&str> = text
        .lines()
        .map(|l| l.split_whitespace().next().unwrap())
        .collect();
    let all = embeddings(names.len(), 8, 3);
    for (i, n) in names.iter().enumerate() {
        let p = fdir.join(n).with_extension("npy");
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        write_npy_matrix(
            &p,
            &Matrix {
                rows: 1,
                cols: 8,
                data: all.row(i).to_vec(),
            },
        )
        .unwrap();
    }
    let db = dir.path().join("heads.hrdb");
    run_ok(&[
        "db",
        "build",
        "--poses",
        train.to_str().unwrap(),
        "--features-dir",
        fdir.to_str().unwrap(),
        "--out",
        db.to_str().unwrap(),
        "--dtype",
        "f16",
        "--extractor",
        "posenet-effb0",
    ]);
    let info = run_ok(&["db", "info", db.to_str().unwrap()]);
    assert!(
        info.contains("entries:     1000")
            && info.contains("dimension:   8")
            && info.contains("dtype:       f16"),
        "{info}"
    );
    assert!(
        info.contains("extractor:   posenet-effb0") && info.contains("scene:       heads"),
        "{info}"
    );
    // Queries: the training embeddings of the nearest-named frames are irrelevant; use the
    // first 1000 rows of another stream.
    let qf = dir.path().join("q.npy");
    write_npy_matrix(&qf, &embeddings(lines(&pred), 8, 4)).unwrap();
    let (out, details) = (dir.path().join("s.txt"), dir.path().join("s.csv"));
    let args = [
        "score",
        "--db",
        db.to_str().unwrap(),
        "--predictions",
        pred.to_str().unwrap(),
        "--features",
        qf.to_str().unwrap(),
        "--dth",
        "0.2",
        "--out",
        out.to_str().unwrap(),
        "--details",
        details.to_str().unwrap(),
    ];
    run_ok(&args);
    let csv = std::fs::read_to_string(&details).unwrap();
    let mut rows = csv.lines();
    assert_eq!(rows.next(), Some("name,score,neighbours,best_match"));
    for r in rows {
        let c: Vec<&str> = r.split(',').collect();
        let (s, n): (f64, usize) = (c[1].parse().unwrap(), c[2].parse().unwrap());
        assert_eq!(n == 0, s == 0.0, "{r}");
        assert_eq!(n == 0, c[3].is_empty(), "{r}");
        assert!(s <= 1.0 + 1e-6);
    }
    // Skip-if-done, then --overwrite redoes it.
    let before = std::fs::metadata(&out).unwrap().modified().unwrap();
    let o = hrapr().args(args).output().unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("skipping"));
    assert_eq!(std::fs::metadata(&out).unwrap().modified().unwrap(), before);
    let mut again = args.to_vec();
    again.push("--overwrite");
    run_ok(&again);
}

#[test]
fn bad_database_inputs_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).display().to_string();
    std::fs::write(
        dir.path().join("train.txt"),
        "a.png 0 0 0 1 0 0 0\nb.png 1 0 0 1 0 0 0\n",
    )
    .unwrap();
    let w = |name: &str, m: Matrix| write_npy_matrix(&dir.path().join(name), &m).unwrap();
    w(
        "three.npy",
        Matrix {
            rows: 3,
            cols: 2,
            data: vec![1.0; 6],
        },
    );
    w(
        "nan.npy",
        Matrix {
            rows: 2,
            cols: 2,
            data: vec![1.0, 0.0, f32::NAN, 1.0],
        },
    );
    w(
        "zero.npy",
        Matrix {
            rows: 2,
            cols: 2,
            data: vec![1.0, 0.0, 0.0, 0.0],
        },
    );
    w(
        "ok.npy",
        Matrix {
            rows: 2,
            cols: 2,
            data: vec![1.0, 0.0, 0.0, 1.0],
        },
    );
    let build = |feats: &str| {
        run_err(&[
            "db",
            "build",
            "--poses",
            &p("train.txt"),
            "--features",
            &p(feats),
            "--out",
            &p("db.hrdb"),
        ])
    };
    assert!(
        build("three.npy").contains("three.npy: 3 rows, but"),
        "{}",
        build("three.npy")
    );
    assert!(build("nan.npy").contains("row 1 (`b.png`) has a non-finite value at column 0"));
    assert!(build("zero.npy").contains("row 1 (`b.png`) has zero norm"));
    std::fs::write(
        dir.path().join("dup.txt"),
        "a.png 0 0 0 1 0 0 0\na.png 1 0 0 1 0 0 0\n",
    )
    .unwrap();
    let e = run_err(&[
        "db",
        "build",
        "--poses",
        &p("dup.txt"),
        "--features",
        &p("ok.npy"),
        "--out",
        &p("db.hrdb"),
    ]);
    assert!(
        e.contains("dup.txt:2: duplicate image name `a.png` (first on line 1)"),
        "{e}"
    );
    std::fs::write(dir.path().join("int.npy"), b"\x93NUMPY\x01\x00v\x00{'descr': '<i4', 'fortran_order': False, 'shape': (2, 2), }                                                            \n\x01\x00\x00\x00\x01\x00\x00\x00\x01\x00\x00\x00\x01\x00\x00\x00").unwrap();
    let e = build("int.npy");
    assert!(
        e.contains("int.npy: expected dtype float32 ('<f4'), found '<i4'"),
        "{e}"
    );
    // A truncated database is refused.
    run_ok(&[
        "db",
        "build",
        "--poses",
        &p("train.txt"),
        "--features",
        &p("ok.npy"),
        "--out",
        &p("db.hrdb"),
    ]);
    let bytes = std::fs::read(dir.path().join("db.hrdb")).unwrap();
    std::fs::write(dir.path().join("cut.hrdb"), &bytes[..bytes.len() - 8]).unwrap();
    let e = run_err(&["db", "info", &p("cut.hrdb")]);
    assert!(
        e.contains("cut.hrdb: not a readable safetensors file (truncated?)"),
        "{e}"
    );
    // Query dimension must match.
    std::fs::write(dir.path().join("pred.txt"), "q.png 0 0 0 1 0 0 0\n").unwrap();
    w(
        "q3.npy",
        Matrix {
            rows: 1,
            cols: 3,
            data: vec![1.0; 3],
        },
    );
    let e = run_err(&[
        "score",
        "--db",
        &p("db.hrdb"),
        "--predictions",
        &p("pred.txt"),
        "--features",
        &p("q3.npy"),
        "--dth",
        "0.2",
        "--out",
        &p("s.txt"),
    ]);
    assert!(e.contains("query embeddings have dimension 3"), "{e}");
}

/// Scoring scene after scene into the same output names gives each scene's own scores: a
/// finished output is reused only when its inputs and settings are the ones it was made from.
#[test]
fn a_loop_over_scenes_into_the_same_names_recomputes_each_scene() {
    let Some(d) = dfnet() else { return };
    let dir = tempfile::tempdir().unwrap();
    let (db, out) = (dir.path().join("db.hrapr"), dir.path().join("s.txt"));
    let arg = |p: &Path| p.to_str().unwrap().to_string();
    let mut scores = Vec::new();
    for (k, scene) in ["chess", "fire"].iter().enumerate() {
        let train = d.join(format!("7Scenes/{scene}_train_gt.txt"));
        let pred = d.join(format!("7Scenes/{scene}_predict.txt"));
        let (dbf, qf) = (
            dir.path().join(format!("{scene}_db.npy")),
            dir.path().join(format!("{scene}_q.npy")),
        );
        write_npy_matrix(&dbf, &embeddings(lines(&train), 8, 10 + k as u64)).unwrap();
        write_npy_matrix(&qf, &embeddings(lines(&pred), 8, 20 + k as u64)).unwrap();
        let build = [
            "db".to_string(),
            "build".into(),
            "--poses".into(),
            arg(&train),
            "--features".into(),
            arg(&dbf),
            "--out".into(),
            arg(&db),
        ];
        let o = hrapr().args(&build).output().unwrap();
        assert!(o.status.success());
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        if k == 1 {
            assert!(
                err.contains("changed since it was written; recomputing"),
                "{err}"
            );
        }
        let info = run_ok(&["db", "info", db.to_str().unwrap()]);
        assert!(info.contains(&format!("scene:       {scene}")), "{info}");
        let score = [
            "score".to_string(),
            "--db".into(),
            arg(&db),
            "--predictions".into(),
            arg(&pred),
            "--features".into(),
            arg(&qf),
            "--dth".into(),
            "0.2".into(),
            "--out".into(),
            arg(&out),
        ];
        let o = hrapr().args(&score).output().unwrap();
        assert!(o.status.success());
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        if k == 1 {
            assert!(
                err.contains("changed since it was written; recomputing"),
                "{err}"
            );
        }
        // The scores are this scene's: one per prediction, under its query names.
        let text = std::fs::read_to_string(&out).unwrap();
        let names = |t: &str| -> std::collections::BTreeSet<String> {
            t.lines()
                .filter_map(|l| l.split_whitespace().next().map(str::to_string))
                .collect()
        };
        assert_eq!(
            names(&text),
            names(&std::fs::read_to_string(&pred).unwrap()),
            "{scene}"
        );
        scores.push(text);
        // An unchanged rerun reuses; a changed setting recomputes.
        let o = hrapr().args(&score).output().unwrap();
        assert!(String::from_utf8_lossy(&o.stderr).contains("skipping"));
        let mut other = score.to_vec();
        other[8] = "0.3".into();
        let o = hrapr().args(&other).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(
            err.contains("its settings differ from these; recomputing"),
            "{err}"
        );
        run_ok(&score.iter().map(String::as_str).collect::<Vec<_>>());
    }
    assert_ne!(scores[0], scores[1]);
}

#[test]
fn fallback_starts_are_the_aprs_pose_or_the_most_similar_training_pose() {
    use hrapr_geometry::{rotation_error_deg, translation_error_m};
    use hrapr_io::pose_file::read_pose_file;
    use hrapr_io::similarity::read_similarity_file;
    let Some(d) = dfnet() else { return };
    let dir = tempfile::tempdir().unwrap();
    let train = d.join("7Scenes/heads_train_gt.txt");
    let pred = d.join("7Scenes/heads_predict.txt");
    let train_poses = read_pose_file(&train).unwrap();
    let apr = read_pose_file(&pred).unwrap();
    let emb = embeddings(train_poses.len(), 8, 5);
    let tf = dir.path().join("train.npy");
    write_npy_matrix(&tf, &emb).unwrap();
    let db = dir.path().join("heads.hrdb");
    run_ok(&[
        "db",
        "build",
        "--poses",
        train.to_str().unwrap(),
        "--features",
        tf.to_str().unwrap(),
        "--out",
        db.to_str().unwrap(),
    ]);
    // Query i's embedding is training row k(i): its most similar entry anywhere is k(i).
    let k = |i: usize| (i * 7 + 3) % train_poses.len();
    let q = Matrix {
        rows: apr.len(),
        cols: 8,
        data: (0..apr.len())
            .flat_map(|i| emb.row(k(i)).to_vec())
            .collect(),
    };
    let qf = dir.path().join("q.npy");
    write_npy_matrix(&qf, &q).unwrap();
    let (simi, starts) = (dir.path().join("s.txt"), dir.path().join("starts.txt"));
    let score = |gamma: &str| {
        hrapr()
            .args(["score", "--db", db.to_str().unwrap(), "--predictions"])
            .arg(&pred)
            .args(["--features", qf.to_str().unwrap(), "--dth", "0.2", "--out"])
            .arg(&simi)
            .arg("--fallback")
            .arg(&starts)
            .args(["--fallback-gamma", gamma, "--overwrite"])
            .output()
            .unwrap()
    };
    assert!(score("0.999").status.success());
    let s = read_similarity_file(&simi).unwrap();
    let st = read_pose_file(&starts).unwrap();
    let same = |a, b| translation_error_m(a, b) < 1e-6 && rotation_error_deg(a, b) < 1e-4;
    let mut moved = 0;
    for (i, e) in apr.iter().enumerate() {
        let start = st.get(&e.name).unwrap();
        if s.get(&e.name).unwrap() >= 0.999 {
            assert!(same(start, &e.pose), "{}", e.name);
        } else {
            moved += 1;
            assert!(
                same(start, &train_poses.iter().nth(k(i)).unwrap().pose),
                "{}",
                e.name
            );
        }
    }
    assert!(moved > apr.len() / 2, "{moved} of {} moved", apr.len());
    // A γ that is not a number is refused before anything is written.
    std::fs::remove_file(&starts).unwrap();
    let o = score("nan");
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--fallback-gamma"));
    assert!(!starts.exists());
}
