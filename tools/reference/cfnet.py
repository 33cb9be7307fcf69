"""Compact PyTorch reference of the Correlation Fusion (CF) network on DenseFusion.

Written from /work/shared/spec/reference_spec.md (sections in brackets below) and the CF paper
(Section III). It is the correctness and performance peer of the Rust implementation: same layers,
same parameter key names as DenseFusion's released checkpoints (spec 17.1), plus clearly named MMCL
keys.

Pieces
------
* ``PSPNet`` on the modified ResNet-18 [2]: no BatchNorm, bias-free backbone convs, output stride 8,
  layer3/layer4 dilated 2/4 except their first block, PSP bins 1/2/3/6 (adaptive avg pool, bilinear
  resize back with align_corners=False), bottleneck 2560->1024 + ReLU, Dropout2d(0.3), three x2
  bilinear (align_corners=True) + 3x3 conv + PReLU up-samplings with Dropout2d(0.15) between,
  final 1x1 conv 64->32 + LogSoftmax over channels. The unused classifier is built (its keys exist).
* Pixel gather [3]: emb = colour_map.view(B, 32, H*W).gather(2, choose.repeat(1, 32, 1)).
* ``PoseNetFeat`` [4] with the optional MMCL block [16], heads + per-object selection [5],
  best hypothesis [7], ``PoseRefineNet`` [8] and one refinement step [8.3] (``refine_step``).

MMCL (the CF part, spec 16.2 defaults, all *inferred*; names and arithmetic = the Rust model)
---------------------------------------------------------------------------------------------
* C = colour feature, P = geometry feature, both channel-first (B, W, N).  Default placement
  ``level='c'``: block ``mmcl2`` on g2/c2 (W = 128) right before pointfeat_2 = cat(g2', c2'), so
  conv5's input stays 256 wide; ``level='b'``: block ``mmcl1`` on g1/c1 (W = 64) before pointfeat_1
  (then conv2/e_conv2 consume the attended features); ``level='both'``: both blocks, own weights.
  The refiner gets the same block(s) at the same level with its own weights (Rust
  ``refiner_mmcl = true``, the paper presets' setting).
* Per stage, two ``ModalityAttention``s, ``color`` on C and ``geometry`` on P, each with three 1x1
  Conv1d with bias: ``query``, ``key`` (W -> d) and ``value`` (W -> W).  d = ``attn_dim``, default
  16 (Rust ``PAPER_ATTN_DIM``, at every level).  No scaling inside the softmax.
* A_C = softmax_rows(Q_C^T K_C) (B, N, N), A[i, j] = exp(q_i.k_j)/sum_j' exp(q_i.k_j');
  likewise A_P.  "A x V" in the paper's row-major notation is ``bmm(V, A^T)`` channel-first.
* Stage kinds (each stage computes its own A_C, A_P once and uses them for both of its updates):
    intra: C' = C + lambda_cc * bmm(V_C, A_C^T);  P' = P + lambda_pp * bmm(V_P, A_P^T)
    inter: C' = C + lambda_pc * bmm(V_C, A_P^T);  P' = P + lambda_cp * bmm(V_P, A_C^T)
    par  : C' = C + (lambda_cc * bmm(V_C, A_C^T) + lambda_pc * bmm(V_C, A_P^T))
           P' = P + (lambda_pp * bmm(V_P, A_P^T) + lambda_cp * bmm(V_P, A_C^T))
  (one residual, the two updates added: spec 16.2 "Fuse_V1").  Both outputs use the stage's
  *input* C and P (the updates of C and P inside one stage are simultaneous).
* Fusion variants -> stage list:
    densefusion: []            (no MMCL keys at all; exactly DenseFusion)
    intra: [intra]     inter: [inter]
    v1: [par, par]     (two stacked parallel stages, separate weights, 8 lambdas)
    v2: [inter, intra] (InterMCM then IntraMCM, as paper III-C and the figure; note the paper's
                        ablation paragraph states the opposite order -- we follow III-C / spec 16.1)
    v3: [intra, inter]
* Every lambda is a Parameter of shape (1,), initialised to 0, so every variant equals DenseFusion
  with lambda = 0 (bit-identical: the update is finite, 0*x = 0, C + 0 = C).

MMCL state_dict keys (estimator: prefix ``feat.``; refiner: prefix ``feat.`` of the refiner),
exactly the Rust VarStore names; L = 1 (level b) or 2 (level c), i = stage index 0..::

    feat.mmclL.{i}.{color,geometry}.{query,key,value}.weight   (out, in, 1)
    feat.mmclL.{i}.{color,geometry}.{query,key,value}.bias     (out,)
    feat.mmclL.{i}.lambda_cc / lambda_pp                       (1,)  intra and par stages
    feat.mmclL.{i}.lambda_pc / lambda_cp                       (1,)  inter and par stages

Batching: batch element b uses its own object index obj[b] (DenseFusion uses element 0 only, which
is the same computation for B = 1).  All crops in a batch have one common size H x W (callers pad or
resize to the largest crop of the batch; the reference itself only asserts equal sizes), N is fixed
by the preset.

Presets (``PRESETS``)
---------------------
  paper-ycbv : N = 1000, 21 objects, 2 refiner iterations, example crop 160 x 160
  paper-lm   : N =  500, 13 objects, 4 refiner iterations (LineMOD evaluation), crop 120 x 120
  small      : N =  100,  5 objects, 2 refiner iterations, crop 40 x 40.  Our own choice: every
               layer width is the paper's (so the code and key names are identical and only the
               head output widths num_obj*k and the pooling length N change); it just makes cases
               small and fast.  40 x 40 is the smallest legal crop (multiple of 40, spec 12.2); its
               5 x 5 PSP input exercises the overlapping adaptive-pool bins of the 6 x 6 stage.
  small-rs   : the Rust ``ModelConfig::small()`` exactly (crates/cfpose-net/src/model/config.rs):
               N = 200, 21 objects, ``SMALL_RS_WIDTHS`` (= Rust ``Widths::small()``), MMCL
               attn_dim 8, no auxiliary classifier; crop 80 x 80 (the small data config's).  Only
               tools/reference/bench_train.py uses it; the Rust parameter count is its check.

Widths (``Widths``): every layer width is a field; ``PAPER_WIDTHS`` (the default everywhere) builds
exactly the modules above, in the same order, so seeded weights of the paper/small presets are
unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

FUSIONS = ("densefusion", "intra", "inter", "v1", "v2", "v3")
_FUSION_BLOCKS = {
    "densefusion": (),
    "intra": ("intra",),
    "inter": ("inter",),
    "v1": ("par", "par"),
    "v2": ("inter", "intra"),
    "v3": ("intra", "inter"),
}


@dataclass(frozen=True)
class Widths:
    """Layer widths, the fields of the Rust ``Widths`` (``global_`` is Rust ``global``)."""
    backbone: tuple = (64, 128, 256, 512)   # conv1/layer1, layer2, layer3, layer4
    psp_bottleneck: int = 1024
    decoder: tuple = (256, 64, 64)          # up_1, up_2, up_3
    emb: int = 32                           # colour embedding (final conv)
    point: tuple = (64, 128)                # conv1/e_conv1, conv2/e_conv2
    global_: tuple = (512, 1024)            # conv5, conv6
    head: tuple = (640, 256, 128)           # estimator conv1-3_{r,t,c}
    refine_head: tuple = (512, 128)         # refiner conv1-2_{r,t}


PAPER_WIDTHS = Widths()
# Rust ``Widths::small()``.
SMALL_RS_WIDTHS = Widths(backbone=(16, 32, 64, 128), psp_bottleneck=256, decoder=(64, 32, 32),
                         emb=32, point=(32, 64), global_=(256, 512), head=(320, 128, 64),
                         refine_head=(256, 64))


@dataclass(frozen=True)
class Preset:
    name: str
    num_points: int
    num_obj: int
    refine_iters: int
    crop_h: int
    crop_w: int
    widths: Widths = PAPER_WIDTHS
    attn_dim: int | None = None  # None: PAPER_ATTN_DIM (or build()'s argument)
    aux_classifier: bool = True


PRESETS = {
    "paper-ycbv": Preset("paper-ycbv", 1000, 21, 2, 160, 160),
    "paper-lm": Preset("paper-lm", 500, 13, 4, 120, 120),
    "small": Preset("small", 100, 5, 2, 40, 40),
    "small-rs": Preset("small-rs", 200, 21, 2, 80, 80, SMALL_RS_WIDTHS, 8, False),
}


# --------------------------------------------------------------------------------------------
# Colour branch (spec 2)
# --------------------------------------------------------------------------------------------

def _conv3x3(cin, cout, stride=1, dilation=1):
    return nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False)


class BasicBlock(nn.Module):
    def __init__(self, cin, cout, stride=1, downsample=None, dilation=1):
        super().__init__()
        self.conv1 = _conv3x3(cin, cout, stride, dilation)
        self.conv2 = _conv3x3(cout, cout, 1, dilation)
        self.downsample = downsample

    def forward(self, x):
        out = F.relu(self.conv1(x))
        out = self.conv2(out)
        skip = x if self.downsample is None else self.downsample(x)
        return F.relu(out + skip)


class ResNet18Mod(nn.Module):
    """Modified ResNet-18 of spec 2.1 (returns layer4 and layer3 outputs)."""

    def __init__(self, widths=(64, 128, 256, 512)):
        super().__init__()
        w1, w2, w3, w4 = widths
        self.inplanes = w1
        self.conv1 = nn.Conv2d(3, w1, 7, stride=2, padding=3, bias=False)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self.layer1 = self._make_layer(w1, 2)
        self.layer2 = self._make_layer(w2, 2, stride=2)
        self.layer3 = self._make_layer(w3, 2, stride=1, dilation=2)
        self.layer4 = self._make_layer(w4, 2, stride=1, dilation=4)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                n = m.kernel_size[0] * m.kernel_size[1] * m.out_channels
                m.weight.data.normal_(0, math.sqrt(2.0 / n))

    def _make_layer(self, planes, blocks, stride=1, dilation=1):
        downsample = None
        if stride != 1 or self.inplanes != planes:
            downsample = nn.Sequential(nn.Conv2d(self.inplanes, planes, 1, stride=stride, bias=False))
        layers = [BasicBlock(self.inplanes, planes, stride, downsample)]  # first block: dilation 1
        self.inplanes = planes
        for _ in range(1, blocks):
            layers.append(BasicBlock(self.inplanes, planes, dilation=dilation))
        return nn.Sequential(*layers)

    def forward(self, x):
        x = F.relu(self.conv1(x))
        x = self.maxpool(x)
        x = self.layer1(x)
        x = self.layer2(x)
        x3 = self.layer3(x)
        x = self.layer4(x3)
        return x, x3


class PSPModule(nn.Module):
    def __init__(self, features=512, out_features=1024, sizes=(1, 2, 3, 6)):
        super().__init__()
        self.stages = nn.ModuleList(
            [nn.Sequential(nn.AdaptiveAvgPool2d((s, s)), nn.Conv2d(features, features, 1, bias=False))
             for s in sizes])
        self.bottleneck = nn.Conv2d(features * (len(sizes) + 1), out_features, 1)

    def forward(self, feats):
        h, w = feats.shape[2], feats.shape[3]
        priors = [F.interpolate(st(feats), size=(h, w), mode="bilinear", align_corners=False)
                  for st in self.stages] + [feats]
        return F.relu(self.bottleneck(torch.cat(priors, 1)))


class PSPUpsample(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True),
            nn.Conv2d(cin, cout, 3, padding=1),
            nn.PReLU(),
        )

    def forward(self, x):
        return self.conv(x)


class PSPNet(nn.Module):
    def __init__(self, n_classes=21, sizes=(1, 2, 3, 6), deep_features_size=256,
                 widths=PAPER_WIDTHS, aux_classifier=True):
        # psp_size (512) is widths.backbone[3]
        super().__init__()
        w = widths
        d1, d2, d3 = w.decoder
        self.feats = ResNet18Mod(w.backbone)
        self.psp = PSPModule(w.backbone[3], w.psp_bottleneck, sizes)
        self.drop_1 = nn.Dropout2d(p=0.3)
        self.up_1 = PSPUpsample(w.psp_bottleneck, d1)
        self.up_2 = PSPUpsample(d1, d2)
        self.up_3 = PSPUpsample(d2, d3)
        self.drop_2 = nn.Dropout2d(p=0.15)
        self.final = nn.Sequential(nn.Conv2d(d3, w.emb, 1), nn.LogSoftmax(dim=1))
        if aux_classifier:
            self.classifier = nn.Sequential(nn.Linear(deep_features_size, 256), nn.ReLU(),
                                            nn.Linear(256, n_classes))  # unused, keys only

    def forward(self, x):
        f, _ = self.feats(x)
        p = self.drop_1(self.psp(f))
        p = self.drop_2(self.up_1(p))
        p = self.drop_2(self.up_2(p))
        p = self.up_3(p)
        return self.final(p)


class DataParallelKeys(nn.Module):
    """Stands in for nn.DataParallel: only reproduces its ``module.`` key segment (spec 17.1)."""

    def __init__(self, module):
        super().__init__()
        self.module = module

    def forward(self, *a):
        return self.module(*a)


class ModifiedResnet(nn.Module):
    def __init__(self, widths=PAPER_WIDTHS, aux_classifier=True):
        super().__init__()
        self.model = DataParallelKeys(PSPNet(widths=widths, aux_classifier=aux_classifier))

    def forward(self, x):
        return self.model(x)


# --------------------------------------------------------------------------------------------
# MMCL (spec 16).  Module and parameter names are those of the Rust model
# (crates/cfpose-net/src/model/mmcl.rs), so one state_dict loads into either.
# --------------------------------------------------------------------------------------------

LAMBDA_INIT = 0.0
V1_STAGES = 2
PAPER_ATTN_DIM = 16
_LEVELS = {"b": ("mmcl1",), "c": ("mmcl2",), "both": ("mmcl1", "mmcl2")}


class ModalityAttention(nn.Module):
    """Q/K/V 1x1 projections of one modality: X (B, W, N) -> (A (B, N, N) row-softmaxed,
    V (B, W, N)).  Keys ``{query,key,value}.{weight,bias}``."""

    def __init__(self, width, attn_dim):
        super().__init__()
        self.query = nn.Conv1d(width, attn_dim, 1)
        self.key = nn.Conv1d(width, attn_dim, 1)
        self.value = nn.Conv1d(width, width, 1)

    def forward(self, x):
        energy = torch.bmm(self.query(x).transpose(1, 2), self.key(x))  # (B, N, N)
        return torch.softmax(energy, dim=-1), self.value(x)


def _attend(v, a):
    """update_i = sum_j A[i, j] v_j: V (B, W, N), A (B, N, N) -> (B, W, N)."""
    return torch.bmm(v, a.transpose(1, 2))


class MMCLStage(nn.Module):
    """One stage: ``color`` and ``geometry`` attentions (computed once, shared by both updates)
    and the lambdas of its kind (shape (1,), initialised to 0)."""

    LAMBDAS = {"intra": ("cc", "pp"), "inter": ("pc", "cp"), "par": ("cc", "pp", "pc", "cp")}

    def __init__(self, kind, width, attn_dim):
        super().__init__()
        assert kind in self.LAMBDAS
        self.kind = kind
        self.color = ModalityAttention(width, attn_dim)
        self.geometry = ModalityAttention(width, attn_dim)
        for s in self.LAMBDAS[kind]:
            setattr(self, f"lambda_{s}", nn.Parameter(torch.full((1,), LAMBDA_INIT)))

    def forward(self, c, p):
        a_c, c_v = self.color(c)
        a_p, p_v = self.geometry(p)
        if self.kind == "intra":
            return c + self.lambda_cc * _attend(c_v, a_c), p + self.lambda_pp * _attend(p_v, a_p)
        if self.kind == "inter":
            return c + self.lambda_pc * _attend(c_v, a_p), p + self.lambda_cp * _attend(p_v, a_c)
        dc = self.lambda_cc * _attend(c_v, a_c) + self.lambda_pc * _attend(c_v, a_p)
        dp = self.lambda_pp * _attend(p_v, a_p) + self.lambda_cp * _attend(p_v, a_c)
        return c + dc, p + dp


def _make_mmcl(fusion, width, attn_dim):
    """The stages of ``fusion`` as a ModuleList (keys ``{i}.…``), or None for densefusion."""
    if fusion not in _FUSION_BLOCKS:
        raise ValueError(f"unknown fusion {fusion!r}; expected one of {FUSIONS}")
    kinds = _FUSION_BLOCKS[fusion]
    if not kinds:
        return None
    return nn.ModuleList([MMCLStage(k, width, attn_dim or PAPER_ATTN_DIM) for k in kinds])


def _check_level(level):
    if level not in _LEVELS:
        raise ValueError("level must be 'b' (g1/c1, 64 wide), 'c' (g2/c2, 128 wide) or 'both'")


def set_lambdas(model, value):
    """Set every MMCL lambda of ``model`` (estimator or refiner) to ``value``."""
    with torch.no_grad():
        for name, p in model.named_parameters():
            if ".lambda_" in name:
                p.fill_(value)


def is_mmcl_key(name):
    """Whether a state_dict key belongs to an MMCL block (``….mmcl1.…`` / ``….mmcl2.…``)."""
    return ".mmcl1." in name or ".mmcl2." in name


# --------------------------------------------------------------------------------------------
# Dense fusion, heads, refiner (spec 4, 5, 8)
# --------------------------------------------------------------------------------------------

class _FeatBase(nn.Module):
    def __init__(self, num_points, conv5_in, fusion, level, attn_dim, widths=PAPER_WIDTHS):
        super().__init__()
        _check_level(level)
        (p1, p2), (g1, g2) = widths.point, widths.global_
        self.conv1 = nn.Conv1d(3, p1, 1)
        self.conv2 = nn.Conv1d(p1, p2, 1)
        self.e_conv1 = nn.Conv1d(widths.emb, p1, 1)
        self.e_conv2 = nn.Conv1d(p1, p2, 1)
        self.conv5 = nn.Conv1d(conv5_in, g1, 1)
        self.conv6 = nn.Conv1d(g1, g2, 1)
        self.ap1 = nn.AvgPool1d(num_points)
        self.num_points = num_points
        self.global_dim = g2
        self.level = level
        here = _LEVELS[level]
        self.mmcl1 = _make_mmcl(fusion, p1, attn_dim) if "mmcl1" in here else None
        self.mmcl2 = _make_mmcl(fusion, p2, attn_dim) if "mmcl2" in here else None

    @staticmethod
    def _mmcl(stages, emb, x):
        for stage in stages or ():
            emb, x = stage(emb, x)  # C = colour (emb side), P = geometry (x side)
        return emb, x

    def _trunk(self, x, emb):
        x = F.relu(self.conv1(x))
        emb = F.relu(self.e_conv1(emb))
        emb, x = self._mmcl(self.mmcl1, emb, x)
        pointfeat_1 = torch.cat((x, emb), dim=1)
        x = F.relu(self.conv2(x))
        emb = F.relu(self.e_conv2(emb))
        emb, x = self._mmcl(self.mmcl2, emb, x)
        pointfeat_2 = torch.cat((x, emb), dim=1)
        return pointfeat_1, pointfeat_2


class PoseNetFeat(_FeatBase):
    def __init__(self, num_points, fusion="densefusion", level="c", attn_dim=None,
                 widths=PAPER_WIDTHS):
        super().__init__(num_points, 2 * widths.point[1], fusion, level, attn_dim, widths)

    def forward(self, x, emb):
        pointfeat_1, pointfeat_2 = self._trunk(x, emb)
        h = F.relu(self.conv5(pointfeat_2))
        h = F.relu(self.conv6(h))
        ap_x = self.ap1(h).view(-1, self.global_dim, 1).repeat(1, 1, self.num_points)
        return torch.cat([pointfeat_1, pointfeat_2, ap_x], 1)


class PoseRefineNetFeat(_FeatBase):
    def __init__(self, num_points, fusion="densefusion", level="c", attn_dim=None,
                 widths=PAPER_WIDTHS):
        super().__init__(num_points, 2 * sum(widths.point), fusion, level, attn_dim, widths)

    def forward(self, x, emb):
        pointfeat_1, pointfeat_2 = self._trunk(x, emb)
        pointfeat_3 = torch.cat([pointfeat_1, pointfeat_2], 1)
        h = F.relu(self.conv5(pointfeat_3))
        h = F.relu(self.conv6(h))
        return self.ap1(h).view(-1, self.global_dim)


def _select(t, obj):
    """t: (B, num_obj, ...) -> (B, ...) with element b taking its own object obj[b]."""
    b = t.shape[0]
    return t[torch.arange(b), obj.reshape(b)]


class PoseNet(nn.Module):
    """Estimator. forward(img (B,3,H,W), x (B,N,3), choose (B,1,N) int64, obj (B,1) int64) ->
    pred_r (B,N,4), pred_t (B,N,3), pred_c (B,N,1), emb (B,32,N)."""

    def __init__(self, num_points, num_obj, fusion="densefusion", level="c", attn_dim=None,
                 widths=PAPER_WIDTHS, aux_classifier=True):
        super().__init__()
        self.num_points = num_points
        self.num_obj = num_obj
        self.cnn = ModifiedResnet(widths, aux_classifier)
        self.feat = PoseNetFeat(num_points, fusion, level, attn_dim, widths)
        d = 2 * sum(widths.point) + widths.global_[1]  # 1408 at paper widths
        h1, h2, h3 = widths.head
        self.conv1_r = nn.Conv1d(d, h1, 1)
        self.conv1_t = nn.Conv1d(d, h1, 1)
        self.conv1_c = nn.Conv1d(d, h1, 1)
        self.conv2_r = nn.Conv1d(h1, h2, 1)
        self.conv2_t = nn.Conv1d(h1, h2, 1)
        self.conv2_c = nn.Conv1d(h1, h2, 1)
        self.conv3_r = nn.Conv1d(h2, h3, 1)
        self.conv3_t = nn.Conv1d(h2, h3, 1)
        self.conv3_c = nn.Conv1d(h2, h3, 1)
        self.conv4_r = nn.Conv1d(h3, num_obj * 4, 1)
        self.conv4_t = nn.Conv1d(h3, num_obj * 3, 1)
        self.conv4_c = nn.Conv1d(h3, num_obj * 1, 1)

    # stages are separate methods so bench.py can time them
    def colour(self, img, choose):
        out_img = self.cnn(img)
        bs, di = out_img.shape[0], out_img.shape[1]
        emb = out_img.view(bs, di, -1)
        return torch.gather(emb, 2, choose.repeat(1, di, 1)).contiguous()

    def fuse(self, x, emb):
        return self.feat(x.transpose(2, 1).contiguous(), emb)

    def heads(self, ap_x, obj):
        bs, n = ap_x.shape[0], self.num_points
        rx = F.relu(self.conv1_r(ap_x))
        tx = F.relu(self.conv1_t(ap_x))
        cx = F.relu(self.conv1_c(ap_x))
        rx = F.relu(self.conv2_r(rx))
        tx = F.relu(self.conv2_t(tx))
        cx = F.relu(self.conv2_c(cx))
        rx = F.relu(self.conv3_r(rx))
        tx = F.relu(self.conv3_t(tx))
        cx = F.relu(self.conv3_c(cx))
        rx = self.conv4_r(rx).view(bs, self.num_obj, 4, n)
        tx = self.conv4_t(tx).view(bs, self.num_obj, 3, n)
        cx = torch.sigmoid(self.conv4_c(cx)).view(bs, self.num_obj, 1, n)
        out_r = _select(rx, obj).transpose(2, 1).contiguous()
        out_t = _select(tx, obj).transpose(2, 1).contiguous()
        out_c = _select(cx, obj).transpose(2, 1).contiguous()
        return out_r, out_t, out_c

    def forward(self, img, x, choose, obj):
        assert x.shape[1] == self.num_points and choose.shape[-1] == self.num_points
        emb = self.colour(img, choose)
        ap_x = self.fuse(x, emb)
        r, t, c = self.heads(ap_x, obj)
        return r, t, c, emb.detach()


class PoseRefineNet(nn.Module):
    """Refiner. forward(x (B,N,3), emb (B,32,N), obj (B,1)) -> delta_q (B,4), delta_t (B,3)."""

    def __init__(self, num_points, num_obj, fusion="densefusion", level="c", attn_dim=None,
                 widths=PAPER_WIDTHS):
        super().__init__()
        self.num_points = num_points
        self.num_obj = num_obj
        self.feat = PoseRefineNetFeat(num_points, fusion, level, attn_dim, widths)
        g, (h1, h2) = widths.global_[1], widths.refine_head
        self.conv1_r = nn.Linear(g, h1)
        self.conv1_t = nn.Linear(g, h1)
        self.conv2_r = nn.Linear(h1, h2)
        self.conv2_t = nn.Linear(h1, h2)
        self.conv3_r = nn.Linear(h2, num_obj * 4)
        self.conv3_t = nn.Linear(h2, num_obj * 3)

    def forward(self, x, emb, obj):
        bs = x.shape[0]
        ap_x = self.feat(x.transpose(2, 1).contiguous(), emb)
        rx = F.relu(self.conv1_r(ap_x))
        tx = F.relu(self.conv1_t(ap_x))
        rx = F.relu(self.conv2_r(rx))
        tx = F.relu(self.conv2_t(tx))
        rx = self.conv3_r(rx).view(bs, self.num_obj, 4)
        tx = self.conv3_t(tx).view(bs, self.num_obj, 3)
        return _select(rx, obj), _select(tx, obj)


# --------------------------------------------------------------------------------------------
# Poses (spec 6, 7, 8.3).  All float32, matrix form (no quaternion round trip).
# --------------------------------------------------------------------------------------------

def quat_to_mat(q):
    """q (..., 4) = (w, x, y, z), any norm -> R (..., 3, 3) of q/|q| (spec 6 table)."""
    q = q / torch.norm(q, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    r = torch.stack([
        1 - 2 * (y * y + z * z), 2 * x * y - 2 * w * z, 2 * w * y + 2 * x * z,
        2 * x * y + 2 * w * z, 1 - 2 * (x * x + z * z), -2 * w * x + 2 * y * z,
        -2 * w * y + 2 * x * z, 2 * w * x + 2 * y * z, 1 - 2 * (x * x + y * y),
    ], dim=-1)
    return r.view(*q.shape[:-1], 3, 3)


def best_hypothesis(pred_r, pred_t, pred_c, points):
    """-> R (B,3,3), t (B,3), index (B,) of argmax_i c_i (first maximum), per spec 7."""
    bs = pred_c.shape[0]
    idx = torch.argmax(pred_c.view(bs, -1), dim=1)
    ar = torch.arange(bs)
    q = pred_r[ar, idx]
    t = points[ar, idx] + pred_t[ar, idx]
    return quat_to_mat(q), t, idx


def refine_step(refiner, points, emb, obj, R, t):
    """One step of spec 8.3: p' = R^T (p - t) (row form (p - t) R), run refiner, compose
    R_new = R dR, t_new = R dt + t.  Returns (R_new, t_new, dq, dt)."""
    new_points = torch.bmm(points - t.unsqueeze(1), R)
    dq, dt = refiner(new_points, emb, obj)
    dR = quat_to_mat(dq)
    R_new = torch.bmm(R, dR)
    t_new = torch.bmm(R, dt.unsqueeze(2)).squeeze(2) + t
    return R_new, t_new, dq, dt


def build(preset, fusion="densefusion", level="c", attn_dim=None):
    """Estimator and refiner of ``preset`` (a name or a ``Preset``); ``attn_dim`` None takes the
    preset's (itself None = PAPER_ATTN_DIM)."""
    p = PRESETS[preset] if isinstance(preset, str) else preset
    attn_dim = attn_dim if attn_dim is not None else p.attn_dim
    est = PoseNet(p.num_points, p.num_obj, fusion, level, attn_dim, p.widths, p.aux_classifier)
    ref = PoseRefineNet(p.num_points, p.num_obj, fusion, level, attn_dim, p.widths)
    return est, ref


def count(model, mmcl=None):
    """Parameter count; mmcl=False excludes MMCL params, True counts only them."""
    total = 0
    for n, p in model.named_parameters():
        is_m = is_mmcl_key(n)
        if mmcl is None or mmcl == is_m:
            total += p.numel()
    return total
