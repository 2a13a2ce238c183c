//! Exact derivatives (forward-mode tangents in gvs-core): tip Jacobians, the SE(3) log error and
//! the derivatives of tip(T) with respect to θ or to joint knots through the RK4 rollout.

use gvs_core::batch;
use gvs_core::ropes::{SampleModels, N_ROPE_PARAMS};
use pyo3::prelude::*;

use crate::convert::{check_threads, to_numpy, Arr, ArrayArg, Dim};
use crate::error::{run_attached, run_detached};
use crate::kinematics::{configurations, per_configuration};
use crate::model::PyWhipModel;
use crate::simulate::{knots, options, ropes_arg};

/// `(tip (B, 3), jac (jac_shape), status)` from a core result.
fn tip_jacobian_tuple<'py>(py: Python<'py>, r: batch::TipJacobian, jac_shape: &[usize]) -> PyResult<(Arr<'py>, Arr<'py>, Vec<String>)> {
    let status = r.status.iter().map(|s| s.to_string()).collect();
    Ok((to_numpy(py, "tip", r.tip, &[jac_shape[0], 3])?, to_numpy(py, "jac", r.jac, jac_shape)?, status))
}

/// Body-frame Jacobian of the tip pose, `[ω; v]` rows.
///
/// Args:
///     model (WhipModel): the model.
///     q (numpy.ndarray[float64]): (B, ndof).
///     threads (int | None): thread count.
///
/// Returns:
///     numpy.ndarray[float64]: (B, 6, ndof).
#[pyfunction]
#[pyo3(signature = (model, q, threads=None))]
pub fn tip_jacobian<'py>(py: Python<'py>, model: &Bound<'py, PyWhipModel>, q: &Bound<'py, PyAny>, threads: Option<usize>) -> PyResult<Arr<'py>> {
    let model = &model.get().inner;
    per_configuration(py, model, q, threads, "tip_jacobian", &[6, model.ndof()], batch::tip_jacobian)
}

/// Derivative of the world tip position with respect to q.
///
/// Args:
///     model (WhipModel): the model.
///     q (numpy.ndarray[float64]): (B, ndof).
///     threads (int | None): thread count.
///
/// Returns:
///     numpy.ndarray[float64]: (B, 3, ndof) [m].
#[pyfunction]
#[pyo3(signature = (model, q, threads=None))]
pub fn tip_position_jacobian<'py>(py: Python<'py>, model: &Bound<'py, PyWhipModel>, q: &Bound<'py, PyAny>, threads: Option<usize>) -> PyResult<Arr<'py>> {
    let model = &model.get().inner;
    per_configuration(py, model, q, threads, "tip_position_jacobian", &[3, model.ndof()], batch::tip_position_jacobian)
}

/// SE(3) log error `δ = log(goal⁻¹ · g_tip(q))` and its derivative.
///
/// Args:
///     model (WhipModel): the model.
///     q (numpy.ndarray[float64]): (B, ndof).
///     goal_pose (numpy.ndarray[float64]): (B, 4, 4) goal poses.
///     threads (int | None): thread count.
///
/// Returns:
///     tuple: δ (B, 6) `[ω; v]` and dδ/dq (B, 6, ndof).
#[pyfunction]
#[pyo3(signature = (model, q, goal_pose, threads=None))]
pub fn tip_log_error<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    q: &Bound<'py, PyAny>,
    goal_pose: &Bound<'py, PyAny>,
    threads: Option<usize>,
) -> PyResult<(Arr<'py>, Arr<'py>)> {
    let model = &model.get().inner;
    let n = model.ndof();
    let (q, b) = configurations(py, q, "q", n)?;
    let g = ArrayArg::extract(goal_pose, "goal_pose")?;
    g.expect(py, &[Dim::Named("B = len(q)", b), Dim::Is(4), Dim::Is(4)])?;
    g.expect_finite(py)?;
    let goal = g.data;
    let threads = check_threads(py, threads)?;
    let (d, j) = run_detached(py, move || batch::tip_log_error(model, &q, &goal, threads))?;
    Ok((to_numpy(py, "tip_log_error", d, &[b, 6])?, to_numpy(py, "tip_log_error jacobian", j, &[b, 6, n])?))
}

