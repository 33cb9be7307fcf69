"""Print parameter counts of the reference network and assert the DenseFusion ones (spec 17.2).

Run: /work/main/.venv/bin/python tools/reference/check_params.py
Also checks a few checkpoint key names of spec 17.1 and lists the MMCL key layout.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cfnet  # noqa: E402

EXPECT = {  # spec 17.2
    "paper-ycbv": (21_449_056, 1_941_331),
    "paper-lm": (21_440_800, 1_934_107),
}
EXPECT_BLOCKS = {  # spec 17.2 per-block rows, estimator
    "backbone": ("cnn.model.module.feats.", 11_166_912),
    "psp": ("cnn.model.module.psp.", 3_671_040),
    "up": ("cnn.model.module.up_", 2_544_003),
    "final": ("cnn.model.module.final.", 2_080),
    "classifier": ("cnn.model.module.classifier.", 71_189),
    "feat": ("feat.", 675_904),
}
KEYS = [
    "cnn.model.module.feats.conv1.weight",
    "cnn.model.module.feats.layer1.0.conv1.weight",
    "cnn.model.module.feats.layer4.1.conv2.weight",
    "cnn.model.module.feats.layer2.0.downsample.0.weight",
    "cnn.model.module.feats.layer4.0.downsample.0.weight",
    "cnn.model.module.psp.stages.3.1.weight",
    "cnn.model.module.psp.bottleneck.bias",
    "cnn.model.module.up_3.conv.1.weight",
    "cnn.model.module.up_1.conv.2.weight",
    "cnn.model.module.final.0.bias",
    "cnn.model.module.classifier.2.weight",
    "feat.conv6.weight", "feat.e_conv2.bias", "conv4_c.weight", "conv1_r.bias",
]


def main():
    ok = True
    for preset, (pe, pr) in EXPECT.items():
        est, ref = cfnet.build(preset)
        ne, nr = cfnet.count(est), cfnet.count(ref)
        print(f"{preset:11s} densefusion  PoseNet {ne:>12,}  PoseRefineNet {nr:>10,}")
        assert ne == pe, (preset, ne, pe)
        assert nr == pr, (preset, nr, pr)
        sd = est.state_dict()
        for k in KEYS:
            assert k in sd, k
        assert not any("downsample" in k for k in sd if ".layer1." in k)
        assert sd["feat.conv6.weight"].shape == (1024, 512, 1)
        assert ref.state_dict()["conv3_r.weight"].shape == (est.num_obj * 4, 128)
        if preset == "paper-ycbv":
            for name, (prefix, n) in EXPECT_BLOCKS.items():
                got = sum(v.numel() for k, v in est.named_parameters() if k.startswith(prefix))
                assert got == n, (name, got, n)
            heads = ne - sum(n for _, n in EXPECT_BLOCKS.values())
            assert heads == 3_317_928, heads
        for fusion in cfnet.FUSIONS[1:]:
            est, ref = cfnet.build(preset, fusion)
            me, mr = cfnet.count(est, mmcl=True), cfnet.count(ref, mmcl=True)
            assert cfnet.count(est, mmcl=False) == pe and cfnet.count(ref, mmcl=False) == pr
            print(f"{preset:11s} {fusion:12s} PoseNet {cfnet.count(est):>12,}  PoseRefineNet "
                  f"{cfnet.count(ref):>10,}  (MMCL {me:,} + {mr:,})")
    est, _ = cfnet.build("paper-ycbv", "v1")
    print("MMCL keys (v1, estimator):")
    for k, v in est.state_dict().items():
        if cfnet.is_mmcl_key(k):
            print(f"  {k:44s} {tuple(v.shape)}")
    print("OK" if ok else "FAIL")


if __name__ == "__main__":
    main()
