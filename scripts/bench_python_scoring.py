"""S from Python against `hrapr score` and a vectorised numpy baseline, side by side in one run.

The redkitchen-sized case of `cargo bench -p hrapr-uncertainty --bench scoring`: the positions of
the authors' DFNet redkitchen files (7000 training views, 5000 predictions; d_th 0.2 m), D = 1024,
query embeddings near those of their ground-truth view's nearest training view. Each side is a
whole call with its inputs ready: Python arrays in memory; `hrapr score` a process reading the
database and a .npy; numpy the better of a dense masked matmul and a per-query masked dot
product. All three must agree to 1e-5.

    pip install ./python && cargo build --release -p hrapr-cli
    python3 scripts/bench_python_scoring.py [--hrapr target/release/hrapr] [--repeat 5]
"""

import argparse
import json
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import hrapr

ROOT = Path(__file__).resolve().parents[1]
DTH = 0.2
D = 1024


def best_of(repeat, f):
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return min(times), float(np.median(times)), out


def numpy_dense(db_pos, db_emb, q_pos, q_emb):
    a = db_emb / np.linalg.norm(db_emb, axis=1, keepdims=True)
    b = q_emb / np.linalg.norm(q_emb, axis=1, keepdims=True)
    cos = b @ a.T
    d2 = (q_pos**2).sum(1)[:, None] + (db_pos**2).sum(1)[None, :] - 2 * q_pos @ db_pos.T
    cos[d2 > DTH * DTH] = -np.inf
    s = cos.max(axis=1)
    s[~np.isfinite(s)] = 0
    return s.astype(np.float32)


def numpy_per_query(db_pos, db_emb, q_pos, q_emb):
    a = db_emb / np.linalg.norm(db_emb, axis=1, keepdims=True)
    out = np.zeros(len(q_pos), np.float32)
    for i in range(len(q_pos)):
        near = np.flatnonzero(((db_pos - q_pos[i]) ** 2).sum(1) <= DTH * DTH)
        if near.size:
            out[i] = (a[near] @ q_emb[i]).max() / np.linalg.norm(q_emb[i])
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--hrapr", default=str(ROOT / "target" / "release" / "hrapr"))
    ap.add_argument("--shared", default=os.environ.get("HRAPR_SHARED", str(ROOT.parent / "shared")))
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", help="write the figures as JSON here")
    args = ap.parse_args()
    d = Path(args.shared) / "data" / "hr-apr-results" / "DFNet" / "7Scenes"
    _, db_pos, db_q = hrapr.read_poses(d / "redkitchen_train_gt.txt")
    gt_names, gt_pos, _ = hrapr.read_poses(d / "redkitchen_test_gt.txt")
    pred_names, pred_pos, pred_q = hrapr.read_poses(d / "redkitchen_predict.txt")
    order = [pred_names.index(n) for n in gt_names]
    q_pos = pred_pos[order]
    rng = np.random.default_rng(0)
    db_emb = rng.normal(size=(len(db_pos), D)).astype(np.float32)
    nearest = np.argmin(((gt_pos[:, None, :] - db_pos[None]) ** 2).sum(2), axis=1)
    q_emb = (db_emb[nearest] + rng.normal(scale=0.6, size=(len(gt_pos), D))).astype(np.float32)

    db = hrapr.FeatureDb.build(db_pos, db_q, db_emb, scene="redkitchen")
    tmp = Path(tempfile.mkdtemp())
    db.save(tmp / "db.hrdb")
    np.save(tmp / "q.npy", q_emb)
    hrapr.write_poses(tmp / "pred.txt", gt_names, q_pos, pred_q[order])

    py_best, py_med, s_py = best_of(args.repeat, lambda: db.score(q_pos, q_emb, dth=DTH))
    cli = [args.hrapr, "score", "--db", str(tmp / "db.hrdb"), "--predictions", str(tmp / "pred.txt"),
           "--features", str(tmp / "q.npy"), "--dth", str(DTH), "--out", str(tmp / "s.txt"), "--overwrite"]
    cli_best, cli_med, _ = best_of(args.repeat, lambda: subprocess.run(cli, check=True, capture_output=True))
    names, s_cli = hrapr.read_similarity(tmp / "s.txt")
    s_cli = np.array(s_cli)[[names.index(n) for n in gt_names]]
    dense_best, dense_med, s_dense = best_of(max(1, args.repeat // 2), lambda: numpy_dense(db_pos, db_emb, q_pos, q_emb))
    loop_best, loop_med, s_loop = best_of(1, lambda: numpy_per_query(db_pos, db_emb, q_pos, q_emb))
    for name, s in [("hrapr score", s_cli), ("numpy dense", s_dense), ("numpy per query", s_loop)]:
        diff = float(np.abs(s - s_py).max())
        assert diff < 1e-5, f"{name} differs from Python by {diff}"
    numpy_best = min(dense_best, loop_best)
    rows = {
        "python FeatureDb.score (arrays in memory)": (py_best, py_med),
        "hrapr score (process: load db + npy, write file)": (cli_best, cli_med),
        "numpy dense masked matmul": (dense_best, dense_med),
        "numpy per-query masked dot": (loop_best, loop_med),
    }
    n = len(q_pos)
    print(f"{n} queries, {len(db_pos)} entries, D {D}, d_th {DTH} m; {platform.node()}, "
          f"{os.cpu_count()} cores, {time.strftime('%Y-%m-%d')}")
    print(f"{'what':<52} {'best s':>9} {'median s':>9} {'µs/query':>9}")
    for k, (b, m) in rows.items():
        print(f"{k:<52} {b:>9.4f} {m:>9.4f} {1e6 * b / n:>9.1f}")
    print(f"python vs hrapr score: {cli_best / py_best:.1f}× faster; vs numpy's better: {numpy_best / py_best:.0f}× faster")
    if args.out:
        Path(args.out).write_text(json.dumps({k: {"best_s": b, "median_s": m} for k, (b, m) in rows.items()}, indent=2))


if __name__ == "__main__":
    main()
