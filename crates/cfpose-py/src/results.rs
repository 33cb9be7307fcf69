//! Results files (BOP19 CSV) as lists of dicts, and `cfpose.evaluate` (what `cfpose eval`
//! computes, returning its `report.json`).

use std::collections::BTreeSet;
use std::path::PathBuf;

use cfpose_data::eval::{self, EvalConfig, Metric, Report};
use cfpose_data::{Estimate, results};
use cfpose_geom::Pose;
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays;
use crate::dataset::Dataset;
use crate::errors::Result;
use crate::metrics;

/// Rotations of results handed in from Python must be orthonormal to this tolerance (the
/// BOP19 reader's own is looser: CSVs round their digits).
const ESTIMATE_TOLERANCE: f64 = 1e-4;

/// Name of in-memory results in error messages.
const IN_MEMORY: &str = "<results list>";

/// Estimates as dicts: `scene_id`, `im_id`, `obj_id`, `score`, `R` (3, 3), `t` (3,) metres,
/// `time` (seconds, -1 unknown).
pub fn estimates_to_py<'py>(
    py: Python<'py>,
    ests: &[Estimate],
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    ests.iter()
        .map(|e| {
            let d = PyDict::new(py);
            d.set_item("scene_id", e.scene_id)?;
            d.set_item("im_id", e.im_id)?;
            d.set_item("obj_id", e.obj_id)?;
            d.set_item("score", e.score)?;
            d.set_item("R", arrays::matrix3(py, &e.pose.r))?;
            d.set_item("t", arrays::vector(py, &e.pose.t_array()))?;
            d.set_item("time", e.time_s)?;
            Ok(d)
        })
        .collect()
}

fn field<'py>(d: &Bound<'py, PyDict>, what: &str, key: &str) -> PyResult<Bound<'py, PyAny>> {
    d.get_item(key)?
        .ok_or_else(|| PyValueError::new_err(format!("{what}: missing {key:?}")))
}

/// Dicts (as [`estimates_to_py`] writes them; `score` and `time` optional) as estimates.
pub fn py_to_estimates(obj: &Bound<'_, PyAny>) -> Result<Vec<Estimate>> {
    let list = obj.cast::<PyList>().map_err(|_| {
        PyTypeError::new_err(
            "results: expected a path or a list of dicts with scene_id, im_id, obj_id, R, t",
        )
    })?;
    let mut out = Vec::with_capacity(list.len());
    for (i, item) in list.iter().enumerate() {
        let what = format!("results[{i}]");
        let d = item.cast::<PyDict>().map_err(|_| {
            PyTypeError::new_err(format!(
                "{what}: expected a dict with scene_id, im_id, obj_id, R, t"
            ))
        })?;
        let int = |key: &str| -> PyResult<u32> {
            field(d, &what, key)?.extract::<u32>().map_err(|_| {
                PyTypeError::new_err(format!("{what}[{key:?}]: expected a non-negative int"))
            })
        };
        let num = |key: &str, default: f64| -> PyResult<f64> {
            match d.get_item(key)? {
                None => Ok(default),
                Some(v) => v.extract::<f64>().map_err(|_| {
                    PyTypeError::new_err(format!("{what}[{key:?}]: expected a number"))
                }),
            }
        };
        let pose = arrays::pose(
            &format!("{what}[\"R\"]"),
            &field(d, &what, "R")?,
            &format!("{what}[\"t\"]"),
            &field(d, &what, "t")?,
        )?;
        pose.validate(ESTIMATE_TOLERANCE)
            .map_err(|e| PyValueError::new_err(format!("{what}[\"R\"]: {e}")))?;
        out.push(Estimate {
            scene_id: int("scene_id")?,
            im_id: int("im_id")?,
            obj_id: int("obj_id")?,
            score: num("score", 1.0)?,
            pose: Pose::new(pose.r, pose.t),
            time_s: num("time", results::UNKNOWN_TIME_S)?,
        });
    }
    Ok(out)
}

