"""Kills hrapr's long stages midway (SIGKILL after a random delay), reruns them and checks that
the final files equal an uninterrupted run's.

Each job is a command run in its own folder with relative paths (so that the records and
JSON files name the same paths). First it runs once uninterrupted (the reference, and its wall
time T); then, until `--kills` kill moments have landed, a fresh folder is started, killed at a
uniform random moment in (0.02 T, 0.98 T) (T: the fastest uninterrupted run seen), started
again (with `--twice` killed again, within (0.02, 0.98) of the rest, T minus the first moment)
and run to the end. A moment after the run had finished kills nothing and does not count.
The outputs are compared file by file: text and binary files byte for byte (CSV files without
their time columns), safetensors by
their tensors (burn writes its metadata in hash order), JSON with timings left out; records and
locks are not outputs. The stage that was running at each kill is the last `hrapr` log line before it.

    python3 scripts/kill_harness.py --hrapr target/release/hrapr --kills 20 --job demo
    python3 scripts/kill_harness.py --small     # CI's version: the quick demo once, synth and DFNet twice

Prints a JSON report (per job: kills, the stages they hit, reruns that resumed a checkpoint,
outputs that differed) and exits 1 when any output differed.
"""

import argparse
import json
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Each job writes `out`; the stage jobs read `inputs/` (made once by INPUTS, linked into every
# run's folder). Sizes keep each stage between a few and ~30 s in a release build.
JOBS = {
    "demo": ["demo", "--quick", "--out", "out"],
    "demo-dfnet": ["demo", "--quick", "--apr", "dfnet", "--out", "out"],
    "demo-mstransformer": ["demo", "--quick", "--apr", "mstransformer", "--out", "out"],
    "synth": ["synth", "--scene", "room", "--train-frames", "300", "--test-frames", "60",
              "--size", "160x120", "--out", "out"],
    "train": ["train", "--dataset", "inputs/room", "--weights", "none", "--epochs", "8",
              "--batch-size", "8", "--resize", "64", "--crop", "64", "--aug-copies", "1",
              "--train-from-stage", "6", "--calibration-holdout", "last", "--out", "out"],
    "field": ["field", "train", "--steps", "400", "--rays", "256", "--grid", "12x16",
              "--samples", "16", "--model", "inputs/model", "--dataset", "inputs/room",
              "--out", "out"],
    "refine": ["refine", "--steps", "10,50", "--field", "inputs/field", "--dataset",
               "inputs/room", "--predictions", "inputs/pred.txt", "--out-dir", "out"],
    "dfnet": ["train", "--apr", "dfnet", "--field", "inputs/field", "--dataset", "inputs/room",
              "--weights", "none", "--epochs", "4", "--feature-epochs", "6",
              "--synthetic-size", "24x32", "--resize", "64", "--crop", "48", "--batch-size", "8",
              "--out", "out"],
    "mstransformer": ["train", "--apr", "mstransformer", "--dataset", "inputs/indoor",
                      "--epochs", "3", "--resize", "64", "--crop", "64", "--aug-copies", "0",
                      "--out", "out"],
}
# `--small`, in CI: (job, kills).
SMALL = [("demo", 1), ("synth", 2), ("dfnet", 2)]
INPUTS = [
    ["synth", "--scene", "room", "--train-frames", "60", "--test-frames", "20", "--size", "96x72",
     "--layout", "7scenes", "--out", "room"],
    ["synth", "--scene", "indoor", "--train-frames", "16", "--test-frames", "6", "--size",
     "64x48", "--out", "indoor"],
    ["train", "--dataset", "room", "--out", "model", "--weights", "none", "--epochs", "1",
     "--batch-size", "8", "--resize", "64", "--crop", "64", "--aug-copies", "0",
     "--train-from-stage", "6"],
    ["predict", "--model", "model", "--dataset", "room", "--out", "pred.txt"],
    ["field", "train", "--steps", "50", "--rays", "256", "--grid", "12x16", "--samples", "16",
     "--model", "model", "--dataset", "room", "--out", "field"],
]
SKIP_SUFFIXES = (".record.json", ".record.lock", ".html")
TIMING_WORDS = ("secs", "seconds", "elapsed", "wall", "timing", "_ms", "_s", "ms_per")
# Columns of a CSV that hold times (the geometric step's `ms`).
TIMING_COLUMNS = ("ms",)


def strip_timings(v):
    if isinstance(v, dict):
        return {k: strip_timings(x) for k, x in v.items()
                if not any(w in k.lower() for w in TIMING_WORDS)}
    if isinstance(v, list):
        return [strip_timings(x) for x in v]
    return v


def safetensors_content(path):
    b = path.read_bytes()
    n = struct.unpack("<Q", b[:8])[0]
    header = json.loads(b[8:8 + n])
    header.pop("__metadata__", None)
    data = b[8 + n:]
    return {k: (h["dtype"], h["shape"], data[h["data_offsets"][0]:h["data_offsets"][1]])
            for k, h in sorted(header.items())}


def csv_content(path):
    rows = [line.split(",") for line in path.read_text().splitlines()]
    if not rows:
        return rows
    keep = [i for i, h in enumerate(rows[0]) if h not in TIMING_COLUMNS]
    return [[r[i] for i in keep if i < len(r)] for r in rows]


def content(path):
    if path.suffix == ".safetensors":
        return safetensors_content(path)
    if path.suffix == ".csv":
        return csv_content(path)
    if path.suffix == ".json":
        return strip_timings(json.loads(path.read_text()))
    return path.read_bytes()


def outputs(folder):
    return {str(p.relative_to(folder)): p for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.endswith(SKIP_SUFFIXES)
            and "checkpoint" not in p.parts}


def differences(ref, run):
    a, b = outputs(ref), outputs(run)
    diff = sorted(set(a) ^ set(b))
    for name in sorted(set(a) & set(b)):
        if content(a[name]) != content(b[name]):
            diff.append(name)
    return diff


def start(hrapr, args, cwd, log):
    env = dict(os.environ, NO_COLOR="1")
    return subprocess.Popen([hrapr, *args], cwd=cwd, stdout=subprocess.DEVNULL,
                            stderr=log, env=env, start_new_session=True)


def last_line(log_path):
    lines = [l for l in Path(log_path).read_text(errors="replace").splitlines() if l.strip()]
    return lines[-1][-160:] if lines else ""


def make_inputs(hrapr, work):
    inputs = work / "inputs"
    if not inputs.exists():
        inputs.mkdir()
        with open(work / "inputs.log", "w") as log:
            for args in INPUTS:
                assert start(hrapr, args, inputs, log).wait() == 0, f"inputs: {args} failed"
    return inputs


def fresh(folder, inputs):
    folder.mkdir()
    (folder / "inputs").symlink_to(inputs)


def run_job(hrapr, name, kills, twice, rng, work, keep=None):
    args = JOBS[name]
    inputs = make_inputs(hrapr, work)
    ref = work / f"{name}-reference"
    fresh(ref, inputs)
    t0 = time.monotonic()
    with open(ref / "log.txt", "w") as log:
        assert start(hrapr, args, ref, log).wait() == 0, f"{name}: the reference run failed"
    wall = time.monotonic() - t0
    report = {"job": name, "reference_s": round(wall, 1), "kills": [], "differ": []}
    landed, k = 0, 0
    # Runs go on until `kills` moments have landed (a moment after the run had finished kills
    # nothing), at most 3 × kills runs.
    while landed < kills and k < 3 * kills:
        run = work / f"{name}-{k}"
        fresh(run, inputs)
        # A fresh run takes about `wall` (the fastest uninterrupted one seen); a rerun after a
        # kill at d about the rest, wall - d: each moment is drawn within the run it kills.
        span = wall
        for attempt in range(2 if twice else 1):
            delay = rng.uniform(0.02, 0.98) * span
            log_path = run / f"log{attempt}.txt"
            t1 = time.monotonic()
            with open(log_path, "w") as log:
                p = start(hrapr, args, run, log)
                try:
                    p.wait(timeout=delay)
                    finished = True
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
                    finished = False
            if finished and attempt == 0 and p.returncode == 0:
                wall = min(wall, time.monotonic() - t1)
            landed += not finished
            report["kills"].append({"run": k, "at_s": round(delay, 1), "finished": finished,
                                    "during": last_line(log_path)})
            if finished:
                break
            span = max(span - delay, 0.05 * wall)
        with open(run / "log_final.txt", "w") as log:
            code = start(hrapr, args, run, log).wait()
        text = (run / "log_final.txt").read_text(errors="replace")
        report["kills"][-1]["rerun_exit"] = code
        report["kills"][-1]["resumed"] = "resuming" in text
        diff = (differences(ref / "out", run / "out") if code == 0
                else [f"(rerun failed: {last_line(run / 'log_final.txt')})"])
        if diff:
            report["differ"].append({"run": k, "files": diff[:20]})
            if keep:
                kept = keep / f"{name}-{k}"
                shutil.rmtree(kept, ignore_errors=True)
                shutil.copytree(run, kept, symlinks=True)
                if not (keep / f"{name}-reference").exists():
                    shutil.copytree(ref, keep / f"{name}-reference", symlinks=True)
        shutil.rmtree(run)
        k += 1
    shutil.rmtree(ref)
    report["killed"] = sum(not k["finished"] for k in report["kills"])
    report["resumed"] = sum(bool(k.get("resumed")) for k in report["kills"])
    return report


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hrapr", default=os.environ.get("HRAPR_BIN", str(ROOT / "target/release/hrapr")))
    ap.add_argument("--job", action="append", choices=sorted(JOBS))
    ap.add_argument("--kills", type=int, default=20, help="kill moments that land, per job")
    ap.add_argument("--twice", action="store_true", help="kill each run twice before finishing it")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--small", action="store_true", help="the quick demo killed once, synth and DFNet twice each")
    ap.add_argument("--keep", type=Path, help="copy the runs whose outputs differ (and the reference) here")
    a = ap.parse_args()
    rng = random.Random(a.seed)
    hrapr = str(Path(a.hrapr).resolve())
    with tempfile.TemporaryDirectory() as tmp:
        # The demo's cache of ImageNet weights and undistorted images: shared, not rebuilt.
        plan = SMALL if a.small else [(j, a.kills) for j in a.job or sorted(JOBS)]
        reports = [run_job(hrapr, j, k, a.twice, rng, Path(tmp), a.keep) for j, k in plan]
    print(json.dumps(reports, indent=1))
    sys.exit(1 if any(r["differ"] for r in reports) else 0)


if __name__ == "__main__":
    main()
