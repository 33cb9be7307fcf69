//! `cfpose._cfpose`, the extension module of the Python package `cfpose` (python/): NumPy
//! arrays in, poses out, on the same crates and libtorch as the command-line tool.
//!
//! Build and install: `pip install --no-build-isolation ./python` (README, *Python*). The
//! Python side (`python/cfpose/__init__.py`) imports torch first, which loads the libtorch
//! this module links, then re-exports what is defined here; `_errors.py` holds the exception
//! classes [`errors`] raises. Every call that computes releases the GIL.

mod arrays;
mod dataset;
mod errors;
mod estimator;
mod metrics;
mod results;
mod train;

use pyo3::prelude::*;

/// Logs of the Rust crates go to stderr at this level unless `CFPOSE_LOG` says otherwise
/// (`tracing_subscriber`'s filter syntax: `info`, `cfpose_net=debug`).
const DEFAULT_LOG_FILTER: &str = "warn";
/// The variable that sets the log filter.
const LOG_ENV: &str = "CFPOSE_LOG";

#[pymodule]
fn _cfpose(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let filter = tracing_subscriber::EnvFilter::try_from_env(LOG_ENV)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_LOG_FILTER));
    // Another subscriber (a second import in a subinterpreter) is not an error.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();

    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add(
        "DEFAULT_REFINE_ITERATIONS",
        cfpose_net::infer::DEFAULT_REFINE_ITERATIONS,
    )?;
    m.add_class::<estimator::Estimator>()?;
    m.add_class::<estimator::FramePoses>()?;
    m.add_class::<estimator::ObjectPose>()?;
    m.add_class::<estimator::LostObject>()?;
    m.add_class::<estimator::Pose>()?;
    m.add_class::<dataset::Dataset>()?;
    m.add_class::<dataset::Frame>()?;
    m.add_class::<dataset::GtInstance>()?;
    m.add_class::<dataset::ObjectInfo>()?;
    m.add_function(wrap_pyfunction!(metrics::py_add, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::py_adi, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::py_mssd, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::py_mspd, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::py_re, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::py_te, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::vocap_auc, m)?)?;
    m.add_function(wrap_pyfunction!(results::read_results, m)?)?;
    m.add_function(wrap_pyfunction!(results::write_results, m)?)?;
    m.add_function(wrap_pyfunction!(results::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(train::run_config, m)?)?;
    m.add_function(wrap_pyfunction!(train::train, m)?)?;
    m.add_function(wrap_pyfunction!(train::init_weights, m)?)?;
    m.add_function(wrap_pyfunction!(train::py_synth, m)?)?;
    Ok(())
}
