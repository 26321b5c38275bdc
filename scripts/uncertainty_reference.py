#!/usr/bin/env python3
"""Reference figures of S as a detector on the authors' DFNet files, computed independently of
hrapr (numpy + scipy): AUROC of S for "error <= the scene's median" (scipy's Mann-Whitney U, ties
counted one half) and Spearman's rank correlation of S with the error (scipy.stats.spearmanr).
Errors use the upstream formulas: Euclidean distance of the centres and
arccos((trace(R_est^T R_gt) - 1) / 2).

Writes crates/hrapr-cli/tests/fixtures/dfnet_uncertainty.json, which the end-to-end test
compares with `hrapr eval --json`'s `uncertainty`.

    pip install numpy scipy
    python3 scripts/uncertainty_reference.py [--results ../shared/data/hr-apr-results]
"""
import argparse
import json
import os

import numpy as np
from scipy.stats import mannwhitneyu, spearmanr

# (dataset, scene, similarity file): the paper's configuration.
SCENES = [
    ("7Scenes", "chess", "chess_simi_20.txt"),
    ("7Scenes", "fire", "fire_simi_20.txt"),
    ("7Scenes", "heads", "heads_simi_20.txt"),
    ("7Scenes", "office", "office_simi_20.txt"),
    ("7Scenes", "pumpkin", "pumpkin_simi_20.txt"),
    ("7Scenes", "redkitchen", "kitchen_simi_20.txt"),
    ("7Scenes", "stairs", "stairs_simi_20.txt"),
    ("Cambridge", "KingsCollege", "KingsCollege_simi_150.txt"),
    ("Cambridge", "OldHospital", "OldHospital_simi_150.txt"),
    ("Cambridge", "ShopFacade", "ShopFacade_simi_150.txt"),
    ("Cambridge", "StMarysChurch", "StMarysChurch_simi_150.txt"),
]


def read_poses(path):
    out = {}
    for line in open(path):
        f = line.split()
        if len(f) == 8:
            out[f[0]] = np.array([float(v) for v in f[1:]])
    return out


def rotmat(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def auroc(scores, positive):
    pos, neg = scores[positive], scores[~positive]
    if len(pos) == 0 or len(neg) == 0:
        return None
    u = mannwhitneyu(pos, neg, alternative="two-sided").statistic
    return float(u / (len(pos) * len(neg)))


def scene_errors(root, dataset, scene, simi):
    """S, translation and rotation errors of one scene's queries, in ground-truth order."""
    gt = read_poses(os.path.join(root, dataset, f"{scene}_test_gt.txt"))
    pred = read_poses(os.path.join(root, dataset, f"{scene}_predict.txt"))
    sim = {}
    for line in open(os.path.join(root, "simi_ranking", simi)):
        f = line.split()
        if len(f) == 2:
            sim[f[0]] = float(f[1])
    names = list(gt)
    s = np.array([sim[n] for n in names])
    t = np.array([np.linalg.norm(pred[n][:3] - gt[n][:3]) for n in names])
    r = []
    for n in names:
        m = rotmat(pred[n][3:]).T @ rotmat(gt[n][3:])
        r.append(np.degrees(np.arccos(np.clip((np.trace(m) - 1) / 2, -1, 1))))
    return s, t, np.array(r)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--results", default="../shared/data/hr-apr-results")
    ap.add_argument("--out", default="crates/hrapr-cli/tests/fixtures/dfnet_uncertainty.json")
    a = ap.parse_args()
    root = os.path.join(a.results, "DFNet")
    out = {}
    for dataset, scene, simi in SCENES:
        s, t, r = scene_errors(root, dataset, scene, simi)
        out[scene] = {
            "count": len(s),
            "auroc_t": auroc(s, t <= np.median(t)),
            "auroc_r": auroc(s, r <= np.median(r)),
            "spearman_t": float(spearmanr(s, t).statistic),
            "spearman_r": float(spearmanr(s, r).statistic),
        }
        print(scene, out[scene])
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(out, f, indent=1, sort_keys=True)
        f.write("\n")


if __name__ == "__main__":
    main()
