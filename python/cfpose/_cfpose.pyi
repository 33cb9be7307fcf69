"""Type stubs of the extension module ``cfpose._cfpose`` (re-exported by ``cfpose``).

Units: metres and radians; ``x_cam = R @ x_model + t``; quaternions (w, x, y, z).
"""

from collections.abc import Iterator, Mapping, Sequence
from os import PathLike
from typing import Any, Literal, TypedDict

import numpy as np
import numpy.typing as npt

_Path = str | PathLike[str]
_Floats = npt.ArrayLike
_Direction = Literal["gt_to_est", "est_to_gt"]

__version__: str
DEFAULT_REFINE_ITERATIONS: int

class Box(TypedDict):
    obj_id: int
    bbox: Sequence[int]  # [x, y, w, h] pixels

class Result(TypedDict, total=False):
    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: npt.NDArray[np.float64]  # (3, 3)
    t: npt.NDArray[np.float64]  # (3,) metres
    time: float  # seconds, -1 unknown

Masks = (
    npt.NDArray[np.integer[Any]]
    | Sequence[tuple[int, npt.NDArray[np.bool_]]]
    | Mapping[int, npt.NDArray[np.bool_]]
    | Sequence[Box]
    | None
)

class Pose:
    """A rigid transform model -> camera, metres."""

    def __init__(self, R: _Floats, t: _Floats) -> None:
        """`R` an orthonormal rotation (3, 3), `t` (3,) metres; ValueError otherwise."""
    @staticmethod
    def from_quaternion(q_wxyz: _Floats, t: _Floats) -> Pose: ...
    @staticmethod
    def from_matrix(m: _Floats) -> Pose:
        """From a 4x4 homogeneous matrix."""
    @property
    def R(self) -> npt.NDArray[np.float64]: ...
    @property
    def t(self) -> npt.NDArray[np.float64]: ...
    @property
    def quaternion_wxyz(self) -> npt.NDArray[np.float64]: ...
    @property
    def matrix(self) -> npt.NDArray[np.float64]:
        """The 4x4 homogeneous matrix."""
    def inverse(self) -> Pose: ...
    def compose(self, other: Pose) -> Pose:
        """`self ∘ other` (apply `other` first)."""
    def transform(self, points: _Floats) -> npt.NDArray[np.float64]:
        """Transforms points (N, 3)."""

class ObjectPose:
    """The pose of one object and what produced it."""

    @property
    def obj_id(self) -> int: ...
    @property
    def name(self) -> str: ...
    @property
    def pose(self) -> Pose: ...
    @property
    def R(self) -> npt.NDArray[np.float64]:
        """Rotation model -> camera (3, 3)."""
    @property
    def t(self) -> npt.NDArray[np.float64]:
        """Translation model -> camera (3,), metres."""
    @property
    def quaternion_wxyz(self) -> npt.NDArray[np.float64]: ...
    @property
    def confidence(self) -> float: ...
    @property
    def refine_iterations(self) -> int: ...
    @property
    def icp_accepted(self) -> bool | None:
        """Whether the depth ICP took its fit (None: it did not run)."""
    @property
    def turned(self) -> bool | None:
        """Whether a turn hypothesis replaced the pose (None: they were not tried)."""
    @property
    def fit(self) -> float | None:
        """How well the pose explains the masked depth and colours (None: no ICP, no turns)."""
    @property
    def unrefined(self) -> Pose:
        """The estimator's pose before refinement."""
    def to_dict(self) -> dict[str, Any]:
        """The object as `poses.json` records it."""

class LostObject:
    obj_id: int
    reason: str

class FramePoses:
    """What `Estimator.estimate` returns."""

    @property
    def objects(self) -> list[ObjectPose]: ...
    @property
    def lost(self) -> list[LostObject]: ...
    @property
    def timings_ms(self) -> dict[str, float | None]:
        """`segmentation`, `sampling`, `estimator`, `refiner`, `icp`, `total` (None: did not
        run)."""
    def to_dict(
        self, name: str = "frame", scene_id: int = 0, im_id: int = 0, rgb: _Path = ""
    ) -> dict[str, Any]:
        """The frame as a `poses.json` frame record."""
    def __len__(self) -> int: ...

