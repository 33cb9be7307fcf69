"""Eager PyTorch timing of estimator + K refiner iterations, per stage (the Rust peer's baseline).

Run: /work/main/.venv/bin/python tools/reference/bench.py --preset paper-ycbv --threads 2
     [--fusion densefusion|intra|inter|v1|v2|v3] [--lambda X] [--batches 1,8] [--reps 10]
     [--warmup 2] [--iters 2] [--crop 160x160] [--json FILE]

Stages, timed with time.perf_counter inside torch.inference_mode(), models in eval mode:
  colour      PSPNet colour map + gather of the N chosen pixels         (est.colour)
  geom+mmcl   PoseNetFeat incl. the MMCL blocks of the fusion variant   (est.fuse)
  heads       r/t/c heads, object selection, best hypothesis -> pose    (est.heads + best_hypothesis)
  refine_k    one refinement step k (transform cloud, refiner, compose) (refine_step)
Each figure is the median over --reps repetitions (after --warmup), in ms for the whole batch and
per sample (divided by B).  "total" is the median of the per-repetition sums.  Peak RSS is
resource.getrusage(RUSAGE_SELF).ru_maxrss after each batch size (process-wide peak so far, so it
includes the weights and the earlier batch sizes).  Inputs come from make_case.make_inputs (seed 0),
weights are random (seed 0); timing does not depend on the values.
"""
import argparse
import json
import os
import resource
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cfnet  # noqa: E402
import make_case  # noqa: E402

STAGES = ["colour", "geom+mmcl", "heads"]


@torch.inference_mode()
def one_pass(est, ref, img, pts, ch, obj, iters):
    tm = {}
    t0 = time.perf_counter()
    emb = est.colour(img, ch)
    t1 = time.perf_counter()
    ap = est.fuse(pts, emb)
    t2 = time.perf_counter()
    r, t, c = est.heads(ap, obj)
    R, tt, _ = cfnet.best_hypothesis(r, t, c, pts)
    t3 = time.perf_counter()
    tm["colour"], tm["geom+mmcl"], tm["heads"] = t1 - t0, t2 - t1, t3 - t2
    for k in range(1, iters + 1):
        a = time.perf_counter()
        R, tt, _, _ = cfnet.refine_step(ref, pts, emb, obj, R, tt)
        tm[f"refine_{k}"] = time.perf_counter() - a
    tm["total"] = sum(tm.values())
    return tm


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="paper-ycbv", choices=sorted(cfnet.PRESETS))
    ap.add_argument("--fusion", default="densefusion", choices=cfnet.FUSIONS)
    ap.add_argument("--lambda", dest="lam", type=float, default=0.0)
    ap.add_argument("--threads", type=int, required=True)
    ap.add_argument("--batches", default="1,8")
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--iters", type=int, default=2)
    ap.add_argument("--crop", default="160x160")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    h, w = map(int, a.crop.lower().split("x"))
    p = cfnet.PRESETS[a.preset]
    est, ref = make_case.build_seeded(a.preset, a.fusion, "c", None, 0, a.lam)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, preset {a.preset} "
          f"(N={p.num_points}, {p.num_obj} obj), fusion {a.fusion}, crop {h}x{w}, "
          f"{a.iters} refiner iters, median of {a.reps} after {a.warmup} warm-up, "
          f"cpus {os.cpu_count()}, loadavg {os.getloadavg()[0]:.2f}")
    results = {}
    names = STAGES + [f"refine_{k}" for k in range(1, a.iters + 1)] + ["total"]
    for b in map(int, a.batches.split(",")):
        inputs = make_case.make_inputs(p, b, 0, h, w)
        for _ in range(a.warmup):
            one_pass(est, ref, *inputs, a.iters)
        runs = [one_pass(est, ref, *inputs, a.iters) for _ in range(a.reps)]
        med = {n: statistics.median(r[n] for r in runs) * 1e3 for n in names}
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        results[b] = {"ms_batch": med, "ms_per_sample": {n: v / b for n, v in med.items()},
                      "peak_rss_mib": rss}
        print(f"B={b}: peak RSS {rss:.0f} MiB (loadavg {os.getloadavg()[0]:.2f})")
        print(f"  {'stage':10s} {'ms/batch':>10s} {'ms/sample':>10s}")
        for n in names:
            print(f"  {n:10s} {med[n]:10.2f} {med[n] / b:10.2f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"args": vars(a), "torch": torch.__version__, "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
