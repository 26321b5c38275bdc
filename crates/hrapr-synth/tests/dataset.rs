//! Generated datasets: geometric consistency of depth, loader round trips in both layouts,
//! determinism, what each test sequence does, and clear errors for broken dataset folders.

use hrapr_geometry::{look_at, Intrinsics, Pose};
use hrapr_io::dataset::{load_depth, load_rgb, Dataset, Layout};
use hrapr_io::pose_file::read_pose_file;
use hrapr_synth::generate::{generate, OutputLayout, SynthConfig};
use hrapr_synth::render::{render, RenderOptions};
use hrapr_synth::scene::{Scene, SceneKind};
use nalgebra::Point3;
use std::path::Path;

/// Lifts pixels of `a` with their depth to 3-D, projects them into `b`, and compares with
/// `b`'s depth there. Returns (tested pixels, share within `tol` metres, median |error|).
fn reprojection(scene: &Scene, k: &Intrinsics, a: &Pose, b: &Pose, tol: f32) -> (usize, f64, f32) {
    let ra = render(scene, a, k, RenderOptions::default());
    let rb = render(scene, b, k, RenderOptions::default());
    let mut errs = Vec::new();
    for y in (2..k.height - 2).step_by(3) {
        for x in (2..k.width - 2).step_by(3) {
            let d = ra.depth[(y * k.width + x) as usize] as f64;
            if d <= 0.0 {
                continue;
            }
            let p_cam = Point3::from(k.ray(x as f64 + 0.5, y as f64 + 0.5) * d);
            let pb = b.world_to_camera(&a.camera_to_world(&p_cam));
            let Some((u, v)) = k.project(&pb) else {
                continue;
            };
            if u < 1.0 || v < 1.0 || u >= k.width as f64 - 1.0 || v >= k.height as f64 - 1.0 {
                continue;
            }
            let db = rb.depth[(v.floor() as u32 * k.width + u.floor() as u32) as usize];
            if db > 0.0 {
                errs.push((db - pb.z as f32).abs());
            }
        }
    }
    let n = errs.len();
    let within = errs.iter().filter(|e| **e <= tol).count() as f64 / n as f64;
    errs.sort_by(f32::total_cmp);
    (n, within, errs[n / 2])
}

#[test]
fn depth_is_geometrically_consistent_between_frames() {
    let k = Intrinsics::seven_scenes_like(160, 120);
    let room = Scene::build(SceneKind::Room, 11);
    let a = look_at(Point3::new(1.2, 1.4, 1.0), Point3::new(3.0, 1.0, 3.0), 0.05);
    let b = look_at(
        Point3::new(1.35, 1.45, 1.1),
        Point3::new(2.9, 1.1, 3.1),
        -0.03,
    );
    let (n, within, median) = reprojection(&room, &k, &a, &b, 0.02);
    // Pixels that are occluded in b or sit on a depth edge disagree; the rest agree to a pixel.
    assert!(n > 1000, "{n}");
    assert!(within > 0.9, "only {within} within 2 cm");
    assert!(median < 0.005, "median {median}");
    let street = Scene::build(SceneKind::Street, 4);
    let a = look_at(
        Point3::new(0.0, 1.7, 12.0),
        Point3::new(8.0, 3.0, 16.0),
        0.0,
    );
    let b = look_at(
        Point3::new(0.5, 1.7, 13.0),
        Point3::new(8.0, 3.2, 17.0),
        0.02,
    );
    let (n, within, median) =
        reprojection(&street, &Intrinsics::cambridge_like(160, 120), &a, &b, 0.05);
    assert!(
        n > 1000 && within > 0.9 && median < 0.02,
        "{n} {within} {median}"
    );
}

fn small(scene: SceneKind, layout: OutputLayout, seed: u64) -> SynthConfig {
    let mut c = SynthConfig::new(scene, 12, 6, seed);
    (c.width, c.height) = (64, 48);
    c.layout = layout;
    c
}

