//! The box a capture saw, from a hand-written COLMAP text model: its points3D bound the scene
//! (robustly: a stray far point and points the training images did not both see are left
//! out), the cameras only without points, and the units follow the scale options.

use hrapr_io::dataset::extent::ExtentSource;
use hrapr_io::dataset::{Dataset, DatasetOptions, Scale, Units};
use std::fmt::Write as _;
use std::path::Path;

/// Eight cameras along x at z = 0, all looking down +z (identity rotation: world-to-camera
/// t = −C), `img0.png` … `img7.png`; the holdout of every 4th ([`options`]) makes img0 and
/// img4 the test images.
fn options(scale: Option<Scale>) -> DatasetOptions {
    DatasetOptions {
        holdout_every: 4,
        scale,
        ..Default::default()
    }
}

fn write_model(root: &Path, points: &str) {
    let sparse = root.join("sparse/0");
    std::fs::create_dir_all(&sparse).unwrap();
    std::fs::create_dir_all(root.join("images")).unwrap();
    std::fs::write(
        sparse.join("cameras.txt"),
        "# id model w h params\n1 PINHOLE 64 48 50 50 32 24\n",
    )
    .unwrap();
    let mut images = String::from("# IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME\n");
    for i in 0..8 {
        writeln!(
            images,
            "{} 1 0 0 0 {} 0 0 1 img{i}.png\n",
            i + 1,
            -(i as f64)
        )
        .unwrap();
        image::RgbImage::new(64, 48)
            .save(root.join(format!("images/img{i}.png")))
            .unwrap();
    }
    std::fs::write(sparse.join("images.txt"), images).unwrap();
    std::fs::write(sparse.join("points3D.txt"), points).unwrap();
}

/// 200 points on the plane z = 5 (x in 0…9.95, y in −1…1) seen by two training images
/// (ids 2 and 3), one stray point 1000 units away seen by the same two, and points the
/// training images did not both see: one by img1 alone with test images (id 1, 5, 2 = img0,
/// img4, img1) at z = −50, one by the test images only at x = −80.
fn points() -> String {
    let mut s = String::from("# POINT3D_ID X Y Z R G B ERROR TRACK[]\n");
    for k in 0..200 {
        let (x, y) = (0.05 * k as f64, -1.0 + 2.0 * (k % 11) as f64 / 10.0);
        writeln!(s, "{} {x} {y} 5 0 0 0 0.5 2 0 3 0", k + 1).unwrap();
    }
    writeln!(s, "201 0 0 1000 0 0 0 0.5 2 1 3 1").unwrap();
    writeln!(s, "202 0 0 -50 0 0 0 0.5 1 1 5 1 2 1").unwrap();
    writeln!(s, "203 -80 0 5 0 0 0 0.5 1 2 5 2").unwrap();
    s
}

#[test]
fn points3d_bound_the_scene_robustly() {
    let dir = tempfile::tempdir().unwrap();
    write_model(dir.path(), &points());
    let ds = Dataset::open_with(dir.path(), &options(None)).unwrap();
    assert_eq!((ds.train.len(), ds.test.len()), (6, 2));
    // The 200 plane points and the stray one: both seen by two training images.
    assert_eq!(ds.points.len(), 201);
    assert_eq!(ds.units, Units::Scene);
    let e = ds.extent().unwrap();
    assert_eq!(
        (e.source, e.points, e.unbounded),
        (ExtentSource::Points, 201, true)
    );
    // x: the points' 1–99 % (0.05 … 9.85 by nearest rank over 201 values, the stray point's
    // x = 0 among them) joined with the cameras' 1 … 7 (the training cameras: img1-3,
    // img5-7), widened by 5 % of 9.8.
    let pad = 0.05 * (9.85 - 0.05);
    assert!((e.min[0] - (0.05 - pad)).abs() < 1e-9, "{:?}", e.min);
    assert!((e.max[0] - (9.85 + pad)).abs() < 1e-9, "{:?}", e.max);
    // z: the cameras at 0 and the plane at 5; the stray point (z = 1000) and img1's own point
    // (z = −50) are out.
    let pad = 0.05 * 5.0;
    assert!(
        (e.min[2] + pad).abs() < 1e-9 && (e.max[2] - (5.0 + pad)).abs() < 1e-9,
        "{e:?}"
    );
    // Depths along +z: 5 for every plane point (the stray point's 1000 is under 1 % of them).
    assert!(
        (e.near - 2.5).abs() < 1e-9 && (e.far - 6.0).abs() < 1e-9,
        "{e:?}"
    );
    // Every camera looks the same way; the box is long in x (10.3 / 2.1 in y).
    assert!((e.forward_alignment - 1.0).abs() < 1e-12);
    assert!(e.elongation > 4.0, "{}", e.elongation);
}

#[test]
fn without_points_the_cameras_bound_the_scene() {
    let dir = tempfile::tempdir().unwrap();
    // Too few points to trust: the cameras' box, widened by their span (6 units in x).
    write_model(dir.path(), "1 0 0 5 0 0 0 0.5 2 0 3 0\n");
    let ds = Dataset::open_with(dir.path(), &options(None)).unwrap();
    let e = ds.extent().unwrap();
    assert_eq!((e.source, e.unbounded), (ExtentSource::Cameras, false));
    assert_eq!((e.min[0], e.max[0]), (1.0 - 6.0, 7.0 + 6.0));
    assert_eq!((e.min[2], e.max[2], e.far), (-6.0, 6.0, 12.0));
}

#[test]
fn a_scale_turns_units_into_metres() {
    let dir = tempfile::tempdir().unwrap();
    write_model(dir.path(), &points());
    let read = |scale| Dataset::open_with(dir.path(), &options(Some(scale)));
    let ds = read(Scale::MetresPerUnit(0.5)).unwrap();
    assert_eq!((ds.units, ds.metres_per_unit), (Units::Metres, Some(0.5)));
    assert_eq!(ds.train[2].pose.centre.x, 1.5); // img3 at x = 3 units
    assert!(ds.points.iter().all(|p| p[2] == 2.5 || p[2] == 500.0));
    // img1 and img5 are 4 units apart: 10 m between them is 2.5 m per unit.
    let ds = read(Scale::From {
        a: "img1.png".into(),
        b: "img5.png".into(),
        metres: 10.0,
    })
    .unwrap();
    assert_eq!(ds.metres_per_unit, Some(2.5));
    let e = read(Scale::From {
        a: "img1.png".into(),
        b: "nope.png".into(),
        metres: 10.0,
    })
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("the scale's image `nope.png` is not in the dataset"),
        "{e}"
    );
    let e = read(Scale::MetresPerUnit(-1.0)).unwrap_err().to_string();
    assert!(e.contains("positive number of metres per unit"), "{e}");
}
