"""Eager PyTorch timing of one estimator training step (the Rust train_step bench's peer).

Run: /work/main/.venv/bin/python tools/reference/bench_train.py --threads 2
     [--presets small,paper-lm] [--fusion v2] [--batches 1,8] [--cases add,adds]
     [--reps-small 10] [--reps-lm 5] [--warmup 1] [--m-small 200] [--m-lm 500] [--json FILE]

The Rust bench ``cargo bench -p cfpose-net --bench train_step`` runs this script right after its
own figures with the same settings, and prints the ratios.

One step, as the reference trains the estimator (spec 9, 11), models in train mode (dropout on):
  forward   PoseNet(img (B,3,H,W), points (B,N,3), choose (B,1,N), obj (B,1))       (cfnet)
  loss      loss_ref.loss_calculation per batch element (it is batch-1 code, like DenseFusion's
            lib/loss.py), w = 0.015, refine = False, summed over the batch: exactly the
            reference's gradient accumulation over B samples, with one backward
  backward  opt.zero_grad() (PyTorch's default set_to_none) + total.backward()
  adam      torch.optim.Adam(lr=1e-4, defaults), opt.step()
Cases: ``add`` = every element non-symmetric (ordered ADD); ``adds`` = every element symmetric
(ADD-S: loss_ref's brute-force 1-NN over all N*M predicted points, the stand-in for DenseFusion's
compiled KNN; the Rust loss uses a k-d tree there).

Presets (the Rust names): ``small`` = cfnet ``small-rs`` (the Rust ModelConfig::small() widths,
N = 200, 21 objects, attn_dim 8, no aux classifier), crop 80x80, M = --m-small model points;
``paper-lm`` = cfnet ``paper-lm`` (N = 500, 13 objects), crop 120x120, M = --m-lm.  MMCL lambdas
stay at their initial 0 (the value does not change the work done).

Inputs (seed 0, same recipe as the Rust bench; timing does not depend on the values):
img ~ N(0, 1); model points U(-0.1, 0.1)^3; target = model points under a random rotation and a
translation near z = 0.8; points = N target points (random indices) + 1 cm noise; choose = N
sorted distinct pixels (shared by the batch); obj uniform over the classes.

Each figure is the median over the repetitions after the warm-up, per sample (batch time / B), in
ms; "total" is the median of the per-step sums.  Besides the tables, one machine-readable line per
(preset, B, case):
  RESULT preset=P batch=B case=C threads=T ms_per_sample=X forward=.. loss=.. backward=.. adam=..
and one per preset: ``PARAMS preset=P fusion=F estimator=COUNT``.

``--serve`` (what the Rust bench uses): no tables; commands on stdin, one per line, so that the
Rust bench can alternate Rust and PyTorch steps one by one (both then see the same machine load):
  build PRESET FUSION THREADS M   -> ``PARAMS preset=P fusion=F estimator=COUNT``
  inputs B                        -> ``OK``
  step CASE                       -> ``STEP forward=S loss=S backward=S adam=S`` (seconds, batch)
  quit
"""
import argparse
import json
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cfnet  # noqa: E402
import loss_ref  # noqa: E402

# Rust preset name -> (cfnet preset, crop)
PRESETS = {"small": ("small-rs", 80), "paper-lm": ("paper-lm", 120)}
PARTS = ["forward", "loss", "backward", "adam"]
W = 0.015
LR = 1e-4


def make_inputs(g, p, b, m, crop):
    n = p.num_points
    img = torch.randn(b, 3, crop, crop, generator=g)
    model_points = (torch.rand(b, m, 3, generator=g) - 0.5) * 0.2
    rot = cfnet.quat_to_mat(torch.randn(b, 4, generator=g))  # (B, 3, 3)
    trans = torch.tensor([0.0, 0.0, 0.8]) + 0.1 * torch.randn(b, 3, generator=g)
    target = torch.bmm(model_points, rot.transpose(1, 2)) + trans[:, None, :]
    idx = torch.randint(0, m, (n,), generator=g)
    points = target[:, idx, :] + 0.01 * torch.randn(b, n, 3, generator=g)
    choose = torch.sort(torch.randperm(crop * crop, generator=g)[:n]).values
    choose = choose.view(1, 1, n).repeat(b, 1, 1).to(torch.int64)
    obj = torch.randint(0, p.num_obj, (b, 1), generator=g, dtype=torch.int64)
    return img, points, choose, obj, model_points, target


def step(est, opt, inputs, sym):
    img, points, choose, obj, model_points, target = inputs
    b = img.shape[0]
    t0 = time.perf_counter()
    pred_r, pred_t, pred_c, _emb = est(img, points, choose, obj)
    t1 = time.perf_counter()
    total = 0.0
    for i in range(b):
        s = slice(i, i + 1)
        loss, _dis, _new_points, _new_target = loss_ref.loss_calculation(
            pred_r[s], pred_t[s], pred_c[s], target[s], model_points[s], points[s], W, False,
            sym)
        total = total + loss
    t2 = time.perf_counter()
    opt.zero_grad()
    total.backward()
    t3 = time.perf_counter()
    opt.step()
    t4 = time.perf_counter()
    return {"forward": t1 - t0, "loss": t2 - t1, "backward": t3 - t2, "adam": t4 - t3,
            "total": t4 - t0}


