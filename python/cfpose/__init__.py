"""cfpose: 6D object pose estimation from RGB-D images (Correlation Fusion on DenseFusion),
from the same Rust code as the ``cfpose`` command-line tool.

NumPy arrays in, poses out::

    import numpy as np, cfpose
    est = cfpose.Estimator("runs/demo/run")               # a weights folder
    poses = est.estimate(rgb, depth, K, masks=labels)    # uint8 HxWx3, uint16 HxW, 3x3
    for p in poses.objects:
        print(p.obj_id, p.name, p.R, p.t, p.confidence)  # model -> camera, metres

Units: metres and radians; ``x_cam = R @ x_model + t``; quaternions (w, x, y, z).
"""

# torch first: it loads the libtorch (libtorch_cpu, libc10) that the extension links, so the
# extension finds it in the process whatever LD_LIBRARY_PATH says, and `import torch` and
# `import cfpose` share one copy.
import torch as _torch  # noqa: F401

from ._errors import (
    Error,
    FileError,
    InvalidError,
    MissingFileError,
    TorchError,
    TrainingError,
)
from ._cfpose import (
    DEFAULT_REFINE_ITERATIONS,
    Dataset,
    Estimator,
    Frame,
    FramePoses,
    GtInstance,
    LostObject,
    ObjectInfo,
    ObjectPose,
    Pose,
    __version__,
    add,
    adi,
    evaluate,
    init_weights,
    mspd,
    mssd,
    re,
    read_results,
    run_config,
    synth,
    te,
    train,
    vocap_auc,
    write_results,
)

__all__ = [
    "DEFAULT_REFINE_ITERATIONS",
    "Dataset",
    "Error",
    "Estimator",
    "FileError",
    "Frame",
    "FramePoses",
    "GtInstance",
    "InvalidError",
    "LostObject",
    "MissingFileError",
    "ObjectInfo",
    "ObjectPose",
    "Pose",
    "TorchError",
    "TrainingError",
    "__version__",
    "add",
    "adi",
    "evaluate",
    "init_weights",
    "mspd",
    "mssd",
    "re",
    "read_results",
    "run_config",
    "synth",
    "te",
    "train",
    "vocap_auc",
    "write_results",
]
