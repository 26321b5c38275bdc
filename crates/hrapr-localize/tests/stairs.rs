//! The map of the shared real 7-Scenes stairs frames: 3D points from the raw depth registered
//! into the colour camera; the test frames (other sequences) refined from their true pose
//! moved by (0.3 m, 5°).

use hrapr_geometry::PoseError;
use hrapr_io::dataset::{load_rgb, Dataset};
use hrapr_io::map::PointSource;
use hrapr_localize::{build_map, GeometricRefiner, GeometricSettings, MapSettings};
use nalgebra::{UnitQuaternion, Vector3};
use std::path::PathBuf;

#[path = "../../hrapr-io/tests/common/mod.rs"]
mod common;

fn stairs() -> Option<PathBuf> {
    common::shared("data/real/7scenes-stairs/7scenes", "TrainSplit.txt")
}

fn moved(pose: &hrapr_geometry::Pose, i: usize) -> hrapr_geometry::Pose {
    let dir = Vector3::new(1.0, (i as f64).sin(), (i as f64).cos()).normalize();
    let mut start = *pose;
    start.centre += dir * 0.3;
    let axis = dir.cross(&Vector3::y()).normalize();
    start.rotation = UnitQuaternion::from_scaled_axis(axis * 5f64.to_radians()) * start.rotation;
    start
}

#[test]
fn real_stairs_map_from_registered_depth_and_frames_refined() {
    let Some(dir) = stairs() else { return };
    let ds = Dataset::open(&dir).unwrap();
    let pb = indicatif::ProgressBar::hidden();
    let map = build_map(&ds, &MapSettings::default(), &pb).unwrap();
    assert_eq!(map.header().source, PointSource::Depth);
    assert_eq!(map.len(), ds.train.len());
    for i in 0..map.len() {
        let n = map.image(i).points.len();
        assert!(n > 150, "{}: {n} points", map.image(i).name);
    }
    // Each training frame against the map of the other five (its sequence's neighbours among
    // them): the registered depth puts the points where the colour camera saw them.
    for i in 0..ds.train.len() {
        let mut rest = ds.clone();
        let f = rest.train.remove(i);
        let g = GeometricRefiner::new(
            build_map(&rest, &MapSettings::default(), &pb).unwrap(),
            GeometricSettings::default(),
        )
        .unwrap();
        let out = g
            .refine(&load_rgb(&f).unwrap(), &moved(&f.pose, i))
            .unwrap();
        let e = PoseError::between(&out.pose, &f.pose);
        eprintln!(
            "{} (leave one out): {} inliers of {}, {:.4} m {:.3}°",
            f.name, out.inliers, out.correspondences, e.translation_m, e.rotation_deg
        );
        assert!(out.accepted, "{}: {out:?}", f.name);
        assert!(
            e.translation_m < 0.03 && e.rotation_deg < 1.0,
            "{}: {e:?}",
            f.name
        );
    }
    // The test sequences: an accepted pose is close, a rejected one keeps the start.
    let g = GeometricRefiner::new(map, GeometricSettings::default()).unwrap();
    for (i, f) in ds.test.iter().enumerate() {
        let start = moved(&f.pose, i);
        let out = g.refine(&load_rgb(f).unwrap(), &start).unwrap();
        let e = PoseError::between(&out.pose, &f.pose);
        eprintln!(
            "{} (test): accepted {}, {} inliers of {}, {:.4} m {:.3}°",
            f.name, out.accepted, out.inliers, out.correspondences, e.translation_m, e.rotation_deg
        );
        if out.accepted {
            assert!(e.translation_m < 0.05, "{}: {e:?}", f.name);
        } else {
            assert_eq!(out.pose, start);
        }
    }
}
