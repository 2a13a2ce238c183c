//! Exact derivatives: the f64 kernels run on [`Dual`] numbers.
//!
//! - Pose derivatives come from the Jacobian the recursion already carries
//!   ([`crate::kinematics::tip_jacobian`]); the SE(3) log error adds the inverse right Jacobian
//!   `T(−δ)⁻¹` of the log.
//! - Rollout derivatives seed the joint-path parameters (θ, or spline knot values) as dual
//!   tangents and integrate the same RK4 rollout in dual arithmetic: the rope state picks the
//!   tangents up through the dynamics, so `d tip(T) / d params` is exact (no finite differences).
//!   Parameters are processed in chunks of [`CHUNK`] tangents to bound memory and cost.

use nalgebra::{Matrix6, Vector3};

use crate::actuation::{CubicSpline, FilteredSteps, JointPath};
use crate::batch::{RolloutOptions, Status};
use crate::dynamics::Workspace;
use crate::integrate::{rollout, Prescribed};
use crate::kinematics::{tip_jacobian, tip_pose};
use crate::lie::{log_se3, Dexp, Se3, V6};
use crate::model::WhipModel;
use crate::scalar::{Dual, Real};

/// Number of tangent directions carried per pass.
pub const CHUNK: usize = 8;

/// Tip pose, `δ = log(goal⁻¹ g_tip(q))` and `dδ/dq` (6 × n, row-major):
/// `dδ = T(−δ)⁻¹ J_body dq`, since `log(exp(δ) exp(ε)) = δ + T(−δ)⁻¹ ε + O(ε²)`.
pub fn tip_log_error(model: &WhipModel, q: &[f64], goal: &Se3<f64>) -> (V6<f64>, Vec<f64>) {
    let n = model.ndof();
    let mut jac = vec![V6::zeros(); n];
    let g = tip_jacobian(model, q, &mut jac);
    let delta = log_se3(&goal.inverse().compose(&g));
    let jr: Matrix6<f64> = Dexp::new(&(-delta)).matrix();
    let lu = jr.lu();
    let mut out = vec![0.0; 6 * n];
    for (c, col) in jac.iter().enumerate() {
        let d = lu.solve(col).expect("T(−δ) is invertible for rotation angles below 2π");
        for k in 0..6 {
            out[k * n + c] = d[k];
        }
    }
    (delta, out)
}

/// Which parameters a rollout derivative is taken with respect to.
#[derive(Debug, Clone, Copy)]
pub enum PathParams<'a> {
    /// θ (m, S) row-major through the filter of [`FilteredSteps`] over `horizon` seconds.
    Theta {
        /// θ values.
        theta: &'a [f64],
        /// Number of segments `S`.
        segments: usize,
    },
    /// Spline knot values (K, m) row-major at `times`.
    Knots {
        /// Knot times (K,).
        times: &'a [f64],
        /// Knot values (K, m).
        values: &'a [f64],
    },
}

impl PathParams<'_> {
    fn len(&self) -> usize {
        match self {
            PathParams::Theta { theta, .. } => theta.len(),
            PathParams::Knots { values, .. } => values.len(),
        }
    }
}

/// Runs one rollout with the parameters `first .. first + CHUNK` seeded; returns the final tip
/// position as duals.
fn tip_with_tangents<P: JointPath<Dual<CHUNK>>>(model: &WhipModel, path: &P, opts: &RolloutOptions) -> (Status, Vector3<Dual<CHUNK>>) {
    let mut ws = Workspace::<Dual<CHUNK>>::new(model);
    let mut sys = Prescribed::new(model, &mut ws, path);
    let x0 = vec![Dual::constant(0.0); 2 * model.n_rope()];
    let mut q_end = Vec::new();
    let last = opts.n_frames() - 1;
    let status = rollout(&mut sys, model, &x0, opts, |frame, _, q, _, _| {
        if frame == last {
            q_end = q.to_vec();
        }
    });
    if !status.is_ok() {
        return (status, Vector3::repeat(Dual::constant(f64::NAN)));
    }
    (status, tip_pose(model, &q_end).p)
}

/// `tip(T)` (3) and `d tip(T) / d params` (3 × P, row-major) of a prescribed-joint rollout
/// from the hanging rest state. NaN where the rollout diverged.
pub fn rollout_tip_jacobian(model: &WhipModel, params: PathParams<'_>, opts: &RolloutOptions) -> (Status, [f64; 3], Vec<f64>) {
    let p = params.len();
    let m = model.n_joints();
    let horizon = opts.steps as f64 * opts.dt;
    let mut tip = [f64::NAN; 3];
    let mut jac = vec![f64::NAN; 3 * p];
    let mut status = Status::Ok;
    for first in (0..p).step_by(CHUNK) {
        let seed = |values: &[f64]| -> Vec<Dual<CHUNK>> {
            values
                .iter()
                .enumerate()
                .map(|(i, &v)| if i >= first && i < first + CHUNK { Dual::variable(v, i - first) } else { Dual::constant(v) })
                .collect()
        };
        let (st, tip_dual) = match params {
            PathParams::Theta { theta, segments } => {
                let path = FilteredSteps::new(&seed(theta), m, segments, horizon, model.description.actuation.filter_bandwidth);
                tip_with_tangents(model, &path, opts)
            }
            PathParams::Knots { times, values } => {
                let path = CubicSpline::new(times, &seed(values), m);
                tip_with_tangents(model, &path, opts)
            }
        };
        if !st.is_ok() {
            return (st, [f64::NAN; 3], vec![f64::NAN; 3 * p]);
        }
        status = st;
        for k in 0..3 {
            tip[k] = tip_dual[k].re();
            for i in first..p.min(first + CHUNK) {
                jac[k * p + i] = tip_dual[k].eps[i - first];
            }
        }
    }
    (status, tip, jac)
}
