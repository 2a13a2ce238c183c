//! Batched rollouts: θ-driven, knot-driven (prescribed joints) and torque-driven.
//!
//! Every function checks its arguments under the GIL, copies them, runs the rayon-parallel core
//! with the GIL released, and returns a dict of NumPy arrays that own the core's buffers.

use gvs_core::batch;
use gvs_core::ropes::{SampleModels, N_ROPE_PARAMS};
use gvs_core::{RolloutBatch, RolloutOptions, WhipModel};
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{check_threads, to_numpy, ArrayArg, Dim};
use crate::error::{run_attached, run_detached};
use crate::model::PyWhipModel;

/// Rollout outputs as a dict: `t` (F,), `q`, `qd` (B, F, n), `torque` (B, F, m), `points`,
/// `points_vel` (B, F, P, 3), `ok` (B,) bool and `status` (list of B str).
fn rollout_dict<'py>(py: Python<'py>, model: &WhipModel, r: RolloutBatch) -> PyResult<Bound<'py, PyDict>> {
    let (b, f) = (r.batch, r.t.len());
    let (n, m, p) = (model.ndof(), model.n_joints(), model.n_points());
    let d = PyDict::new(py);
    d.set_item("t", to_numpy(py, "t", r.t, &[f])?)?;
    d.set_item("q", to_numpy(py, "q", r.q, &[b, f, n])?)?;
    d.set_item("qd", to_numpy(py, "qd", r.qd, &[b, f, n])?)?;
    d.set_item("torque", to_numpy(py, "torque", r.torque, &[b, f, m])?)?;
    d.set_item("points", to_numpy(py, "points", r.points, &[b, f, p, 3])?)?;
    d.set_item("points_vel", to_numpy(py, "points_vel", r.points_vel, &[b, f, p, 3])?)?;
    let ok: Vec<bool> = r.status.iter().map(|s| s.is_ok()).collect();
    let status: Vec<String> = r.status.iter().map(|s| s.to_string()).collect();
    d.set_item("ok", ok.into_pyarray(py))?;
    d.set_item("status", status)?;
    Ok(d)
}

/// Checked rollout options (dt > 0, a whole number of steps, record_every divides them).
pub fn options(py: Python<'_>, dt: f64, duration: f64, record_every: usize) -> PyResult<RolloutOptions> {
    run_attached(py, || RolloutOptions::new(dt, duration, record_every))
}

/// Checks the optional per-sample rope parameters `ropes` (B, 4) against the batch size; their
/// values are checked by the core, row and field named, when the models are built.
pub fn ropes_arg(py: Python<'_>, obj: Option<&Bound<'_, PyAny>>, b: usize) -> PyResult<Option<Vec<f64>>> {
    match ArrayArg::extract_opt(obj, "ropes")? {
        None => Ok(None),
        Some(a) => {
            a.expect(py, &[Dim::Named("B", b), Dim::Is(N_ROPE_PARAMS)])?;
            Ok(Some(a.data))
        }
    }
}

/// Simulates a batch of θ-driven rollouts (prescribed joints; the θ action of docs/benchmark.md).
///
/// Args:
///     model (WhipModel): the model.
///     theta (numpy.ndarray[float64]): (B, n_joints, S) set points [rad], S equal segments.
///     dt (float): RK4 step [s].
///     duration (float): horizon T [s], a whole number of steps.
///     record_every (int): record every k-th step (and t = 0).
///     threads (int | None): None: the per-process default pool (all cores, or RAYON_NUM_THREADS); k: a pool of k threads.
///     ropes (numpy.ndarray[float64] | None): (B, 4) per-sample rope parameters in `ROPE_PARAMS`
///         order (length [m], density [kg/m³], Young's modulus [Pa], damping [Pa·s]) replacing the
///         model's; None: the model's rope for every sample.
///     kernels (str): "auto" (the batch path where it applies, else the generic one), "generic"
///         or "batch"; each sample's results are the same bits on either.
///
/// Returns:
///     dict: `t`, `q`, `qd`, `torque`, `points`, `points_vel`, `ok`, `status`.
#[pyfunction]
#[pyo3(signature = (model, theta, dt, duration, record_every, threads=None, ropes=None, kernels="auto"))]
#[allow(clippy::too_many_arguments)]
pub fn simulate_theta<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    theta: &Bound<'py, PyAny>,
    dt: f64,
    duration: f64,
    record_every: usize,
    threads: Option<usize>,
    ropes: Option<&Bound<'py, PyAny>>,
    kernels: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let model = &model.get().inner;
    let kernels = run_attached(py, || batch::Kernels::from_name("kernels", kernels))?;
    let theta = ArrayArg::extract(theta, "theta")?;
    let shape = theta.expect(py, &[Dim::Any("B", 1), Dim::Is(model.n_joints()), Dim::Any("S", 1)])?;
    theta.expect_finite(py)?;
    let ropes = ropes_arg(py, ropes, shape[0])?;
    let threads = check_threads(py, threads)?;
    let opts = options(py, dt, duration, record_every)?;
    let n_segments = shape[2];
    let data = theta.data;
    let r = run_detached(py, move || {
        let models = SampleModels::with_ropes(model, ropes.as_deref(), shape[0])?;
        batch::simulate_theta_on(kernels, &models, &data, n_segments, opts, threads)
    })?;
    rollout_dict(py, model, r)
}

