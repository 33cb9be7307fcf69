//! `cfpose.Estimator`: weights folder → poses from NumPy frames, and the pose types it returns.

use std::path::PathBuf;
use std::sync::{Mutex, PoisonError};
use std::time::Instant;

use cfpose_geom::Pose as RustPose;
use cfpose_net::DeviceSpec;
use cfpose_net::infer::{
    self, DEFAULT_MIN_FRACTION_OF_LARGEST, DEFAULT_MIN_MASK_PIXELS, DEFAULT_REFINE_ITERATIONS,
    DEFAULT_SEG_DIR, EstimateOptions,
};
use numpy::{PyArray1, PyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::arrays::{self, Masks};
use crate::errors::{self, Result};

/// Rotations given to `Pose(R, t)` must be orthonormal to this tolerance.
pub const POSE_TOLERANCE: f64 = 1e-6;

/// A rigid transform model → camera: `x_cam = R @ x_model + t`, metres.
#[pyclass(module = "cfpose", frozen, eq)]
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    pub inner: RustPose,
}

#[pymethods]
impl Pose {
    /// `Pose(R, t)`: `R` a rotation (3, 3), `t` metres (3,).
    #[new]
    fn new(r: &Bound<'_, PyAny>, t: &Bound<'_, PyAny>) -> Result<Self> {
        let p = arrays::pose("R", r, "t", t)?;
        p.validate(POSE_TOLERANCE)
            .map_err(|e| PyValueError::new_err(format!("R: {e}")))?;
        Ok(Self { inner: p })
    }

    /// The pose of a unit quaternion (w, x, y, z) and a translation in metres.
    #[staticmethod]
    fn from_quaternion(q_wxyz: &Bound<'_, PyAny>, t: &Bound<'_, PyAny>) -> Result<Self> {
        let (q, _) = arrays::float_array("q_wxyz", q_wxyz, &[Some(4)])?;
        let t = arrays::translation("t", t)?;
        let p = RustPose::from_quaternion_wxyz([q[0], q[1], q[2], q[3]], [t[0], t[1], t[2]])
            .map_err(|e| PyValueError::new_err(format!("q_wxyz: {e}")))?;
        Ok(Self { inner: p })
    }

    /// The pose of a 4×4 homogeneous matrix.
    #[staticmethod]
    fn from_matrix(m: &Bound<'_, PyAny>) -> Result<Self> {
        let (v, _) = arrays::float_array("matrix", m, &[Some(4), Some(4)])?;
        let r = [v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]];
        let p = RustPose::from_row_major(&r, [v[3], v[7], v[11]], POSE_TOLERANCE)
            .map_err(|e| PyValueError::new_err(format!("matrix: {e}")))?;
        Ok(Self { inner: p })
    }

    /// Rotation (3, 3).
    #[getter(R)]
    fn r<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        arrays::matrix3(py, &self.inner.r)
    }

    /// Translation (3,), metres.
    #[getter]
    fn t<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        arrays::vector(py, &self.inner.t_array())
    }

    /// The rotation as a unit quaternion (w, x, y, z).
    #[getter]
    fn quaternion_wxyz<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        arrays::vector(py, &self.inner.quaternion_wxyz())
    }

    /// The 4×4 homogeneous matrix.
    #[getter]
    fn matrix<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray2<f64>>> {
        let r = &self.inner.r;
        let t = self.inner.t_array();
        let rows = (0..3)
            .map(|i| vec![r[(i, 0)], r[(i, 1)], r[(i, 2)], t[i]])
            .chain(std::iter::once(vec![0.0, 0.0, 0.0, 1.0]))
            .collect::<Vec<_>>();
        Ok(PyArray2::from_vec2(py, &rows).map_err(|e| PyValueError::new_err(e.to_string()))?)
    }

    /// The inverse transform (camera → model).
    fn inverse(&self) -> Self {
        Self {
            inner: self.inner.inverse(),
        }
    }

    /// `self ∘ other` (apply `other` first).
    fn compose(&self, other: &Self) -> Self {
        Self {
            inner: self.inner.compose(&other.inner),
        }
    }

    /// Transforms points (N, 3).
    fn transform<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
    ) -> Result<Bound<'py, PyArray2<f64>>> {
        let pts = arrays::points("points", points)?;
        Ok(arrays::points_array(py, &self.inner.transform_all(&pts))?)
    }

    fn __repr__(&self) -> String {
        let t = self.inner.t_array();
        let q = self.inner.quaternion_wxyz();
        format!(
            "Pose(t=[{:.4}, {:.4}, {:.4}] m, q_wxyz=[{:.4}, {:.4}, {:.4}, {:.4}])",
            t[0], t[1], t[2], q[0], q[1], q[2], q[3]
        )
    }
}

