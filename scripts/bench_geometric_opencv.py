#!/usr/bin/env python3
"""OpenCV (Python) on the geometric benchmark's own inputs: SIFT on the query image and
PnP in USAC + Levenberg–Marquardt on the step's correspondences, with the settings hrapr's
geometric step uses (2000 features, contrast 0.01; 2 px, confidence 0.9999, 10 000 iterations,
inner local optimisation, MSAC score, seed 0). `cargo bench -p hrapr-localize --bench
geometric` runs it after its own timings, in the same run.

    python3 scripts/bench_geometric_opencv.py target/geometric-bench/correspondences_320x240.txt \
        target/geometric-bench/query_320x240.png
"""

import sys
import time

import cv2
import numpy as np


def p50_ms(f, runs):
    f()
    t = []
    for _ in range(runs):
        t0 = time.perf_counter()
        f()
        t.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(t))


def main():
    corr, query = sys.argv[1], sys.argv[2]
    rows = open(corr).read().split("\n")
    w, h, fx, fy, cx, cy = map(float, rows[0].split())
    data = np.array([list(map(float, r.split())) for r in rows[1:] if r.strip()])
    # hrapr's pixels put pixel centres at half-integers, OpenCV's at integers: the same
    # shift on both sides leaves the pose unchanged.
    pixels = np.ascontiguousarray(data[:, :2])
    world = np.ascontiguousarray(data[:, 2:])
    k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    params = cv2.UsacParams()
    params.threshold = 2.0
    params.confidence = 0.9999
    params.maxIterations = 10000
    params.randomGeneratorState = 0
    params.isParallel = False
    params.loMethod = cv2.LOCAL_OPTIM_INNER_LO
    params.sampler = cv2.SAMPLING_UNIFORM
    params.score = cv2.SCORE_METHOD_MSAC

    def solve():
        # The USAC overload also returns the camera matrix.
        ok, _, r, t, inl = cv2.solvePnPRansac(world, pixels, k, None, params=params)
        if ok and inl is not None and len(inl) >= 4:
            idx = inl[:, 0]
            cv2.solvePnPRefineLM(world[idx], pixels[idx], k, None, r, t)
        return ok, inl

    ok, inl = solve()
    grey = cv2.cvtColor(cv2.imread(query), cv2.COLOR_BGR2GRAY)
    sift = cv2.SIFT_create(2000, 3, 0.01, 10, 1.6)
    kps = sift.detectAndCompute(grey, None)[0]
    label = f"{int(w)}x{int(h)}"
    print(f"OpenCV {cv2.__version__} (Python) {label}: SIFT {len(kps)} keypoints p50 "
          f"{p50_ms(lambda: sift.detectAndCompute(grey, None), 20):.2f} ms; "
          f"solvePnPRansac (USAC) + RefineLM on the {len(world)} correspondences "
          f"({0 if inl is None else len(inl)} inliers) p50 {p50_ms(solve, 50):.3f} ms")


if __name__ == "__main__":
    main()
