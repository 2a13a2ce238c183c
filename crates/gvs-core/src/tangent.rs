//! Exact derivatives: the f64 kernels run on [`Dual`] numbers.
//!
//! - Pose derivatives come from the Jacobian the recursion already carries
//!   ([`crate::kinematics::tip_jacobian`]); the SE(3) log error adds the inverse right Jacobian
//!   `T(−δ)⁻¹` of the log.
//! - Rollout derivatives seed the joint-path parameters (θ, or spline knot values) as dual
//!   tangents and integrate the same RK4 rollout in dual arithmetic: the rope state picks the
//!   tangents up through the dynamics, so `d tip(T) / d params` is exact (no finite differences).
//!   Parameters are processed in chunks of [`CHUNK`] tangents to bound memory and cost.
//! - The dynamics inside that rollout ([`TangentWorkspace`]) never forms a dual mass matrix. The
//!   rope accelerations solve `ID_r(q, q̇, q̈) = 0` and the torques are `τ = ID_j(q, q̇, q̈)`
//!   ([`crate::rnea`]), so along any tangent direction, with `q̈` held at its value,
//!   ```text
//!   M_rr dq̈_r = −dID_r,        dτ = dID_j + M_jr dq̈_r.
//!   ```
//!   The values come from the f64 forward dynamics (whose `M` and Cholesky factor give the
//!   solves); `dID` is one inverse-dynamics pass on duals, O(sites · (6 + n)) per tangent instead
//!   of the O(sites · 6n) dual Jacobian and the dual `JᵀMJ`.
//! - Rope-parameter derivatives ([`rollout_rope_tangents`]) run the same rollout with the joint
//!   path constant and the rope's parameters seeded instead, as the unit factors of
//!   [`RopeScales::log_parameter_tangents`]: the dual pass then adds the explicit
//!   `∂ID_r/∂log p` to `dID_r`,
//!   ```text
//!   M_rr dq̈_r = −(∂ID_r/∂q_r dq_r + ∂ID_r/∂q̇_r dq̇_r + ∂ID_r/∂log p),
//!   ```
//!   and the output walk adds `∂tip/∂log p` (length only) at every recorded frame. For ρ, E, η
//!   the explicit terms are `ID_r − K q − D q̇`, `K q_r` and `D q̇_r`; L enters every table
//!   (crate::ropes).

use std::ops::Range;

use nalgebra::{Matrix6, Vector3};

use crate::actuation::{CubicSpline, FilteredSteps, JointPath};
use crate::dynamics::{NotPositiveDefinite, Workspace};
use crate::integrate::{rollout, Prescribed, PrescribedDynamics};
use crate::kinematics::{tip_jacobian, tip_pose, tip_pose_scaled};
use crate::lie::{log_se3, Dexp, Se3, V6};
use crate::model::WhipModel;
use crate::rnea::{rnea_scaled, RneaWorkspace};
use crate::rollout::{RolloutOptions, Status};
use crate::ropes::{RopeScales, N_ROPE_PARAMS};
use crate::scalar::{cholesky_solve, Columns, Dual, Real};

/// Number of tangent directions carried per pass.
pub const CHUNK: usize = 8;

/// The narrower chunk of a batch that has fewer samples than threads (`crate::batch`): each
/// sample's tangents then run as two rollouts of `HALF` in parallel.
pub(crate) const HALF: usize = CHUNK / 2;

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

/// Prescribed-joint dynamics with `N` exact tangents (see the module documentation): the f64
/// forward dynamics for the values, one dual inverse-dynamics pass for the tangents.
#[derive(Debug, Clone)]
pub struct TangentWorkspace<const N: usize> {
    values: Workspace<f64>,
    rnea: RneaWorkspace<Dual<N>>,
    /// Real parts of `q`, `q̇` (n) and `q̈_j` (m); the f64 `q̈_r` (n − m) and torques (m).
    q: Vec<f64>,
    qd: Vec<f64>,
    qdd_j: Vec<f64>,
    qdd_r: Vec<f64>,
    torque: Vec<f64>,
    /// `q̈` with the tangents of `q̈_j` and the value of `q̈_r` (n); `ID` there (n).
    qdd: Vec<Dual<N>>,
    tau: Vec<Dual<N>>,
    rhs: Vec<Columns<N>>,
    /// The rope's parameters as seeded factors, when they are differentiated.
    scales: Option<RopeScales<Dual<N>>>,
}

impl<const N: usize> TangentWorkspace<N> {
    /// Buffers sized for `model`, for tangents carried by `q`, `q̇` and the joint path.
    pub fn new(model: &WhipModel) -> Self {
        Self::with_rope_scales(model, None)
    }

