"""Reference estimator and refiner losses (spec 9, 10): DenseFusion's lib/loss.py and
lib/loss_refiner.py, batch size 1 as there, with the compiled KNN replaced by a brute-force
search (squared Euclidean, ties to the lower index, as the KNN's CPU kernel).  Writes a random
case with the losses, the refiner inputs and the gradients, for the Rust test
``crates/cfpose-net/tests/loss.rs``.

Usage
-----
    /work/main/.venv/bin/python tools/reference/loss_ref.py --out DIR [--seed 0] [--n 12]
        [--m 9] [--sym 1,0,1] [--w 0.015]

The batch is the length of --sym (1 = symmetric object).  Batch elements are independent
samples; each runs through the batch-1 reference functions and the losses are summed before
backward, as DenseFusion's gradient accumulation does.

Files written to DIR: ``case.json`` and one ``<name>.bin`` per tensor (float64 or int64, C order,
little-endian, no header), in the format of make_case.py ("cfpose-loss-case/1").

Tensors (B batch, N points, M model points):
  inputs   pred_r (B,N,4) unnormalised (w,x,y,z); pred_t (B,N,3); pred_c (B,N,1) in (0,1);
           points (B,N,3); model_points (B,M,3); target (B,M,3); symmetric (B,) int64;
           dq (B,4), dt (B,3) a refiner delta per element
  estimator (refine = False)
           loss (B,); dis (B,); new_points (B,N,3); new_target (B,M,3);
           grad_r, grad_t, grad_c: d(sum_b loss_b)/d(pred_r, pred_t, pred_c)
  estimator (refine = True)
           loss_refine (B,); dis_refine (B,)
  refiner on (new_points, model_points, new_target)
           ref_dis (B,); ref_new_points (B,N,3); ref_new_target (B,M,3);
           grad_dq, grad_dt: d(sum_b ref_dis_b)/d(dq, dt)
"""

import argparse
import ctypes
import json
import os

import torch

_DT = {torch.float64: "float64", torch.int64: "int64"}
# Queries per chunk of the brute-force KNN (bounds the distance matrix).
KNN_CHUNK = 4096


def knn_1(ref, query):
    """1-based index of the nearest ``ref`` column for every ``query`` column, like
    ``KNearestNeighbor(1)(ref.unsqueeze(0), query.unsqueeze(0))`` on (3, M) and (3, Q)."""
    r = ref.t()  # (M, 3)
    q = query.t()  # (Q, 3)
    out = []
    for s in range(0, q.shape[0], KNN_CHUNK):
        d = ((q[s:s + KNN_CHUNK, None, :] - r[None, :, :]) ** 2).sum(-1)  # (chunk, M)
        out.append(d.argmin(1))  # first minimum: the lower index on ties
    return torch.cat(out).view(1, 1, -1) + 1


def quat_base(pred_r, bs, num_p):
    """DenseFusion's rotation matrices of normalised quaternions, (bs*num_p, 3, 3) row-major."""
    pred_r = pred_r / (torch.norm(pred_r, dim=2).view(bs, num_p, 1))
    q0, q1, q2, q3 = (pred_r[:, :, i] for i in range(4))
    base = torch.cat((
        (1.0 - 2.0 * (q2 ** 2 + q3 ** 2)).view(bs, num_p, 1),
        (2.0 * q1 * q2 - 2.0 * q0 * q3).view(bs, num_p, 1),
        (2.0 * q0 * q2 + 2.0 * q1 * q3).view(bs, num_p, 1),
        (2.0 * q1 * q2 + 2.0 * q3 * q0).view(bs, num_p, 1),
        (1.0 - 2.0 * (q1 ** 2 + q3 ** 2)).view(bs, num_p, 1),
        (-2.0 * q0 * q1 + 2.0 * q2 * q3).view(bs, num_p, 1),
        (-2.0 * q0 * q2 + 2.0 * q1 * q3).view(bs, num_p, 1),
        (2.0 * q0 * q1 + 2.0 * q2 * q3).view(bs, num_p, 1),
        (1.0 - 2.0 * (q1 ** 2 + q2 ** 2)).view(bs, num_p, 1),
    ), dim=2).contiguous().view(bs * num_p, 3, 3)
    return base


