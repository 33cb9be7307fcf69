//! NumPy arrays ↔ the crates' types, with the checks that turn a wrong dtype into a
//! `TypeError` and a wrong shape or value into a `ValueError`, each saying what was expected.

use std::path::Path;

use cfpose_data::RgbdFrame;
use cfpose_data::imageio::{self, DepthImage};
use cfpose_data::masks::{InstanceMask, InstanceSplit, LabelMap, ObjectBox};
use cfpose_geom::{Intrinsics, Pose, Vec3};
use nalgebra::{Matrix3, Vector3};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{
    Element, IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDescrMethods, PyArrayDyn,
    PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};

use crate::errors::Result;

/// Depth arrays name themselves in the plausibility check's message (no file is involved).
pub const DEPTH_ARRAY: &str = "<depth array>";

/// `obj` as a NumPy array, or a `TypeError` naming `what`.
fn ndarray<'py>(what: &str, obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyUntypedArray>> {
    obj.cast::<PyUntypedArray>().cloned().map_err(|_| {
        PyTypeError::new_err(format!(
            "{what}: expected a numpy.ndarray, got {}",
            type_name(obj)
        ))
    })
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map_or_else(|_| "an object".into(), |n| n.to_string())
}

fn dtype_name(a: &Bound<'_, PyUntypedArray>) -> String {
    a.dtype().to_string()
}

fn is<T: Element>(a: &Bound<'_, PyUntypedArray>) -> bool {
    a.dtype().is_equiv_to(&numpy::dtype::<T>(a.py()))
}

/// The elements of an array of dtype `T` in row-major order (any strides).
fn elements<T: Element + Copy>(a: &Bound<'_, PyUntypedArray>) -> PyResult<Vec<T>> {
    let typed = a.as_any().cast::<PyArrayDyn<T>>()?;
    let ro = typed.try_readonly()?;
    Ok(ro.as_array().iter().copied().collect())
}

/// `obj` converted by `numpy.asarray(obj, dtype=float64)` with the given shape (`None` = any
/// length on that axis).
pub fn float_array(
    what: &str,
    obj: &Bound<'_, PyAny>,
    shape: &[Option<usize>],
) -> PyResult<(Vec<f64>, Vec<usize>)> {
    let py = obj.py();
    let np = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", "float64")?;
    let arr = np
        .call_method("asarray", (obj,), Some(&kwargs))
        .map_err(|e| {
            PyTypeError::new_err(format!(
                "{what}: expected an array of numbers of shape {}, got {} ({e})",
                shape_text(shape),
                type_name(obj)
            ))
        })?;
    let arr = ndarray(what, &arr)?;
    let got = arr.shape().to_vec();
    let fits = got.len() == shape.len()
        && got
            .iter()
            .zip(shape)
            .all(|(g, s)| s.is_none_or(|s| s == *g));
    if !fits {
        return Err(PyValueError::new_err(format!(
            "{what}: expected shape {}, got {:?}",
            shape_text(shape),
            got
        )));
    }
    let v = elements::<f64>(&arr)?;
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{what}: element {i} is {}, expected a finite number",
            v[i]
        )));
    }
    Ok((v, got))
}

