//! Two rendered views of the generated room: view A's keypoints lifted by its depth form a
//! one-image map, view B's keypoints matched to it, and PnP recovers B's known pose (so the
//! relative pose of the two views).

use hrapr_geometry::{look_at, Intrinsics, PoseError};
use hrapr_io::dataset::DepthMap;
use hrapr_io::map::{Map, PointSource};
use hrapr_localize::features::{detect, DIM};
use hrapr_localize::mapping::{header, lift_all, map_image};
use hrapr_localize::{GeometricRefiner, GeometricSettings, SiftSettings};
use hrapr_synth::render::{finish, render, Nuisance, RenderOptions};
use hrapr_synth::scene::{Scene, SceneKind};
use nalgebra::Point3;

#[test]
fn matching_two_views_of_the_room_recovers_their_relative_pose() {
    let scene = Scene::build(SceneKind::Room, 3);
    let k = Intrinsics::seven_scenes_like(320, 240);
    // Across the room at the shelves and the desk (a view of many keypoints).
    let a = look_at(
        Point3::new(2.0, 1.4, 1.7),
        Point3::new(0.59, 1.1, 3.11),
        0.0,
    );
    // B: 24 cm aside and turned by a few degrees.
    let b = look_at(
        Point3::new(2.18, 1.35, 1.55),
        Point3::new(0.8, 1.2, 3.3),
        0.03,
    );
    let view = |p| render(&scene, p, &k, RenderOptions::default());
    let (ra, rb) = (view(&a), view(&b));
    let (ia, ib) = (finish(&ra, &Nuisance::NONE), finish(&rb, &Nuisance::NONE));
    let depth = DepthMap {
        width: k.width,
        height: k.height,
        metres: ra.depth.clone(),
    };
    let fa = detect(&ia, &SiftSettings::default()).unwrap();
    let image = map_image("a", a, &fa, &lift_all(&fa, &depth, &k, &a, 0.02));
    assert!(
        image.points.len() > 200,
        "{} lifted keypoints",
        image.points.len()
    );
    let header = header(k, PointSource::Depth, serde_json::json!({}));
    let map = Map::new(header, vec![image], DIM).unwrap();
    let g = GeometricRefiner::new(map, GeometricSettings::default()).unwrap();
    // From a start ~0.3 m and a few degrees off B.
    let start = look_at(Point3::new(2.4, 1.5, 1.75), Point3::new(0.9, 1.0, 3.2), 0.0);
    let out = g.refine(&ib, &start).unwrap();
    assert!(out.accepted, "{out:?}");
    let e = PoseError::between(&out.pose, &b);
    // Depth in whole millimetres and keypoints to a tenth of a pixel.
    assert!(
        e.translation_m < 0.01 && e.rotation_deg < 0.2,
        "{e:?}, {} inliers",
        out.inliers
    );
    assert!(out.inlier_ratio > 0.5 && out.rms_px < 1.5, "{out:?}");
    // The relative pose of the two views follows.
    let rel = |p: &hrapr_geometry::Pose| {
        (
            a.rotation.inverse() * p.rotation,
            a.rotation.inverse() * (p.centre - a.centre),
        )
    };
    let ((qr, tr), (qg, tg)) = (rel(&out.pose), rel(&b));
    assert!((tr - tg).norm() < 0.01 && qr.angle_to(&qg).to_degrees() < 0.2);
}
