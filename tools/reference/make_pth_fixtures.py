"""Write the small PyTorch checkpoints that `crates/cfpose-net/tests/pth.rs` reads.

Run from the repository root with the project's virtualenv (torch, no numpy needed):

    .venv/bin/python tools/reference/make_pth_fixtures.py

Writes into `crates/cfpose-net/tests/fixtures/pth/`:

* `tiny_legacy.pth`, `tiny_zip.pth`: the OrderedDict state_dict of a tiny conv + linear + PReLU
  module wrapped in `nn.DataParallel` (keys `module.*`, as DenseFusion's released files have),
  saved in the legacy (pre-1.6, `_use_new_zipfile_serialization=False`) and the zip layout;
* `views_legacy.pth`, `views_zip.pth`: a plain dict with a transpose (non-contiguous), a slice view
  sharing its base's storage, an `nn.Parameter`, a 0-d tensor, an empty tensor and one tensor of
  each supported dtype (float64, float16, bfloat16, int64, int32, int16, int8, uint8, bool);
* `wrapped_zip.pth`: `{'epoch': 7, 'best': 0.25, 'state_dict': <the tiny state_dict>}`;
* `expected.json`: per file, each key's shape, stride, storage offset, dtype and flattened
  (row-major) values, so the Rust test needs no Python.
"""

import collections
import json
import os

import torch
from torch import nn

OUT_DIR = os.path.join("crates", "cfpose-net", "tests", "fixtures", "pth")
SEED = 0


class Tiny(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 4, kernel_size=3)
        self.prelu = nn.PReLU()
        self.fc = nn.Linear(6, 5)


def dtype_name(dtype):
    return str(dtype).removeprefix("torch.")


def describe(t):
    flat = t.detach().contiguous().reshape(-1)
    if t.dtype == torch.bool:
        values = [bool(v) for v in flat.tolist()]
    elif t.dtype.is_floating_point:
        values = [float(v) for v in flat.double().tolist()]
    else:
        values = [int(v) for v in flat.tolist()]
    return {
        "shape": list(t.shape),
        "stride": list(t.stride()),
        "storage_offset": t.storage_offset(),
        "dtype": dtype_name(t.dtype),
        "values": values,
    }


def tiny_state_dict():
    torch.manual_seed(SEED)
    sd = nn.DataParallel(Tiny()).state_dict()
    assert isinstance(sd, collections.OrderedDict)
    assert all(k.startswith("module.") for k in sd)
    return sd


def views_dict():
    torch.manual_seed(SEED + 1)
    base = torch.arange(24, dtype=torch.float32).reshape(4, 6) / 8.0
    return {
        "base": base,
        "transposed": base.t(),  # (6, 4), stride (1, 6): non-contiguous
        "slice": base[1:3, 2:5],  # (2, 3), offset 8, stride (6, 1): shares base's storage
        "param": nn.Parameter(torch.randn(2, 3)),
        "scalar": torch.tensor(3.5, dtype=torch.float64),
        "empty": torch.zeros(0, 3),
        "f64": torch.randn(3, 2, dtype=torch.float64),
        "f16": torch.tensor([0.5, -1.25, 65504.0, 6.1035e-05], dtype=torch.float16),
        "bf16": torch.tensor([1.0, -2.5, 3.0e38, 0.0078125], dtype=torch.bfloat16),
        "i64": torch.tensor([[-(2**62), 2**40 + 3], [0, -1]], dtype=torch.int64),
        "i32": torch.tensor([-(2**31), 2**31 - 1, 7], dtype=torch.int32),
        "i16": torch.tensor([-32768, 32767, 0], dtype=torch.int16),
        "i8": torch.tensor([-128, 127, 1], dtype=torch.int8),
        "u8": torch.tensor([0, 255, 9], dtype=torch.uint8),
        "bool": torch.tensor([[True, False], [False, True]]),
        "bool_t": torch.tensor([[True, False, True], [False, False, True]]).t(),
    }


def main():
    os.makedirs(OUT_DIR, exist_ok=True)
    tiny = tiny_state_dict()
    views = views_dict()
    files = {
        "tiny_legacy.pth": (tiny, False),
        "tiny_zip.pth": (tiny, True),
        "views_legacy.pth": (views, False),
        "views_zip.pth": (views, True),
        "wrapped_zip.pth": ({"epoch": 7, "best": 0.25, "state_dict": tiny}, True),
    }
    expected = {}
    for name, (obj, use_zip) in files.items():
        path = os.path.join(OUT_DIR, name)
        torch.save(obj, path, _use_new_zipfile_serialization=use_zip)
        state = obj.get("state_dict", obj)
        expected[name] = {k: describe(v) for k, v in state.items()}
        # The files must read back as written.
        back = torch.load(path, weights_only=True)
        back = back.get("state_dict", back)
        for k, v in state.items():
            assert torch.equal(back[k], v.detach()), (name, k)
    with open(os.path.join(OUT_DIR, "expected.json"), "w") as f:
        json.dump(expected, f, indent=1, sort_keys=True)
        f.write("\n")
    total = sum(os.path.getsize(os.path.join(OUT_DIR, n)) for n in os.listdir(OUT_DIR))
    print(f"wrote {len(files)} checkpoints + expected.json to {OUT_DIR} ({total} bytes)")


if __name__ == "__main__":
    main()
