//! Real 7-Scenes depth registered into the colour camera (`seven_scenes::register_depth`), on
//! the shared stairs frames: each depth reading lands where the world point it measures projects
//! in the colour camera at the dataset's colour pose, and the registered maps of different
//! frames agree where they see the same surface — better than the raw maps read as if they were
//! the colour camera's.

use hrapr_geometry::{Intrinsics, Pose};
use hrapr_io::dataset::{read_depth_png, Dataset, DatasetFrame, DepthMap};
use hrapr_io::seven_scenes::{depth_camera, read_frame_pose, register_depth};
use nalgebra::Point3;
use std::path::{Path, PathBuf};

mod common;

fn stairs() -> Option<PathBuf> {
    common::shared("data/real/7scenes-stairs/7scenes", "TrainSplit.txt")
}

fn beside(f: &DatasetFrame, suffix: &str) -> PathBuf {
    let name = f.image.file_name().unwrap().to_string_lossy();
    let stem = name.split(".color.").next().unwrap();
    f.image.with_file_name(format!("{stem}{suffix}"))
}

fn world_of(d: &DepthMap, k: &Intrinsics, pose: &Pose, x: usize, y: usize) -> Option<Point3<f64>> {
    let z = d.metres[y * d.width as usize + x] as f64;
    (z > 0.0).then(|| {
        pose.rotation * Point3::from(k.ray(x as f64 + 0.5, y as f64 + 0.5) * z) + pose.centre.coords
    })
}

fn camera_point(pose: &Pose, p: &Point3<f64>) -> Point3<f64> {
    Point3::from(pose.rotation.inverse() * (p - pose.centre))
}

/// Median |Δz| where frame `a`'s map, lifted with `ka` at `pa`, lands on valid depth of `b`'s.
fn disagreement(
    a: (&DepthMap, &Intrinsics, &Pose),
    b: (&DepthMap, &Intrinsics, &Pose),
) -> Option<(f64, usize)> {
    let mut d = Vec::new();
    for y in (0..a.0.height as usize).step_by(4) {
        for x in (0..a.0.width as usize).step_by(4) {
            let Some(w) = world_of(a.0, a.1, a.2, x, y) else {
                continue;
            };
            let c = camera_point(b.2, &w);
            let Some((u, v)) = b.1.project(&c) else {
                continue;
            };
            if u < 0.0 || v < 0.0 || u >= b.0.width as f64 || v >= b.0.height as f64 {
                continue;
            }
            let z = b.0.metres[v as usize * b.0.width as usize + u as usize] as f64;
            if z > 0.0 {
                d.push((z - c.z).abs());
            }
        }
    }
    (d.len() > 2000).then(|| {
        d.sort_by(f64::total_cmp);
        (d[d.len() / 2], d.len())
    })
}

#[test]
fn registered_depth_lands_where_the_colour_camera_sees_it_and_frames_agree() {
    let Some(dir) = stairs() else { return };
    let ds = Dataset::open(Path::new(&dir)).unwrap();
    let k = ds.intrinsics;
    let frames: Vec<&DatasetFrame> = ds.train.iter().chain(&ds.test).collect();
    let mut maps = Vec::new();
    for f in &frames {
        let raw = read_depth_png(&beside(f, ".depth.png")).unwrap();
        let reg = register_depth(&raw, &k);
        let valid =
            reg.metres.iter().filter(|z| **z > 0.0).count() as f64 / reg.metres.len() as f64;
        assert!(
            valid > 0.5,
            "{}: {valid:.2} of the colour pixels got depth",
            f.name
        );
        // Through the world instead of the rig: the depth camera's own pose (the .pose.txt)
        // and the dataset's colour pose.
        let depth_pose = read_frame_pose(&beside(f, ".pose.txt")).unwrap();
        let kd = depth_camera(raw.width, raw.height);
        let (mut landed, mut tried) = (0, 0);
        for y in (0..raw.height as usize).step_by(7) {
            for x in (0..raw.width as usize).step_by(7) {
                let Some(w) = world_of(&raw, &kd, &depth_pose, x, y) else {
                    continue;
                };
                let c = camera_point(&f.pose, &w);
                let Some((u, v)) = k.project(&c) else {
                    continue;
                };
                if u < 0.0 || v < 0.0 || u >= k.width as f64 || v >= k.height as f64 {
                    continue;
                }
                tried += 1;
                let z = reg.metres[v as usize * k.width as usize + u as usize] as f64;
                // The z-buffer keeps the nearest of what lands there.
                assert!(
                    z > 0.0 && z <= c.z + 1e-3,
                    "{} ({x}, {y}): {z} vs {}",
                    f.name,
                    c.z
                );
                landed += ((z - c.z).abs() < 1e-3) as usize;
            }
        }
        assert!(
            landed as f64 > 0.9 * tried as f64,
            "{}: {landed} of {tried}",
            f.name
        );
        maps.push((raw, reg));
    }
    // Every pair of frames that overlaps: the registered maps agree better than raw ones read
    // as the colour camera's.
    let (mut reg_d, mut raw_d) = (Vec::new(), Vec::new());
    for i in 0..frames.len() {
        for j in 0..frames.len() {
            if i == j {
                continue;
            }
            let (a, b) = (&maps[i], &maps[j]);
            let (pa, pb) = (&frames[i].pose, &frames[j].pose);
            if let (Some(r), Some(u)) = (
                disagreement((&a.1, &k, pa), (&b.1, &k, pb)),
                disagreement((&a.0, &k, pa), (&b.0, &k, pb)),
            ) {
                reg_d.push(r.0);
                raw_d.push(u.0);
            }
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (r, u) = (median(&mut reg_d), median(&mut raw_d));
    eprintln!(
        "{} overlapping pairs: median |Δz| registered {:.4} m, raw {:.4} m",
        reg_d.len(),
        r,
        u
    );
    assert!(reg_d.len() >= 10, "{} overlapping pairs", reg_d.len());
    assert!(r < 0.03 && r < u, "registered {r:.4} m, raw {u:.4} m");
}
