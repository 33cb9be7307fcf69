"""Self-checks of the PyTorch reference.  Plain script: exits non-zero on the first failure.

Run: /work/main/.venv/bin/python tools/reference/test_reference.py

1. lambda = 0: every fusion variant gives bit-identical outputs to `densefusion` with the same
   shared weights (small preset, B = 1 and B = 2); lambda != 0 changes them (path exercised).
2. B = 2 row b equals a B = 1 run on sample b (per-sample object selection), to 1e-5.
3. MMCL block matches an explicit per-point loop of the paper's formulas.
4. Colour map: log-softmax (exp sums to 1), same H x W as the crop; 40x40 crop (5x5 PSP input).
5. make_case round trip: legacy .pth and safetensors (built-in writer) reload to the same tensors,
   and the .bin files reproduce the outputs.
"""
import json
import os
import struct
import sys
import tempfile
import zipfile

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cfnet  # noqa: E402
import make_case  # noqa: E402

KEYS = ["pred_r", "pred_t", "pred_c", "emb", "best_index", "best_pose", "refine_1_pose",
        "refined_pose"]


def outputs(est, ref, inputs):
    return make_case.run_case(est, ref, *inputs, iters=2)


def shared_densefusion(est_v, ref_v, preset):
    est, ref = cfnet.build(preset, "densefusion")
    est.load_state_dict({k: v for k, v in est_v.state_dict().items() if not cfnet.is_mmcl_key(k)})
    ref.load_state_dict({k: v for k, v in ref_v.state_dict().items() if not cfnet.is_mmcl_key(k)})
    return est.eval(), ref.eval()


def test_lambda_zero_identity():
    preset = "small"
    p = cfnet.PRESETS[preset]
    for b in (1, 2):
        inputs = make_case.make_inputs(p, b, 3, p.crop_h, p.crop_w)
        for fusion in cfnet.FUSIONS[1:]:
            est_v, ref_v = make_case.build_seeded(preset, fusion, "c", None, 7, 0.0)
            est_d, ref_d = shared_densefusion(est_v, ref_v, preset)
            ov, od = outputs(est_v, ref_v, inputs), outputs(est_d, ref_d, inputs)
            for k in KEYS:
                assert torch.equal(ov[k], od[k]), (fusion, b, k, (ov[k] - od[k]).abs().max())
            cfnet.set_lambdas(est_v, 0.5)
            cfnet.set_lambdas(ref_v, 0.5)
            on = outputs(est_v, ref_v, inputs)
            for k in ("pred_r", "pred_t", "pred_c", "refined_pose"):
                assert not torch.allclose(on[k], od[k], rtol=1e-4, atol=1e-6), (fusion, b, k)
            print(f"ok lambda=0 identity + lambda=0.5 differs: {fusion} B={b}")


def test_batch_rows():
    preset = "small"
    p = cfnet.PRESETS[preset]
    img, pts, ch, obj = make_case.make_inputs(p, 2, 11, p.crop_h, p.crop_w)
    obj = torch.tensor([[1], [3]])
    for fusion in ("densefusion", "v2"):
        est, ref = make_case.build_seeded(preset, fusion, "c", None, 1, 0.3)
        ob = outputs(est, ref, (img, pts, ch, obj))
        for i in range(2):
            o1 = outputs(est, ref, (img[i:i + 1], pts[i:i + 1], ch[i:i + 1], obj[i:i + 1]))
            for k in KEYS:
                assert torch.allclose(ob[k][i:i + 1], o1[k], rtol=1e-5, atol=1e-6), (fusion, i, k)
        print(f"ok B=2 rows == B=1 runs: {fusion}")


