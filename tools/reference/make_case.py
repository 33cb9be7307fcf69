"""Write a reference case: random (seeded) weights, fixed inputs and the reference outputs.

Usage
-----
    /work/main/.venv/bin/python tools/reference/make_case.py --preset small --fusion v2 \
        --batch 2 --seed 0 --lambda 0.5 --out /tmp/case_small_v2_b2

Options: --preset paper-ycbv|paper-lm|small, --fusion densefusion|intra|inter|v1|v2|v3,
--batch B, --seed S, --lambda X (value given to every MMCL lambda, default 0), --iters K (refiner
iterations, default 2), --crop HxW (default the preset's), --level c|b|both (MMCL placement, default c),
--attn-dim d (default 16), --safetensors auto|builtin|off (see below), --threads T.

Files written to DIR
--------------------
* ``estimator.pth``, ``refiner.pth``: ``state_dict()`` saved with
  ``torch.save(sd, f, _use_new_zipfile_serialization=False)`` (legacy format, like DenseFusion's
  released ``pose_model_*.pth`` / ``pose_refine_model_*.pth``).  Keys: spec 17.1, MMCL keys as in
  the cfnet.py docstring.
* ``estimator.safetensors``, ``refiner.safetensors``: the same tensors, same key names, F32.
  ``--safetensors auto`` (default) uses the ``safetensors`` package when importable, otherwise a
  built-in writer of the same format (8-byte LE header length, JSON header, padded with spaces to a
  multiple of 8, raw LE data; ``__metadata__`` holds preset/fusion/level/attn_dim); ``off`` skips.
* ``case.json`` and one ``<name>.bin`` per tensor.

case.json (format "cfpose-reference-case/1")::

    {
      "format": "cfpose-reference-case/1",
      "preset": "small", "fusion": "v2", "level": "c", "attn_dim": 16,
      "num_points": 100, "num_obj": 5, "batch": 2, "crop_h": 40, "crop_w": 40,
      "seed": 0, "lambda": 0.5, "refine_iters": 2, "torch": "2.11.0",
      "best_conf_margin": [top-1 minus top-2 pred_c per batch element],
      "weights": {"estimator_pth": "estimator.pth", "refiner_pth": "refiner.pth",
                  "estimator_safetensors": "estimator.safetensors" | null, "refiner_safetensors": ...},
      "tensors": {"<name>": {"file": "<name>.bin", "dtype": "float32" | "int64",
                             "shape": [d0, d1, ...]}, ...}
    }

Each ``.bin`` is the tensor in C (row-major) order, little-endian, no header: 4 bytes per element for
float32, 8 for int64; its size is prod(shape) * itemsize.

Tensors (B = batch, N = num_points).  Inputs:
    img (B,3,H,W) f32  crop: U[0,255) pixels normalised as spec 12.4 (values ~ -2 .. 1130);     points (B,N,3) f32 camera-frame cloud, metres (a 0.2 m box near z = 0.8)
    choose (B,1,N) i64 ascending indices into the row-major H*W crop;  obj (B,1) i64 0-based class
Outputs (estimator in eval mode, refiner in eval mode):
    pred_r (B,N,4) unnormalised quaternion (w,x,y,z);  pred_t (B,N,3) offsets;  pred_c (B,N,1)
    emb (B,32,N) gathered log-softmax colour embedding
    best_index (B,) i64 argmax of pred_c;  best_q (B,4) normalised quaternion of that point
    best_pose (B,4,4) [R(best_q) | points[i]+pred_t[i]; 0 0 0 1]
    refine_{k}_dq (B,4) raw refiner quaternion, refine_{k}_dt (B,3), refine_{k}_pose (B,4,4) pose
        after step k (k = 1..iters), composition T_k = T_{k-1} . [R(dq) | dt] (spec 8.3)
    refined_pose (B,4,4) = refine_{iters}_pose
All pose arithmetic is float32 in matrix form (no quaternion round trip).
Inputs are drawn from torch.Generator seeded with S+1 (weights: torch.manual_seed(S) before the
estimator is built, then the refiner).  Rows of different batch elements are independent samples.
"""

import argparse
import ctypes
import json
import os
import struct
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cfnet  # noqa: E402

_DT = {torch.float32: ("float32", "F32"), torch.int64: ("int64", "I64")}


def _raw(t):
    t = t.detach().contiguous()
    return ctypes.string_at(t.data_ptr(), t.numel() * t.element_size())


def write_safetensors(sd, path, metadata, use_package=True):
    if use_package:
        try:
            from safetensors.torch import save_file
            save_file({k: v.detach().contiguous() for k, v in sd.items()}, path, metadata=metadata)
            return "package"
        except ImportError:
            pass
    header, off = {"__metadata__": metadata}, 0
    for k, v in sd.items():
        n = v.numel() * v.element_size()
        header[k] = {"dtype": _DT[v.dtype][1], "shape": list(v.shape), "data_offsets": [off, off + n]}
        off += n
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for v in sd.values():
            f.write(_raw(v))
    return "builtin"