/// Checks `knot_times` (K,) and the per-sample knot values (B, K, n_joints); returns them with B.
pub fn knots<'py>(
    py: Python<'py>,
    model: &WhipModel,
    knot_times: &Bound<'py, PyAny>,
    values: &Bound<'py, PyAny>,
    values_name: &'static str,
) -> PyResult<(ArrayArg, ArrayArg, usize)> {
    let kt = ArrayArg::extract(knot_times, "knot_times")?;
    let k = kt.expect(py, &[Dim::Any("K", 1)])?[0];
    kt.expect_finite(py)?;
    let kv = ArrayArg::extract(values, values_name)?;
    let b = kv.expect(py, &[Dim::Any("B", 1), Dim::Named("K = len(knot_times)", k), Dim::Is(model.n_joints())])?[0];
    kv.expect_finite(py)?;
    Ok((kt, kv, b))
}

fn optional_state(
    py: Python<'_>,
    obj: Option<&Bound<'_, PyAny>>,
    name: &'static str,
    b: usize,
    width: usize,
) -> PyResult<Option<Vec<f64>>> {
    match ArrayArg::extract_opt(obj, name)? {
        None => Ok(None),
        Some(a) => {
            a.expect(py, &[Dim::Named("B (the batch size)", b), Dim::Is(width)])?;
            a.expect_finite(py)?;
            Ok(Some(a.data))
        }
    }
}

/// Simulates rollouts whose joints follow the C² cubic spline through knots (prescribed joints).
///
/// Args:
///     model (WhipModel): the model.
///     knot_times (numpy.ndarray[float64]): (K,) knot times [s], starting at 0, increasing.
///     joint_knots (numpy.ndarray[float64]): (B, K, n_joints) joint angles at the knots [rad].
///     dt (float): RK4 step [s].
///     duration (float): horizon [s]; the joints hold the last knot after it.
///     record_every (int): record every k-th step.
///     rope_q0 (numpy.ndarray[float64] | None): (B, n_rope) initial rope coordinates.
///     rope_qd0 (numpy.ndarray[float64] | None): (B, n_rope) initial rope rates [1/s].
///     threads (int | None): thread count.
///     ropes (numpy.ndarray[float64] | None): (B, 4) per-sample rope parameters, as `simulate_theta`.
///     kernels (str): as `simulate_theta`.
///
/// Returns:
///     dict: as `simulate_theta`.
#[pyfunction]
#[pyo3(signature = (model, knot_times, joint_knots, dt, duration, record_every, rope_q0=None, rope_qd0=None, threads=None, ropes=None, kernels="auto"))]
#[allow(clippy::too_many_arguments)]
pub fn simulate_joints<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    knot_times: &Bound<'py, PyAny>,
    joint_knots: &Bound<'py, PyAny>,
    dt: f64,
    duration: f64,
    record_every: usize,
    rope_q0: Option<&Bound<'py, PyAny>>,
    rope_qd0: Option<&Bound<'py, PyAny>>,
    threads: Option<usize>,
    ropes: Option<&Bound<'py, PyAny>>,
    kernels: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let model = &model.get().inner;
    let kernels = run_attached(py, || batch::Kernels::from_name("kernels", kernels))?;
    let (kt, kv, b) = knots(py, model, knot_times, joint_knots, "joint_knots")?;
    let q0 = optional_state(py, rope_q0, "rope_q0", b, model.n_rope())?;
    let qd0 = optional_state(py, rope_qd0, "rope_qd0", b, model.n_rope())?;
    let ropes = ropes_arg(py, ropes, b)?;
    let threads = check_threads(py, threads)?;
    let opts = options(py, dt, duration, record_every)?;
    let (kt, kv) = (kt.data, kv.data);
    let r = run_detached(py, move || {
        let models = SampleModels::with_ropes(model, ropes.as_deref(), b)?;
        batch::simulate_joints_on(kernels, &models, &kt, &kv, (q0.as_deref(), qd0.as_deref()), opts, threads)
    })?;
    rollout_dict(py, model, r)
}