def test_mmcl_formula():
    torch.manual_seed(0)
    w, n = 8, 6
    for kind in ("intra", "inter", "par"):
        blk = cfnet.MMCLStage(kind, w, 2)
        with torch.no_grad():
            for name, prm in blk.named_parameters():
                if name.startswith("lambda_"):
                    prm.uniform_(0.2, 1.0)
        c, p = torch.randn(1, w, n), torch.randn(1, w, n)
        with torch.no_grad():
            c2, p2 = blk(c, p)
            lin = lambda conv, x: conv.weight[:, :, 0] @ x[0] + conv.bias[:, None]  # noqa: E731
            qc, kc, vc = (lin(m, c) for m in (blk.color.query, blk.color.key, blk.color.value))
            qp, kp, vp = (lin(m, p) for m in (blk.geometry.query, blk.geometry.key,
                                              blk.geometry.value))
            ac, apm = torch.zeros(n, n), torch.zeros(n, n)
            for i in range(n):
                ac[i] = torch.softmax(torch.stack([qc[:, i] @ kc[:, j] for j in range(n)]), 0)
                apm[i] = torch.softmax(torch.stack([qp[:, i] @ kp[:, j] for j in range(n)]), 0)
            ec, ep = c[0].clone(), p[0].clone()
            for i in range(n):
                cc = sum(ac[i, j] * vc[:, j] for j in range(n))  # C_A x C_V, row i
                pp = sum(apm[i, j] * vp[:, j] for j in range(n))
                pc = sum(apm[i, j] * vc[:, j] for j in range(n))  # P_A x C_V
                cp = sum(ac[i, j] * vp[:, j] for j in range(n))  # C_A x P_V
                if kind in ("intra", "par"):
                    ec[:, i] += blk.lambda_cc * cc
                    ep[:, i] += blk.lambda_pp * pp
                if kind in ("inter", "par"):
                    ec[:, i] += blk.lambda_pc * pc
                    ep[:, i] += blk.lambda_cp * cp
        assert torch.allclose(c2[0], ec, atol=1e-5) and torch.allclose(p2[0], ep, atol=1e-5), kind
    print("ok MMCL block == explicit formulas (intra, inter, par)")


def test_colour_map():
    torch.manual_seed(0)
    est, _ = cfnet.build("small")
    est.eval()
    for h, w in ((40, 40), (80, 120)):
        with torch.no_grad():
            m = est.cnn(torch.randn(1, 3, h, w) * 50)
        assert m.shape == (1, 32, h, w), m.shape
        assert torch.allclose(m.exp().sum(1), torch.ones(1, h, w), atol=1e-5)
    print("ok colour map: 32 x H x W log-probabilities")


def test_case_roundtrip():
    with tempfile.TemporaryDirectory() as d:
        out = make_case.main(["--preset", "small", "--fusion", "v3", "--batch", "2", "--seed", "5",
                              "--lambda", "0.25", "--safetensors", "builtin", "--out", d])
        case = json.load(open(os.path.join(d, "case.json")))
        for name, t in case["tensors"].items():
            dt = {"float32": torch.float32, "int64": torch.int64}[t["dtype"]]
            raw = bytearray(open(os.path.join(d, t["file"]), "rb").read())
            got = torch.frombuffer(raw, dtype=dt).view(t["shape"])
            if name in out:
                assert torch.equal(got, out[name]), name
        est, ref = make_case.build_seeded("small", "v3", "c", None, 5, 0.25)
        for name, m in (("estimator", est), ("refiner", ref)):
            sd = m.state_dict()
            assert not zipfile.is_zipfile(os.path.join(d, f"{name}.pth"))  # legacy format
            loaded = torch.load(os.path.join(d, f"{name}.pth"), weights_only=True)
            assert list(loaded) == list(sd)
            assert all(torch.equal(loaded[k], sd[k]) for k in sd)
            raw = open(os.path.join(d, f"{name}.safetensors"), "rb").read()
            hl = struct.unpack("<Q", raw[:8])[0]
            header = json.loads(raw[8:8 + hl])
            assert header["__metadata__"]["fusion"] == "v3"
            for k, v in sd.items():
                s, e = header[k]["data_offsets"]
                t = torch.frombuffer(bytearray(raw[8 + hl + s:8 + hl + e]), dtype=torch.float32)
                assert header[k]["shape"] == list(v.shape) and torch.equal(t.view(v.shape), v), k
        print("ok make_case round trip (.bin, legacy .pth, safetensors)")


if __name__ == "__main__":
    test_mmcl_formula()
    test_colour_map()
    test_batch_rows()
    test_lambda_zero_identity()
    test_case_roundtrip()
    print("ALL OK")