    /// Buffers sized for `model`; with `scales`, the tangents of the rope's parameters seeded
    /// in them are added ([`crate::ropes`]).
    pub fn with_rope_scales(model: &WhipModel, scales: Option<RopeScales<Dual<N>>>) -> Self {
        let (n, m) = (model.ndof(), model.n_joints());
        TangentWorkspace {
            values: Workspace::new(model),
            rnea: RneaWorkspace::new(),
            q: vec![0.0; n],
            qd: vec![0.0; n],
            qdd_j: vec![0.0; m],
            qdd_r: vec![0.0; n - m],
            torque: vec![0.0; m],
            qdd: vec![Dual::constant(0.0); n],
            tau: vec![Dual::constant(0.0); n],
            rhs: vec![Columns([0.0; N]); n - m],
            scales,
        }
    }
}

impl<const N: usize> PrescribedDynamics<Dual<N>> for TangentWorkspace<N> {
    fn accelerations(
        &mut self,
        model: &WhipModel,
        q: &[Dual<N>],
        qd: &[Dual<N>],
        qdd_joints: &[Dual<N>],
        qdd_rope: &mut [Dual<N>],
        torque: &mut [Dual<N>],
    ) -> Result<(), NotPositiveDefinite> {
        let (n, m) = (model.ndof(), model.n_joints());
        let r = n - m;
        let values = |dst: &mut [f64], src: &[Dual<N>]| dst.iter_mut().zip(src).for_each(|(d, s)| *d = s.re);
        values(&mut self.q, q);
        values(&mut self.qd, qd);
        values(&mut self.qdd_j, qdd_joints);
        crate::dynamics::prescribed_accelerations(model, &mut self.values, &self.q, &self.qd, &self.qdd_j, &mut self.qdd_r, &mut self.torque)?;
        self.qdd[..m].copy_from_slice(qdd_joints);
        for (a, &v) in self.qdd[m..].iter_mut().zip(&self.qdd_r) {
            *a = Dual::constant(v);
        }
        rnea_scaled(model, &mut self.rnea, q, qd, &self.qdd, self.scales.as_ref(), &mut self.tau);
        let factor = self.values.rope_factor(model);
        let mass = &self.values.mass;
        for (a, &v) in qdd_rope.iter_mut().zip(&self.qdd_r) {
            *a = Dual::constant(v);
        }
        for (j, t) in torque.iter_mut().enumerate() {
            *t = Dual { re: self.torque[j], eps: self.tau[j].eps };
        }
        for (b, t) in self.rhs.iter_mut().zip(&self.tau[m..]) {
            *b = Columns(t.eps.map(|x| -x));
        }
        cholesky_solve(factor, r, &mut self.rhs);
        for (a, d) in qdd_rope.iter_mut().zip(&self.rhs) {
            a.eps = d.0;
        }
        for (j, t) in torque.iter_mut().enumerate() {
            let row = &mass[j * n + m..(j + 1) * n];
            for e in 0..N {
                t.eps[e] += row.iter().zip(&self.rhs).map(|(a, b)| a * b.0[e]).sum::<f64>();
            }
        }
        Ok(())
    }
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
    /// The number of parameters.
    pub(crate) fn len(&self) -> usize {
        match self {
            PathParams::Theta { theta, .. } => theta.len(),
            PathParams::Knots { values, .. } => values.len(),
        }
    }

    /// The parameter that tangent position `pos` (`0 .. len()`, the order in which [`chunks`]
    /// take the parameters) seeds. θ goes segment by segment (every joint's set point of
    /// segment 0, then of segment 1, …): a segment's set points move nothing before the segment
    /// starts, so the tangents of a chunk's later segments stay exactly zero for longer, and the
    /// batch path skips an inverse-dynamics pass whose tangents are all zero. Knot values keep
    /// their order (each moves the whole spline).
    pub(crate) fn seeded_param(&self, pos: usize) -> usize {
        match self {
            PathParams::Theta { theta, segments } => {
                let m = theta.len() / segments;
                (pos % m) * segments + pos / m
            }
            PathParams::Knots { .. } => pos,
        }
    }
}

/// The columns of a Jacobian of `p` parameters that one tangent rollout computes, `width` at a
/// time (the last chunk may be narrower).
pub(crate) fn chunks(p: usize, width: usize) -> impl Iterator<Item = Range<usize>> {
    (0..p).step_by(width.max(1)).map(move |first| first..(first + width).min(p))
}