fn shape_text(shape: &[Option<usize>]) -> String {
    let parts: Vec<String> = shape
        .iter()
        .map(|s| s.map_or_else(|| "N".into(), |n| n.to_string()))
        .collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

/// A 3×3 camera matrix.
pub fn intrinsics(obj: &Bound<'_, PyAny>) -> Result<Intrinsics> {
    let (k, _) = float_array("K", obj, &[Some(3), Some(3)])?;
    let mut k9 = [0.0; 9];
    k9.copy_from_slice(&k);
    Intrinsics::from_k_row_major(&k9).map_err(|e| PyValueError::new_err(format!("K: {e}")).into())
}

/// A rotation matrix (3×3, not checked for orthonormality: the metrics take any matrix, as
/// bop_toolkit's do).
pub fn rotation(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Matrix3<f64>> {
    let (r, _) = float_array(what, obj, &[Some(3), Some(3)])?;
    Ok(Matrix3::from_row_slice(&r))
}

/// A translation (3,), metres.
pub fn translation(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vector3<f64>> {
    let (t, _) = float_array(what, obj, &[Some(3)])?;
    Ok(Vector3::new(t[0], t[1], t[2]))
}

/// A pose from a rotation and a translation.
pub fn pose(
    r_what: &str,
    r: &Bound<'_, PyAny>,
    t_what: &str,
    t: &Bound<'_, PyAny>,
) -> PyResult<Pose> {
    Ok(Pose::new(rotation(r_what, r)?, translation(t_what, t)?))
}

/// Points (N, 3), metres.
pub fn points(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<Vec3>> {
    let (v, shape) = float_array(what, obj, &[None, Some(3)])?;
    if shape[0] == 0 {
        return Err(PyValueError::new_err(format!(
            "{what}: no points (shape (0, 3))"
        )));
    }
    Ok(v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// An RGB image: uint8, (H, W, 3).
pub fn rgb(obj: &Bound<'_, PyAny>) -> PyResult<image::RgbImage> {
    let a = ndarray("rgb", obj)?;
    if !is::<u8>(&a) {
        return Err(PyTypeError::new_err(format!(
            "rgb: expected dtype uint8 (an 8-bit RGB image of shape (H, W, 3)), got {}",
            dtype_name(&a)
        )));
    }
    let shape = a.shape();
    if shape.len() != 3 || shape[2] != 3 || shape[0] == 0 || shape[1] == 0 {
        return Err(PyValueError::new_err(format!(
            "rgb: expected shape (H, W, 3), got {shape:?}"
        )));
    }
    let (h, w) = (dims(shape[0])?, dims(shape[1])?);
    image::RgbImage::from_raw(w, h, elements::<u8>(&a)?)
        .ok_or_else(|| PyValueError::new_err("rgb: the buffer does not hold H x W x 3 bytes"))
}

fn dims(n: usize) -> PyResult<u32> {
    u32::try_from(n).map_err(|_| PyValueError::new_err(format!("image side {n} is too large")))
}

/// Depth in metres from `uint16` raw units (× `depth_scale_mm` mm, default BOP's 1.0) or
/// `float32` metres, checked against the RGB size and for plausibility like `cfpose predict`
/// checks a depth PNG.
pub fn depth_m(
    obj: &Bound<'_, PyAny>,
    size: (u32, u32),
    depth_scale_mm: Option<f64>,
) -> Result<Vec<f32>> {
    let a = ndarray("depth", obj)?;
    let shape = a.shape().to_vec();
    let (w, h) = size;
    if shape != [h as usize, w as usize] {
        return Err(PyValueError::new_err(format!(
            "depth: expected shape ({h}, {w}) like rgb, got {shape:?}"
        ))
        .into());
    }
    let (depth, scale) = if is::<u16>(&a) {
        let scale = depth_scale_mm.unwrap_or(cfpose_data::frame_io::DEFAULT_DEPTH_SCALE_MM);
        if !(scale > 0.0 && scale.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "depth_scale: {scale} is not a positive number of mm per raw unit"
            ))
            .into());
        }
        let raw = DepthImage::from_raw(w, h, elements::<u16>(&a)?)
            .ok_or_else(|| PyValueError::new_err("depth: the buffer does not hold H x W values"))?;
        (imageio::depth_to_metres(&raw, scale), scale)
    } else if is::<f32>(&a) {
        if depth_scale_mm.is_some() {
            return Err(PyValueError::new_err(
                "depth_scale: applies to uint16 depth only; float32 depth is in metres",
            )
            .into());
        }
        (elements::<f32>(&a)?, cfpose_data::MM_PER_M)
    } else {
        return Err(PyTypeError::new_err(format!(
            "depth: expected dtype uint16 (raw units, with depth_scale in mm per unit) or \
             float32 (metres), got {}",
            dtype_name(&a)
        ))
        .into());
    };
    cfpose_data::frame_io::check_depth_plausible(&depth, Path::new(DEPTH_ARRAY), scale)?;
    Ok(depth)
}

/// An RGB-D frame from arrays.
pub fn frame(
    rgb_obj: &Bound<'_, PyAny>,
    depth_obj: &Bound<'_, PyAny>,
    depth_scale_mm: Option<f64>,
) -> Result<RgbdFrame> {
    let rgb = rgb(rgb_obj)?;
    let size = (rgb.width(), rgb.height());
    let depth = depth_m(depth_obj, size, depth_scale_mm)?;
    Ok(RgbdFrame::new(rgb, depth)?)
}

/// Where the object masks of an `estimate` call come from.
#[derive(Debug)]
pub enum Masks {
    /// The estimator's segmentation network.
    Segment,
    /// Given masks (from a label map or boolean masks).
    Given(Vec<InstanceMask>),
    /// Boxes, segmented inside by the network.
    Boxes(Vec<ObjectBox>),
}

/// Integer dtypes a label map may have.
fn labels(what: &str, a: &Bound<'_, PyUntypedArray>) -> PyResult<Option<Vec<u32>>> {
    let wide: Vec<i64> = if is::<u8>(a) {
        elements::<u8>(a)?.into_iter().map(i64::from).collect()
    } else if is::<u16>(a) {
        elements::<u16>(a)?.into_iter().map(i64::from).collect()
    } else if is::<u32>(a) {
        elements::<u32>(a)?.into_iter().map(i64::from).collect()
    } else if is::<i32>(a) {
        elements::<i32>(a)?.into_iter().map(i64::from).collect()
    } else if is::<i64>(a) {
        elements::<i64>(a)?
    } else {
        return Ok(None);
    };
    wide.into_iter()
        .map(|v| {
            u32::try_from(v).map_err(|_| {
                PyValueError::new_err(format!(
                    "{what}: label {v} is not an object id (0 = background, ids >= 1)"
                ))
            })
        })
        .collect::<PyResult<_>>()
        .map(Some)
}

/// A boolean mask of the frame's size.
fn bool_mask(what: &str, obj: &Bound<'_, PyAny>, size: (u32, u32)) -> PyResult<Vec<bool>> {
    let a = ndarray(what, obj)?;
    if !is::<bool>(&a) {
        return Err(PyTypeError::new_err(format!(
            "{what}: expected a boolean mask (dtype bool, shape (H, W)), got dtype {}",
            dtype_name(&a)
        )));
    }
    check_hw(what, &a, size)?;
    elements::<bool>(&a)
}

fn check_hw(what: &str, a: &Bound<'_, PyUntypedArray>, (w, h): (u32, u32)) -> PyResult<()> {
    if a.shape() != [h as usize, w as usize] {
        return Err(PyValueError::new_err(format!(
            "{what}: expected shape ({h}, {w}) like rgb, got {:?}",
            a.shape()
        )));
    }
    Ok(())
}

fn obj_id(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<u32> {
    obj.extract::<u32>().map_err(|_| {
        PyTypeError::new_err(format!(
            "{what}: expected an object id (a non-negative int), got {}",
            type_name(obj)
        ))
    })
}

const MASKS_EXPECTED: &str = "expected None (the segmentation network), a label map (integer \
     array (H, W), pixel = object id), a list of (obj_id, boolean mask) pairs or a dict \
     {obj_id: mask}, or a list of boxes {\"obj_id\": N, \"bbox\": [x, y, w, h]}";

/// The `masks` argument of `estimate`.
pub fn masks(obj: Option<&Bound<'_, PyAny>>, size: (u32, u32), min_pixels: usize) -> Result<Masks> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(Masks::Segment);
    };
    if let Ok(a) = obj.cast::<PyUntypedArray>() {
        if is::<bool>(a) {
            return Err(PyValueError::new_err(
                "masks: a single boolean mask needs its object id: pass [(obj_id, mask)]",
            )
            .into());
        }
        let Some(labels) = labels("masks", a)? else {
            return Err(PyTypeError::new_err(format!(
                "masks: a label map must have an integer dtype, got {}",
                dtype_name(a)
            ))
            .into());
        };
        check_hw("masks", a, size)?;
        let map = LabelMap::new(size.0, size.1, labels)?;
        // `cfpose predict --masks labels.png` splits the same way (one instance per id).
        let found = map.split_instances(InstanceSplit::Class, min_pixels, None);
        return Ok(Masks::Given(found.masks));
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        let mut out = Vec::new();
        for (k, v) in d.iter() {
            let id = obj_id("masks key", &k)?;
            let m = bool_mask(&format!("masks[{id}]"), &v, size)?;
            out.push(InstanceMask::new(id, size.0, size.1, m)?);
        }
        return Ok(Masks::Given(out));
    }
    let items: Vec<Bound<'_, PyAny>> = if let Ok(l) = obj.cast::<PyList>() {
        l.iter().collect()
    } else if let Ok(t) = obj.cast::<PyTuple>() {
        t.iter().collect()
    } else {
        return Err(PyTypeError::new_err(format!(
            "masks: {MASKS_EXPECTED}; got {}",
            type_name(obj)
        ))
        .into());
    };
    let mut given = Vec::new();
    let mut boxes = Vec::new();
    for (i, item) in items.iter().enumerate() {
        let what = format!("masks[{i}]");
        if let Ok(d) = item.cast::<PyDict>() {
            let id = match d.get_item("obj_id")? {
                Some(v) => obj_id(&format!("{what}[\"obj_id\"]"), &v)?,
                None => {
                    return Err(PyValueError::new_err(format!("{what}: missing \"obj_id\"")).into());
                }
            };
            if let Some(b) = d.get_item("bbox")? {
                let (v, _) = float_array(&format!("{what}[\"bbox\"]"), &b, &[Some(4)])?;
                let bbox = [v[0] as i32, v[1] as i32, v[2] as i32, v[3] as i32];
                if bbox[2] <= 0 || bbox[3] <= 0 {
                    return Err(PyValueError::new_err(format!(
                        "{what}[\"bbox\"]: width and height must be positive, got {bbox:?}"
                    ))
                    .into());
                }
                boxes.push(ObjectBox { obj_id: id, bbox });
            } else if let Some(m) = d.get_item("mask")? {
                let m = bool_mask(&format!("{what}[\"mask\"]"), &m, size)?;
                given.push(InstanceMask::new(id, size.0, size.1, m)?);
            } else {
                return Err(
                    PyValueError::new_err(format!("{what}: needs \"bbox\" or \"mask\"")).into(),
                );
            }
        } else if let Ok((id, m)) = item.extract::<(Bound<'_, PyAny>, Bound<'_, PyAny>)>() {
            let id = obj_id(&format!("{what}[0]"), &id)?;
            let m = bool_mask(&format!("{what}[1]"), &m, size)?;
            given.push(InstanceMask::new(id, size.0, size.1, m)?);
        } else {
            return Err(PyTypeError::new_err(format!(
                "{what}: {MASKS_EXPECTED}; got {}",
                type_name(item)
            ))
            .into());
        }
    }
    match (given.is_empty(), boxes.is_empty()) {
        (_, true) => Ok(Masks::Given(given)),
        (true, false) => Ok(Masks::Boxes(boxes)),
        (false, false) => Err(PyValueError::new_err("masks: give masks or boxes, not both").into()),
    }
}

/// A (3, 3) array of a rotation.
pub fn matrix3<'py>(py: Python<'py>, r: &Matrix3<f64>) -> Bound<'py, PyArray2<f64>> {
    let mut a = Array2::zeros((3, 3));
    for i in 0..3 {
        for j in 0..3 {
            a[[i, j]] = r[(i, j)];
        }
    }
    a.into_pyarray(py)
}

