#!/usr/bin/env python3
"""Tabulates `cfpose demo --objects ycbv` folders side by side (the sim-to-real ablation of
issue 13): for each folder, the real frames and the synthetic test split, GT and segmented
masks, from the `eval_*/report.json` files the demo wrote.

    scripts/sim2real_table.py runs/ycbv_all runs/ycbv_look ...

Columns: AUC of ADD(-S), ADD-S AUC, instances under 2 cm ADD-S, instances within
ADD(-S) < 0.1 d, mean ADD-S in mm, BOP's MSSD recall; then the per-instance ADD(-S) in mm
of the real frames with GT masks.
"""
import json
import sys
from pathlib import Path

STAGES = [("refined", "refined"), ("refined_turns", "refined + ICP + turns")]


def load(path: Path):
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        return None


def row(report):
    o = report["overall"]
    n = o["count"]
    return (
        f"{o['ad_auc']:5.1f} | {o['adi_auc']:5.1f} | {round(o['adi_lt_2cm'] * n / 100):d} of {n} | "
        f"{round(o['ad_lt_0.1d'] * n / 100):d} of {n} | {o['adi_mean_m'] * 1000:6.1f} | {o['mssd_recall']:5.1f}"
    )


def main(folders):
    if not folders:
        sys.exit(__doc__)
    print("| run | split, masks, stage | AUC of ADD(-S) | ADD-S AUC | ADD-S < 2 cm | ADD(-S) < 0.1 d | mean ADD-S mm | MSSD recall |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for d in map(Path, folders):
        for split, sub in [("real", d / "real"), ("synthetic test", d)]:
            for masks in ["gt", "segmented"]:
                for stage, label in STAGES:
                    r = load(sub / f"eval_{stage}_{masks}" / "report.json")
                    if r is None:
                        continue
                    print(f"| {d.name} | {split}, {masks}, {label} | {row(r)} |")
    print()
    print("Real frames, GT masks, refined + ICP + turns: ADD(-S) per instance, mm")
    names = None
    for d in map(Path, folders):
        r = load(d / "real" / "eval_refined_turns_gt" / "report.json")
        if r is None:
            continue
        objs = sorted(r["objects"].items(), key=lambda kv: int(kv[0]))
        if names is None:
            names = [v["name"] for _, v in objs]
            print("| run | " + " | ".join(names) + " |")
            print("| --- |" + " ---: |" * len(names))
        cells = []
        for _, v in objs:
            m = v["adi_mean_m"] if v["ad_metric"] == "adi" else v["add_mean_m"]
            cells.append(f"{m * 1000:.0f}")
        print(f"| {d.name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
