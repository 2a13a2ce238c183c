//! Configuration-level quantities: tip pose, mass matrix, energy, inverse dynamics.

use gvs_core::batch;
use gvs_core::WhipModel;
use pyo3::prelude::*;

use crate::convert::{check_threads, to_numpy, Arr, ArrayArg, Dim};
use crate::error::run_detached;
use crate::model::PyWhipModel;

/// Extracts a batch of configurations (B, ndof) and returns them with B.
pub fn configurations(py: Python<'_>, obj: &Bound<'_, PyAny>, name: &'static str, n: usize) -> PyResult<(Vec<f64>, usize)> {
    let a = ArrayArg::extract(obj, name)?;
    let b = a.expect(py, &[Dim::Any("B", 1), Dim::Named("ndof", n)])?[0];
    a.expect_finite(py)?;
    Ok((a.data, b))
}

/// A core function of a batch of configurations: `(model, q (B, ndof), threads) → (B, …)`.
type PerConfiguration = fn(&WhipModel, &[f64], Option<usize>) -> gvs_core::Result<Vec<f64>>;

/// The common body of the functions of `q` alone: checks `q` (B, ndof) and the thread count, runs
/// `f` with the GIL released and returns its output as a (B, *tail) array.
pub fn per_configuration<'py>(
    py: Python<'py>,
    model: &WhipModel,
    q: &Bound<'py, PyAny>,
    threads: Option<usize>,
    what: &str,
    tail: &[usize],
    f: PerConfiguration,
) -> PyResult<Arr<'py>> {
    let (q, b) = configurations(py, q, "q", model.ndof())?;
    let threads = check_threads(py, threads)?;
    let out = run_detached(py, move || f(model, &q, threads))?;
    let shape: Vec<usize> = std::iter::once(b).chain(tail.iter().copied()).collect();
    to_numpy(py, what, out, &shape)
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
) -> PyResult<Arr<'py>> {
    let model = &model.get().inner;
    per_configuration(py, model, q, threads, "arm_points", &[model.n_joints() + 1, 3], batch::arm_points)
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
) -> PyResult<Arr<'py>> {
    let model = &model.get().inner;
    per_configuration(py, model, q, threads, "tip_pose", &[4, 4], batch::tip_pose)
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
) -> PyResult<Arr<'py>> {
    let model = &model.get().inner;
    let n = model.ndof();
    per_configuration(py, model, q, threads, "mass_matrix", &[n, n], batch::mass_matrix)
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
) -> PyResult<Arr<'py>> {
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

/// A batch of states: q, q̇, q̈, each (B, ndof) row-major, and B.
struct States {
    q: Vec<f64>,
    qd: Vec<f64>,
    qdd: Vec<f64>,
    b: usize,
}

/// Extracts a state (q, q̇, q̈), each (B, ndof), checked against `q`'s batch.
fn state<'py>(py: Python<'py>, q: &Bound<'py, PyAny>, qd: &Bound<'py, PyAny>, qdd: &Bound<'py, PyAny>, n: usize) -> PyResult<States> {
    let (q, b) = configurations(py, q, "q", n)?;
    let mut rates = Vec::with_capacity(2);
    for (obj, name) in [(qd, "qd"), (qdd, "qdd")] {
        let a = ArrayArg::extract(obj, name)?;
        a.expect(py, &[Dim::Named("B = len(q)", b), Dim::Named("ndof", n)])?;
        a.expect_finite(py)?;
        rates.push(a.data);
    }
    let qdd = rates.pop().unwrap_or_default();
    let qd = rates.pop().unwrap_or_default();
    Ok(States { q, qd, qdd, b })
}

/// Inverse dynamics τ = M(q) q̈ − F(q, q̇) + K q + D q̇ by the recursive Newton–Euler algorithm.
///
/// Args:
///     model (WhipModel): the model.
///     q, qd, qdd (numpy.ndarray[float64]): (B, ndof) coordinates, rates, accelerations.
///     threads (int | None): thread count.
///
/// Returns:
///     numpy.ndarray[float64]: (B, ndof) generalised forces (joint torques [N·m] in the joint rows).
#[pyfunction]
#[pyo3(signature = (model, q, qd, qdd, threads=None))]
pub fn inverse_dynamics<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    q: &Bound<'py, PyAny>,
    qd: &Bound<'py, PyAny>,
    qdd: &Bound<'py, PyAny>,
    threads: Option<usize>,
) -> PyResult<Arr<'py>> {
    let model = &model.get().inner;
    let n = model.ndof();
    let States { q, qd, qdd, b } = state(py, q, qd, qdd, n)?;
    let threads = check_threads(py, threads)?;
    let out = run_detached(py, move || batch::inverse_dynamics(model, &q, &qd, &qdd, threads))?;
    to_numpy(py, "inverse_dynamics", out, &[b, n])
}

/// Inverse dynamics and its exact derivatives [∂τ/∂q, ∂τ/∂q̇, ∂τ/∂q̈] (forward-mode duals).
///
/// Args:
///     model (WhipModel): the model.
///     q, qd, qdd (numpy.ndarray[float64]): (B, ndof) coordinates, rates, accelerations.
///     threads (int | None): thread count.
///
/// Returns:
///     tuple[numpy.ndarray, numpy.ndarray]: τ (B, ndof) and its Jacobian (B, ndof, 3·ndof).
#[pyfunction]
#[pyo3(signature = (model, q, qd, qdd, threads=None))]
pub fn inverse_dynamics_jacobian<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    q: &Bound<'py, PyAny>,
    qd: &Bound<'py, PyAny>,
    qdd: &Bound<'py, PyAny>,
    threads: Option<usize>,
) -> PyResult<(Arr<'py>, Arr<'py>)> {
    let model = &model.get().inner;
    let n = model.ndof();
    let States { q, qd, qdd, b } = state(py, q, qd, qdd, n)?;
    let threads = check_threads(py, threads)?;
    let (tau, jac) = run_detached(py, move || batch::inverse_dynamics_jacobian(model, &q, &qd, &qdd, threads))?;
    Ok((to_numpy(py, "inverse_dynamics", tau, &[b, n])?, to_numpy(py, "inverse_dynamics_jacobian", jac, &[b, n, 3 * n])?))
}
