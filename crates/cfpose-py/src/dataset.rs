//! `cfpose.Dataset`: a BOP / YCB-Video / LineMOD split, its frames as arrays with their GT.

use std::path::PathBuf;

use cfpose_data::imageio;
use cfpose_data::sample::FrameImages;
use cfpose_data::{Dataset as RustDataset, DatasetFormat, FrameInfo, GtInstance as RustGt};
use numpy::{PyArray1, PyArray2, PyArray3};
use pyo3::exceptions::{PyIndexError, PyValueError};
use pyo3::prelude::*;

use crate::arrays;
use crate::errors::Result;
use crate::estimator::Pose;

/// Parses a dataset format name.
pub fn format(s: Option<&str>) -> PyResult<Option<DatasetFormat>> {
    match s {
        None => Ok(None),
        Some("bop") => Ok(Some(DatasetFormat::Bop)),
        Some("ycbv") => Ok(Some(DatasetFormat::Ycbv)),
        Some("linemod") => Ok(Some(DatasetFormat::Linemod)),
        Some(other) => Err(PyValueError::new_err(format!(
            "format: expected \"bop\", \"ycbv\" or \"linemod\" (or None to detect), got {other:?}"
        ))),
    }
}

/// One object class of a dataset.
#[pyclass(module = "cfpose", frozen)]
#[derive(Debug, Clone)]
pub struct ObjectInfo {
    inner: cfpose_data::ObjectInfo,
}

#[pymethods]
impl ObjectInfo {
    #[getter]
    fn obj_id(&self) -> u32 {
        self.inner.obj_id
    }

    #[getter]
    fn name(&self) -> &str {
        &self.inner.name
    }

    /// Metres.
    #[getter]
    fn diameter_m(&self) -> f64 {
        self.inner.diameter_m
    }

    /// Whether the `ad` metric uses ADD-S for this object.
    #[getter]
    fn symmetric(&self) -> bool {
        self.inner.symmetric
    }

    /// The evaluation model file (what `model_points` reads).
    #[getter]
    fn eval_model_path(&self) -> PathBuf {
        self.inner.eval_model_path.clone()
    }

    /// The evaluation model's points (N, 3), metres: what `cfpose eval` scores with.
    fn model_points<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray2<f64>>> {
        let info = self.inner.clone();
        let model = py.detach(move || cfpose_data::eval::load_eval_model(&info))?;
        Ok(arrays::points_array(py, model.points())?)
    }

    /// The symmetry transforms MSSD and MSPD search, discretised with BOP19's step as
    /// `cfpose eval` does (the identity first).
    fn symmetries(&self) -> Vec<Pose> {
        self.inner
            .symmetries
            .transformations(cfpose_geom::symmetry::BOP19_MAX_SYM_DISC_STEP)
            .into_iter()
            .map(|inner| Pose { inner })
            .collect()
    }

    fn __repr__(&self) -> String {
        format!(
            "ObjectInfo(obj_id={}, name={:?}, diameter_m={:.4}, symmetric={})",
            self.inner.obj_id, self.inner.name, self.inner.diameter_m, self.inner.symmetric
        )
    }
}

/// One annotated object instance of a frame.
#[pyclass(module = "cfpose", frozen)]
#[derive(Debug, Clone)]
pub struct GtInstance {
    inner: RustGt,
}

#[pymethods]
impl GtInstance {
    #[getter]
    fn obj_id(&self) -> u32 {
        self.inner.obj_id
    }

    /// Index of this annotation in the frame's list.
    #[getter]
    fn gt_index(&self) -> usize {
        self.inner.gt_index
    }

    #[getter]
    fn pose(&self) -> Pose {
        Pose {
            inner: self.inner.pose,
        }
    }