#[test]
fn loaders_round_trip_both_layouts() {
    for (scene, layout, expected) in [
        (
            SceneKind::Room,
            OutputLayout::SevenScenes,
            Layout::SevenScenes,
        ),
        (
            SceneKind::Street,
            OutputLayout::Cambridge,
            Layout::Cambridge,
        ),
        (SceneKind::Room, OutputLayout::Cambridge, Layout::Cambridge),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let cfg = small(scene, layout, 5);
        let labels = generate(&cfg, dir.path(), &|| {}).unwrap();
        assert_eq!(labels.len(), 6);
        let ds = Dataset::open(dir.path()).unwrap();
        assert_eq!(ds.layout, expected);
        assert_eq!(ds.intrinsics, cfg.intrinsics());
        assert_eq!((ds.train.len(), ds.test.len()), (12, 6));
        let gt = read_pose_file(&dir.path().join("train_gt.txt")).unwrap();
        for (f, e) in ds.train.iter().zip(gt.iter()) {
            assert_eq!(f.name, e.name);
            assert!((f.pose.centre - e.pose.centre).norm() < 1e-9);
            assert!(f.pose.rotation.angle_to(&e.pose.rotation) < 1e-7);
        }
        let test_gt = read_pose_file(&dir.path().join("test_gt.txt")).unwrap();
        assert_eq!(
            ds.test.iter().map(|f| f.name.clone()).collect::<Vec<_>>(),
            test_gt.iter().map(|e| e.name.clone()).collect::<Vec<_>>()
        );
        // Images decode at the configured size; depth matches the renderer to the millimetre.
        let f = &ds.test[2];
        let img = load_rgb(f).unwrap();
        assert_eq!(img.dimensions(), (64, 48));
        let depth = load_depth(f).unwrap().expect("synthetic frames have depth");
        let fresh = render(
            &Scene::build(scene, 5),
            &f.pose,
            &cfg.intrinsics(),
            RenderOptions::default(),
        );
        for (a, b) in depth.metres.iter().zip(&fresh.depth) {
            assert!((a - b).abs() <= 0.0006, "{a} vs {b}");
        }
        if layout == OutputLayout::SevenScenes {
            assert!(dir.path().join("seq-01/frame-000000.pose.txt").exists());
            assert_eq!(
                std::fs::read_to_string(dir.path().join("TestSplit.txt")).unwrap(),
                "sequence5\nsequence6\nsequence7\n"
            );
        } else {
            assert!(dir.path().join("seq1/frame00001.png").exists());
        }
    }
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(dir).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn same_seed_gives_byte_identical_datasets() {
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    let cfg = small(SceneKind::Room, OutputLayout::SevenScenes, 9);
    generate(&cfg, a.path(), &|| {}).unwrap();
    generate(&cfg, b.path(), &|| {}).unwrap();
    let (fa, fb) = (files(a.path()), files(b.path()));
    assert_eq!(fa.len(), 18 * 3 + 5);
    assert!(fa == fb, "datasets differ");
    generate(
        &small(SceneKind::Room, OutputLayout::SevenScenes, 10),
        c.path(),
        &|| {},
    )
    .unwrap();
    assert!(files(c.path()) != fa);
}

#[test]
fn broken_dataset_folders_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    generate(
        &small(SceneKind::Room, OutputLayout::SevenScenes, 1),
        dir.path(),
        &|| {},
    )
    .unwrap();
    let root = dir.path();
    // A pose file that is not 4×4.
    let pose = root.join("seq-02/frame-000001.pose.txt");
    let good = std::fs::read_to_string(&pose).unwrap();
    std::fs::write(&pose, good.lines().take(3).collect::<Vec<_>>().join("\n")).unwrap();
    let e = Dataset::open(root).unwrap_err().to_string();
    assert!(
        e.contains(
            "seq-02/frame-000001.pose.txt: expected a 4×4 matrix (4 rows), found 3 non-empty rows"
        ),
        "{e}"
    );
    std::fs::write(&pose, good).unwrap();
    // An image that does not decode.
    std::fs::write(root.join("seq-05/frame-000000.color.png"), b"not a png").unwrap();
    let ds = Dataset::open(root).unwrap();
    let e = load_rgb(&ds.test[0]).unwrap_err().to_string();
    assert!(
        e.contains("seq-05/frame-000000.color.png: cannot decode image"),
        "{e}"
    );
    // A missing split file.
    std::fs::remove_file(root.join("TestSplit.txt")).unwrap();
    let e = Dataset::open(root).unwrap_err().to_string();
    assert!(
        e.contains("TestSplit.txt") && e.contains("No such file"),
        "{e}"
    );
    std::fs::remove_file(root.join("TrainSplit.txt")).unwrap();
    let e = Dataset::open(root).unwrap_err().to_string();
    assert!(e.contains("not a dataset folder"), "{e}");
    // Cambridge: a malformed line in dataset_test.txt.
    let dir = tempfile::tempdir().unwrap();
    generate(
        &small(SceneKind::Street, OutputLayout::Cambridge, 1),
        dir.path(),
        &|| {},
    )
    .unwrap();
    let p = dir.path().join("dataset_test.txt");
    let mut t = std::fs::read_to_string(&p).unwrap();
    t.push_str("seq9/frame00001.png 1 2 3\n");
    std::fs::write(&p, t).unwrap();
    let e = Dataset::open(dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("dataset_test.txt:10: expected 8 fields `ImageFile X Y Z W P Q R`, found 4"),
        "{e}"
    );
}

#[test]
fn test_coverage_decides_what_each_test_sequence_does() {
    use hrapr_synth::trajectory::Coverage;
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = SynthConfig::new(SceneKind::Street, 80, 30, 2);
    (cfg.width, cfg.height) = (16, 12);
    cfg.test_coverage = [Coverage::Far, Coverage::Near, Coverage::Near];
    let labels = generate(&cfg, dir.path(), &|| {}).unwrap();
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("scene.json")).unwrap())
            .unwrap();
    let roles: Vec<(u64, String)> = meta["sequences"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                s["number"].as_u64().unwrap(),
                s["coverage"].as_str().unwrap().to_string(),
            )
        })
        .filter(|(n, _)| *n >= 5)
        .collect();
    assert_eq!(
        roles,
        [(5, "far".into()), (6, "near".into()), (7, "near".into())]
    );
    // The near walks stay by the training views, the far one does not.
    let near_share = |seq: &str| {
        let of: Vec<_> = labels.iter().filter(|l| l.name.starts_with(seq)).collect();
        of.iter().filter(|l| l.near).count() as f64 / of.len() as f64
    };
    assert!(near_share("seq5/") < 0.1, "{}", near_share("seq5/"));
    assert!(near_share("seq6/") > 0.5 && near_share("seq7/") > 0.5);

    cfg.test_coverage[0] = Coverage::Train;
    let err = generate(&cfg, &dir.path().join("bad"), &|| {}).unwrap_err();
    assert!(err.to_string().contains("`train`"), "{err}");
}