def build(preset, fusion, threads):
    """Seeded estimator in train mode and its Adam; (est, opt, cfnet preset, crop)."""
    ref_name, crop = PRESETS[preset]
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    est, _ = cfnet.build(ref_name, fusion)
    est.train()
    return est, torch.optim.Adam(est.parameters(), lr=LR), cfnet.PRESETS[ref_name], crop


def serve():
    est = opt = p = crop = inputs = None
    m = 0
    g = torch.Generator()
    for line in sys.stdin:
        cmd = line.split()
        if not cmd:
            continue
        if cmd[0] == "build":
            preset, fusion, threads, m = cmd[1], cmd[2], int(cmd[3]), int(cmd[4])
            est = opt = inputs = None
            est, opt, p, crop = build(preset, fusion, threads)
            g = torch.Generator().manual_seed(0)
            print(f"PARAMS preset={preset} fusion={fusion} estimator={cfnet.count(est)}")
        elif cmd[0] == "inputs":
            inputs = None
            inputs = make_inputs(g, p, int(cmd[1]), m, crop)
            print("OK")
        elif cmd[0] == "step":
            r = step(est, opt, inputs, {"add": False, "adds": True}[cmd[1]])
            print("STEP " + " ".join(f"{k}={r[k]:.9f}" for k in PARTS))
        elif cmd[0] == "quit":
            break
        else:
            raise SystemExit(f"bench_train.py --serve: unknown command {line!r}")
        sys.stdout.flush()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--serve", action="store_true", help="command mode for the Rust bench")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--presets", default="small,paper-lm")
    ap.add_argument("--fusion", default="v2", choices=cfnet.FUSIONS)
    ap.add_argument("--batches", default="1,8")
    ap.add_argument("--cases", default="add,adds")
    ap.add_argument("--reps-small", type=int, default=10)
    ap.add_argument("--reps-lm", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--m-small", type=int, default=200)
    ap.add_argument("--m-lm", type=int, default=500)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    if a.serve:
        serve()
        return
    if a.threads is None:
        ap.error("--threads is required")
    results = []
    for preset in a.presets.split(","):
        m = a.m_small if preset == "small" else a.m_lm
        reps = a.reps_small if preset == "small" else a.reps_lm
        est, opt, p, crop = build(preset, a.fusion, a.threads)
        n_par = cfnet.count(est)
        print(f"PyTorch {torch.__version__} eager, threads {torch.get_num_threads()}, {preset} "
              f"(cfnet {PRESETS[preset][0]}: N={p.num_points}, {p.num_obj} obj), fusion "
              f"{a.fusion}, crop {crop}x{crop}, M={m}, estimator params {n_par:,}, median of "
              f"{reps} after {a.warmup} warm-up, loadavg {os.getloadavg()[0]:.2f}")
        print(f"PARAMS preset={preset} fusion={a.fusion} estimator={n_par}")
        g = torch.Generator().manual_seed(0)
        for b in map(int, a.batches.split(",")):
            inputs = make_inputs(g, p, b, m, crop)
            for case in a.cases.split(","):
                sym = {"add": False, "adds": True}[case]
                for _ in range(a.warmup):
                    step(est, opt, inputs, sym)
                runs = [step(est, opt, inputs, sym) for _ in range(reps)]
                med = {k: statistics.median(r[k] for r in runs) * 1e3 / b
                       for k in PARTS + ["total"]}
                spread = (min(r["total"] for r in runs) * 1e3 / b,
                          max(r["total"] for r in runs) * 1e3 / b)
                print(f"  B={b} {case:4s}: {med['total']:8.2f} ms/sample "
                      f"({1e3 / med['total']:7.2f} samples/s; min {spread[0]:.2f}, max "
                      f"{spread[1]:.2f}) | forward {med['forward']:.2f} | loss {med['loss']:.2f} "
                      f"| backward {med['backward']:.2f} | adam {med['adam']:.2f} "
                      f"(loadavg {os.getloadavg()[0]:.2f})")
                print(f"RESULT preset={preset} batch={b} case={case} threads={a.threads} "
                      f"ms_per_sample={med['total']:.4f} "
                      + " ".join(f"{k}={med[k]:.4f}" for k in PARTS), flush=True)
                results.append({"preset": preset, "batch": b, "case": case,
                                "threads": a.threads, "ms_per_sample": med, "reps": reps})
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"args": vars(a), "torch": torch.__version__, "results": results}, f,
                      indent=1)


if __name__ == "__main__":
    main()