/// tip(T) of θ-driven rollouts and its exact derivative with respect to θ.
///
/// Args:
///     model (WhipModel): the model.
///     theta (numpy.ndarray[float64]): (B, n_joints, S).
///     dt (float): RK4 step [s].
///     duration (float): horizon T [s], a whole number of steps.
///     threads (int | None): thread count.
///     ropes (numpy.ndarray[float64] | None): (B, 4) per-sample rope parameters in `ROPE_PARAMS`
///         order replacing the model's (None: the model's rope for every sample).
///     kernels (str): "auto", "generic" or "batch", as `simulate_theta`; each sample's results
///         are the same bits on either.
///
/// Returns:
///     tuple: tip (B, 3) [m], jac (B, 3, n_joints, S) [m/rad], status (list of B str).
#[pyfunction]
#[pyo3(signature = (model, theta, dt, duration, threads=None, ropes=None, kernels="auto"))]
#[allow(clippy::too_many_arguments)]
pub fn rollout_jacobian_theta<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    theta: &Bound<'py, PyAny>,
    dt: f64,
    duration: f64,
    threads: Option<usize>,
    ropes: Option<&Bound<'py, PyAny>>,
    kernels: &str,
) -> PyResult<(Arr<'py>, Arr<'py>, Vec<String>)> {
    let model = &model.get().inner;
    let kernels = run_attached(py, || batch::Kernels::from_name("kernels", kernels))?;
    let m = model.n_joints();
    let theta = ArrayArg::extract(theta, "theta")?;
    let shape = theta.expect(py, &[Dim::Any("B", 1), Dim::Is(m), Dim::Any("S", 1)])?;
    theta.expect_finite(py)?;
    let (b, s) = (shape[0], shape[2]);
    let ropes = ropes_arg(py, ropes, b)?;
    let threads = check_threads(py, threads)?;
    let steps = options(py, dt, duration, 1)?.steps;
    let data = theta.data;
    let r = run_detached(py, move || {
        let models = SampleModels::with_ropes(model, ropes.as_deref(), b)?;
        batch::rollout_jacobian_theta_on(kernels, &models, &data, s, dt, steps, threads)
    })?;
    tip_jacobian_tuple(py, r, &[b, 3, m, s])
}

/// The tip path of θ-driven rollouts and its exact derivatives with respect to the log rope
/// parameters (forward-mode tangents through the RK4 rollout, each sample on its own rope).
///
/// `jac[b, k, :, j] = d tip(t_k) / d log p_j` with `p = ROPE_PARAMS` (length, density,
/// youngs_modulus, damping): the tip's displacement [m] per relative change of `p_j`.
///
/// Args:
///     model (WhipModel): the model (the rope of every sample unless `ropes` is given).
///     theta (numpy.ndarray[float64]): (B, n_joints, S) set points [rad].
///     dt (float): RK4 step [s].
///     duration (float): horizon T [s], a whole number of steps.
///     record_every (int): record every k-th step (and t = 0).
///     ropes (numpy.ndarray[float64] | None): (B, 4) per-sample rope parameters.
///     threads (int | None): thread count.
///
/// Returns:
///     tuple: tip (B, F, 3) [m], jac (B, F, 3, 4) [m], status (list of B str); NaN from a
///     divergence on.
#[pyfunction]
#[pyo3(signature = (model, theta, dt, duration, record_every, ropes=None, threads=None))]
#[allow(clippy::too_many_arguments)]
pub fn rope_jacobian_theta<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    theta: &Bound<'py, PyAny>,
    dt: f64,
    duration: f64,
    record_every: usize,
    ropes: Option<&Bound<'py, PyAny>>,
    threads: Option<usize>,
) -> PyResult<(Arr<'py>, Arr<'py>, Vec<String>)> {
    let model = &model.get().inner;
    let m = model.n_joints();
    let theta = ArrayArg::extract(theta, "theta")?;
    let shape = theta.expect(py, &[Dim::Any("B", 1), Dim::Is(m), Dim::Any("S", 1)])?;
    theta.expect_finite(py)?;
    let (b, s) = (shape[0], shape[2]);
    let ropes = ropes_arg(py, ropes, b)?;
    let threads = check_threads(py, threads)?;
    let opts = options(py, dt, duration, record_every)?;
    let data = theta.data;
    let r = run_detached(py, move || {
        let models = SampleModels::with_ropes(model, ropes.as_deref(), b)?;
        batch::rope_jacobian_theta(&models, &data, s, opts, threads)
    })?;
    rope_jacobian_tuple(py, r)
}