    #[getter(R)]
    fn r<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        arrays::matrix3(py, &self.inner.pose.r)
    }

    /// Metres.
    #[getter]
    fn t<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        arrays::vector(py, &self.inner.pose.t_array())
    }

    /// `[x, y, w, h]` of the full silhouette, when known.
    #[getter]
    fn bbox_obj(&self) -> Option<[i32; 4]> {
        self.inner.bbox_obj
    }

    /// `[x, y, w, h]` of the visible part, when known.
    #[getter]
    fn bbox_visib(&self) -> Option<[i32; 4]> {
        self.inner.bbox_visib
    }

    #[getter]
    fn visib_fract(&self) -> Option<f64> {
        self.inner.visib_fract
    }

    fn __repr__(&self) -> String {
        let t = self.inner.pose.t_array();
        format!(
            "GtInstance(obj_id={}, gt_index={}, t=[{:.4}, {:.4}, {:.4}] m)",
            self.inner.obj_id, self.inner.gt_index, t[0], t[1], t[2]
        )
    }
}

/// One frame of a dataset: its images as arrays, camera and GT.
#[pyclass(module = "cfpose", frozen)]
#[derive(Debug)]
pub struct Frame {
    info: FrameInfo,
}

#[pymethods]
impl Frame {
    #[getter]
    fn scene_id(&self) -> u32 {
        self.info.scene_id
    }

    #[getter]
    fn im_id(&self) -> u32 {
        self.info.im_id
    }

    /// The camera matrix (3, 3).
    #[getter(K)]
    fn k<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let k = self.info.intrinsics;
        let m = nalgebra::Matrix3::new(k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0);
        arrays::matrix3(py, &m)
    }

    /// Millimetres per raw depth unit.
    #[getter]
    fn depth_scale(&self) -> f64 {
        self.info.depth_scale_mm
    }

    #[getter]
    fn width(&self) -> u32 {
        self.info.width
    }

    #[getter]
    fn height(&self) -> u32 {
        self.info.height
    }

    #[getter]
    fn rgb_path(&self) -> PathBuf {
        self.info.rgb_path.clone()
    }

    #[getter]
    fn depth_path(&self) -> Option<PathBuf> {
        self.info.depth_path.clone()
    }

    /// The RGB image, uint8 (H, W, 3) (read on each access).
    #[getter]
    fn rgb<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray3<u8>>> {
        let (path, size) = (
            self.info.rgb_path.clone(),
            (self.info.width, self.info.height),
        );
        let img = py.detach(move || imageio::read_rgb(&path, Some(size)))?;
        Ok(arrays::rgb_array(py, &img)?)
    }

    /// Depth in metres, float32 (H, W), 0 where the sensor has none; None when the dataset
    /// has no depth (read on each access, converted with `depth_scale`).
    #[getter]
    fn depth<'py>(&self, py: Python<'py>) -> Result<Option<Bound<'py, PyArray2<f32>>>> {
        if self.info.depth_path.is_none() {
            return Ok(None);
        }
        let info = self.info.clone();
        let images = py.detach(move || FrameImages::load(&info))?;
        Ok(Some(arrays::image_array(
            py,
            (self.info.width, self.info.height),
            images.depth_m,
        )?))
    }

    /// The raw 16-bit depth image (H, W), or None (what `depth_scale` converts).
    #[getter]
    fn depth_raw<'py>(&self, py: Python<'py>) -> Result<Option<Bound<'py, PyArray2<u16>>>> {
        let Some(path) = self.info.depth_path.clone() else {
            return Ok(None);
        };
        let size = (self.info.width, self.info.height);
        let raw = py.detach(move || imageio::read_depth_raw(&path, Some(size)))?;
        Ok(Some(arrays::image_array(py, size, raw.into_raw())?))
    }

    /// The annotated instances.
    #[getter]
    fn gt(&self) -> Vec<GtInstance> {
        self.info
            .instances
            .iter()
            .map(|g| GtInstance { inner: g.clone() })
            .collect()
    }

    /// The frame's own instance masks, `[(obj_id, bool (H, W))]` in GT order (BOP
    /// `mask_visib`, YCB-Video labels): what `cfpose predict --masks gt` uses, and a valid
    /// `masks` argument of `Estimator.estimate`.
    #[getter]
    fn masks<'py>(&self, py: Python<'py>) -> Result<Vec<(u32, Bound<'py, PyArray2<bool>>)>> {
        let info = self.info.clone();
        let size = Some((self.info.width, self.info.height));
        let masks = py.detach(move || cfpose_net::mask_source::gt_masks(&info, size))?;
        masks
            .into_iter()
            .map(|m| {
                Ok((
                    m.obj_id,
                    arrays::image_array(py, (m.width, m.height), m.mask)?,
                ))
            })
            .collect()
    }

    fn __repr__(&self) -> String {
        format!(
            "Frame(scene_id={}, im_id={}, {}x{}, {} instances)",
            self.info.scene_id,
            self.info.im_id,
            self.info.width,
            self.info.height,
            self.info.instances.len()
        )
    }
}