/// Reads a BOP19 results CSV (millimetres on disk, metres here).
#[pyfunction]
pub fn read_results<'py>(py: Python<'py>, path: PathBuf) -> Result<Vec<Bound<'py, PyDict>>> {
    let ests = py.detach(move || results::read_bop19_csv(&path))?;
    Ok(estimates_to_py(py, &ests)?)
}

/// Writes a BOP19 results CSV from dicts with `scene_id`, `im_id`, `obj_id`, `R`, `t`
/// (metres) and optionally `score` (default 1) and `time` (seconds, default -1).
#[pyfunction]
pub fn write_results(py: Python<'_>, path: PathBuf, results: &Bound<'_, PyAny>) -> Result<()> {
    let ests = py_to_estimates(results)?;
    py.detach(move || results::write_bop19_csv(&path, &ests))?;
    Ok(())
}

fn metric_set(metrics: Option<Vec<String>>) -> PyResult<BTreeSet<Metric>> {
    match metrics {
        None => Ok(Metric::ALL.into_iter().collect()),
        Some(m) => m
            .iter()
            .map(|s| {
                s.parse::<Metric>()
                    .map_err(|e| PyValueError::new_err(format!("metrics: {e}")))
            })
            .collect(),
    }
}

/// Scores `results` (a BOP19 CSV path, a list of result dicts, or `"gt"` for the ground truth
/// itself) against `dataset` (a `Dataset`, or a folder opened at `split`) and returns the
/// `report.json` dictionary `cfpose eval` writes; with `out`, writes its files there too.
#[pyfunction]
#[pyo3(signature = (dataset, results, *, split = "test", metrics = None, adi_direction = "gt_to_est", out = None))]
pub fn evaluate<'py>(
    py: Python<'py>,
    dataset: &Bound<'py, PyAny>,
    results: &Bound<'py, PyAny>,
    split: &str,
    metrics: Option<Vec<String>>,
    adi_direction: &str,
    out: Option<PathBuf>,
) -> Result<Bound<'py, PyAny>> {
    let config = EvalConfig {
        metrics: metric_set(metrics)?,
        adi_direction: metrics::direction(adi_direction)?,
        ..EvalConfig::default()
    };
    let owned = match dataset.cast::<Dataset>() {
        Ok(_) => None,
        Err(_) => {
            let root: PathBuf = dataset.extract().map_err(|_| {
                PyTypeError::new_err("dataset: expected a cfpose.Dataset or a dataset folder path")
            })?;
            let split = split.to_string();
            Some(py.detach(move || cfpose_data::Dataset::open(&root, None, &split, None))?)
        }
    };
    let given = dataset.cast::<Dataset>().ok();
    let ds: &cfpose_data::Dataset = match (&owned, &given) {
        (Some(d), _) => d,
        (None, Some(d)) => &d.get().inner,
        (None, None) => {
            return Err(
                PyTypeError::new_err("dataset: expected a cfpose.Dataset or a path").into(),
            );
        }
    };
    let (estimates, name) = if results.extract::<String>().is_ok_and(|s| s == "gt") {
        (eval::gt_as_results(ds), PathBuf::from("<ground truth>"))
    } else if let Ok(path) = results.extract::<PathBuf>() {
        let p = path.clone();
        (py.detach(move || results::read_bop19_csv(&p))?, path)
    } else {
        (py_to_estimates(results)?, PathBuf::from(IN_MEMORY))
    };
    let report = py.detach(|| -> Result<Report> {
        let ev = eval::evaluate(ds, &estimates, &name, &config)?;
        Ok(match &out {
            Some(dir) => eval::write_report(&ev, dir)?.0,
            None => Report::from_evaluation(&ev),
        })
    })?;
    Ok(arrays::from_json(py, &report.to_json())?)
}