class Estimator:
    """Loaded weights: the estimator, the refiner and, when present, the segmentation network."""

    def __init__(
        self,
        weights_dir: _Path,
        device: str = "cpu",
        *,
        seg: _Path | None = None,
        refine: int = ...,
        objects: Sequence[int] | None = None,
        min_mask_pixels: int = ...,
        min_fraction: float = ...,
        threads: int = 0,
        icp: bool = False,
        turns: bool = False,
        every_component: bool = False,
    ) -> None:
        """Loads `weights_dir` (its `best/` when present) on `device` (`cpu`, `cuda`,
        `cuda:N`); the segmentation network from `seg`, default `weights_dir/segmentation`
        when it exists. `icp`: fit each object's surface points to its masked depth after
        the networks. `turns` (implies `icp`): also try each pose turned about the model's
        principal axes, each fitted to the depth, and keep the one that explains the most
        depth and matches the object's colours best. `every_component`: with no masks, keep
        every component the network gives an object (by default one per object: the one
        whose pose fits the depth best). Raises MissingFileError / InvalidError naming the file and field."""
    def estimate(
        self,
        rgb: npt.NDArray[np.uint8],
        depth: npt.NDArray[np.uint16] | npt.NDArray[np.float32],
        K: _Floats,
        masks: Masks = None,
        *,
        depth_scale: float | None = None,
    ) -> FramePoses:
        """Poses of the objects in one frame: `rgb` uint8 (H, W, 3); `depth` uint16 raw
        units (`depth_scale` mm per unit, default 1.0) or float32 metres (H, W); `K` (3, 3);
        `masks` None (segmentation network; one object per class, the best-fitting of an
        object's separate segments), a label map (H, W) of object ids, a list of
        `(obj_id, bool mask)` or a dict `{obj_id: mask}`, or a list of boxes. TypeError for a
        wrong dtype, ValueError for a wrong shape. Releases the GIL."""
    @property
    def obj_ids(self) -> list[int]: ...
    @property
    def objects(self) -> list[tuple[int, str]]: ...
    @property
    def has_refiner(self) -> bool: ...
    @property
    def has_segmenter(self) -> bool: ...
    @property
    def weights_dir(self) -> str: ...
    def object_points(self, obj_id: int) -> npt.NDArray[np.float64] | None:
        """Model points (N, 3) in metres, when the weights carry them."""
    def diameter(self, obj_id: int) -> float | None: ...

class ObjectInfo:
    @property
    def obj_id(self) -> int: ...
    @property
    def name(self) -> str: ...
    @property
    def diameter_m(self) -> float: ...
    @property
    def symmetric(self) -> bool: ...
    @property
    def eval_model_path(self) -> str: ...
    def model_points(self) -> npt.NDArray[np.float64]:
        """The evaluation model's points (N, 3), metres."""
    def symmetries(self) -> list[Pose]:
        """Symmetry transforms as `cfpose eval`'s MSSD/MSPD use them."""

class GtInstance:
    @property
    def obj_id(self) -> int: ...
    @property
    def gt_index(self) -> int: ...
    @property
    def pose(self) -> Pose: ...
    @property
    def R(self) -> npt.NDArray[np.float64]: ...
    @property
    def t(self) -> npt.NDArray[np.float64]: ...
    @property
    def bbox_obj(self) -> list[int] | None: ...
    @property
    def bbox_visib(self) -> list[int] | None: ...
    @property
    def visib_fract(self) -> float | None: ...

class Frame:
    @property
    def scene_id(self) -> int: ...
    @property
    def im_id(self) -> int: ...
    @property
    def K(self) -> npt.NDArray[np.float64]: ...
    @property
    def depth_scale(self) -> float:
        """Millimetres per raw depth unit."""
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def rgb_path(self) -> str: ...
    @property
    def depth_path(self) -> str | None: ...
    @property
    def rgb(self) -> npt.NDArray[np.uint8]: ...
    @property
    def depth(self) -> npt.NDArray[np.float32] | None:
        """Metres (H, W); None when the dataset has no depth."""
    @property
    def depth_raw(self) -> npt.NDArray[np.uint16] | None: ...
    @property
    def gt(self) -> list[GtInstance]: ...
    @property
    def masks(self) -> list[tuple[int, npt.NDArray[np.bool_]]]:
        """The frame's own instance masks in GT order."""