/// The joint path of `PathParams` with the parameters at the tangent positions `cols`
/// ([`PathParams::seeded_param`]) seeded as the tangents `0 .. cols.len()` of `Dual<N>` (the
/// others constant, the remaining tangents zero).
#[derive(Debug, Clone)]
pub(crate) enum SeededPath<const N: usize> {
    /// θ through the filter.
    Theta(FilteredSteps<Dual<N>>),
    /// Spline knots.
    Knots(CubicSpline<Dual<N>>),
}

impl<const N: usize> SeededPath<N> {
    /// The path of `params` for `model` over `horizon` seconds, the parameters at the tangent
    /// positions `cols` seeded.
    pub(crate) fn new(model: &WhipModel, params: PathParams<'_>, cols: Range<usize>, horizon: f64) -> Self {
        assert!(cols.len() <= N, "SeededPath: expected at most {N} seeded parameters, got {}", cols.len());
        let m = model.n_joints();
        let mut tangent = vec![None; params.len()];
        for (e, pos) in cols.enumerate() {
            tangent[params.seeded_param(pos)] = Some(e);
        }
        let seed = |values: &[f64]| -> Vec<Dual<N>> {
            values.iter().zip(&tangent).map(|(&v, e)| e.map_or(Dual::constant(v), |e| Dual::variable(v, e))).collect()
        };
        match params {
            PathParams::Theta { theta, segments } => SeededPath::Theta(FilteredSteps::new(&seed(theta), m, segments, horizon, model.description.actuation.filter_bandwidth)),
            PathParams::Knots { times, values } => SeededPath::Knots(CubicSpline::new(times, &seed(values), m)),
        }
    }
}

impl<const N: usize> JointPath<Dual<N>> for SeededPath<N> {
    fn eval(&self, t: f64, q: &mut [Dual<N>], qd: &mut [Dual<N>], qdd: &mut [Dual<N>]) {
        match self {
            SeededPath::Theta(path) => path.eval(t, q, qd, qdd),
            SeededPath::Knots(path) => path.eval(t, q, qd, qdd),
        }
    }
}

/// What one tangent rollout gives of a sample's Jacobian: how it ended, `tip(T)` and the
/// columns `cols` of `d tip(T) / d params` (3 × cols.len(), row-major), column e that of the
/// parameter `cols[e]`; NaN if it failed.
#[derive(Debug, Clone)]
pub(crate) struct JacobianChunk {
    cols: Vec<usize>,
    status: Status,
    tip: [f64; 3],
    jac: Vec<f64>,
}

impl JacobianChunk {
    /// The chunk of the parameters of `params` at the tangent positions `positions`, seeded as
    /// the first tangents of `tip`, from a rollout that ended with `status` (`tip` is read only
    /// if it is ok).
    pub(crate) fn new<const N: usize>(params: &PathParams<'_>, positions: Range<usize>, status: Status, tip: &Vector3<Dual<N>>) -> Self {
        let cols: Vec<usize> = positions.map(|pos| params.seeded_param(pos)).collect();
        let w = cols.len();
        if !status.is_ok() {
            return JacobianChunk { cols, status, tip: [f64::NAN; 3], jac: vec![f64::NAN; 3 * w] };
        }
        let jac = (0..3).flat_map(|k| tip[k].eps[..w].iter().copied()).collect();
        JacobianChunk { cols, status, tip: [tip[0].re(), tip[1].re(), tip[2].re()], jac }
    }
}

/// [`rollout_tip_jacobian`]'s result of one sample, filled chunk of parameters by chunk.
#[derive(Debug, Clone)]
pub(crate) struct TipJacobianOfSample {
    status: Status,
    tip: [f64; 3],
    /// `d tip(T) / d params` (3 × P, row-major).
    jac: Vec<f64>,
}

impl TipJacobianOfSample {
    /// Nothing recorded yet, for `p` parameters.
    pub(crate) fn unfinished(p: usize) -> Self {
        TipJacobianOfSample { status: Status::Ok, tip: [f64::NAN; 3], jac: vec![f64::NAN; 3 * p] }
    }

    /// Whether every chunk recorded so far ended well (later chunks would change nothing else).
    pub(crate) fn is_ok(&self) -> bool {
        self.status.is_ok()
    }

