"""Shared fixtures: a generated dataset, untrained weights, the `cfpose` binary, shared data.

Run by scripts/test.sh after `cargo test` (which builds the binary this suite compares with);
`CFPOSE_BIN` names the binary. Under CI (`CI=true`) a missing binary or ../shared/data fails
instead of skipping, as the Rust tests do.
"""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import cfpose

REPO = Path(__file__).resolve().parents[2]
SHARED_DATA = REPO.parent / "shared" / "data"
# A small frame keeps the suite quick; the network crops and resamples, so size is no issue.
SIZE = (320, 240)


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def skip_or_fail(reason: str):
    if in_ci():
        pytest.fail(f"{reason} (CI=true: required)")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def cfpose_bin() -> Path:
    given = os.environ.get("CFPOSE_BIN")
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    candidates = [Path(given)] if given else [target / "debug" / "cfpose", target / "release" / "cfpose"]
    for c in candidates:
        if c.is_file():
            return c
    skip_or_fail(f"no cfpose binary at {', '.join(map(str, candidates))} (run scripts/test.sh)")


def run_cli(binary: Path, *args: str) -> subprocess.CompletedProcess:
    out = subprocess.run([str(binary), *map(str, args)], capture_output=True, text=True)
    assert out.returncode == 0, f"cfpose {' '.join(map(str, args))} failed:\n{out.stderr}"
    return out


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not (SHARED_DATA / "lmo_bop_sample").is_dir():
        skip_or_fail(f"{SHARED_DATA}/lmo_bop_sample is absent")
    return SHARED_DATA


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory) -> Path:
    """A BOP test split of the built-in objects: 1 scene, 2 frames, 3 objects each."""
    root = tmp_path_factory.mktemp("synth") / "data"
    summary = cfpose.synth(
        root,
        split="test",
        scenes=1,
        frames=2,
        seed=3,
        size=SIZE,
        plain=True,
        objects_per_frame=(3, 3),
        distractors=(0, 0),
    )
    assert summary["frames"] == 2
    return root


@pytest.fixture(scope="session")
def dataset(synth_root) -> "cfpose.Dataset":
    return cfpose.Dataset(synth_root, split="test")


@pytest.fixture(scope="session")
def weights(tmp_path_factory) -> Path:
    """Untrained `small` weights for the built-in objects (poses are arbitrary but
    deterministic: what the comparisons with the CLI need)."""
    return Path(cfpose.init_weights(tmp_path_factory.mktemp("weights") / "w", seed=5))


@pytest.fixture(scope="session")
def estimator(weights) -> "cfpose.Estimator":
    return cfpose.Estimator(weights)


def camera_json(path: Path, K: np.ndarray, depth_scale: float) -> Path:
    path.write_text(
        json.dumps(
            {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "depth_scale": depth_scale}
        )
    )
    return path
