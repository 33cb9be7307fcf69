#!/usr/bin/env python3
"""Where a demo folder's poses from segmented masks lose against the same weights with GT masks.

    scripts/seg_gap.py DEMO_FOLDER [STAGE]

STAGE is an evaluation of the folder (default `refined_turns`: refined + ICP + turns). Each GT
instance of the synthetic test split contributes max(0, 1 - e / 10 cm) / n AUC points of the
AUC of ADD(-S) (ADD-S for symmetric objects), e its error; the script sums, per bin of the IoU
between the instance's segmented mask (`seg_labels/`) and its GT visible mask, how many AUC
points the segmented masks lose against the GT masks, and lists the instances that lose most.
A missed instance (no segmented pixel of its class) loses its whole share.

Needs numpy and pillow (`pip install numpy pillow`).
"""

import csv
import json
import os
import sys

import numpy as np
from PIL import Image

BINS = [("missed", None), ("IoU < 0.8", 0.8), ("0.8-0.9", 0.9), ("0.9-0.95", 0.95), (">= 0.95", 1.01)]


def errors(run, stage, masks, symmetric):
    """(scene, image, object) -> ADD(-S) in metres (inf without an estimate)."""
    out = {}
    path = os.path.join(run, f"eval_{stage}_{masks}", "records.csv")
    for r in csv.DictReader(open(path)):
        key = (int(r["scene_id"]), int(r["im_id"]), int(r["obj_id"]))
        if key in out:
            raise SystemExit(f"{path}: object {key[2]} twice in scene {key[0]} image {key[1]}")
        out[key] = float(r["adi_m"] if key[2] in symmetric else r["add_m"])
    return out


def main():
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    run = sys.argv[1]
    stage = sys.argv[2] if len(sys.argv) > 2 else "refined_turns"
    info = json.load(open(os.path.join(run, "data", "models", "models_info.json")))
    symmetric = {
        int(k) for k, v in info.items() if v.get("symmetries_discrete") or v.get("symmetries_continuous")
    }
    seg, gt = errors(run, stage, "segmented", symmetric), errors(run, stage, "gt", symmetric)
    n = len(gt)
    share = lambda e: max(0.0, 1.0 - e / 0.1) * 100.0 / n
    bins = {name: [0, 0.0] for name, _ in BINS}
    rows = []
    for (scene, im, obj), e_gt in sorted(gt.items()):
        d = os.path.join(run, "data", "test", f"{scene:06d}")
        objs = [g["obj_id"] for g in json.load(open(os.path.join(d, "scene_gt.json")))[str(im)]]
        mask = np.array(Image.open(os.path.join(d, "mask_visib", f"{im:06d}_{objs.index(obj):06d}.png"))) > 0
        lab = np.array(Image.open(os.path.join(run, "seg_labels", f"{scene:06d}", f"{im:06d}.png"))) == obj
        iou = (mask & lab).sum() / max((mask | lab).sum(), 1)
        loss = share(e_gt) - share(seg.get((scene, im, obj), float("inf")))
        name = "missed" if not lab.any() else next(b for b, hi in BINS[1:] if iou < hi)
        bins[name][0] += 1
        bins[name][1] += loss
        recall = (mask & lab).sum() / max(mask.sum(), 1)
        rows.append((loss, scene, im, obj, iou, recall, seg.get((scene, im, obj)), e_gt))
    print(f"{run}, {stage}: {n} instances; AUC points lost with segmented masks, by mask IoU")
    for name, _ in BINS:
        c, l = bins[name]
        print(f"  {name:<10} {c:>4} instances {l:>6.2f} points")
    print(f"  {'all':<10} {n:>4} instances {sum(l for _, l in bins.values()):>6.2f} points")
    print("the instances that lose most: scene image object, IoU, recall, ADD(-S) cm segmented / GT")
    for loss, scene, im, obj, iou, recall, e_seg, e_gt in sorted(rows, reverse=True)[:10]:
        es = "-" if e_seg is None or e_seg == float("inf") else f"{100 * e_seg:.1f}"
        print(f"  {scene:>3} {im:>3} {obj:>3}  {iou:.2f} {recall:.2f}  {es:>5} / {100 * e_gt:.1f}  {loss:.2f}")


if __name__ == "__main__":
    main()
