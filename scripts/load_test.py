#!/usr/bin/env python3
"""Load test of `hrapr serve` on loopback, bounded in requests and time (standard library only).

Starts `hrapr serve --demo DEMO` on a free port, sends the demo's test images from 1, 2, 8, 32
and 128 concurrent clients (each a keep-alive connection sending one request after another),
without refinement and with `refine=auto`, and prints per level: requests answered, share of
503s, throughput (200s a second), p50 / p99 latency, and the server's peak RSS so far; then the
batch CLI's whole-process throughput on the same images (`hrapr predict`), and SIGTERM (exit 0).

    python3 scripts/load_test.py --hrapr target/release/hrapr --demo results/demo \
        --clients 1,2,8,32,128 --requests 400 --refine-requests 24

Every answer is checked: a 200 must carry a pose and S; 503 (queue full) and 504 (past the
deadline) are counted; anything else fails the run, as does a reset connection.
"""
import argparse
import http.client
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def peak_rss_mib(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def start_server(hrapr, demo, extra):
    cmd = [hrapr, "serve", "--demo", str(demo), "--addr", "127.0.0.1:0", *extra]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while time.time() < deadline:
        line = proc.stderr.readline()
        if not line:
            sys.exit(f"hrapr serve exited with {proc.wait()} before listening")
        sys.stderr.write(line)
        m = re.search(r"listening on http://([\d.]+):(\d+)", line)
        if m:
            # Keep draining stderr so that the server never blocks on a full pipe.
            threading.Thread(target=lambda: [None for _ in proc.stderr], daemon=True).start()
            return proc, m.group(1), int(m.group(2))
    proc.kill()
    sys.exit("hrapr serve did not start within 300 s")


def client_loop(host, port, images, path, count, deadline, results, lock):
    conn = http.client.HTTPConnection(host, port, timeout=120)
    i = 0
    while True:
        with lock:
            if results["sent"] >= count or time.time() > deadline:
                break
            results["sent"] += 1
            k = results["sent"]
        body = images[k % len(images)]
        t = time.perf_counter()
        try:
            conn.request("POST", path, body=body, headers={"Content-Type": "image/png"})
            r = conn.getresponse()
            data = r.read()
        except (ConnectionError, http.client.HTTPException, OSError) as e:
            with lock:
                results["errors"].append(f"connection: {e!r}")
            conn.close()
            conn = http.client.HTTPConnection(host, port, timeout=120)
            continue
        elapsed = time.perf_counter() - t
        with lock:
            results["status"][r.status] = results["status"].get(r.status, 0) + 1
            if r.status == 200:
                a = json.loads(data)
                if len(a["position"]) != 3 or not 0.0 <= a["similarity"] <= 1.0 + 1e-6:
                    results["errors"].append(f"bad answer: {a}")
                results["latency"].append(elapsed)
            elif r.status not in (503, 504):
                results["errors"].append(f"HTTP {r.status}: {data[:200]!r}")
        i += 1
    conn.close()


def run_level(host, port, images, clients, path, count, seconds):
    results = {"sent": 0, "status": {}, "latency": [], "errors": []}
    lock = threading.Lock()
    deadline = time.time() + seconds
    threads = [threading.Thread(target=client_loop,
                                args=(host, port, images, path, count, deadline, results, lock))
               for _ in range(clients)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    lat = sorted(results["latency"])
    ok = results["status"].get(200, 0)
    busy = results["status"].get(503, 0)
    late = results["status"].get(504, 0)
    answered = sum(results["status"].values())
    pct = lambda q: lat[min(len(lat) - 1, int(q * len(lat)))] * 1e3 if lat else float("nan")
    return {
        "clients": clients, "answered": answered, "ok": ok,
        "busy_share": busy / answered if answered else 0.0,
        "late_share": late / answered if answered else 0.0,
        "throughput": ok / wall, "p50_ms": pct(0.50), "p99_ms": pct(0.99),
        "errors": results["errors"], "wall_s": wall,
    }


def predict_throughput(hrapr, demo, scene):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "p.txt"
        t = time.perf_counter()
        subprocess.run([hrapr, "predict", "--model", str(demo / "model"), "--dataset",
                        str(demo / scene), "--split", "test", "--out", str(out)],
                       check=True, stderr=subprocess.DEVNULL)
        wall = time.perf_counter() - t
        n = sum(1 for _ in open(out))
    return n / wall, n, wall


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--hrapr", default="target/release/hrapr")
    ap.add_argument("--demo", type=Path, required=True, help="a finished `hrapr demo` folder")
    ap.add_argument("--clients", default="1,2,8,32,128")
    ap.add_argument("--requests", type=int, default=400, help="requests per level without refinement")
    ap.add_argument("--refine-requests", type=int, default=24, help="requests per level with refine=auto (0: none)")
    ap.add_argument("--seconds", type=float, default=120, help="time bound per level")
    ap.add_argument("--images", type=int, default=64, help="distinct test images sent")
    ap.add_argument("--serve-arg", action="append", default=[], help="extra `hrapr serve` flag (repeatable)")
    args = ap.parse_args()

    summary = json.loads((args.demo / "summary.json").read_text())
    scene = summary["scene"]
    names = [l.split()[0] for l in open(args.demo / "predictions.txt")][: args.images]
    images = [(args.demo / scene / n).read_bytes() for n in names]
    levels = [int(c) for c in args.clients.split(",")]

    proc, host, port = start_server(args.hrapr, args.demo, args.serve_arg)
    rows, failed = [], False
    try:
        for refine, count in (("none", args.requests), ("auto", args.refine_requests)):
            if count == 0:
                continue
            path = "/v1/localize" + ("?refine=auto" if refine == "auto" else "")
            run_level(host, port, images, 1, path, min(4, count), args.seconds)  # warm-up
            for c in levels:
                r = run_level(host, port, images, c, path, count, args.seconds)
                r["refine"] = refine
                r["rss_mib"] = peak_rss_mib(proc.pid)
                rows.append(r)
                print(f"{refine:>5} {c:>4} clients: {r['ok']}/{r['answered']} ok, "
                      f"503 {r['busy_share']:.1%}, 504 {r['late_share']:.1%}, {r['throughput']:.1f}/s, p50 {r['p50_ms']:.0f} ms, "
                      f"p99 {r['p99_ms']:.0f} ms, RSS {r['rss_mib']:.0f} MiB", file=sys.stderr)
                if r["errors"]:
                    failed = True
                    print("  errors:", r["errors"][:5], file=sys.stderr)
    finally:
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=120)
    print(f"SIGTERM: exit {rc}", file=sys.stderr)
    cli, n, wall = predict_throughput(args.hrapr, args.demo, scene)

    print("| refine | clients | answered | 503 | 504 | images/s | p50 ms | p99 ms | peak RSS MiB |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['refine']} | {r['clients']} | {r['answered']} | {r['busy_share']:.1%} | {r['late_share']:.1%} | "
              f"{r['throughput']:.1f} | {r['p50_ms']:.0f} | {r['p99_ms']:.0f} | {r['rss_mib']:.0f} |")
    print(f"\n`hrapr predict` on the {n} test images: {cli:.1f} images/s whole process ({wall:.1f} s)")
    eight = [r for r in rows if r["refine"] == "none" and r["clients"] == 8]
    if eight:
        print(f"8 clients without refinement: {eight[0]['throughput'] / cli:.2f}× `hrapr predict`")
    if failed or rc != 0:
        sys.exit("errors above")


if __name__ == "__main__":
    main()