    /// Adds a chunk's columns. Chunks are recorded in the order of their columns: a failed
    /// rollout makes the whole sample NaN with its status, and later chunks change nothing.
    pub(crate) fn record(&mut self, chunk: JacobianChunk) {
        if !self.status.is_ok() {
            return;
        }
        let p = self.jac.len() / 3;
        if !chunk.status.is_ok() {
            *self = TipJacobianOfSample { status: chunk.status, tip: [f64::NAN; 3], jac: vec![f64::NAN; 3 * p] };
            return;
        }
        let w = chunk.cols.len();
        self.tip = chunk.tip;
        for k in 0..3 {
            for (e, &col) in chunk.cols.iter().enumerate() {
                self.jac[k * p + col] = chunk.jac[k * w + e];
            }
        }
    }

    /// `(status, tip(T), d tip(T) / d params)`.
    pub(crate) fn into_parts(self) -> (Status, [f64; 3], Vec<f64>) {
        (self.status, self.tip, self.jac)
    }
}

/// One rollout with the parameters of `params` at the tangent positions `cols` seeded as the
/// tangents of `Dual<N>`: those columns of the sample's Jacobian.
pub(crate) fn rollout_jacobian_chunk<const N: usize>(model: &WhipModel, params: PathParams<'_>, cols: Range<usize>, opts: &RolloutOptions) -> JacobianChunk {
    let horizon = opts.steps as f64 * opts.dt;
    let path = SeededPath::<N>::new(model, params, cols.clone(), horizon);
    let mut ws = TangentWorkspace::<N>::new(model);
    let mut sys = Prescribed::new(model, &mut ws, &path);
    let x0 = vec![Dual::constant(0.0); 2 * model.n_rope()];
    let mut q_end = Vec::new();
    let last = opts.n_frames() - 1;
    let status = rollout(&mut sys, model, &x0, opts, |frame, _, q, _, _| {
        if frame == last {
            q_end = q.to_vec();
        }
    });
    let tip = if status.is_ok() { tip_pose(model, &q_end).p } else { Vector3::repeat(Dual::constant(f64::NAN)) };
    JacobianChunk::new(&params, cols, status, &tip)
}

/// `tip(T)` (3) and `d tip(T) / d params` (3 × P, row-major) of a prescribed-joint rollout
/// from the hanging rest state. NaN where the rollout diverged.
pub fn rollout_tip_jacobian(model: &WhipModel, params: PathParams<'_>, opts: &RolloutOptions) -> (Status, [f64; 3], Vec<f64>) {
    let mut out = TipJacobianOfSample::unfinished(params.len());
    for cols in chunks(params.len(), CHUNK) {
        out.record(rollout_jacobian_chunk::<CHUNK>(model, params, cols, opts));
        if !out.is_ok() {
            break;
        }
    }
    out.into_parts()
}

/// Tip positions at the recorded frames of a prescribed-joint rollout and their derivatives with
/// respect to the log rope parameters ([`crate::ropes::ROPE_PARAMS`] order).
#[derive(Debug, Clone, PartialEq)]
pub struct RopeTangents {
    /// How the rollout ended.
    pub status: Status,
    /// `tip(t_k)` (F, 3) \[m\]; NaN from the frame of a divergence on.
    pub tip: Vec<f64>,
    /// `d tip(t_k) / d log p` (F, 3, 4) \[m\]: the tip's displacement per relative change of each
    /// parameter; NaN where `tip` is.
    pub jac: Vec<f64>,
}

/// [`RopeTangents`] of the rollout whose joints follow `params` (θ or knots, not differentiated),
/// from the hanging rest state (which does not depend on the rope's parameters).
pub fn rollout_rope_tangents(model: &WhipModel, params: PathParams<'_>, opts: &RolloutOptions) -> RopeTangents {
    const P: usize = N_ROPE_PARAMS;
    let constant = |v: &[f64]| -> Vec<Dual<P>> { v.iter().map(|&x| Dual::constant(x)).collect() };
    let m = model.n_joints();
    let horizon = opts.steps as f64 * opts.dt;
    match params {
        PathParams::Theta { theta, segments } => {
            let path = FilteredSteps::new(&constant(theta), m, segments, horizon, model.description.actuation.filter_bandwidth);
            rope_tangents_along(model, &path, opts)
        }
        PathParams::Knots { times, values } => rope_tangents_along(model, &CubicSpline::new(times, &constant(values), m), opts),
    }
}

