//! Every dataset layout read as distributed: real 7-Scenes frames in two layouts (the shared
//! `data/real/7scenes-stairs`), and hand-written COLMAP (text and binary), transforms.json,
//! kapture and Cambridge folders.

use hrapr_geometry::{Camera, Distortion, Intrinsics, Pose};
use hrapr_io::colmap::{write_model_txt, ColmapImage, ColmapModel};
use hrapr_io::dataset::{Dataset, DatasetOptions, Layout};
use nalgebra::{Point3, UnitQuaternion};
use std::path::{Path, PathBuf};

mod common;

fn stairs() -> Option<PathBuf> {
    common::shared("data/real/7scenes-stairs", "7scenes/TrainSplit.txt")
}

#[test]
fn real_stairs_read_alike_in_7scenes_and_kapture_layouts() {
    let Some(dir) = stairs() else { return };
    let seven = Dataset::open(&dir.join("7scenes")).unwrap();
    let kapture = Dataset::open(&dir.join("kapture")).unwrap();
    assert_eq!(
        (seven.layout, kapture.layout),
        (Layout::SevenScenes, Layout::Kapture)
    );
    assert_eq!((seven.train.len(), seven.test.len()), (6, 6));
    assert_eq!(kapture.train.len() + kapture.test.len(), 12);
    // The colour camera as kapture publishes it: SIMPLE_PINHOLE 640×480, f 525, c (320, 240).
    let rgb = Camera::pinhole(Intrinsics {
        width: 640,
        height: 480,
        fx: 525.0,
        fy: 525.0,
        cx: 320.0,
        cy: 240.0,
    });
    for f in kapture.train.iter().chain(&kapture.test) {
        assert_eq!(f.camera, rgb);
        assert!(f.image.is_file(), "{}", f.image.display());
        let name = f.name.replace(".color.jpg", ".color.png");
        let s = seven
            .train
            .iter()
            .chain(&seven.test)
            .find(|s| s.name == name)
            .unwrap_or_else(|| panic!("{name} in the 7Scenes layout"));
        assert_eq!(s.camera, rgb);
        assert!(s.depth.is_none(), "raw depth is not registered to colour");
        let dc = (s.pose.centre - f.pose.centre).norm();
        let dr = s.pose.rotation.angle_to(&f.pose.rotation);
        assert!(dc < 1e-9 && dr < 1e-9, "{name}: {dc} m, {dr} rad apart");
        // And the colour camera is not the depth camera of .pose.txt: ~2.6 cm away.
        let stem = name.trim_end_matches(".color.png");
        let depth =
            hrapr_io::seven_scenes::read_frame_pose(&dir.join(format!("7scenes/{stem}.pose.txt")))
                .unwrap();
        let offset = (depth.centre - s.pose.centre).norm();
        assert!((0.02..0.03).contains(&offset), "{name}: {offset} m");
    }
    assert_eq!(seven.intrinsics, rgb.intrinsics);
}

fn pose(i: usize) -> Pose {
    Pose::new(
        Point3::new(0.2 * i as f64, -0.1, 1.5),
        UnitQuaternion::from_euler_angles(0.05 * i as f64, 0.3, -0.2),
    )
}

fn write_images(dir: &Path, names: &[String], w: u32, h: u32) {
    for n in names {
        let p = dir.join(n);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        image::RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8, y as u8, 9]))
            .save(&p)
            .unwrap();
    }
}

fn phone(w: u32, h: u32) -> Camera {
    Camera {
        intrinsics: Intrinsics {
            width: w,
            height: h,
            fx: 0.9 * h as f64,
            fy: 0.9 * h as f64,
            cx: w as f64 / 2.0 + 0.7,
            cy: h as f64 / 2.0 - 0.4,
        },
        distortion: Distortion {
            k1: 0.06,
            k2: -0.08,
            p1: -0.001,
            p2: 0.0002,
            k3: 0.0,
        },
    }
}

fn colmap_model(n: usize) -> ColmapModel {
    let mut cameras = std::collections::BTreeMap::new();
    cameras.insert(1, phone(24, 40));
    ColmapModel {
        cameras,
        images: (0..n)
            // Out of name order in the file: the holdout goes by name.
            .map(|i| ColmapImage {
                name: format!("IMG_{:04}.jpg", (i * 7) % n),
                camera_id: 1,
                pose: pose((i * 7) % n),
                id: i as u32 + 1,
            })
            .collect(),
        points: Vec::new(),
    }
}

