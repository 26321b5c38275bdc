#!/usr/bin/env python3
"""Runs `hrapr demo` over learning seeds (`--train-seed`; the generated scene stays the same)
and prints each demo's README row as the median of the seeds with its range.

    python3 scripts/seed_spread.py --hrapr target/release/hrapr --out results/seeds \
        --runs room:0,1,2 dfnet:0,1,2 street:0,1,2 mstransformer:0,1,2

A run whose folder already holds summary.json is read, not rerun. Each run's log (with the
per-stage peak RSS the demo logs) and `/usr/bin/time -v` report lie in its folder.
"""
import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

DEMOS = {
    "room": [],
    "dfnet": ["--apr", "dfnet"],
    "street": ["--scene", "street"],
    "mstransformer": ["--apr", "mstransformer"],
}

# The README's columns: (label, summary key, with steps).
COLUMNS = [
    ("APR", "original", False),
    ("filter S ≥ γ", "filter", False),
    ("≤ 50 steps", "uniform_50", False),
    ("paper's rule", "hierarchical", False),
    ("escalating", "escalate", True),
]


def run(hrapr, out, demo, seed, quick):
    folder = out / f"{demo}-seed{seed}"
    summary = folder / "summary.json"
    if summary.exists():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    cmd = ["/usr/bin/time", "-v", "-o", str(folder / "time.txt"), hrapr, "demo",
           "--out", str(folder), "--train-seed", str(seed), *DEMOS[demo]]
    if quick:
        cmd.append("--quick")
    start = time.time()
    with open(folder / "demo.log", "w") as log:
        rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT).returncode
    print(f"{demo} seed {seed}: exit {rc} after {time.time() - start:.0f} s", file=sys.stderr)
    if rc != 0:
        sys.exit(f"{demo} seed {seed} failed: see {folder / 'demo.log'}")
    return folder


def metrics_of(summary, key):
    """(translation m, rotation °, steps) of one column; MS-Transformer: means over scenes."""
    if "per_scene" in summary:
        # Each scene's entry is that scene's own summary (with its name beside the keys).
        rows = [metrics_of(s.get("summary", s), key) for s in summary["per_scene"]]
        rows = [r for r in rows if r is not None]
        if not rows:
            return None
        return tuple(statistics.fmean(r[i] for r in rows) if rows[0][i] is not None else None
                     for i in range(3))
    value = summary.get(key)
    if value is None:
        return None
    steps = value.get("avg_steps")
    m = value.get("metrics") if "metrics" in value else value
    if m is None or "median_t_m" not in m:
        # A filter that kept no query has no median.
        return None
    return (m["median_t_m"], m["median_r_deg"], steps)


def spread(values, digits):
    values = sorted(values)
    med = statistics.median(values)
    return f"{med:.{digits}f} [{values[0]:.{digits}f}–{values[-1]:.{digits}f}]"


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--hrapr", default="target/release/hrapr")
    p.add_argument("--out", type=Path, default=Path("results/seeds"))
    p.add_argument("--quick", action="store_true")
    p.add_argument("--runs", nargs="+", default=["room:0,1,2"],
                   help="DEMO:SEED,SEED,... with DEMO one of " + ", ".join(DEMOS))
    a = p.parse_args()
    plan = []
    for r in a.runs:
        demo, seeds = r.split(":")
        if demo not in DEMOS:
            sys.exit(f"unknown demo {demo!r}")
        plan.append((demo, [int(s) for s in seeds.split(",")]))
    for demo, seeds in plan:
        for seed in seeds:
            run(a.hrapr, a.out, demo, seed, a.quick)
    print("| demo | seeds | " + " | ".join(c[0] for c in COLUMNS) + " |")
    print("|---|---|" + "---|" * len(COLUMNS))
    for demo, seeds in plan:
        summaries = [json.loads((a.out / f"{demo}-seed{s}" / "summary.json").read_text())
                     for s in seeds]
        cells = []
        for _, key, with_steps in COLUMNS:
            got = [metrics_of(s, key) for s in summaries]
            if any(g is None for g in got):
                cells.append("–")
                continue
            cell = f"{spread([g[0] for g in got], 3)} m / {spread([g[1] for g in got], 1)}°"
            if with_steps:
                cell += f" ({spread([g[2] for g in got], 1)} steps)"
            cells.append(cell)
        print(f"| {demo} | {','.join(map(str, seeds))} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