fn rope_tangents_along<P: JointPath<Dual<N_ROPE_PARAMS>>>(model: &WhipModel, path: &P, opts: &RolloutOptions) -> RopeTangents {
    const K: usize = N_ROPE_PARAMS;
    let scales = RopeScales::log_parameter_tangents();
    let mut ws = TangentWorkspace::<K>::with_rope_scales(model, Some(scales));
    let mut sys = Prescribed::new(model, &mut ws, path);
    let x0 = vec![Dual::constant(0.0); 2 * model.n_rope()];
    let f = opts.n_frames();
    let (mut tip, mut jac) = (vec![f64::NAN; 3 * f], vec![f64::NAN; 3 * K * f]);
    let mut q_values = vec![0.0; model.ndof()];
    let status = rollout(&mut sys, model, &x0, opts, |frame, _, q, _, _| {
        // The values by the f64 walk, so that they are the plain rollout's bits: the dual walk's
        // real parts can differ from them in the last bit (a dual divides by multiplying with
        // the inverse, in the closed-form exponential coefficients of large rotations).
        q_values.iter_mut().zip(q).for_each(|(v, x)| *v = x.re);
        let value = tip_pose(model, &q_values).p;
        let tangent = tip_pose_scaled(model, q, Some(&scales)).p;
        for c in 0..3 {
            tip[3 * frame + c] = value[c];
            jac[(3 * frame + c) * K..(3 * frame + c + 1) * K].copy_from_slice(&tangent[c].eps);
        }
    });
    RopeTangents { status, tip, jac }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::prescribed_accelerations;
    use crate::testing::uniform;

    /// Duals with values `re` and tangents drawn from `seed`.
    fn seeded<const N: usize>(re: &[f64], seed: u64, scale: f64) -> Vec<Dual<N>> {
        let eps = uniform(re.len() * N, seed, scale);
        re.iter().enumerate().map(|(i, &v)| Dual { re: v, eps: std::array::from_fn(|e| eps[i * N + e]) }).collect()
    }

    /// θ (m, S) row-major is seeded segment by segment, every parameter once; knots in order.
    #[test]
    fn tangent_positions_take_theta_segment_by_segment() {
        let theta = [0.0; 8];
        let params = PathParams::Theta { theta: &theta, segments: 4 };
        let order: Vec<usize> = (0..8).map(|pos| params.seeded_param(pos)).collect();
        assert_eq!(order, [0, 4, 1, 5, 2, 6, 3, 7]);
        let values = [0.0; 6];
        let knots = PathParams::Knots { times: &[0.0, 0.1, 0.2], values: &values };
        assert_eq!((0..6).map(|pos| knots.seeded_param(pos)).collect::<Vec<_>>(), [0, 1, 2, 3, 4, 5]);
    }

    #[test]
    fn tangents_through_the_inverse_dynamics_equal_the_fully_dual_forward_dynamics() {
        // Two different algorithms for the same exact derivative: the dual inverse dynamics with
        // the f64 factor, and dual arithmetic through M, F and the Cholesky solve.
        for model in [WhipModel::whip20(), crate::testing::many_strains_model()] {
            compare_with_fully_dual(&model);
        }
    }

    fn compare_with_fully_dual(model: &WhipModel) {
        const N: usize = 3;
        let (n, m) = (model.ndof(), model.n_joints());
        let mut fast = TangentWorkspace::<N>::new(model);
        let mut slow = Workspace::<Dual<N>>::new(model);
        for (seed, scale) in [(1, 0.0), (2, 1.0), (3, 2.0)] {
            let q = seeded::<N>(&uniform(n, seed, scale), seed + 10, 1.0);
            let qd = seeded::<N>(&uniform(n, seed + 1, 2.0 * scale), seed + 11, 1.0);
            let qdd_j = seeded::<N>(&uniform(m, seed + 2, 5.0), seed + 12, 1.0);
            let (mut a_fast, mut t_fast) = (vec![Dual::constant(0.0); n - m], vec![Dual::constant(0.0); m]);
            let (mut a_slow, mut t_slow) = (a_fast.clone(), t_fast.clone());
            fast.accelerations(model, &q, &qd, &qdd_j, &mut a_fast, &mut t_fast).unwrap();
            prescribed_accelerations(model, &mut slow, &q, &qd, &qdd_j, &mut a_slow, &mut t_slow).unwrap();
            for (x, y) in a_fast.iter().chain(&t_fast).zip(a_slow.iter().chain(&t_slow)) {
                let tol = 1e-9 * (1.0 + y.re.abs() + y.eps.iter().fold(0.0f64, |a, e| a.max(e.abs())));
                assert!((x.re - y.re).abs() <= tol, "value {} vs {}", x.re, y.re);
                for e in 0..N {
                    assert!((x.eps[e] - y.eps[e]).abs() <= tol, "tangent {e}: {} vs {}", x.eps[e], y.eps[e]);
                }
            }
        }
    }
}
