#!/usr/bin/env python3
"""Reference γ of `hrapr gamma` on the authors' DFNet files, computed independently of hrapr
(numpy, brute force): a query is good when its translation error is at most the scene's median
(numpy's median); γ maximises Youden's J = TPR - FPR of "S >= γ" for "good" over every value S
takes, ties of J going to the lowest γ. J is compared exactly (as tp*neg - fp*pos).

Writes crates/hrapr-cli/tests/fixtures/dfnet_gamma.json, which the end-to-end test compares with
`hrapr gamma`'s output.

    pip install numpy
    python3 scripts/gamma_reference.py [--results ../shared/data/hr-apr-results]
"""
import argparse
import json
import os

import numpy as np

from uncertainty_reference import SCENES, scene_errors


def youden(s, t):
    good = t <= np.median(t)
    pos, neg = int(good.sum()), int((~good).sum())
    best = None
    for g in np.unique(s):
        kept = s >= g
        tp, fp = int((kept & good).sum()), int((kept & ~good).sum())
        key = tp * neg - fp * pos
        if best is None or key > best[0] or (key == best[0] and g < best[1]):
            best = (key, float(g), tp, fp)
    _, g, tp, fp = best
    return {
        "gamma": g,
        "youden_j": tp / pos - fp / neg,
        "retained": (tp + fp) / len(s),
        "median_t_m": float(np.median(t)),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--results", default="../shared/data/hr-apr-results")
    ap.add_argument("--out", default="crates/hrapr-cli/tests/fixtures/dfnet_gamma.json")
    a = ap.parse_args()
    root = os.path.join(a.results, "DFNet")
    out = {}
    for dataset, scene, simi in SCENES:
        s, t, _ = scene_errors(root, dataset, scene, simi)
        out[scene] = youden(s, t)
    with open(a.out, "w") as fh:
        json.dump(out, fh, indent=1, sort_keys=True)
        fh.write("\n")


if __name__ == "__main__":
    main()