/// The pose of one object and what produced it.
#[pyclass(module = "cfpose", frozen)]
#[derive(Debug, Clone)]
pub struct ObjectPose {
    inner: infer::ObjectPose,
}

#[pymethods]
impl ObjectPose {
    #[getter]
    fn obj_id(&self) -> u32 {
        self.inner.obj_id
    }

    /// The object's name in the weights' object table.
    #[getter]
    fn name(&self) -> &str {
        &self.inner.name
    }

    /// The final pose (refined when refinement ran, then by the depth ICP when it ran).
    #[getter]
    fn pose(&self) -> Pose {
        Pose {
            inner: self.inner.pose,
        }
    }

    /// Rotation model → camera (3, 3).
    #[getter(R)]
    fn r<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        arrays::matrix3(py, &self.inner.pose.r)
    }

    /// Translation model → camera (3,), metres.
    #[getter]
    fn t<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        arrays::vector(py, &self.inner.pose.t_array())
    }

    #[getter]
    fn quaternion_wxyz<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        arrays::vector(py, &self.inner.pose.quaternion_wxyz())
    }

    /// The estimator's confidence in (0, 1).
    #[getter]
    fn confidence(&self) -> f64 {
        self.inner.confidence
    }

    #[getter]
    fn refine_iterations(&self) -> usize {
        self.inner.refine_iterations
    }

    /// Whether the depth ICP (`Estimator(..., icp=True)`) took its fit: `None` when it did
    /// not run, `False` when it ran and kept the networks' pose.
    #[getter]
    fn icp_accepted(&self) -> Option<bool> {
        self.inner.icp_accepted
    }

    /// Whether a turn hypothesis (`Estimator(..., turns=True)`) replaced the pose: `None`
    /// when they were not tried.
    #[getter]
    fn turned(&self) -> Option<bool> {
        self.inner.turned
    }

    /// How well the final pose explains the object's masked depth and colours (the share of
    /// its depth points within 1 cm of the model times one plus the colour correlation, 0 to
    /// 2): `None` when neither the ICP nor the turns ran.
    #[getter]
    fn fit(&self) -> Option<f64> {
        self.inner.fit
    }

    /// The estimator's pose before refinement.
    #[getter]
    fn unrefined(&self) -> Pose {
        Pose {
            inner: self.inner.unrefined,
        }
    }

    /// The object as `poses.json` records it.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v = serde_json::to_value(self.inner.record())
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        arrays::from_json(py, &v)
    }

    fn __repr__(&self) -> String {
        let t = self.inner.pose.t_array();
        format!(
            "ObjectPose(obj_id={}, name={:?}, t=[{:.4}, {:.4}, {:.4}] m, confidence={:.3})",
            self.inner.obj_id, self.inner.name, t[0], t[1], t[2], self.inner.confidence
        )
    }
}

/// An object that got no pose, and why.
#[pyclass(module = "cfpose", frozen, get_all)]
#[derive(Debug, Clone)]
pub struct LostObject {
    pub obj_id: u32,
    pub reason: String,
}

#[pymethods]
impl LostObject {
    fn __repr__(&self) -> String {
        format!(
            "LostObject(obj_id={}, reason={:?})",
            self.obj_id, self.reason
        )
    }
}

/// What `Estimator.estimate` returns: the poses, the lost objects and the stage times.
#[pyclass(module = "cfpose", frozen)]
#[derive(Debug, Clone)]
pub struct FramePoses {
    inner: infer::FramePoses,
}

#[pymethods]
impl FramePoses {
    /// One `ObjectPose` per object found.
    #[getter]
    fn objects(&self) -> Vec<ObjectPose> {
        self.inner
            .poses
            .iter()
            .map(|p| ObjectPose { inner: p.clone() })
            .collect()
    }