def make_inputs(preset, batch, seed, crop_h, crop_w):
    g = torch.Generator().manual_seed(seed + 1)
    n = preset.num_points
    # 0..255 pixels normalised like spec 12.4 (no /255), so the colour map varies across pixels
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    img = (torch.rand(batch, 3, crop_h, crop_w, generator=g) * 255.0 - mean) / std
    centre = torch.tensor([0.0, 0.0, 0.8]) + (torch.rand(batch, 1, 3, generator=g) - 0.5) * 0.2
    points = centre + (torch.rand(batch, n, 3, generator=g) - 0.5) * 0.2
    if n > crop_h * crop_w:
        raise SystemExit("crop has fewer pixels than N")
    choose = torch.stack([torch.sort(torch.randperm(crop_h * crop_w, generator=g)[:n]).values
                          for _ in range(batch)]).view(batch, 1, n).to(torch.int64)
    obj = torch.randint(0, preset.num_obj, (batch, 1), generator=g, dtype=torch.int64)
    return img, points, choose, obj


def conf_margin(pred_c):
    """Per batch element: top-1 minus top-2 confidence (how safely argmax picks best_index)."""
    top = torch.topk(pred_c.view(pred_c.shape[0], -1), 2, dim=1).values
    return (top[:, 0] - top[:, 1]).tolist()


def pose44(R, t):
    b = R.shape[0]
    T = torch.zeros(b, 4, 4)
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    T[:, 3, 3] = 1.0
    return T


@torch.no_grad()
def run_case(est, ref, img, points, choose, obj, iters):
    est.eval()
    ref.eval()
    pred_r, pred_t, pred_c, emb = est(img, points, choose, obj)
    R, t, idx = cfnet.best_hypothesis(pred_r, pred_t, pred_c, points)
    ar = torch.arange(pred_r.shape[0])
    q = pred_r[ar, idx]
    out = {"pred_r": pred_r, "pred_t": pred_t, "pred_c": pred_c, "emb": emb,
           "best_index": idx, "best_q": q / torch.norm(q, dim=1, keepdim=True),
           "best_pose": pose44(R, t)}
    for k in range(1, iters + 1):
        R, t, dq, dt = cfnet.refine_step(ref, points, emb, obj, R, t)
        out[f"refine_{k}_dq"] = dq
        out[f"refine_{k}_dt"] = dt
        out[f"refine_{k}_pose"] = pose44(R, t)
    out["refined_pose"] = pose44(R, t)
    return out


def build_seeded(preset, fusion, level, attn_dim, seed, lam):
    torch.manual_seed(seed)
    est, ref = cfnet.build(preset, fusion, level, attn_dim)
    cfnet.set_lambdas(est, lam)
    cfnet.set_lambdas(ref, lam)
    return est.eval(), ref.eval()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="small", choices=sorted(cfnet.PRESETS))
    ap.add_argument("--fusion", default="densefusion", choices=cfnet.FUSIONS)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lambda", dest="lam", type=float, default=0.0)
    ap.add_argument("--iters", type=int, default=2)
    ap.add_argument("--crop", default=None, help="HxW, multiples of 40 (default: preset's)")
    ap.add_argument("--level", default="c", choices=("b", "c", "both"))
    ap.add_argument("--attn-dim", type=int, default=None)
    ap.add_argument("--safetensors", default="auto", choices=("auto", "builtin", "off"))
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    preset = cfnet.PRESETS[a.preset]
    ch, cw = (preset.crop_h, preset.crop_w) if a.crop is None else map(int, a.crop.lower().split("x"))
    os.makedirs(a.out, exist_ok=True)

    est, ref = build_seeded(a.preset, a.fusion, a.level, a.attn_dim, a.seed, a.lam)
    img, points, choose, obj = make_inputs(preset, a.batch, a.seed, ch, cw)
    out = run_case(est, ref, img, points, choose, obj, a.iters)

    blk = est.feat.mmcl2 if est.feat.mmcl2 is not None else est.feat.mmcl1
    attn_dim = blk[0].color.query.out_channels if blk is not None else None
    meta = {"preset": a.preset, "fusion": a.fusion, "level": a.level, "attn_dim": str(attn_dim)}
    weights = {}
    for name, m in (("estimator", est), ("refiner", ref)):
        sd = m.state_dict()
        torch.save(sd, os.path.join(a.out, f"{name}.pth"), _use_new_zipfile_serialization=False)
        weights[f"{name}_pth"] = f"{name}.pth"
        st = None
        if a.safetensors != "off":
            st = f"{name}.safetensors"
            write_safetensors(sd, os.path.join(a.out, st), meta, a.safetensors == "auto")
        weights[f"{name}_safetensors"] = st

    tensors = {}
    for name, t in list({"img": img, "points": points, "choose": choose, "obj": obj}.items()) + \
            list(out.items()):
        fn = f"{name}.bin"
        with open(os.path.join(a.out, fn), "wb") as f:
            f.write(_raw(t))
        tensors[name] = {"file": fn, "dtype": _DT[t.dtype][0], "shape": list(t.shape)}
    case = {"format": "cfpose-reference-case/1", "preset": a.preset, "fusion": a.fusion,
            "level": a.level, "attn_dim": attn_dim, "num_points": preset.num_points,
            "num_obj": preset.num_obj, "batch": a.batch, "crop_h": ch, "crop_w": cw,
            "seed": a.seed, "lambda": a.lam, "refine_iters": a.iters,
            "torch": torch.__version__.split("+")[0],
            "best_conf_margin": [float(m) for m in conf_margin(out["pred_c"])],
            "weights": weights, "tensors": tensors}
    with open(os.path.join(a.out, "case.json"), "w") as f:
        json.dump(case, f, indent=1)
    print(f"wrote {a.out}: {a.preset}/{a.fusion} B={a.batch} lambda={a.lam} "
          f"refined t[0]={out['refined_pose'][0, :3, 3].tolist()}")
    return out


if __name__ == "__main__":
    main()
