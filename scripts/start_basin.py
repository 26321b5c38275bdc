#!/usr/bin/env python3
"""How many of a demo's refined queries start inside the field's basin, and how many could.

    python3 scripts/start_basin.py results/seeds/mstransformer-seed1 [--basin 0.5 10]

For each scene folder of an `hrapr demo` (the folder itself, or its chess/fire/kitchen/stairs
folders) and the queries it refined (`refine/refined_50.txt`), it prints the share of
refinement starts within `--basin` metres and degrees of the ground truth for:

- the APR's pose (`predictions.txt`);
- the retrieval fallback's (the training image most similar to the query by E's embedding,
  `db.safetensors` and `test_features.npy`, as `hrapr score --fallback` picks it);
- any of the K most similar training images (what re-ranking K candidates could reach);
- any training image at all (the best any retrieval of training poses could do);

and, for the queries refined from the APR's pose, the share that ends within half the basin
after 50 steps, split by whether they started inside it. Then, per test sequence (indoors the
generator's first lies near the training views, the second leaves them, the third is far),
the mean over the scenes of the median errors: the APR, 50 steps from its pose, the fallback's
starts and 50 steps from them (`refine_fallback/`, from `hrapr demo --fallback`). Independent of hrapr's code: it
reads the files with numpy and a safetensors header parser of its own.
"""
import argparse
import json
import struct
import sys
from pathlib import Path

import numpy as np

SCENES = ["chess", "fire", "kitchen", "stairs"]
TOP_K = [1, 5, 10, 20]


def safetensors(path):
    raw = path.read_bytes()
    n = struct.unpack("<Q", raw[:8])[0]
    header = json.loads(raw[8:8 + n])
    dtypes = {"F16": np.float16, "F32": np.float32, "F64": np.float64}
    out = {}
    for name, t in header.items():
        if name == "__metadata__":
            continue
        start, end = t["data_offsets"]
        out[name] = np.frombuffer(raw[8 + n + start:8 + n + end], dtype=dtypes[t["dtype"]]).reshape(t["shape"])
    return out


def pose_file(path):
    poses = {}
    for line in path.read_text().splitlines():
        f = line.split()
        if len(f) >= 8 and not line.startswith("#"):
            poses[f[0]] = np.array([float(x) for x in f[1:8]])
    return poses


def rotation_deg(q, qs):
    """Angle between unit quaternion q and each row of qs (w x y z), degrees."""
    q = q / np.linalg.norm(q)
    qs = qs / np.linalg.norm(qs, axis=-1, keepdims=True)
    return np.degrees(2 * np.arccos(np.clip(np.abs(qs @ q), 0.0, 1.0)))


NEEDED = ["db.safetensors", "test_features.npy", "test_features.names.txt", "test_gt.txt",
          "predictions.txt", "refine/refined_50.txt"]


def check(folder):
    missing = [n for n in NEEDED if not (folder / n).is_file()]
    if missing:
        sys.exit(f"{folder}: not an `hrapr demo` scene folder (no {', '.join(missing)})")


def scene(folder, basin_t, basin_r):
    db = safetensors(folder / "db.safetensors")
    positions, rotations = db["positions"], db["rotations"]
    emb = db["embeddings"].astype(np.float64)
    emb /= np.linalg.norm(emb, axis=1, keepdims=True)
    feats = np.load(folder / "test_features.npy").astype(np.float64)
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    names = (folder / "test_features.names.txt").read_text().split()
    row = {n: i for i, n in enumerate(names)}
    gt, apr = pose_file(folder / "test_gt.txt"), pose_file(folder / "predictions.txt")
    refined = pose_file(folder / "refine" / "refined_50.txt")
    counts = {"APR": 0, **{f"top {k}": 0 for k in TOP_K}, "any training pose": 0}
    converged = {True: [0, 0], False: [0, 0]}
    for name, end in refined.items():
        g = gt[name]
        t = np.linalg.norm(positions - g[:3], axis=1)
        inside = (t < basin_t) & (rotation_deg(g[3:], rotations) < basin_r)
        order = np.argsort(-(emb @ feats[row[name]]))
        a = apr[name]
        a_in = np.linalg.norm(a[:3] - g[:3]) < basin_t and rotation_deg(g[3:], a[None, 3:])[0] < basin_r
        counts["APR"] += a_in
        for k in TOP_K:
            counts[f"top {k}"] += bool(inside[order[:k]].any())
        counts["any training pose"] += bool(inside.any())
        done = np.linalg.norm(end[:3] - g[:3]) < basin_t / 2 and rotation_deg(g[3:], end[None, 3:])[0] < basin_r / 2
        converged[bool(a_in)][0] += done
        converged[bool(a_in)][1] += 1
    return len(refined), counts, converged


def errors(poses, gt, names):
    t = np.median([np.linalg.norm(poses[n][:3] - gt[n][:3]) for n in names])
    r = np.median([rotation_deg(gt[n][3:], poses[n][None, 3:])[0] for n in names])
    return t, r


def by_sequence(folders):
    rows = {}
    for f in folders:
        gt, apr = pose_file(f / "test_gt.txt"), pose_file(f / "predictions.txt")
        refined = pose_file(f / "refine" / "refined_50.txt")
        fb_end = f / "refine_fallback" / "refined_50.txt"
        starts = pose_file(f / "fallback.txt") if (f / "fallback.txt").exists() else None
        for seq in sorted({n.split("/")[0] for n in refined}):
            names = [n for n in refined if n.split("/")[0] == seq]
            cells = [errors(apr, gt, names), errors(refined, gt, names)]
            if starts is not None and fb_end.exists():
                cells += [errors(starts, gt, names), errors(pose_file(fb_end), gt, names)]
            rows.setdefault(seq, []).append(cells)
    print()
    print("per test sequence, mean over the scenes of the median translation (m) / rotation (°)")
    print("| sequence | scenes | APR | 50 steps | fallback's starts | 50 steps from them |")
    print("|---|---:|---|---|---|---|")
    for seq, per_scene in rows.items():
        width = min(len(c) for c in per_scene)
        mean = [np.mean([c[i] for c in per_scene], axis=0) for i in range(width)]
        cells = [f"{t:.3f} / {r:.1f}" for t, r in mean] + ["–"] * (4 - width)
        print(f"| {seq} | {len(per_scene)} | " + " | ".join(cells) + " |")


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("demo", type=Path)
    p.add_argument("--basin", type=float, nargs=2, default=[0.5, 10.0], metavar=("M", "DEG"))
    a = p.parse_args()
    folders = [a.demo / s for s in SCENES if (a.demo / s / "refine" / "refined_50.txt").exists()] or [a.demo]
    for f in folders:
        check(f)
    print(f"starts within {a.basin[0]} m and {a.basin[1]}° of the ground truth (% of the refined queries)")
    header = None
    for f in folders:
        n, counts, conv = scene(f, *a.basin)
        if header is None:
            header = list(counts)
            print("| scene | refined | " + " | ".join(header) + " | APR start inside → ends inside half | outside → inside half |")
            print("|---|---:|" + "---:|" * (len(header) + 2))
        share = lambda c, m: f"{100 * c / m:.0f} %" if m else "–"
        cells = [share(counts[h], n) for h in header]
        print(f"| {f.name} | {n} | " + " | ".join(cells)
              + f" | {conv[True][0]}/{conv[True][1]} | {conv[False][0]}/{conv[False][1]} |")
    by_sequence(folders)


if __name__ == "__main__":
    main()
