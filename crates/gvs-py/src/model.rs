//! `didp._gvs.WhipModel`: an immutable, validated model (a frozen wrapper of
//! [`gvs_core::WhipModel`]). The Python facade `didp.sim.WhipModel` builds it from JSON.

use gvs_core::{ModelDescription, WhipModel};
use pyo3::prelude::*;

use crate::error::run_attached;

/// A validated, precomputed whip model (immutable).
///
/// Build it with `WhipModel()` (the benchmark default, whip20) or `WhipModel.from_json(s)`; the
/// JSON may be partial (missing keys take the defaults) and unknown keys are an error.
#[pyclass(frozen, eq, name = "WhipModel", module = "didp._gvs")]
#[derive(Debug, PartialEq)]
pub struct PyWhipModel {
    /// The core model (read-only, `Sync`, shared with the worker threads while detached).
    pub inner: WhipModel,
}

#[pymethods]
impl PyWhipModel {
    /// The benchmark default (whip20).
    #[new]
    fn py_new() -> Self {
        PyWhipModel { inner: WhipModel::whip20() }
    }

    /// Parses and validates a model description.
    ///
    /// Args:
    ///     json (str): a JSON object; missing keys take the defaults, unknown keys are an error.
    ///
    /// Raises:
    ///     InvalidValueError: the JSON is malformed, has unknown keys or invalid values.
    #[staticmethod]
    fn from_json(py: Python<'_>, json: &str) -> PyResult<Self> {
        let inner = run_attached(py, || WhipModel::from_json(json))?;
        Ok(PyWhipModel { inner })
    }

    /// The canonical JSON of the default description (every key present, fixed order).
    #[staticmethod]
    fn default_json() -> String {
        ModelDescription::default().to_json()
    }

    /// The canonical JSON of this model's description (every key present, fixed order).
    fn to_json(&self) -> String {
        self.inner.description.to_json()
    }

    /// Number of generalised coordinates (joints + rope; 20 for whip20).
    #[getter]
    fn ndof(&self) -> usize {
        self.inner.ndof()
    }

    /// Number of arm joints (2 for whip20).
    #[getter]
    fn n_joints(&self) -> usize {
        self.inner.n_joints()
    }

    /// Number of rope coordinates (18 for whip20).
    #[getter]
    fn n_rope(&self) -> usize {
        self.inner.n_rope()
    }

    /// Number of reported material points along the rope (21 for whip20).
    #[getter]
    fn n_points(&self) -> usize {
        self.inner.n_points()
    }

    /// The model's label.
    #[getter]
    fn name(&self) -> String {
        self.inner.description.name.clone()
    }

    fn __repr__(&self) -> String {
        format!(
            "didp._gvs.WhipModel(name={:?}, ndof={}, n_joints={}, n_points={})",
            self.inner.description.name,
            self.inner.ndof(),
            self.inner.n_joints(),
            self.inner.n_points()
        )
    }
}