    /// Objects whose mask gave no usable sample.
    #[getter]
    fn lost(&self) -> Vec<LostObject> {
        self.inner
            .lost
            .iter()
            .map(|l| LostObject {
                obj_id: l.obj_id,
                reason: l.reason.clone(),
            })
            .collect()
    }

    /// Milliseconds per stage (`segmentation`, `sampling`, `estimator`, `refiner`, `total`;
    /// `None` for a stage that did not run), as in `poses.json`.
    #[getter]
    fn timings_ms<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v = serde_json::to_value(self.inner.timings.to_ms())
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        arrays::from_json(py, &v)
    }

    /// The frame as a `poses.json` frame record (`objects`, `lost`, `timings_ms`; R
    /// row-major, `t_m` metres), named `name`.
    #[pyo3(signature = (name = "frame".to_string(), scene_id = 0, im_id = 0, rgb = PathBuf::new()))]
    fn to_dict<'py>(
        &self,
        py: Python<'py>,
        name: String,
        scene_id: u32,
        im_id: u32,
        rgb: PathBuf,
    ) -> PyResult<Bound<'py, PyAny>> {
        let v = serde_json::to_value(self.inner.record(name, scene_id, im_id, rgb))
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        arrays::from_json(py, &v)
    }

    fn __len__(&self) -> usize {
        self.inner.poses.len()
    }

    fn __repr__(&self) -> String {
        format!(
            "FramePoses({} objects, {} lost, {:.1} ms)",
            self.inner.poses.len(),
            self.inner.lost.len(),
            self.inner.timings.total_s * 1e3
        )
    }
}

/// Loaded weights (estimator, refiner, optionally the segmentation network).
#[pyclass(module = "cfpose", frozen)]
#[derive(Debug)]
pub struct Estimator {
    inner: Mutex<infer::Estimator>,
    weights: PathBuf,
}

impl Estimator {
    fn lock(&self) -> std::sync::MutexGuard<'_, infer::Estimator> {
        self.inner.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// The libtorch device of a device string, with libtorch's thread count set.
pub fn device(spec: &str, threads: usize) -> Result<tch::Device> {
    let d: DeviceSpec = spec.parse()?;
    cfpose_net::engine::set_threads(threads);
    Ok(d.to_device()?)
}

#[pymethods]
impl Estimator {
    /// Loads the weights in `weights_dir` (a run folder: its `best/` when present), and the
    /// segmentation network from `seg` (default: `weights_dir/segmentation` when it exists).
    #[new]
    #[pyo3(signature = (
        weights_dir, device = "cpu", *, seg = None, refine = DEFAULT_REFINE_ITERATIONS,
        objects = None, min_mask_pixels = DEFAULT_MIN_MASK_PIXELS,
        min_fraction = DEFAULT_MIN_FRACTION_OF_LARGEST, threads = 0, icp = false,
        turns = false, every_component = false
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        weights_dir: PathBuf,
        device: &str,
        seg: Option<PathBuf>,
        refine: usize,
        objects: Option<Vec<u32>>,
        min_mask_pixels: usize,
        min_fraction: f64,
        threads: usize,
        icp: bool,
        turns: bool,
        every_component: bool,
    ) -> Result<Self> {
        let dev = self::device(device, threads)?;
        let dir = weights_dir.clone();
        let est = py.detach(move || -> Result<infer::Estimator> {
            let mut est = infer::Estimator::load(&dir, dev)?.with_options(EstimateOptions {
                refine,
                objects: objects.clone(),
                min_mask_pixels,
                min_fraction_of_largest: min_fraction,
                icp: (icp || turns).then(cfpose_geom::icp::IcpConfig::default),
                turns: turns.then(cfpose_geom::turns::TurnConfig::default),
                one_per_object: !every_component,
                ..EstimateOptions::default()
            });
            for id in objects.iter().flatten() {
                if est.object_name(*id).is_none() {
                    return Err(errors::invalid(format!(
                        "objects: object id {id} is not one the weights in {} know (they know \
                         {:?})",
                        dir.display(),
                        est.obj_ids()
                    ))
                    .into());
                }
            }
            let seg_dir = seg.unwrap_or_else(|| dir.join(DEFAULT_SEG_DIR));
            if seg_dir.is_dir() {
                est = est.with_segmenter_from(&seg_dir)?;
            }
            Ok(est)
        })?;
        Ok(Self {
            inner: Mutex::new(est),
            weights: weights_dir,
        })
    }