/// A dataset split opened by one of the readers (BOP scenewise, YCB-Video, LineMOD).
#[pyclass(module = "cfpose", frozen, sequence)]
#[derive(Debug)]
pub struct Dataset {
    pub inner: RustDataset,
}

#[pymethods]
impl Dataset {
    /// Opens `root` (`format` None = detect) at `split`, with the BOP19 `targets` file when
    /// given (default: the dataset's `test_targets_bop19.json` for test splits).
    #[new]
    #[pyo3(signature = (root, format = None, split = "test", targets = None))]
    fn new(
        py: Python<'_>,
        root: PathBuf,
        format: Option<&str>,
        split: &str,
        targets: Option<PathBuf>,
    ) -> Result<Self> {
        let fmt = self::format(format)?;
        let split = split.to_string();
        let inner = py.detach(move || RustDataset::open(&root, fmt, &split, targets.as_deref()))?;
        Ok(Self { inner })
    }

    #[getter]
    fn root(&self) -> PathBuf {
        self.inner.root.clone()
    }

    /// `bop`, `ycbv` or `linemod`.
    #[getter]
    fn format(&self) -> &'static str {
        self.inner.format.as_str()
    }

    #[getter]
    fn split(&self) -> &str {
        &self.inner.split
    }

    /// `{obj_id: ObjectInfo}`.
    #[getter]
    fn objects(&self) -> std::collections::BTreeMap<u32, ObjectInfo> {
        self.inner
            .objects
            .iter()
            .map(|(&id, o)| (id, ObjectInfo { inner: o.clone() }))
            .collect()
    }

    /// The BOP19 targets: `(scene_id, im_id, obj_id, inst_count)`.
    #[getter]
    fn targets(&self) -> Vec<(u32, u32, u32, u32)> {
        self.inner
            .targets
            .iter()
            .map(|t| (t.scene_id, t.im_id, t.obj_id, t.inst_count))
            .collect()
    }

    fn __len__(&self) -> usize {
        self.inner.frames.len()
    }

    fn __getitem__(&self, index: isize) -> PyResult<Frame> {
        let n = self.inner.frames.len() as isize;
        let i = if index < 0 { index + n } else { index };
        if !(0..n).contains(&i) {
            return Err(PyIndexError::new_err(format!(
                "frame {index} out of range: the split has {n} frames"
            )));
        }
        Ok(Frame {
            info: self.inner.frames[i as usize].clone(),
        })
    }

    /// The frame of scene `scene_id`, image `im_id`.
    fn frame(&self, scene_id: u32, im_id: u32) -> PyResult<Frame> {
        self.inner
            .frames
            .iter()
            .find(|f| f.scene_id == scene_id && f.im_id == im_id)
            .map(|f| Frame { info: f.clone() })
            .ok_or_else(|| {
                PyIndexError::new_err(format!(
                    "no frame with scene_id {scene_id} and im_id {im_id} in {} ({})",
                    self.inner.root.display(),
                    self.inner.split
                ))
            })
    }

    /// The ground truth as results (score 1): what `cfpose eval --gt-as-results` scores.
    fn gt_as_results<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<Vec<Bound<'py, pyo3::types::PyDict>>> {
        crate::results::estimates_to_py(py, &cfpose_data::eval::gt_as_results(&self.inner))
    }

    fn __repr__(&self) -> String {
        format!(
            "Dataset({:?}, format={:?}, split={:?}: {} frames, {} objects)",
            self.inner.root.display().to_string(),
            self.inner.format.as_str(),
            self.inner.split,
            self.inner.frames.len(),
            self.inner.objects.len()
        )
    }
}