/// `rope_jacobian_theta` for rollouts whose joints follow the C² spline through knots (as
/// `simulate_joints`, the rope starting at rest).
///
/// Args:
///     model (WhipModel): the model.
///     knot_times (numpy.ndarray[float64]): (K,) knot times [s].
///     joint_knots (numpy.ndarray[float64]): (B, K, n_joints) joint angles at the knots [rad].
///     dt (float): RK4 step [s].
///     duration (float): horizon [s], a whole number of steps.
///     record_every (int): record every k-th step (and t = 0).
///     ropes (numpy.ndarray[float64] | None): (B, 4) per-sample rope parameters.
///     threads (int | None): thread count.
///
/// Returns:
///     tuple: tip (B, F, 3) [m], jac (B, F, 3, 4) [m], status (list of B str).
#[pyfunction]
#[pyo3(signature = (model, knot_times, joint_knots, dt, duration, record_every, ropes=None, threads=None))]
#[allow(clippy::too_many_arguments)]
pub fn rope_jacobian_joints<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    knot_times: &Bound<'py, PyAny>,
    joint_knots: &Bound<'py, PyAny>,
    dt: f64,
    duration: f64,
    record_every: usize,
    ropes: Option<&Bound<'py, PyAny>>,
    threads: Option<usize>,
) -> PyResult<(Arr<'py>, Arr<'py>, Vec<String>)> {
    let model = &model.get().inner;
    let (kt, kv, b) = knots(py, model, knot_times, joint_knots, "joint_knots")?;
    let ropes = ropes_arg(py, ropes, b)?;
    let threads = check_threads(py, threads)?;
    let opts = options(py, dt, duration, record_every)?;
    let (kt, kv) = (kt.data, kv.data);
    let r = run_detached(py, move || {
        let models = SampleModels::with_ropes(model, ropes.as_deref(), b)?;
        batch::rope_jacobian_joints(&models, &kt, &kv, opts, threads)
    })?;
    rope_jacobian_tuple(py, r)
}

/// tip(T) of knot-driven rollouts and its exact derivative with respect to the joint knots.
///
/// Args:
///     model (WhipModel): the model.
///     knot_times (numpy.ndarray[float64]): (K,) knot times [s].
///     joint_knots (numpy.ndarray[float64]): (B, K, n_joints) joint angles [rad].
///     dt (float): RK4 step [s].
///     duration (float): horizon [s], a whole number of steps.
///     threads (int | None): thread count.
///     ropes (numpy.ndarray[float64] | None): (B, 4) per-sample rope parameters.
///     kernels (str): "auto", "generic" or "batch", as `simulate_theta`.
///
/// Returns:
///     tuple: tip (B, 3) [m], jac (B, 3, K, n_joints) [m/rad], status (list of B str).
#[pyfunction]
#[pyo3(signature = (model, knot_times, joint_knots, dt, duration, threads=None, ropes=None, kernels="auto"))]
#[allow(clippy::too_many_arguments)]
pub fn rollout_jacobian_joints<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    knot_times: &Bound<'py, PyAny>,
    joint_knots: &Bound<'py, PyAny>,
    dt: f64,
    duration: f64,
    threads: Option<usize>,
    ropes: Option<&Bound<'py, PyAny>>,
    kernels: &str,
) -> PyResult<(Arr<'py>, Arr<'py>, Vec<String>)> {
    let model = &model.get().inner;
    let kernels = run_attached(py, || batch::Kernels::from_name("kernels", kernels))?;
    let m = model.n_joints();
    let (kt, kv, b) = knots(py, model, knot_times, joint_knots, "joint_knots")?;
    let k = kt.data.len();
    let ropes = ropes_arg(py, ropes, b)?;
    let threads = check_threads(py, threads)?;
    let steps = options(py, dt, duration, 1)?.steps;
    let (kt, kv) = (kt.data, kv.data);
    let r = run_detached(py, move || {
        let models = SampleModels::with_ropes(model, ropes.as_deref(), b)?;
        batch::rollout_jacobian_joints_on(kernels, &models, &kt, &kv, dt, steps, threads)
    })?;
    tip_jacobian_tuple(py, r, &[b, 3, k, m])
}

/// `(tip (B, F, 3), jac (B, F, 3, 4), status)` from a core result.
fn rope_jacobian_tuple<'py>(py: Python<'py>, r: batch::RopeJacobian) -> PyResult<(Arr<'py>, Arr<'py>, Vec<String>)> {
    let (b, f) = (r.batch, r.t.len());
    let status = r.status.iter().map(|s| s.to_string()).collect();
    Ok((to_numpy(py, "tip", r.tip, &[b, f, 3])?, to_numpy(py, "jac", r.jac, &[b, f, 3, N_ROPE_PARAMS])?, status))
}