/// A COLMAP text folder of `n` images (`sparse/0`, `images/`) and its model.
fn colmap_folder(n: usize) -> (tempfile::TempDir, ColmapModel) {
    let dir = tempfile::tempdir().unwrap();
    let m = colmap_model(n);
    write_model_txt(&dir.path().join("sparse/0"), &m).unwrap();
    let names: Vec<String> = m
        .images
        .iter()
        .map(|i| format!("images/{}", i.name))
        .collect();
    write_images(dir.path(), &names, 24, 40);
    (dir, m)
}

#[test]
fn colmap_text_layout_holds_out_every_eighth_image_by_name() {
    let (dir, _) = colmap_folder(17);
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.layout, Layout::Colmap);
    let test: Vec<&str> = ds.test.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(test, ["IMG_0000.jpg", "IMG_0008.jpg", "IMG_0016.jpg"]);
    assert_eq!(ds.train.len(), 14);
    assert_eq!(ds.test[1].camera, phone(24, 40));
    assert!((ds.test[1].pose.centre - pose(8).centre).norm() < 1e-12);
    // The working camera is the phone's without distortion, at the same size.
    assert_eq!((ds.intrinsics.width, ds.intrinsics.height), (24, 40));
    assert_eq!(ds.intrinsics, phone(24, 40).undistorted());
    assert_eq!(ds.frames_to_remap(), 17);
    // Another holdout, and --intrinsics over the model's camera.
    let opts = DatasetOptions {
        holdout_every: 5,
        intrinsics: Some([30.0, 31.0, 12.0, 20.0]),
        ..Default::default()
    };
    let ds = Dataset::open_with(dir.path(), &opts).unwrap();
    assert_eq!(ds.test.len(), 4);
    let k = ds.train[0].camera.intrinsics;
    assert_eq!((k.fx, k.fy, k.cx, k.cy), (30.0, 31.0, 12.0, 20.0));
    assert_eq!(ds.train[0].camera.distortion, phone(24, 40).distortion);
    // A split list wins over the holdout.
    std::fs::write(dir.path().join("test.txt"), "IMG_0003.jpg\nIMG_0004.jpg\n").unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!((ds.train.len(), ds.test.len()), (15, 2));
    std::fs::write(dir.path().join("test.txt"), "IMG_9999.jpg\n").unwrap();
    let e = Dataset::open(dir.path()).unwrap_err().to_string();
    assert!(
        e.ends_with("test.txt: image `IMG_9999.jpg` is not in the dataset"),
        "{e}"
    );
}

fn f64s(out: &mut Vec<u8>, v: &[f64]) {
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

#[test]
fn colmap_binary_layout_reads_like_the_text_one() {
    let text_dir = tempfile::tempdir().unwrap();
    let bin_dir = tempfile::tempdir().unwrap();
    let m = colmap_model(9);
    write_model_txt(&text_dir.path().join("sparse/0"), &m).unwrap();
    // The same model as COLMAP's binary writer lays it out: OPENCV is model id 4.
    let cam = phone(24, 40);
    let k = cam.intrinsics;
    let d = cam.distortion;
    let mut c = 1u64.to_le_bytes().to_vec();
    c.extend_from_slice(&1i32.to_le_bytes());
    c.extend_from_slice(&4i32.to_le_bytes());
    c.extend_from_slice(&24u64.to_le_bytes());
    c.extend_from_slice(&40u64.to_le_bytes());
    f64s(&mut c, &[k.fx, k.fy, k.cx, k.cy, d.k1, d.k2, d.p1, d.p2]);
    let mut im = (m.images.len() as u64).to_le_bytes().to_vec();
    for (i, img) in m.images.iter().enumerate() {
        im.extend_from_slice(&(i as i32 + 1).to_le_bytes());
        let (r, t) = img.pose.to_world_to_camera();
        let q = r.quaternion();
        f64s(&mut im, &[q.w, q.i, q.j, q.k, t.x, t.y, t.z]);
        im.extend_from_slice(&1i32.to_le_bytes());
        im.extend_from_slice(img.name.as_bytes());
        im.push(0);
        im.extend_from_slice(&1u64.to_le_bytes());
        f64s(&mut im, &[3.5, 4.5]);
        im.extend_from_slice(&42i64.to_le_bytes());
    }
    let sparse = bin_dir.path().join("sparse");
    std::fs::create_dir_all(&sparse).unwrap();
    std::fs::write(sparse.join("cameras.bin"), c).unwrap();
    std::fs::write(sparse.join("images.bin"), im).unwrap();
    let names: Vec<String> = m
        .images
        .iter()
        .map(|i| format!("images/{}", i.name))
        .collect();
    write_images(text_dir.path(), &names, 24, 40);
    write_images(bin_dir.path(), &names, 24, 40);
    let a = Dataset::open(text_dir.path()).unwrap();
    let b = Dataset::open(bin_dir.path()).unwrap();
    for (x, y) in a
        .train
        .iter()
        .chain(&a.test)
        .zip(b.train.iter().chain(&b.test))
    {
        assert_eq!((&x.name, x.camera), (&y.name, y.camera));
        assert!((x.pose.centre - y.pose.centre).norm() < 1e-12);
    }
    // A missing image is named; --skip-missing leaves it out with a warning.
    std::fs::remove_file(bin_dir.path().join("images/IMG_0003.jpg")).unwrap();
    let e = Dataset::open(bin_dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("IMG_0003.jpg: image of frame `IMG_0003.jpg` is missing"),
        "{e}"
    );
    let opts = DatasetOptions {
        skip_missing: true,
        ..Default::default()
    };
    let ds = Dataset::open_with(bin_dir.path(), &opts).unwrap();
    assert_eq!(ds.train.len() + ds.test.len(), 8);
    assert!(
        ds.warnings[0].contains("left out 1 frames"),
        "{:?}",
        ds.warnings
    );
}

fn transforms_json(frames: &[(String, Pose)]) -> String {
    let c = phone(24, 40);
    let k = c.intrinsics;
    let flip = nalgebra::Matrix4::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0));
    let frames: Vec<serde_json::Value> = frames
        .iter()
        .map(|(n, p)| {
            let m = p.to_camera_to_world_matrix() * flip;
            let rows: Vec<Vec<f64>> = (0..4)
                .map(|r| (0..4).map(|c| m[(r, c)]).collect())
                .collect();
            serde_json::json!({"file_path": n, "transform_matrix": rows})
        })
        .collect();
    serde_json::json!({
        "fl_x": k.fx, "fl_y": k.fy, "cx": k.cx, "cy": k.cy, "w": 24, "h": 40,
        "k1": c.distortion.k1, "k2": c.distortion.k2, "p1": c.distortion.p1, "p2": c.distortion.p2,
        "frames": frames,
    })
    .to_string()
}

