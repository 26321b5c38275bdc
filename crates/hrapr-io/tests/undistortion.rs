//! hrapr's undistortion maps against OpenCV's `initUndistortRectifyMap`, from the fixture that
//! `scripts/undistortion_reference.py` writes.

use hrapr_geometry::{Camera, Distortion, Intrinsics};
use hrapr_io::dataset::undistortion_map;

#[test]
fn maps_match_opencv_within_five_hundredths_of_a_pixel() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/opencv_undistortion.json"
    );
    let fixture: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let cases = fixture["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 3);
    for case in cases {
        let n = |v: &serde_json::Value| v.as_f64().unwrap();
        let four = |key: &str| -> [f64; 4] {
            let a = case[key].as_array().unwrap();
            [n(&a[0]), n(&a[1]), n(&a[2]), n(&a[3])]
        };
        let [fx, fy, cx, cy] = four("camera");
        let d = &case["distortion"];
        let camera = Camera {
            intrinsics: Intrinsics {
                width: case["width"].as_u64().unwrap() as u32,
                height: case["height"].as_u64().unwrap() as u32,
                fx,
                fy,
                cx,
                cy,
            },
            distortion: Distortion {
                k1: n(&d["k1"]),
                k2: n(&d["k2"]),
                k3: n(&d["k3"]),
                p1: n(&d["p1"]),
                p2: n(&d["p2"]),
            },
        };
        let [tfx, tfy, tcx, tcy] = four("target");
        let size = case["target_size"].as_array().unwrap();
        let target = Intrinsics {
            width: size[0].as_u64().unwrap() as u32,
            height: size[1].as_u64().unwrap() as u32,
            fx: tfx,
            fy: tfy,
            cx: tcx,
            cy: tcy,
        };
        let map = undistortion_map(&camera, &target);
        let mut worst: f64 = 0.0;
        for s in case["samples"].as_array().unwrap() {
            let (u, v) = (s[0].as_u64().unwrap(), s[1].as_u64().unwrap());
            let ours = map[(v * target.width as u64 + u) as usize];
            let e = (ours[0] as f64 - n(&s[2])).hypot(ours[1] as f64 - n(&s[3]));
            worst = worst.max(e);
        }
        assert!(worst < 0.05, "{}: {worst} px from OpenCV", case["name"]);
    }
}