/// Simulates rollouts driven by joint torques given at knots (the joints are free).
///
/// Args:
///     model (WhipModel): the model.
///     knot_times (numpy.ndarray[float64]): (K,) knot times [s], starting at 0, increasing.
///     torque_knots (numpy.ndarray[float64]): (B, K, n_joints) joint torques at the knots [N·m].
///     dt (float): RK4 step [s].
///     duration (float): horizon [s].
///     record_every (int): record every k-th step.
///     q0 (numpy.ndarray[float64] | None): (B, ndof) initial coordinates (default 0).
///     qd0 (numpy.ndarray[float64] | None): (B, ndof) initial rates (default 0).
///     threads (int | None): thread count.
///     ropes (numpy.ndarray[float64] | None): (B, 4) per-sample rope parameters, as `simulate_theta`.
///     kernels (str): as `simulate_theta`.
///
/// Returns:
///     dict: as `simulate_theta`.
#[pyfunction]
#[pyo3(signature = (model, knot_times, torque_knots, dt, duration, record_every, q0=None, qd0=None, threads=None, ropes=None, kernels="auto"))]
#[allow(clippy::too_many_arguments)]
pub fn simulate_torques<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    knot_times: &Bound<'py, PyAny>,
    torque_knots: &Bound<'py, PyAny>,
    dt: f64,
    duration: f64,
    record_every: usize,
    q0: Option<&Bound<'py, PyAny>>,
    qd0: Option<&Bound<'py, PyAny>>,
    threads: Option<usize>,
    ropes: Option<&Bound<'py, PyAny>>,
    kernels: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let model = &model.get().inner;
    let kernels = run_attached(py, || batch::Kernels::from_name("kernels", kernels))?;
    let (kt, kv, b) = knots(py, model, knot_times, torque_knots, "torque_knots")?;
    let q0 = optional_state(py, q0, "q0", b, model.ndof())?;
    let qd0 = optional_state(py, qd0, "qd0", b, model.ndof())?;
    let ropes = ropes_arg(py, ropes, b)?;
    let threads = check_threads(py, threads)?;
    let opts = options(py, dt, duration, record_every)?;
    let (kt, kv) = (kt.data, kv.data);
    let r = run_detached(py, move || {
        let models = SampleModels::with_ropes(model, ropes.as_deref(), b)?;
        batch::simulate_torques_on(kernels, &models, &kt, &kv, (q0.as_deref(), qd0.as_deref()), opts, threads)
    })?;
    rollout_dict(py, model, r)
}

/// The joint paths that θ prescribes: q, q̇, q̈ of each joint at the given times.
///
/// Args:
///     model (WhipModel): the model (its `actuation.filter_bandwidth`).
///     theta (numpy.ndarray[float64]): (B, n_joints, S) set points [rad].
///     duration (float): horizon T [s] (the segments are T / S long).
///     times (numpy.ndarray[float64]): (F,) times [s].
///
/// Returns:
///     numpy.ndarray[float64]: (B, F, n_joints, 3) [rad, rad/s, rad/s²].
#[pyfunction]
#[pyo3(signature = (model, theta, duration, times))]
pub fn theta_joint_path<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyWhipModel>,
    theta: &Bound<'py, PyAny>,
    duration: f64,
    times: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, numpy::PyArrayDyn<f64>>> {
    let model = &model.get().inner;
    let m = model.n_joints();
    let theta = ArrayArg::extract(theta, "theta")?;
    let shape = theta.expect(py, &[Dim::Any("B", 1), Dim::Is(m), Dim::Any("S", 1)])?;
    theta.expect_finite(py)?;
    let times = ArrayArg::extract(times, "times")?;
    let f = times.expect(py, &[Dim::Any("F", 0)])?[0];
    times.expect_finite(py)?;
    let (b, s) = (shape[0], shape[2]);
    let (th, ts) = (theta.data, times.data);
    let out = run_detached(py, move || batch::theta_joint_path(model, &th, s, duration, &ts))?;
    to_numpy(py, "theta_joint_path", out, &[b, f, m, 3])
}