#[test]
fn transforms_layouts_split_by_file_or_holdout() {
    let dir = tempfile::tempdir().unwrap();
    let names: Vec<String> = (0..10).map(|i| format!("images/{i:04}.jpg")).collect();
    write_images(dir.path(), &names, 24, 40);
    let framed = |r: std::ops::Range<usize>| -> Vec<(String, Pose)> {
        r.map(|i| (format!("./{}", names[i]), pose(i))).collect()
    };
    // instant-ngp's split files.
    std::fs::write(
        dir.path().join("transforms_train.json"),
        transforms_json(&framed(0..7)),
    )
    .unwrap();
    std::fs::write(
        dir.path().join("transforms_test.json"),
        transforms_json(&framed(7..10)),
    )
    .unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.layout, Layout::Transforms);
    assert_eq!((ds.train.len(), ds.test.len()), (7, 3));
    assert_eq!(ds.test[0].name, "images/0007.jpg");
    assert_eq!(ds.test[0].camera, phone(24, 40));
    let p = &ds.test[0].pose;
    assert!((p.centre - pose(7).centre).norm() < 1e-12);
    assert!(p.rotation.angle_to(&pose(7).rotation) < 1e-9);
    // One transforms.json: the holdout.
    for f in ["transforms_train.json", "transforms_test.json"] {
        std::fs::remove_file(dir.path().join(f)).unwrap();
    }
    std::fs::write(
        dir.path().join("transforms.json"),
        transforms_json(&framed(0..10)),
    )
    .unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    let test: Vec<&str> = ds.test.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(test, ["images/0000.jpg", "images/0008.jpg"]);
}