/// A 1-D array.
pub fn vector<'py>(py: Python<'py>, v: &[f64]) -> Bound<'py, PyArray1<f64>> {
    Array1::from(v.to_vec()).into_pyarray(py)
}

/// An (N, 3) array of points.
pub fn points_array<'py>(py: Python<'py>, pts: &[Vec3]) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let flat: Vec<f64> = pts.iter().flatten().copied().collect();
    Array2::from_shape_vec((pts.len(), 3), flat)
        .map(|a| a.into_pyarray(py))
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

/// An RGB image as (H, W, 3) uint8.
pub fn rgb_array<'py>(
    py: Python<'py>,
    img: &image::RgbImage,
) -> PyResult<Bound<'py, PyArray3<u8>>> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    Array3::from_shape_vec((h, w, 3), img.as_raw().clone())
        .map(|a| a.into_pyarray(py))
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

/// An (H, W) array.
pub fn image_array<'py, T: Element + Copy>(
    py: Python<'py>,
    (w, h): (u32, u32),
    values: Vec<T>,
) -> PyResult<Bound<'py, PyArray2<T>>> {
    Array2::from_shape_vec((h as usize, w as usize), values)
        .map(|a| a.into_pyarray(py))
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

/// A JSON value as Python objects (`json.loads`).
pub fn from_json<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(v).map_err(|e| PyValueError::new_err(e.to_string()))?;
    py.import("json")?.call_method1("loads", (text,))
}

/// Python objects as a JSON value (`json.dumps`; NumPy scalars and arrays are not JSON).
pub fn to_json(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<serde_json::Value> {
    let text: String = obj
        .py()
        .import("json")?
        .call_method1("dumps", (obj,))
        .map_err(|e| PyTypeError::new_err(format!("{what}: not JSON-serialisable: {e}")))?
        .extract()?;
    serde_json::from_str(&text).map_err(|e| PyValueError::new_err(format!("{what}: {e}")))
}
