"""Scores a BOP19 results file against a dataset, as `cfpose eval` does, and prints the
paper's numbers per object.

    python examples/python/score_results.py --dataset data/test_set --results results.csv \
        [--split test] [--out runs/eval]
"""

import argparse
import sys

import cfpose


def fmt(v) -> str:
    return "   -  " if v is None else f"{v:6.2f}"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--results", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--out", help="also write report.json, report.md, records.csv here")
    a = ap.parse_args(argv)

    dataset = cfpose.Dataset(a.dataset, split=a.split)
    report = cfpose.evaluate(dataset, a.results, out=a.out)
    print(f"{'object':24s} {'AUC ADD(-S)':>11s} {'<2cm':>6s} {'ADD-S AUC':>9s} {'<0.1d':>6s}")
    rows = [(v.get("name", k), v) for k, v in report["objects"].items()] + [("ALL", report["overall"])]
    for name, s in rows:
        print(f"{name:24s} {fmt(s['ad_auc']):>11s} {fmt(s['ad_lt_2cm'])} {fmt(s['adi_auc']):>9s} {fmt(s['ad_lt_0.1d'])}")
    return report


if __name__ == "__main__":
    main(sys.argv[1:])