class Dataset:
    """A BOP / YCB-Video / LineMOD split; iterate it for its frames."""

    def __init__(
        self,
        root: _Path,
        format: Literal["bop", "ycbv", "linemod"] | None = None,
        split: str = "test",
        targets: _Path | None = None,
    ) -> None: ...
    @property
    def root(self) -> str: ...
    @property
    def format(self) -> str: ...
    @property
    def split(self) -> str: ...
    @property
    def objects(self) -> dict[int, ObjectInfo]: ...
    @property
    def targets(self) -> list[tuple[int, int, int, int]]:
        """`(scene_id, im_id, obj_id, inst_count)`."""
    def __len__(self) -> int: ...
    def __getitem__(self, index: int) -> Frame: ...
    def __iter__(self) -> Iterator[Frame]: ...
    def frame(self, scene_id: int, im_id: int) -> Frame: ...
    def gt_as_results(self) -> list[Result]: ...

def add(R_est: _Floats, t_est: _Floats, R_gt: _Floats, t_gt: _Floats, pts: _Floats) -> float:
    """ADD: mean distance of corresponding model points (N, 3)."""

def adi(
    R_est: _Floats,
    t_est: _Floats,
    R_gt: _Floats,
    t_gt: _Floats,
    pts: _Floats,
    direction: _Direction = "gt_to_est",
) -> float:
    """ADD-S: mean distance to the nearest model point."""

def mssd(
    R_est: _Floats,
    t_est: _Floats,
    R_gt: _Floats,
    t_gt: _Floats,
    pts: _Floats,
    syms: Sequence[Pose | Mapping[str, _Floats]] | None = None,
) -> float:
    """MSSD over the symmetry transforms `syms` (None: the identity)."""

def mspd(
    R_est: _Floats,
    t_est: _Floats,
    R_gt: _Floats,
    t_gt: _Floats,
    K: _Floats,
    pts: _Floats,
    syms: Sequence[Pose | Mapping[str, _Floats]] | None = None,
) -> float:
    """MSPD in pixels (`cfpose eval` scales it by 640 / width)."""

def re(R_est: _Floats, R_gt: _Floats) -> float:
    """Rotation error, radians."""

def te(t_est: _Floats, t_gt: _Floats) -> float:
    """Translation error."""

def vocap_auc(distances: _Floats) -> float:
    """VOCap AUC (YCB-Video toolbox, 0.1 m), a fraction in [0, 1]."""

def read_results(path: _Path) -> list[Result]:
    """A BOP19 results CSV (mm on disk, metres here)."""

def write_results(path: _Path, results: Sequence[Result]) -> None: ...

def evaluate(
    dataset: Dataset | _Path,
    results: _Path | Sequence[Result] | Literal["gt"],
    *,
    split: str = "test",
    metrics: Sequence[str] | None = None,
    adi_direction: _Direction = "gt_to_est",
    out: _Path | None = None,
) -> dict[str, Any]:
    """The `report.json` dictionary of `cfpose eval`; with `out`, its files too."""

def run_config(dataset: _Path, *, preset: str = "small", fusion: str = "v2") -> dict[str, Any]:
    """The config `train` starts from (`preset`, `model`, `train`, `data`)."""

def train(
    config: Mapping[str, Any] | _Path | None,
    out: _Path,
    *,
    device: str = "cpu",
    resume: bool = False,
    max_steps: int | None = None,
) -> dict[str, Any]:
    """Trains into `out` like `cfpose train`; progress on stderr; Ctrl-C writes a checkpoint
    and raises KeyboardInterrupt. Returns the run's summary."""

def init_weights(
    out: _Path,
    *,
    preset: str = "small",
    fusion: str = "v2",
    dataset: Dataset | None = None,
    seed: int = 1,
) -> str:
    """Untrained weights for the built-in objects (or `dataset`'s) in `out`."""

def synth(
    out: _Path,
    *,
    objects: str = "builtin",
    unit: str = "mm",
    split: str = "train",
    scenes: int = 1,
    frames: int = 10,
    seed: int = 1,
    size: tuple[int, int] | None = None,
    camera: Literal["default", "ycbv"] = "default",
    plain: bool = False,
    ideal_sensor: bool = False,
    objects_per_frame: tuple[int, int] = (3, 6),
    distractors: tuple[int, int] = (1, 4),
    free_floating: bool = False,
    overwrite: bool = False,
    append: bool = False,
) -> dict[str, Any]:
    """Renders a BOP dataset like `cfpose synth`; returns the run's summary."""
