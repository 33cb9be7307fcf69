//! The dataset-independent view every reader produces and every consumer (evaluation, the
//! sample builder, training) reads. Metres and radians throughout; millimetres exist only
//! inside the BOP and LineMOD readers and writers.

use std::collections::BTreeMap;
use std::path::PathBuf;

use cfpose_geom::{Intrinsics, Pose, Symmetries};
use serde::{Deserialize, Serialize};

use crate::mesh::LengthUnit;

/// The on-disk layouts cfpose reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DatasetFormat {
    /// BOP scenewise (`docs/bop_datasets_format.md`).
    Bop,
    /// The original YCB-Video (PoseCNN) layout: `-color/-depth/-label.png`, `-meta.mat`.
    Ycbv,
    /// DenseFusion's preprocessed LineMOD (`Linemod_preprocessed`).
    Linemod,
}

impl DatasetFormat {
    /// The name used on the command line and in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Bop => "bop",
            Self::Ycbv => "ycbv",
            Self::Linemod => "linemod",
        }
    }
}

/// One object class of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectInfo {
    /// The dataset's own id (BOP obj_id, YCB class index 1..21, LineMOD object number).
    pub obj_id: u32,
    /// Human-readable name (`"025_mug"`, `"ape"`, or `"obj_000005"` when the dataset has none).
    pub name: String,
    /// Diameter in metres as the dataset states it (models_info), or computed from the model.
    pub diameter_m: f64,
    /// Symmetries for MSSD/MSPD (BOP models_info; empty when the dataset has none).
    pub symmetries: Symmetries,
    /// Whether the `ad` metric uses ADD-S (true) or ADD for this object: the dataset's
    /// symmetric-object list (BOP: any stated symmetry; YCB-V: the BOP ycbv list; LineMOD:
    /// eggbox and glue).
    pub symmetric: bool,
    /// File of the points used for error computation (models_eval PLY, `points.xyz`, ...).
    pub eval_model_path: PathBuf,
    /// Unit the eval model file is written in (BOP/LineMOD PLY: mm; `points.xyz`: m).
    pub eval_model_unit: LengthUnit,
    /// File of the full mesh, when there is one (for rendering and overlays).
    pub mesh_path: Option<PathBuf>,
}

/// One annotated object instance in a frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GtInstance {
    pub obj_id: u32,
    /// 0-based index of this annotation in the frame's list (BOP's `GTID` in mask names).
    pub gt_index: usize,
    /// Ground-truth pose, model -> camera, metres.
    pub pose: Pose,
    /// Full-silhouette box `[x, y, w, h]` (BOP `bbox_obj`), when known.
    pub bbox_obj: Option<[i32; 4]>,
    /// Visible-part box `[x, y, w, h]`, when known.
    pub bbox_visib: Option<[i32; 4]>,
    /// Visible fraction of the silhouette, when known.
    pub visib_fract: Option<f64>,
    /// Full-silhouette mask file (8-bit, 255 = object), when the dataset has one.
    pub mask_path: Option<PathBuf>,
    /// Visible-part mask file, when the dataset has one.
    pub mask_visib_path: Option<PathBuf>,
    /// Silhouette pixel counts (BOP `scene_gt_info`), when known.
    #[serde(default)]
    pub px_counts: Option<PxCounts>,
}

impl GtInstance {
    /// An instance with only its object, index and pose known (boxes, visibility, masks and
    /// pixel counts unset).
    pub fn new(obj_id: u32, gt_index: usize, pose: Pose) -> Self {
        Self {
            obj_id,
            gt_index,
            pose,
            bbox_obj: None,
            bbox_visib: None,
            visib_fract: None,
            mask_path: None,
            mask_visib_path: None,
            px_counts: None,
        }
    }
}

/// The pixel counts BOP's `scene_gt_info.json` stores per instance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct PxCounts {
    /// Silhouette pixels, including the part truncated by the image border (`px_count_all`).
    pub all: u64,
    /// Silhouette pixels with a nonzero sensor depth (`px_count_valid`).
    pub valid: u64,
    /// Visible silhouette pixels (`px_count_visib`).
    pub visib: u64,
}

/// A detector region of interest in a frame (YCB-Video `-box.txt`, PoseCNN-style), in file
/// order; DenseFusion's result rows follow this order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Roi {
    pub obj_id: u32,
    /// `[x1, y1, x2, y2]` in pixels.
    pub box_xyxy: [f64; 4],
}

/// One RGB-D frame and its annotations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameInfo {
    /// Scene (BOP scene, YCB video, LineMOD object folder).
    pub scene_id: u32,
    /// Image id within the scene.
    pub im_id: u32,
    pub intrinsics: Intrinsics,
    /// Millimetres per raw depth unit (BOP `depth_scale`; YCB-V 0.1; LineMOD 1.0).
    pub depth_scale_mm: f64,
    pub width: u32,
    pub height: u32,
    pub rgb_path: PathBuf,
    /// Depth PNG, when the dataset has depth (the LM-O sample has none).
    pub depth_path: Option<PathBuf>,
    /// Per-pixel class label PNG (YCB-V `-label.png`), when present.
    pub label_path: Option<PathBuf>,
    pub instances: Vec<GtInstance>,
    /// Detector ROIs in file order (YCB-V `-box.txt`); empty elsewhere.
    pub rois: Vec<Roi>,
}

/// One (image, object) pair to evaluate, with how many instances it holds (BOP19 targets).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Target {
    pub scene_id: u32,
    pub im_id: u32,
    pub obj_id: u32,
    pub inst_count: u32,
}

/// A dataset split opened by one of the readers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dataset {
    pub root: PathBuf,
    pub format: DatasetFormat,
    /// Split name (`"test"`, `"train"`, a BOP split folder, or a YCB-V list file stem).
    pub split: String,
    pub objects: BTreeMap<u32, ObjectInfo>,
    /// Frames in a stable order (scene, then image id, or the order of the frame list).
    pub frames: Vec<FrameInfo>,
    /// What to evaluate: from `test_targets_bop19.json` when given or present, otherwise every
    /// (frame, object) with its GT instance count.
    pub targets: Vec<Target>,
}

/// A pose estimate for one object in one image (a row of a BOP19 results CSV).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub scene_id: u32,
    pub im_id: u32,
    pub obj_id: u32,
    /// Confidence; higher is better.
    pub score: f64,
    /// Model -> camera, metres.
    pub pose: Pose,
    /// Wall-clock seconds for the whole image, or -1 when unknown.
    pub time_s: f64,
}