def loss_calculation(pred_r, pred_t, pred_c, target, model_points, points, w, refine, sym):
    """lib/loss.py loss_calculation for bs = 1 (``sym`` replaces ``idx in sym_list``)."""
    bs, num_p, _ = pred_c.size()
    num_point_mesh = model_points.shape[1]
    base = quat_base(pred_r, bs, num_p)
    ori_base = base
    base = base.contiguous().transpose(2, 1).contiguous()
    model_points = model_points.view(bs, 1, num_point_mesh, 3).repeat(1, num_p, 1, 1).view(
        bs * num_p, num_point_mesh, 3)
    target = target.view(bs, 1, num_point_mesh, 3).repeat(1, num_p, 1, 1).view(
        bs * num_p, num_point_mesh, 3)
    ori_target = target
    pred_t = pred_t.contiguous().view(bs * num_p, 1, 3)
    ori_t = pred_t
    points = points.contiguous().view(bs * num_p, 1, 3)
    pred_c = pred_c.contiguous().view(bs * num_p)

    pred = torch.add(torch.bmm(model_points, base), points + pred_t)

    if not refine and sym:
        target = target[0].transpose(1, 0).contiguous().view(3, -1)
        pred = pred.permute(2, 0, 1).contiguous().view(3, -1)
        inds = knn_1(target, pred.detach())
        target = torch.index_select(target, 1, inds.view(-1).detach() - 1)
        target = target.view(3, bs * num_p, num_point_mesh).permute(1, 2, 0).contiguous()
        pred = pred.view(3, bs * num_p, num_point_mesh).permute(1, 2, 0).contiguous()

    dis = torch.mean(torch.norm((pred - target), dim=2), dim=1)
    loss = torch.mean((dis * pred_c - w * torch.log(pred_c)), dim=0)

    pred_c = pred_c.view(bs, num_p)
    how_max, which_max = torch.max(pred_c, 1)
    dis = dis.view(bs, num_p)

    t = ori_t[which_max[0]] + points[which_max[0]]
    points = points.view(1, bs * num_p, 3)

    ori_base = ori_base[which_max[0]].view(1, 3, 3).contiguous()
    ori_t = t.repeat(bs * num_p, 1).contiguous().view(1, bs * num_p, 3)
    new_points = torch.bmm((points - ori_t), ori_base).contiguous()

    new_target = ori_target[0].view(1, num_point_mesh, 3).contiguous()
    ori_t = t.repeat(num_point_mesh, 1).contiguous().view(1, num_point_mesh, 3)
    new_target = torch.bmm((new_target - ori_t), ori_base).contiguous()

    return loss, dis[0][which_max[0]], new_points.detach(), new_target.detach()


def refiner_loss_calculation(pred_r, pred_t, target, model_points, points, sym):
    """lib/loss_refiner.py loss_calculation (``sym`` replaces ``idx in sym_list``)."""
    pred_r = pred_r.view(1, 1, -1)
    pred_t = pred_t.view(1, 1, -1)
    bs, num_p, _ = pred_r.size()
    num_input_points = len(points[0])
    num_point_mesh = model_points.shape[1]
    base = quat_base(pred_r, bs, num_p)
    ori_base = base
    base = base.contiguous().transpose(2, 1).contiguous()
    model_points = model_points.view(bs, 1, num_point_mesh, 3).repeat(1, num_p, 1, 1).view(
        bs * num_p, num_point_mesh, 3)
    target = target.view(bs, 1, num_point_mesh, 3).repeat(1, num_p, 1, 1).view(
        bs * num_p, num_point_mesh, 3)
    ori_target = target
    pred_t = pred_t.contiguous().view(bs * num_p, 1, 3)
    ori_t = pred_t

    pred = torch.add(torch.bmm(model_points, base), pred_t)

    if sym:
        target = target[0].transpose(1, 0).contiguous().view(3, -1)
        pred = pred.permute(2, 0, 1).contiguous().view(3, -1)
        inds = knn_1(target, pred.detach())
        target = torch.index_select(target, 1, inds.view(-1) - 1)
        target = target.view(3, bs * num_p, num_point_mesh).permute(1, 2, 0).contiguous()
        pred = pred.view(3, bs * num_p, num_point_mesh).permute(1, 2, 0).contiguous()

    dis = torch.mean(torch.norm((pred - target), dim=2), dim=1)

    t = ori_t[0]
    points = points.view(1, num_input_points, 3)

    ori_base = ori_base[0].view(1, 3, 3).contiguous()
    ori_t = t.repeat(bs * num_input_points, 1).contiguous().view(1, bs * num_input_points, 3)
    new_points = torch.bmm((points - ori_t), ori_base).contiguous()

    new_target = ori_target[0].view(1, num_point_mesh, 3).contiguous()
    ori_t = t.repeat(num_point_mesh, 1).contiguous().view(1, num_point_mesh, 3)
    new_target = torch.bmm((new_target - ori_t), ori_base).contiguous()

    return dis, new_points.detach(), new_target.detach()


def random_rotation(g, k):
    q = torch.randn(k, 4, generator=g, dtype=torch.float64)
    return quat_base(q.view(1, k, 4), 1, k)  # (k, 3, 3)


