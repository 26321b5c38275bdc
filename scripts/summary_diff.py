#!/usr/bin/env python3
"""Compares two `summary.json` files (or any two JSON files) leaf by leaf.

    python3 scripts/summary_diff.py A/summary.json B/summary.json [--ignore REGEX]

Every leaf is named by its path (`refined.escalate.median_t`, `rows[3].steps`); the leaves
whose own key matches the ignore pattern (by default wall times, memory and the hrapr
version: what two runs of the same computation may differ in) are left out. Prints each leaf present in
one file only or different in value, and the counts; exits 1 when any differ, 2 on an
unreadable file.
"""

import argparse
import json
import re
import sys

DEFAULT_IGNORE = r"^(.*_secs?|.*seconds|.*_s|s_per_.*|ms_per_.*|.*_ms|wall.*|elapsed.*|.*rss.*|.*_mib|version)$"


def leaves(value, path="", key=""):
    """(path, key, leaf) for every number, string, bool and null under `value`."""
    if isinstance(value, dict):
        for k, v in value.items():
            yield from leaves(v, f"{path}.{k}" if path else k, k)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from leaves(v, f"{path}[{i}]", key)
    else:
        yield path, key, value


def load(path):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        sys.exit(print(f"{path}: {e}", file=sys.stderr) or 2)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--ignore", default=DEFAULT_IGNORE, help="regex of the keys whose leaves are left out")
    args = p.parse_args()
    ignore = re.compile(args.ignore, re.IGNORECASE)
    a = {p: v for p, k, v in leaves(load(args.a)) if not ignore.search(k)}
    b = {p: v for p, k, v in leaves(load(args.b)) if not ignore.search(k)}
    differ = 0
    for k in sorted(a.keys() | b.keys()):
        if k not in a or k not in b:
            print(f"{k}: only in {args.a if k in a else args.b}")
            differ += 1
        elif a[k] != b[k]:
            print(f"{k}: {a[k]!r} != {b[k]!r}")
            differ += 1
    same = len(a.keys() & b.keys()) - sum(1 for k in a.keys() & b.keys() if a[k] != b[k])
    print(f"{same} leaves equal, {differ} differ (left out: /{args.ignore}/)")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
