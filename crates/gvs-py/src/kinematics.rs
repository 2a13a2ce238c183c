//! Configuration-level quantities: tip pose, mass matrix, energy.

use gvs_core::batch;
use numpy::PyArrayDyn;
use pyo3::prelude::*;

use crate::convert::{check_threads, to_numpy, ArrayArg, Dim};
use crate::error::run_detached;
use crate::model::PyWhipModel;

/// Extracts a batch of configurations (B, ndof) and returns them with B.
pub fn configurations(py: Python<'_>, obj: &Bound<'_, PyAny>, name: &'static str, n: usize) -> PyResult<(Vec<f64>, usize)> {
    let a = ArrayArg::extract(obj, name)?;
    let b = a.expect(py, &[Dim::Any("B", 1), Dim::Named("ndof", n)])?[0];
    a.expect_finite(py)?;
    Ok((a.data, b))
}

/// World positions of the arm: its base and the tip of every link.
///
/// Args:
///     model (WhipModel): the model.
///     q (numpy.ndarray[float64]): (B, ndof) generalised coordinates.
///     threads (int | None): thread count.
///
/// Returns:
///     numpy.ndarray[float64]: (B, n_joints + 1, 3) positions [m]; the last is the rope base.
#[pyfunction]
#[pyo3(signature = (model, q, threads=None))]
pub fn arm_points<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    q: &Bound<'py, PyAny>,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let model = &model.get().inner;
    let (q, b) = configurations(py, q, "q", model.ndof())?;
    let threads = check_threads(py, threads)?;
    let m = model.n_joints();
    let out = run_detached(py, move || batch::arm_points(model, &q, threads))?;
    to_numpy(py, "arm_points", out, &[b, m + 1, 3])
}

/// World pose of the rope tip.
///
/// Args:
///     model (WhipModel): the model.
///     q (numpy.ndarray[float64]): (B, ndof) generalised coordinates.
///     threads (int | None): thread count.
///
/// Returns:
///     numpy.ndarray[float64]: (B, 4, 4) homogeneous transforms g_world_from_tip [m].
#[pyfunction]
#[pyo3(signature = (model, q, threads=None))]
pub fn tip_pose<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    q: &Bound<'py, PyAny>,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let model = &model.get().inner;
    let (q, b) = configurations(py, q, "q", model.ndof())?;
    let threads = check_threads(py, threads)?;
    let out = run_detached(py, move || batch::tip_pose(model, &q, threads))?;
    to_numpy(py, "tip_pose", out, &[b, 4, 4])
}

/// Generalised mass matrix M(q).
///
/// Args:
///     model (WhipModel): the model.
///     q (numpy.ndarray[float64]): (B, ndof) generalised coordinates.
///     threads (int | None): thread count.
///
/// Returns:
///     numpy.ndarray[float64]: (B, ndof, ndof), symmetric positive definite.
#[pyfunction]
#[pyo3(signature = (model, q, threads=None))]
pub fn mass_matrix<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    q: &Bound<'py, PyAny>,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let model = &model.get().inner;
    let n = model.ndof();
    let (q, b) = configurations(py, q, "q", n)?;
    let threads = check_threads(py, threads)?;
    let out = run_detached(py, move || batch::mass_matrix(model, &q, threads))?;
    to_numpy(py, "mass_matrix", out, &[b, n, n])
}

/// Total energy: kinetic + gravitational + elastic.
///
/// Args:
///     model (WhipModel): the model.
///     q (numpy.ndarray[float64]): (B, ndof) generalised coordinates.
///     qd (numpy.ndarray[float64]): (B, ndof) their rates.
///     threads (int | None): thread count.
///
/// Returns:
///     numpy.ndarray[float64]: (B,) [J].
#[pyfunction]
#[pyo3(signature = (model, q, qd, threads=None))]
pub fn energy<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    q: &Bound<'py, PyAny>,
    qd: &Bound<'py, PyAny>,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let model = &model.get().inner;
    let n = model.ndof();
    let (q, b) = configurations(py, q, "q", n)?;
    let a = ArrayArg::extract(qd, "qd")?;
    a.expect(py, &[Dim::Named("B = len(q)", b), Dim::Named("ndof", n)])?;
    a.expect_finite(py)?;
    let qd = a.data;
    let threads = check_threads(py, threads)?;
    let out = run_detached(py, move || batch::energy(model, &q, &qd, threads))?;
    to_numpy(py, "energy", out, &[b])
}
