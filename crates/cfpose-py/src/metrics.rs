//! Pose-error metrics on arrays, with bop_toolkit's names and argument order: the functions
//! `cfpose eval` computes per instance (`cfpose_geom::metrics`).

use cfpose_geom::metrics::{self, AdiDirection};
use cfpose_geom::{ModelPoints, Pose};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays;
use crate::errors::Result;
use crate::estimator;

/// Parses `gt_to_est` / `est_to_gt`.
pub fn direction(s: &str) -> PyResult<AdiDirection> {
    match s {
        "gt_to_est" | "gt-to-est" => Ok(AdiDirection::GtToEst),
        "est_to_gt" | "est-to-gt" => Ok(AdiDirection::EstToGt),
        other => Err(PyValueError::new_err(format!(
            "direction: expected \"gt_to_est\" or \"est_to_gt\", got {other:?}"
        ))),
    }
}

/// Symmetry transforms: None (the identity only), or a list of `cfpose.Pose` or of dicts with
/// `R` (3, 3) and `t` (3,) metres.
fn symmetries(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<Pose>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(vec![Pose::identity()]);
    };
    let mut out = Vec::new();
    for (i, item) in obj.try_iter()?.enumerate() {
        let item = item?;
        if let Ok(p) = item.cast::<estimator::Pose>() {
            out.push(p.get().inner);
        } else if let Ok(d) = item.cast::<PyDict>() {
            let what = format!("syms[{i}]");
            let (Some(r), Some(t)) = (d.get_item("R")?, d.get_item("t")?) else {
                return Err(PyValueError::new_err(format!(
                    "{what}: needs \"R\" and \"t\""
                )));
            };
            out.push(arrays::pose(
                &format!("{what}[\"R\"]"),
                &r,
                &format!("{what}[\"t\"]"),
                &t,
            )?);
        } else {
            return Err(PyValueError::new_err(format!(
                "syms[{i}]: expected a cfpose.Pose or a dict with \"R\" and \"t\""
            )));
        }
    }
    if out.is_empty() {
        return Err(PyValueError::new_err(
            "syms: empty (pass None for the identity alone)",
        ));
    }
    Ok(out)
}

fn poses(
    r_est: &Bound<'_, PyAny>,
    t_est: &Bound<'_, PyAny>,
    r_gt: &Bound<'_, PyAny>,
    t_gt: &Bound<'_, PyAny>,
) -> PyResult<(Pose, Pose)> {
    Ok((
        arrays::pose("R_est", r_est, "t_est", t_est)?,
        arrays::pose("R_gt", r_gt, "t_gt", t_gt)?,
    ))
}

/// ADD: mean distance between corresponding model points `pts` (N, 3) under the two poses
/// (metres when `t` and `pts` are).
#[pyfunction]
#[pyo3(name = "add")]
#[allow(non_snake_case)]
pub fn py_add(
    py: Python<'_>,
    R_est: &Bound<'_, PyAny>,
    t_est: &Bound<'_, PyAny>,
    R_gt: &Bound<'_, PyAny>,
    t_gt: &Bound<'_, PyAny>,
    pts: &Bound<'_, PyAny>,
) -> Result<f64> {
    let (est, gt) = poses(R_est, t_est, R_gt, t_gt)?;
    let pts = arrays::points("pts", pts)?;
    Ok(py.detach(|| metrics::add(&est, &gt, &pts)))
}

/// ADD-S: mean distance to the nearest model point (k-d tree), `direction` `gt_to_est`
/// (bop_toolkit, the YCB-Video toolbox, `cfpose eval`'s default) or `est_to_gt`.
#[pyfunction]
#[pyo3(name = "adi", signature = (R_est, t_est, R_gt, t_gt, pts, direction = "gt_to_est"))]
#[allow(non_snake_case)]
pub fn py_adi(
    py: Python<'_>,
    R_est: &Bound<'_, PyAny>,
    t_est: &Bound<'_, PyAny>,
    R_gt: &Bound<'_, PyAny>,
    t_gt: &Bound<'_, PyAny>,
    pts: &Bound<'_, PyAny>,
    direction: &str,
) -> Result<f64> {
    let (est, gt) = poses(R_est, t_est, R_gt, t_gt)?;
    let dir = self::direction(direction)?;
    let pts = arrays::points("pts", pts)?;
    let d = py.detach(move || -> Result<f64> {
        let model = ModelPoints::new(pts, None)?;
        Ok(metrics::adi(&est, &gt, &model, dir))
    })?;
    Ok(d)
}

