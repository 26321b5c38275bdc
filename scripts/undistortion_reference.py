#!/usr/bin/env python3
"""OpenCV's undistortion maps for hrapr's undistortion test.

Writes `crates/hrapr-io/tests/fixtures/opencv_undistortion.json`: for a few cameras (a phone's
portrait OPENCV camera from the instant-ngp fox capture, a strong barrel lens with k3, a
tangential-only lens) and a target pinhole camera, the source position that
`cv2.initUndistortRectifyMap` gives for a grid of target pixels. hrapr's test
(`crates/hrapr-io/tests/undistortion.rs`) computes the same positions with
`hrapr_io::dataset::undistortion_map` and requires them within 0.05 px.

Conventions: hrapr (like COLMAP) puts pixel centres at half-integers, OpenCV at integers, so
the principal points passed to OpenCV are hrapr's minus 0.5 and OpenCV's map plus 0.5 is
hrapr's.

    python3 -m pip install opencv-python-headless numpy
    python3 scripts/undistortion_reference.py
"""

import json
import pathlib

import cv2
import numpy as np

OUT = pathlib.Path(__file__).resolve().parent.parent / "crates/hrapr-io/tests/fixtures/opencv_undistortion.json"

CASES = [
    {
        "name": "phone portrait (instant-ngp fox)",
        "width": 1080,
        "height": 1920,
        "camera": [1375.52, 1374.49, 554.558, 965.268],
        "distortion": {"k1": 0.0578421, "k2": -0.0805099, "k3": 0.0, "p1": -0.000980296, "p2": 0.00015575},
        "target": [1300.0, 1300.0, 540.0, 960.0],
    },
    {
        "name": "wide barrel lens with k3",
        "width": 640,
        "height": 480,
        "camera": [420.0, 418.0, 322.5, 238.0],
        "distortion": {"k1": -0.28, "k2": 0.09, "k3": -0.012, "p1": 0.0004, "p2": -0.0007},
        "target": [380.0, 380.0, 320.0, 240.0],
    },
    {
        "name": "tangential only, target of another size",
        "width": 400,
        "height": 300,
        "camera": [350.0, 352.0, 200.0, 150.0],
        "distortion": {"k1": 0.0, "k2": 0.0, "k3": 0.0, "p1": 0.003, "p2": -0.002},
        "target": [300.0, 300.0, 160.0, 120.0],
        "target_size": [320, 240],
    },
]


def reference(case):
    fx, fy, cx, cy = case["camera"]
    d = case["distortion"]
    k = np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1]], dtype=np.float64)
    dist = np.array([d["k1"], d["k2"], d["p1"], d["p2"], d["k3"]], dtype=np.float64)
    tfx, tfy, tcx, tcy = case["target"]
    new_k = np.array([[tfx, 0, tcx - 0.5], [0, tfy, tcy - 0.5], [0, 0, 1]], dtype=np.float64)
    tw, th = case.get("target_size", [case["width"], case["height"]])
    map_x, map_y = cv2.initUndistortRectifyMap(k, dist, None, new_k, (tw, th), cv2.CV_32FC1)
    step = max(1, min(tw, th) // 12)
    samples = []
    for v in list(range(0, th, step)) + [th - 1]:
        for u in list(range(0, tw, step)) + [tw - 1]:
            samples.append([u, v, float(map_x[v, u]) + 0.5, float(map_y[v, u]) + 0.5])
    return {**case, "target_size": [tw, th], "samples": samples}


def main():
    out = {
        "generator": "scripts/undistortion_reference.py",
        "opencv": cv2.__version__,
        "cases": [reference(c) for c in CASES],
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(out, indent=1) + "\n")
    print(f"{OUT}: {sum(len(c['samples']) for c in out['cases'])} samples, OpenCV {cv2.__version__}")


if __name__ == "__main__":
    main()