#[test]
fn kapture_mapping_and_query_are_the_split() {
    let dir = tempfile::tempdir().unwrap();
    for (part, range) in [("mapping", 0..5), ("query", 5..7)] {
        let s = dir.path().join(part).join("sensors");
        std::fs::create_dir_all(&s).unwrap();
        std::fs::write(
            s.join("sensors.txt"),
            "# kapture format: 1.1\ncam, phone, camera, OPENCV, 24, 40, 36, 36, 12.7, 19.6, 0.06, -0.08, -0.001, 0.0002\n",
        )
        .unwrap();
        let mut records = String::from("# kapture format: 1.1\n");
        let mut traj = String::from("# kapture format: 1.1\n");
        let mut names = Vec::new();
        for i in range {
            records.push_str(&format!("{i}, cam, img{i}.jpg\n"));
            let (r, t) = pose(i).to_world_to_camera();
            let q = r.quaternion();
            traj.push_str(&format!(
                "{i}, cam, {}, {}, {}, {}, {}, {}, {}\n",
                q.w, q.i, q.j, q.k, t.x, t.y, t.z
            ));
            names.push(format!("img{i}.jpg"));
        }
        std::fs::write(s.join("records_camera.txt"), records).unwrap();
        std::fs::write(s.join("trajectories.txt"), traj).unwrap();
        write_images(&s.join("records_data"), &names, 24, 40);
    }
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.layout, Layout::Kapture);
    assert_eq!((ds.train.len(), ds.test.len()), (5, 2));
    assert_eq!(ds.test[1].name, "query/img6.jpg");
    assert!((ds.test[1].pose.centre - pose(6).centre).norm() < 1e-9);
    assert_eq!(ds.test[1].camera.distortion.k2, -0.08);
}

#[test]
fn cambridge_focal_lengths_come_from_the_reconstruction_else_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let names: Vec<String> = (1..=3).map(|i| format!("seq1/frame{i:05}.png")).collect();
    write_images(dir.path(), &names, 48, 27);
    let mut split = String::from("Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z], Camera Orientation [W P Q R]\n\n");
    for n in &names {
        split.push_str(&format!("{n} 1 2 3 1 0 0 0\n"));
    }
    std::fs::write(dir.path().join("dataset_train.txt"), &split).unwrap();
    std::fs::write(dir.path().join("dataset_test.txt"), &split[..split.len()]).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert!(
        ds.warnings[0].contains("there is no reconstruction.nvm"),
        "{:?}",
        ds.warnings
    );
    std::fs::write(
        dir.path().join("reconstruction.nvm"),
        "NVM_V3\n\n3\nseq1/frame00001.jpg 40 1 0 0 0 1 2 3 0 0\nseq1/frame00002.jpg 42 1 0 0 0 1 2 3 0 0\nseq1/frame00003.jpg 44 1 0 0 0 1 2 3 0 0\n",
    )
    .unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert!(ds.warnings.is_empty(), "{:?}", ds.warnings);
    let f: Vec<f64> = ds.train.iter().map(|f| f.camera.intrinsics.fx).collect();
    assert_eq!(f, [40.0, 42.0, 44.0]);
    // The working camera is the median one; the other two are remapped into it.
    assert_eq!(ds.intrinsics.fx, 42.0);
    assert_eq!(ds.frames_to_remap(), 4);
}

#[test]
fn undistorted_frames_are_remapped_once_into_the_working_camera() {
    let (dir, _) = colmap_folder(6);
    let ds = Dataset::open(dir.path()).unwrap();
    ds.check_image_sizes().unwrap();
    let cache = tempfile::tempdir().unwrap();
    let pb = indicatif::ProgressBar::hidden();
    let u = ds.undistorted(cache.path(), &pb).unwrap();
    assert_eq!(u.frames_to_remap(), 0);
    let img = hrapr_io::dataset::load_rgb(&u.test[0]).unwrap();
    assert_eq!(img.dimensions(), (24, 40));
    // The pixel at the principal point (12.7, 19.6) shows what the distorted image shows there.
    let src = hrapr_io::dataset::load_rgb(&ds.test[0]).unwrap();
    let c = img.get_pixel(12, 19).0;
    let s = src.get_pixel(12, 19).0;
    assert!(
        (c[0] as i32 - s[0] as i32).abs() <= 1 && (c[1] as i32 - s[1] as i32).abs() <= 1,
        "{c:?} vs {s:?}"
    );
    // A second run reuses the folder; the names and poses are the dataset's.
    let first = std::fs::metadata(&u.test[0].image)
        .unwrap()
        .modified()
        .unwrap();
    let again = ds.undistorted(cache.path(), &pb).unwrap();
    assert_eq!(again.test[0].image, u.test[0].image);
    assert_eq!(
        std::fs::metadata(&again.test[0].image)
            .unwrap()
            .modified()
            .unwrap(),
        first
    );
    assert_eq!(u.test[0].name, ds.test[0].name);
    assert_eq!(u.test[0].pose, ds.test[0].pose);
    // An image stored the other way up than its camera is refused by name.
    write_images(
        dir.path(),
        &[format!("images/{}", ds.train[1].name)],
        40,
        24,
    );
    let e = ds.check_image_sizes().unwrap_err().to_string();
    assert!(
        e.contains("image is 40×24 but its camera is 24×40 (turned by 90°"),
        "{e}"
    );
}