def make_inputs(seed, n, m, sym):
    """Poses near a ground truth, so the symmetric matching is not trivial."""
    g = torch.Generator().manual_seed(seed)
    b = len(sym)
    f = dict(dtype=torch.float64)
    model_points = (torch.rand(b, m, 3, generator=g, **f) - 0.5) * 0.2
    rot = random_rotation(g, b)
    trans = torch.tensor([0.0, 0.0, 0.8], **f) + 0.1 * torch.randn(b, 3, generator=g, **f)
    target = torch.bmm(model_points, rot.transpose(1, 2)) + trans[:, None, :]
    points = target[:, torch.randint(0, m, (n,), generator=g), :] + 0.01 * torch.randn(
        b, n, 3, generator=g, **f)
    pred_r = torch.randn(b, n, 4, generator=g, **f)
    pred_t = trans[:, None, :] - points + 0.03 * torch.randn(b, n, 3, generator=g, **f)
    pred_c = torch.sigmoid(torch.randn(b, n, 1, generator=g, **f))
    dq = torch.tensor([1.0, 0.0, 0.0, 0.0], **f) + 0.3 * torch.randn(b, 4, generator=g, **f)
    dt = 0.02 * torch.randn(b, 3, generator=g, **f)
    symmetric = torch.tensor([int(s) for s in sym], dtype=torch.int64)
    return dict(pred_r=pred_r, pred_t=pred_t, pred_c=pred_c, points=points,
                model_points=model_points, target=target, symmetric=symmetric, dq=dq, dt=dt)


def run(inp, w):
    b = inp["pred_r"].shape[0]
    pred_r = inp["pred_r"].clone().requires_grad_(True)
    pred_t = inp["pred_t"].clone().requires_grad_(True)
    pred_c = inp["pred_c"].clone().requires_grad_(True)
    out = {k: [] for k in ("loss", "dis", "new_points", "new_target", "loss_refine",
                           "dis_refine", "ref_dis", "ref_new_points", "ref_new_target")}
    total = 0.0
    for i in range(b):
        s = slice(i, i + 1)
        sym = bool(inp["symmetric"][i])
        args = (inp["target"][s], inp["model_points"][s], inp["points"][s], w)
        loss, dis, new_points, new_target = loss_calculation(
            pred_r[s], pred_t[s], pred_c[s], *args, False, sym)
        total = total + loss
        out["loss"].append(loss.detach().view(1))
        out["dis"].append(dis.detach().view(1))
        out["new_points"].append(new_points)
        out["new_target"].append(new_target)
        with torch.no_grad():
            loss_r, dis_r, _, _ = loss_calculation(
                pred_r[s], pred_t[s], pred_c[s], *args, True, sym)
        out["loss_refine"].append(loss_r.view(1))
        out["dis_refine"].append(dis_r.view(1))
    total.backward()
    dq = inp["dq"].clone().requires_grad_(True)
    dt = inp["dt"].clone().requires_grad_(True)
    ref_total = 0.0
    for i in range(b):
        dis, new_points, new_target = refiner_loss_calculation(
            dq[i], dt[i], out["new_target"][i], inp["model_points"][i:i + 1],
            out["new_points"][i], bool(inp["symmetric"][i]))
        ref_total = ref_total + dis.sum()
        out["ref_dis"].append(dis.detach().view(1))
        out["ref_new_points"].append(new_points)
        out["ref_new_target"].append(new_target)
    ref_total.backward()
    res = {k: torch.cat(v, 0) for k, v in out.items()}
    res.update(grad_r=pred_r.grad, grad_t=pred_t.grad, grad_c=pred_c.grad,
               grad_dq=dq.grad, grad_dt=dt.grad)
    return res


def _raw(t):
    t = t.detach().contiguous()
    return ctypes.string_at(t.data_ptr(), t.numel() * t.element_size())


def write_case(out_dir, tensors, meta):
    os.makedirs(out_dir, exist_ok=True)
    entries = {}
    for name, t in tensors.items():
        with open(os.path.join(out_dir, name + ".bin"), "wb") as f:
            f.write(_raw(t))
        entries[name] = {"file": name + ".bin", "dtype": _DT[t.dtype], "shape": list(t.shape)}
    meta = dict(meta, format="cfpose-loss-case/1", torch=torch.__version__, tensors=entries)
    with open(os.path.join(out_dir, "case.json"), "w") as f:
        json.dump(meta, f, indent=1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--m", type=int, default=9)
    ap.add_argument("--sym", default="1,0,1")
    ap.add_argument("--w", type=float, default=0.015)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    sym = [s.strip() == "1" for s in a.sym.split(",")]
    inp = make_inputs(a.seed, a.n, a.m, sym)
    res = run(inp, a.w)
    write_case(a.out, {**inp, **res}, dict(seed=a.seed, n=a.n, m=a.m, w=a.w, batch=len(sym)))


if __name__ == "__main__":
    main()
