#!/usr/bin/env python3
"""The measurements of docs/own-photographs.md on a real phone capture: instant-ngp's fox.

Takes a checkout of NVlabs/instant-ngp (its `data/nerf/fox`: 50 portrait 1080×1920 photos with
an OPENCV camera) and writes, under OUT:

- `fox_ngp/`: the instant-ngp layout, `transforms_train.json`/`transforms_test.json` with
  every 8th image in name order (from the first) as the test split;
- `fox_colmap/`: the same cameras and poses as a COLMAP text model (`sparse/0`), no split file
  (the default holdout picks the same test images);
- `fox_nodist/`: the instant-ngp layout with the distortion set to zero (the ablation).

Only the frames whose image the repository ships are kept (its transforms.json lists 67 of
which 50 are there). Then, with `--run`, runs the issue's commands in each folder with the
release binary and prints `hrapr eval`'s table:

    cargo build --release -p hrapr-cli
    python3 scripts/own_photographs_fox.py ~/src/instant-ngp /tmp/fox --run
"""

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

import numpy as np

HRAPR = pathlib.Path(__file__).resolve().parent.parent / "target/release/hrapr"


def quaternion_wxyz(r):
    """The unit quaternion of a rotation matrix (Shepperd's method)."""
    t = np.trace(r)
    if t > 0:
        s = 2 * np.sqrt(1 + t)
        return [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    i = int(np.argmax(np.diag(r)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2 * np.sqrt(1 + r[i, i] - r[j, j] - r[k, k])
    q = [0.0] * 4
    q[0] = (r[k, j] - r[j, k]) / s
    q[1 + i] = s / 4
    q[1 + j] = (r[j, i] + r[i, j]) / s
    q[1 + k] = (r[k, i] + r[i, k]) / s
    return q


def write_layouts(ngp, out):
    fox = pathlib.Path(ngp) / "data/nerf/fox"
    meta = json.loads((fox / "transforms.json").read_text())
    frames = sorted(
        (f for f in meta["frames"] if (fox / f["file_path"]).is_file()), key=lambda f: f["file_path"]
    )
    top = {k: v for k, v in meta.items() if k != "frames"}
    test = [f for i, f in enumerate(frames) if i % 8 == 0]
    train = [f for i, f in enumerate(frames) if i % 8 != 0]
    for name, camera in [("fox_ngp", top), ("fox_nodist", {**top, "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0})]:
        d = out / name
        d.mkdir(parents=True, exist_ok=True)
        if not (d / "images").exists():
            os.symlink(fox / "images", d / "images")
        (d / "transforms_train.json").write_text(json.dumps({**camera, "frames": train}, indent=1))
        (d / "transforms_test.json").write_text(json.dumps({**camera, "frames": test}, indent=1))
    d = out / "fox_colmap"
    (d / "sparse/0").mkdir(parents=True, exist_ok=True)
    if not (d / "images").exists():
        os.symlink(fox / "images", d / "images")
    p = [top[k] for k in ["fl_x", "fl_y", "cx", "cy", "k1", "k2", "p1", "p2"]]
    (d / "sparse/0/cameras.txt").write_text(
        f"1 OPENCV {int(top['w'])} {int(top['h'])} " + " ".join(repr(float(v)) for v in p) + "\n"
    )
    lines = []
    for i, f in enumerate(frames):
        # OpenGL camera-to-world → OpenCV axes → COLMAP's world-to-camera.
        m = np.array(f["transform_matrix"]) @ np.diag([1.0, -1.0, -1.0, 1.0])
        r = m[:3, :3].T
        t = -r @ m[:3, 3]
        q = quaternion_wxyz(r)
        fields = " ".join(repr(float(v)) for v in [*q, *t])
        lines += [f"{i + 1} {fields} 1 {pathlib.Path(f['file_path']).name}", ""]
    (d / "sparse/0/images.txt").write_text("\n".join(lines) + "\n")
    (d / "sparse/0/points3D.txt").write_text("")
    print(f"{len(frames)} frames: {len(train)} train, {len(test)} test")


def hrapr(*args):
    subprocess.run([str(HRAPR), *map(str, args)], check=True)


def run(dataset, work):
    work.mkdir(parents=True, exist_ok=True)
    gt, start, field, refine = work / "gt.txt", work / "start.txt", work / "field", work / "refine"
    hrapr("dataset", "gt", "--dataset", dataset, "--split", "test", "--out", gt)
    t0 = time.time()
    hrapr("field", "train", "--dataset", dataset, "--weights", "pretrained", "--out", field)
    t1 = time.time()
    hrapr("perturb", "--poses", gt, "--translation", "0.3", "--rotation", "5", "--out", start)
    hrapr("refine", "--field", field, "--dataset", dataset, "--predictions", start,
          "--steps", "10,50", "--optimizer", "lm", "--blur-sigma", "4", "--blur-steps", "10",
          "--out-dir", refine)
    t2 = time.time()
    hrapr("eval", "--gt", gt, "--predictions", start,
          "--refined", f"10={refine / 'refined_10.txt'}", "--refined", f"50={refine / 'refined_50.txt'}")
    print(f"{dataset.name}: field train {t1 - t0:.0f} s, perturb + refine {t2 - t1:.0f} s")


def main():
    a = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    a.add_argument("instant_ngp", help="a checkout of NVlabs/instant-ngp")
    a.add_argument("out", type=pathlib.Path)
    a.add_argument("--run", action="store_true", help="also run the commands in each layout")
    args = a.parse_args()
    write_layouts(args.instant_ngp, args.out)
    if args.run:
        if not HRAPR.is_file():
            sys.exit(f"{HRAPR} is missing: cargo build --release -p hrapr-cli")
        for name in ["fox_ngp", "fox_colmap", "fox_nodist"]:
            run(args.out / name, args.out / "work" / name)


if __name__ == "__main__":
    main()