    /// Poses of the objects in one RGB-D frame.
    ///
    /// `rgb` uint8 (H, W, 3); `depth` uint16 (raw units, `depth_scale` mm per unit, default
    /// BOP's 1.0) or float32 metres (H, W); `K` (3, 3); `masks` None (the segmentation
    /// network), a label map (H, W) of object ids, a list of `(obj_id, bool mask)` or a dict
    /// `{obj_id: mask}`, or a list of boxes `{"obj_id": N, "bbox": [x, y, w, h]}`.
    #[pyo3(signature = (rgb, depth, K, masks = None, *, depth_scale = None))]
    #[allow(non_snake_case)]
    fn estimate(
        &self,
        py: Python<'_>,
        rgb: &Bound<'_, PyAny>,
        depth: &Bound<'_, PyAny>,
        K: &Bound<'_, PyAny>,
        masks: Option<&Bound<'_, PyAny>>,
        depth_scale: Option<f64>,
    ) -> Result<FramePoses> {
        let frame = arrays::frame(rgb, depth, depth_scale)?;
        let k = arrays::intrinsics(K)?;
        let min_pixels = self.lock().options.min_mask_pixels;
        let masks = arrays::masks(masks, (frame.width(), frame.height()), min_pixels)?;
        let out = py.detach(|| -> Result<infer::FramePoses> {
            let est = self.lock();
            let started = Instant::now();
            let (given, boxes) = match masks {
                Masks::Segment => (None, false),
                Masks::Given(m) => (Some(m), false),
                Masks::Boxes(b) => (Some(est.segment_boxes(&frame, &b)?), true),
            };
            let masks_s = started.elapsed().as_secs_f64();
            let mut out = est.estimate_frame(&frame, &k, given.as_deref())?;
            if boxes {
                // As `cfpose predict`: the network segmented inside the boxes first.
                out.timings.segmentation_s += masks_s;
                out.timings.total_s += masks_s;
            }
            Ok(out)
        })?;
        Ok(FramePoses { inner: out })
    }

    /// The object ids the weights know.
    #[getter]
    fn obj_ids(&self) -> Vec<u32> {
        self.lock().obj_ids()
    }

    /// `{obj_id: name}` of the weights' object table.
    #[getter]
    fn objects(&self) -> Vec<(u32, String)> {
        self.lock()
            .bundle
            .card
            .objects
            .iter()
            .map(|o| (o.obj_id, o.name.clone()))
            .collect()
    }

    /// Whether a refiner was loaded.
    #[getter]
    fn has_refiner(&self) -> bool {
        self.lock().has_refiner()
    }

    /// Whether a segmentation network was loaded (needed for `masks=None` and boxes).
    #[getter]
    fn has_segmenter(&self) -> bool {
        self.lock().segmenter.is_some()
    }

    /// The weights folder.
    #[getter]
    fn weights_dir(&self) -> PathBuf {
        self.weights.clone()
    }

    /// The model points (N, 3) of `obj_id` in metres when the weights carry them
    /// (`points.safetensors`), else None: what overlays draw.
    fn object_points<'py>(
        &self,
        py: Python<'py>,
        obj_id: u32,
    ) -> PyResult<Option<Bound<'py, PyArray2<f64>>>> {
        let est = self.lock();
        est.object_points
            .as_ref()
            .and_then(|m| m.get(&obj_id))
            .map(|p| arrays::points_array(py, p))
            .transpose()
    }

    /// The object's diameter in metres, when the weights state it.
    fn diameter(&self, obj_id: u32) -> Option<f64> {
        self.lock()
            .bundle
            .card
            .objects
            .iter()
            .find(|o| o.obj_id == obj_id)
            .and_then(|o| o.diameter_m)
    }

    fn __repr__(&self) -> String {
        format!(
            "Estimator({:?}, objects={:?})",
            self.weights.display().to_string(),
            self.lock().obj_ids()
        )
    }
}
