//! The exception hierarchy of `didp._gvs` and the mapping from [`gvs_core::Error`] to it.
//!
//! ```text
//! GvsError(Exception)                 base of everything raised by the simulator
//! ├── ShapeError(GvsError, ValueError)         an array has the wrong number of dimensions or sizes
//! ├── InvalidValueError(GvsError, ValueError)  non-finite / out-of-domain values, bad model keys
//! └── DivergenceError(GvsError)                reserved: a caller asked for divergence to raise
//! ```
//!
//! `ShapeError` and `InvalidValueError` have two bases, which `create_exception!` cannot express,
//! so they are built once with Python's `type(name, bases, dict)` and cached.

use std::panic::{catch_unwind, AssertUnwindSafe};

use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};

create_exception!(
    didp._gvs,
    GvsError,
    PyException,
    "Base class of every error raised by the gvs simulator (didp._gvs)."
);
create_exception!(
    didp._gvs,
    DivergenceError,
    GvsError,
    "A rollout diverged where the caller asked for divergence to be an error."
);

static SHAPE_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static INVALID_VALUE_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();

fn two_base_exception<'py>(
    py: Python<'py>,
    cell: &'static PyOnceLock<Py<PyType>>,
    name: &str,
    doc: &str,
) -> PyResult<Bound<'py, PyType>> {
    let ty = cell.get_or_try_init(py, || -> PyResult<Py<PyType>> {
        let bases = PyTuple::new(py, [py.get_type::<GvsError>(), py.get_type::<PyValueError>()])?;
        let dict = PyDict::new(py);
        dict.set_item("__module__", "didp._gvs")?;
        dict.set_item("__doc__", doc)?;
        let builtins = py.import("builtins")?;
        let ty = builtins.getattr("type")?.call1((name, bases, dict))?;
        Ok(ty.cast_into::<PyType>()?.unbind())
    })?;
    Ok(ty.bind(py).clone())
}

/// `didp._gvs.ShapeError`: an array argument has the wrong number of dimensions or sizes.
pub fn shape_error_type(py: Python<'_>) -> PyResult<Bound<'_, PyType>> {
    two_base_exception(
        py,
        &SHAPE_ERROR,
        "ShapeError",
        "An array argument has the wrong number of dimensions or the wrong sizes. Also a ValueError.",
    )
}

/// `didp._gvs.InvalidValueError`: a value is non-finite or out of its domain, or a model
/// description is invalid.
pub fn invalid_value_error_type(py: Python<'_>) -> PyResult<Bound<'_, PyType>> {
    two_base_exception(
        py,
        &INVALID_VALUE_ERROR,
        "InvalidValueError",
        "A value is non-finite or outside its domain (dt <= 0, a duration that is not a whole \
         number of steps, ...), or a model description is invalid (unknown keys, bad values). \
         Also a ValueError.",
    )
}

/// A `ShapeError` with `msg`.
pub fn shape_error(py: Python<'_>, msg: impl Into<String>) -> PyErr {
    match shape_error_type(py) {
        Ok(ty) => PyErr::from_type(ty, msg.into()),
        Err(e) => e,
    }
}

/// An `InvalidValueError` with `msg`.
pub fn invalid_value(py: Python<'_>, msg: impl Into<String>) -> PyErr {
    match invalid_value_error_type(py) {
        Ok(ty) => PyErr::from_type(ty, msg.into()),
        Err(e) => e,
    }
}

/// Newtype around the core error so that it can be turned into a `PyErr` (orphan rule).
#[derive(Debug)]
pub struct PyGvsErr(pub gvs_core::Error);

impl PyGvsErr {
    /// The Python exception for this error; the core's message already names the argument, the
    /// expectation and the actual value, so it is passed through unchanged.
    pub fn into_pyerr(self, py: Python<'_>) -> PyErr {
        let msg = self.0.to_string();
        match self.0 {
            gvs_core::Error::Shape { .. } => shape_error(py, msg),
            gvs_core::Error::Value { .. } | gvs_core::Error::InvalidModel(_) => invalid_value(py, msg),
            _ => GvsError::new_err(msg),
        }
    }
}

impl From<PyGvsErr> for PyErr {
    fn from(e: PyGvsErr) -> PyErr {
        Python::attach(|py| e.into_pyerr(py))
    }
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "a panic with a non-string payload".to_string()
    }
}

/// Runs a core computation with the GIL released, turning its error into the matching Python
/// exception and a panic (a bug in gvs-core) into `GvsError("internal error in gvs-core: ...")`
/// instead of a crash of the interpreter.
pub fn run_detached<T, F>(py: Python<'_>, f: F) -> PyResult<T>
where
    T: Send,
    F: FnOnce() -> gvs_core::Result<T> + Send,
{
    match py.detach(move || catch_unwind(AssertUnwindSafe(f))) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(PyGvsErr(e).into_pyerr(py)),
        Err(payload) => Err(GvsError::new_err(format!(
            "internal error in gvs-core: {} (please report this bug)",
            panic_message(payload.as_ref())
        ))),
    }
}

/// Like [`run_detached`] for quick calls that do not need to release the GIL (model building).
pub fn run_attached<T, F>(py: Python<'_>, f: F) -> PyResult<T>
where
    F: FnOnce() -> gvs_core::Result<T>,
{
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(PyGvsErr(e).into_pyerr(py)),
        Err(payload) => Err(GvsError::new_err(format!(
            "internal error in gvs-core: {} (please report this bug)",
            panic_message(payload.as_ref())
        ))),
    }
}

/// Registers the exception types on the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("GvsError", py.get_type::<GvsError>())?;
    m.add("ShapeError", shape_error_type(py)?)?;
    m.add("InvalidValueError", invalid_value_error_type(py)?)?;
    m.add("DivergenceError", py.get_type::<DivergenceError>())?;
    Ok(())
}
