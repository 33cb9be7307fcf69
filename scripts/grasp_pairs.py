#!/usr/bin/env python3
"""Rows of a `cfpose grasp` report, and paired exact McNemar tests between them.

Usage: scripts/grasp_pairs.py DIR/grasp_report.json

For each row: successes, median ADD and ADD-S of the estimates, and the failure reasons. For
each pair of rows: the trials only the first grasped, only the second, and the two-sided exact
McNemar p-value. The rows' trials are paired by object and trial index (the same placements
and seeds). Standard library only.
"""
import json
import math
import statistics
import sys


def rows_of(path):
    with open(path) as f:
        report = json.load(f)
    rows = {}
    for row in report["rows"]:
        rows[row["variant"]] = {
            (o["obj_id"], t["trial"]): t for o in row["objects"] for t in o["trials"]
        }
    return rows


def mcnemar(a, b):
    keys = a.keys() & b.keys()
    only_a = sum(1 for k in keys if a[k]["success"] and not b[k]["success"])
    only_b = sum(1 for k in keys if b[k]["success"] and not a[k]["success"])
    n = only_a + only_b
    if n == 0:
        return only_a, only_b, 1.0
    tail = sum(math.comb(n, i) for i in range(min(only_a, only_b) + 1)) / 2**n
    return only_a, only_b, min(1.0, 2 * tail)


def median_cm(trials, key):
    values = [t[key] for t in trials if t.get(key) is not None]
    return f"{statistics.median(values) * 100:.1f} cm" if values else "-"


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    rows = rows_of(sys.argv[1])
    for name, trials in rows.items():
        ts = list(trials.values())
        fails = {}
        for t in ts:
            if t["failure"]:
                fails[t["failure"]] = fails.get(t["failure"], 0) + 1
        ok = sum(t["success"] for t in ts)
        print(
            f"{name}: {ok}/{len(ts)}, median ADD {median_cm(ts, 'add_m')}, "
            f"ADD-S {median_cm(ts, 'adds_m')}, failures {fails}"
        )
    names = list(rows)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            x, y, p = mcnemar(rows[a], rows[b])
            print(f"  {a} vs {b}: only the first {x}, only the second {y}, p = {p:.3f}")


if __name__ == "__main__":
    main()