/// MSSD: over the symmetry transforms `syms`, the smallest maximum surface distance.
#[pyfunction]
#[pyo3(name = "mssd", signature = (R_est, t_est, R_gt, t_gt, pts, syms = None))]
#[allow(non_snake_case)]
pub fn py_mssd(
    py: Python<'_>,
    R_est: &Bound<'_, PyAny>,
    t_est: &Bound<'_, PyAny>,
    R_gt: &Bound<'_, PyAny>,
    t_gt: &Bound<'_, PyAny>,
    pts: &Bound<'_, PyAny>,
    syms: Option<&Bound<'_, PyAny>>,
) -> Result<f64> {
    let (est, gt) = poses(R_est, t_est, R_gt, t_gt)?;
    let pts = arrays::points("pts", pts)?;
    let syms = symmetries(syms)?;
    Ok(py.detach(|| metrics::mssd(&est, &gt, &pts, &syms)))
}

/// MSPD: as MSSD with 2D projection distances through `K`, pixels (`cfpose eval` scales them
/// by 640 / image width before thresholding).
#[pyfunction]
#[pyo3(name = "mspd", signature = (R_est, t_est, R_gt, t_gt, K, pts, syms = None))]
#[allow(non_snake_case)]
#[allow(clippy::too_many_arguments)]
pub fn py_mspd(
    py: Python<'_>,
    R_est: &Bound<'_, PyAny>,
    t_est: &Bound<'_, PyAny>,
    R_gt: &Bound<'_, PyAny>,
    t_gt: &Bound<'_, PyAny>,
    K: &Bound<'_, PyAny>,
    pts: &Bound<'_, PyAny>,
    syms: Option<&Bound<'_, PyAny>>,
) -> Result<f64> {
    let (est, gt) = poses(R_est, t_est, R_gt, t_gt)?;
    let k = arrays::intrinsics(K)?;
    let pts = arrays::points("pts", pts)?;
    let syms = symmetries(syms)?;
    Ok(py.detach(|| metrics::mspd(&est, &gt, &pts, &k, &syms)))
}

/// Rotation error in radians (bop_toolkit `re`).
#[pyfunction]
#[pyo3(name = "re")]
#[allow(non_snake_case)]
pub fn py_re(R_est: &Bound<'_, PyAny>, R_gt: &Bound<'_, PyAny>) -> Result<f64> {
    Ok(cfpose_geom::pose::re(
        &arrays::rotation("R_est", R_est)?,
        &arrays::rotation("R_gt", R_gt)?,
    ))
}

/// Translation error, the units of `t` (bop_toolkit `te`).
#[pyfunction]
#[pyo3(name = "te")]
pub fn py_te(t_est: &Bound<'_, PyAny>, t_gt: &Bound<'_, PyAny>) -> Result<f64> {
    Ok(cfpose_geom::pose::te(
        &arrays::translation("t_est", t_est)?,
        &arrays::translation("t_gt", t_gt)?,
    ))
}

/// The YCB-Video toolbox's VOCap AUC of `distances` (metres; above 0.1 m, inf and NaN count
/// as failures), a fraction in [0, 1] (`report.json` states it in percent). NaN for no
/// distances.
#[pyfunction]
pub fn vocap_auc(distances: &Bound<'_, PyAny>) -> Result<f64> {
    let py = distances.py();
    let np = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", "float64")?;
    let arr = np.call_method("asarray", (distances,), Some(&kwargs))?;
    let flat = arr.call_method0("ravel")?.call_method0("tolist")?;
    let d: Vec<f64> = flat.extract()?;
    Ok(metrics::vocap_auc(&d))
}
