//! RK4 rollouts of a group of samples on the batch path: [`crate::integrate::rollout`] of
//! [`crate::integrate::Prescribed`] (the joints follow paths) or of
//! [`crate::integrate::TorqueDriven`] (the joints are free, driven by torques) for every lane
//! at once, with the same operations in the same order, so each lane's frames and status are
//! the generic ones bit for bit.
//!
//! Lanes are independent: a lane whose mass matrix stops being positive definite, or whose
//! state diverges, gets the status the generic rollout would have returned at that point and
//! records nothing more; its lane keeps computing (its numbers are never read again) until every
//! lane has stopped or the horizon is reached.

use pulp::Simd;

use crate::actuation::JointPath;
use crate::integrate::divergence_of;
use crate::lanes::dynamics::{assemble_lanes, LaneRopes, LaneWorkspace};
use crate::lanes::pack::{Lane, Pack, PackNumber, MAX_LANES};
use crate::model::WhipModel;
use crate::rollout::{RolloutOptions, Status};

/// The most joints a batch-path rollout takes (its joint-path buffers are fixed arrays); a model
/// with more runs the generic path.
pub const MAX_JOINTS: usize = 8;

/// Per-lane flags, bit l for lane l.
pub(crate) type LaneMask = u32;

/// The f64 forward dynamics of a group ([`crate::dynamics::prescribed_accelerations`] of every
/// lane): its buffers, and the joints and rope state it reads.
pub(crate) struct LaneValues<'r, S: Simd> {
    ws: LaneWorkspace<S>,
    /// Each lane's rope.
    pub(crate) ropes: &'r LaneRopes<S>,
    /// `M_rr`, then its Cholesky factor (r × r).
    a: Vec<Pack<S>>,
    /// The right-hand side, then `q̈_r` (r).
    b: Vec<Pack<S>>,
    /// `q`, `q̇` (n) and `q̈_j` (m) of every lane, set by the caller.
    pub(crate) q: Vec<Pack<S>>,
    pub(crate) qd: Vec<Pack<S>>,
    pub(crate) qdd_joints: Vec<Pack<S>>,
}

/// The lanes where `x > 0` fails (NaN included), as in `scalar::cholesky_in_place`.
#[inline(always)]
fn not_positive<S: Simd>(x: Pack<S>) -> LaneMask {
    let mut mask = 0;
    for (l, &v) in x.lanes().iter().enumerate() {
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        if !(v > 0.0) {
            mask |= 1 << l;
        }
    }
    mask
}

/// `scalar::cholesky_in_place` on every lane; returns the lanes whose factorisation failed
/// (their factor is garbage).
#[inline(always)]
fn cholesky_lanes<S: Simd>(a: &mut [Pack<S>], n: usize) -> LaneMask {
    let mut failed = 0;
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            let l = a[j * n + k];
            d -= l * l;
        }
        failed |= not_positive(d);
        let d = d.sqrt();
        a[j * n + j] = d;
        let inv = d.like(1.0) / d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s * inv;
        }
    }
    failed
}

/// `scalar::cholesky_solve` of the `N` right-hand sides of `b` with the factor `l` (n × n) on
/// every lane: the operations of `Columns<N>` there (`N` = 1: of a plain vector).
#[inline(always)]
pub(crate) fn cholesky_solve_columns<S: Simd, const N: usize>(l: &[Pack<S>], n: usize, b: &mut [[Pack<S>; N]]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            let lik = l[i * n + k];
            for e in 0..N {
                s[e] -= b[k][e] * lik;
            }
        }
        let d = l[i * n + i];
        // A loop, not `s.map(..)`: that closure was compiled outlined, each division a call
        // outside the target-feature region ("Closures in the dual kernels", docs/performance.md).
        for (x, y) in b[i].iter_mut().zip(s) {
            *x = y / d;
        }
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            let lki = l[k * n + i];
            for e in 0..N {
                s[e] -= b[k][e] * lki;
            }
        }
        let d = l[i * n + i];
        for (x, y) in b[i].iter_mut().zip(s) {
            *x = y / d;
        }
    }
}

impl<'r, S: Simd> LaneValues<'r, S> {
    pub(crate) fn new(simd: S, model: &WhipModel, ropes: &'r LaneRopes<S>) -> Self {
        let (n, m, r) = (model.ndof(), model.n_joints(), model.n_rope());
        let z = Pack::zero(simd);
        LaneValues { ws: LaneWorkspace::new(simd, model), ropes, a: vec![z; r * r], b: vec![z; r], q: vec![z; n], qd: vec![z; n], qdd_joints: vec![z; m] }
    }

    /// `M(q)` of every lane after [`Self::prescribed`] (n × n).
    pub(crate) fn mass(&self) -> &[Pack<S>] {
        &self.ws.mass
    }

    /// The Cholesky factor of `M_rr` after [`Self::prescribed`] (r × r, lower triangle).
    pub(crate) fn rope_factor(&self) -> &[Pack<S>] {
        &self.a
    }

    /// `dynamics::prescribed_accelerations` of every lane at `q`, `qd`, `qdd_joints`: `q̈_r`
    /// (r) and the joint torques (m); returns the lanes whose `M_rr` was not positive definite.
    #[inline(always)]
    pub(crate) fn prescribed<const FMA: bool>(&mut self, model: &WhipModel, qdd_rope: &mut [Pack<S>], torque: &mut [Pack<S>]) -> LaneMask {
        let (n, m, r) = (model.ndof(), model.n_joints(), model.n_rope());
        assemble_lanes::<S, FMA>(model, self.ropes, &mut self.ws, &self.q, &self.qd);
        let (mass, force) = (&self.ws.mass, &self.ws.force);
        for i in 0..r {
            let row = &mass[(m + i) * n..(m + i + 1) * n];
            let mut s = force[m + i];
            for j in 0..m {
                s -= row[j] * self.qdd_joints[j];
            }
            self.b[i] = s;
            self.a[i * r..(i + 1) * r].copy_from_slice(&row[m..]);
        }
        let failed = cholesky_lanes(&mut self.a, r);
        cholesky_solve_columns(&self.a, r, self.b.as_chunks_mut::<1>().0);
        qdd_rope.copy_from_slice(&self.b);
        for j in 0..m {
            let row = &mass[j * n..(j + 1) * n];
            let mut s = -force[j];
            for k in 0..m {
                s += row[k] * self.qdd_joints[k];
            }
            for k in 0..r {
                s += row[m + k] * qdd_rope[k];
            }
            torque[j] = s;
        }
        failed
    }
}

/// `q_j(t)`, `q̇_j(t)`, `q̈_j(t)` of every lane (each path on its lane's scalars) into the
/// first m entries of `q`, `qd` and into `qdd` (m).
#[inline(always)]
pub(crate) fn joints_at<S: Simd, P: PackNumber<S>, J: JointPath<P::Scalar>>(paths: &[&J], t: f64, q: &mut [P], qd: &mut [P], qdd: &mut [P]) {
    let m = qdd.len();
    let simd = q[0].simd();
    let zero = <P::Scalar as num_traits::Zero>::zero();
    let mut values = [[[zero; MAX_LANES]; MAX_JOINTS]; 3];
    for (l, path) in paths.iter().enumerate() {
        let (mut q, mut qd, mut qdd) = ([zero; MAX_JOINTS], [zero; MAX_JOINTS], [zero; MAX_JOINTS]);
        path.eval(t, &mut q[..m], &mut qd[..m], &mut qdd[..m]);
        for j in 0..m {
            values[0][j][l] = q[j];
            values[1][j][l] = qd[j];
            values[2][j][l] = qdd[j];
        }
    }
    let lanes = Pack::<S>::LANES;
    for j in 0..m {
        q[j] = P::from_scalars(simd, &values[0][j][..lanes]);
        qd[j] = P::from_scalars(simd, &values[1][j][..lanes]);
        qdd[j] = P::from_scalars(simd, &values[2][j][..lanes]);
    }
}

/// `integrate::Prescribed::full_state` of lane `l` at `t`: the joints from its `path`, the rope
/// from its lane of the state `x` (2r), into `q` and `qd` (n each).
#[inline(always)]
pub(crate) fn lane_full_state<S: Simd, P: PackNumber<S>, J: JointPath<P::Scalar>>(path: &J, t: f64, x: &[P], l: usize, q: &mut [P::Scalar], qd: &mut [P::Scalar]) {
    let r = x.len() / 2;
    let m = q.len() - r;
    let mut qdd = [<P::Scalar as num_traits::Zero>::zero(); MAX_JOINTS];
    path.eval(t, &mut q[..m], &mut qd[..m], &mut qdd[..m]);
    for i in 0..r {
        q[m + i] = x[i].lane(l);
        qd[m + i] = x[r + i].lane(l);
    }
}

/// The right-hand side `ẋ = f(t, x)` of a group's RK4 rollout, on lane numbers `Number`: what
/// [`rk4_lanes`] integrates (as `integrate::System::rhs` for `integrate::rollout`).
pub(crate) trait LaneRhs<S: Simd> {
    /// The numbers of the state: [`Pack`], or dual packs for tangents.
    type Number: PackNumber<S>;
    /// `ẋ` and the joint torques of every lane at `(t, x)`; returns the lanes whose mass matrix
    /// (`M_rr` with prescribed joints, `M` driven by torques) was not positive definite.
    fn rhs(&mut self, model: &WhipModel, t: f64, x: &[Self::Number], xdot: &mut [Self::Number], torque: &mut [Self::Number]) -> LaneMask;
    /// Where the rope coordinates and rates lie in the state (`integrate::System::rope_ranges`):
    /// the whole state is the rope's, `x = [q_r; q̇_r]`, unless the system says otherwise.
    fn rope_ranges(&self, model: &WhipModel) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let r = model.n_rope();
        (0..r, r..2 * r)
    }
}

/// `integrate::Prescribed` of every lane on the f64 forward dynamics, the joints following
/// `paths` (one per lane).
struct PathLanes<'a, S: Simd, J, const FMA: bool> {
    values: LaneValues<'a, S>,
    paths: Vec<&'a J>,
}

impl<S: Simd, J: JointPath<f64>, const FMA: bool> LaneRhs<S> for PathLanes<'_, S, J, FMA> {
    type Number = Pack<S>;
    #[inline(always)]
    fn rhs(&mut self, model: &WhipModel, t: f64, x: &[Pack<S>], xdot: &mut [Pack<S>], torque: &mut [Pack<S>]) -> LaneMask {
        let (m, r) = (model.n_joints(), model.n_rope());
        let v = &mut self.values;
        joints_at(&self.paths, t, &mut v.q, &mut v.qd, &mut v.qdd_joints);
        v.q[m..].copy_from_slice(&x[..r]);
        v.qd[m..].copy_from_slice(&x[r..]);
        xdot[..r].copy_from_slice(&x[r..]);
        v.prescribed::<FMA>(model, &mut xdot[r..], torque)
    }
}

/// One frame of one lane, as `integrate::rollout`'s `on_frame` sees it: (lane, frame, t, q,
/// q̇, torque).
pub(crate) type FrameOfLane<'a> = (usize, usize, f64, &'a [f64], &'a [f64], &'a [f64]);

/// [`crate::integrate::rollout`] of `Prescribed` systems whose joints follow `paths` (one per
/// lane, at most [`Pack::LANES`]; missing lanes repeat the last path and are not reported),
/// lane l on its rope of `ropes` from the rope state `x0[l]` (2r; one per path); `model` gives
/// everything else. Calls `on_frame` for every recorded frame of every live lane, and returns
/// each reported lane's status.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn rollout_lanes<S: Simd, const FMA: bool, P: JointPath<f64>>(
    simd: S,
    model: &WhipModel,
    ropes: &LaneRopes<S>,
    paths: &[P],
    x0: &[&[f64]],
    opts: &RolloutOptions,
    on_frame: impl FnMut(FrameOfLane<'_>),
) -> Vec<Status> {
    let (m, r) = (model.n_joints(), model.n_rope());
    let lanes = Pack::<S>::LANES;
    let reported = paths.len().min(lanes);
    assert!(
        reported >= 1 && m <= MAX_JOINTS && x0.len() == paths.len() && x0.iter().all(|x| x.len() == 2 * r),
        "rollout_lanes: expected 1 to {lanes} paths, at most {MAX_JOINTS} joints and an x0 of 2 × {r} per path"
    );
    let paths = padded::<S, P>(paths);
    let mut sys = PathLanes::<S, P, FMA> { values: LaneValues::new(simd, model, ropes), paths: paths.clone() };
    rollout_frames(simd, model, &mut sys, x0, opts, |l, t, x, q, qd| lane_full_state(paths[l], t, x, l, q, qd), on_frame)
}

/// `drivers` (1 or more) padded to the lane count: the missing lanes repeat the last driver
/// (they are computed, and not reported).
#[inline(always)]
fn padded<S: Simd, D>(drivers: &[D]) -> Vec<&D> {
    let last = drivers.len() - 1;
    (0..Pack::<S>::LANES).map(|l| &drivers[l.min(last)]).collect()
}

/// What the plain and the torque-driven batch rollouts share: [`rk4_lanes`] of `sys` from the
/// states `x0` (one per reported lane, at most [`Pack::LANES`]; the missing lanes repeat the
/// last), calling `on_frame` for every recorded frame of every live lane, with the lane's full
/// state `q`, `q̇` (n each) written by `full_state(l, t, x, q, q̇)` from the packed state `x`.
#[inline(always)]
fn rollout_frames<S: Simd, R: LaneRhs<S, Number = Pack<S>>>(
    simd: S,
    model: &WhipModel,
    sys: &mut R,
    x0: &[&[f64]],
    opts: &RolloutOptions,
    full_state: impl Fn(usize, f64, &[Pack<S>], &mut [f64], &mut [f64]),
    mut on_frame: impl FnMut(FrameOfLane<'_>),
) -> Vec<Status> {
    let (n, m) = (model.ndof(), model.n_joints());
    let reported = x0.len().min(Pack::<S>::LANES);
    let mut x = vec![Pack::zero(simd); x0[0].len()];
    crate::lanes::gather(x0, &mut x);
    let (mut q_l, mut qd_l, mut tau_l) = (vec![0.0; n], vec![0.0; n], vec![0.0; m]);
    rk4_lanes(model, sys, x, reported, opts, |status, frame, t, x, torque| {
        for l in (0..reported).filter(|&l| status[l].is_none()) {
            full_state(l, t, x, &mut q_l, &mut qd_l);
            for (u, p) in tau_l.iter_mut().zip(torque) {
                *u = p.lanes()[l];
            }
            on_frame((l, frame, t, &q_l, &qd_l, &tau_l));
        }
    })
}

/// `integrate::TorqueDriven` of every lane: the state is everything, `x = [q; q̇]` (2n), and
/// `q̈ = M(q)⁻¹ (F(q, q̇) − K q − D q̇ + [u; 0])` with the joint torques `u(t)` of each lane's
/// input (the "position" channel of a [`JointPath`]), as `dynamics::torque_accelerations`.
struct TorqueLanes<'a, S: Simd, J, const FMA: bool> {
    ws: LaneWorkspace<S>,
    ropes: &'a LaneRopes<S>,
    inputs: Vec<&'a J>,
    /// `M`, then its Cholesky factor (n × n).
    a: Vec<Pack<S>>,
    /// The input's rate channels, unused (m each).
    rates: [Vec<Pack<S>>; 2],
}

impl<S: Simd, J: JointPath<f64>, const FMA: bool> LaneRhs<S> for TorqueLanes<'_, S, J, FMA> {
    type Number = Pack<S>;

    #[inline(always)]
    fn rhs(&mut self, model: &WhipModel, t: f64, x: &[Pack<S>], xdot: &mut [Pack<S>], torque: &mut [Pack<S>]) -> LaneMask {
        let n = model.ndof();
        let [rate, rate_dot] = &mut self.rates;
        joints_at(&self.inputs, t, torque, rate, rate_dot);
        xdot[..n].copy_from_slice(&x[n..]);
        assemble_lanes::<S, FMA>(model, self.ropes, &mut self.ws, &x[..n], &x[n..]);
        self.a.copy_from_slice(&self.ws.mass);
        let qdd = &mut xdot[n..];
        qdd.copy_from_slice(&self.ws.force);
        for (a, &u) in qdd.iter_mut().zip(torque.iter()) {
            *a += u;
        }
        let failed = cholesky_lanes(&mut self.a, n);
        cholesky_solve_columns(&self.a, n, qdd.as_chunks_mut::<1>().0);
        failed
    }

    fn rope_ranges(&self, model: &WhipModel) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let (n, m) = (model.ndof(), model.n_joints());
        (m..n, n + m..2 * n)
    }
}

/// [`crate::integrate::rollout`] of `TorqueDriven` systems driven by `inputs` (one per lane,
/// at most [`Pack::LANES`]; missing lanes repeat the last input and are not reported), lane l on
/// its rope of `ropes` from the state `x0[l]` (2n; one per input); `model` gives everything
/// else. Calls `on_frame` for every recorded frame of every live lane, and returns each
/// reported lane's status.
#[inline(always)]
pub(crate) fn torque_rollout_lanes<S: Simd, const FMA: bool, J: JointPath<f64>>(
    simd: S,
    model: &WhipModel,
    ropes: &LaneRopes<S>,
    inputs: &[J],
    x0: &[&[f64]],
    opts: &RolloutOptions,
    on_frame: impl FnMut(FrameOfLane<'_>),
) -> Vec<Status> {
    let (n, m) = (model.ndof(), model.n_joints());
    let lanes = Pack::<S>::LANES;
    let reported = inputs.len().min(lanes);
    assert!(
        reported >= 1 && m <= MAX_JOINTS && x0.len() == inputs.len() && x0.iter().all(|x| x.len() == 2 * n),
        "torque_rollout_lanes: expected 1 to {lanes} inputs, at most {MAX_JOINTS} joints and an x0 of 2 × {n} per input"
    );
    let z = Pack::zero(simd);
    let mut sys = TorqueLanes::<S, J, FMA> { ws: LaneWorkspace::new(simd, model), ropes, inputs: padded::<S, J>(inputs), a: vec![z; n * n], rates: [vec![z; m], vec![z; m]] };
    // The state is everything: the lane's q and q̇ are its lanes of x.
    let full_state = |l: usize, _: f64, x: &[Pack<S>], q: &mut [f64], qd: &mut [f64]| {
        for i in 0..n {
            q[i] = x[i].lane(l);
            qd[i] = x[n + i].lane(l);
        }
    };
    rollout_frames(simd, model, &mut sys, x0, opts, full_state, on_frame)
}

/// [`crate::integrate::rollout`] of `sys` for every lane at once from the state `x` (2r
/// numbers with prescribed joints, 2n driven by torques), the first `reported` lanes reported: calls `on_frame(status, frame, t, x,
/// torque)` at every recorded frame (a lane is live where its `status` is still `None`), and
/// returns each reported lane's status. Each lane stops where the generic rollout would have
/// stopped its sample, and records nothing after.
#[inline(always)]
pub(crate) fn rk4_lanes<S: Simd, R: LaneRhs<S>>(
    model: &WhipModel,
    sys: &mut R,
    mut x: Vec<R::Number>,
    reported: usize,
    opts: &RolloutOptions,
    mut on_frame: impl FnMut(&[Option<Status>], usize, f64, &[R::Number], &[R::Number]),
) -> Vec<Status> {
    let m = model.n_joints();
    let d = x.len();
    let (rope_q, rope_qd) = sys.rope_ranges(model);
    let dt = opts.dt;
    let z = x[0].like(0.0);
    let mut k = [vec![z; d], vec![z; d], vec![z; d], vec![z; d]];
    let mut stage = vec![z; d];
    let (mut torque, mut scratch_torque) = (vec![z; m], vec![z; m]);
    let mut status: Vec<Option<Status>> = vec![None; reported];
    let all_stopped = |status: &[Option<Status>]| status.iter().all(Option::is_some);
    let not_pd = |step: usize| Status::Diverged { step, time: step as f64 * dt, reason: "mass matrix not positive definite".into() };
    // Lanes newly failed at `step`: each gets the status of its first failure.
    let stop = |status: &mut [Option<Status>], failed: LaneMask, make: &dyn Fn() -> Status| {
        for (l, s) in status.iter_mut().enumerate() {
            if failed & (1 << l) != 0 && s.is_none() {
                *s = Some(make());
            }
        }
    };
    let mut x_l = Vec::with_capacity(d);
    let half = 0.5 * dt;
    // The steps, and a last pass at t = T for the final frame; the stages go through one call
    // site of `rhs`, whose body (inlined) is large: stage s evaluates at `x + k_{s−1} h_s`.
    for step in 0..=opts.steps {
        let t = step as f64 * dt;
        let last = step == opts.steps;
        for s in 0..if last { 1 } else { 4 } {
            let (t_s, h_s) = [(t, 0.0), (t + 0.5 * dt, half), (t + 0.5 * dt, half), (t + dt, dt)][s];
            let (done, rest) = k.split_at_mut(s);
            let input: &[R::Number] = if s == 0 {
                &x
            } else {
                let previous = &done[s - 1];
                for i in 0..d {
                    stage[i] = x[i] + previous[i] * h_s;
                }
                &stage
            };
            let out = if s == 0 { &mut torque } else { &mut scratch_torque };
            let failed = sys.rhs(model, t_s, input, &mut rest[0], out);
            stop(&mut status, failed, &|| not_pd(if s == 0 { step } else { step + 1 }));
            if s == 0 && (last || step % opts.record_every == 0) {
                on_frame(&status, step / opts.record_every, t, &x, &torque);
            }
        }
        if last {
            break;
        }
        let [k1, k2, k3, k4] = &k;
        let sixth = dt / 6.0;
        for i in 0..d {
            x[i] += (k1[i] + (k2[i] + k3[i]) * 2.0 + k4[i]) * sixth;
        }
        for (l, s) in status.iter_mut().enumerate() {
            if s.is_none() {
                x_l.clear();
                x_l.extend(x.iter().map(|p| p.lane(l)));
                if let Some(reason) = divergence_of(model, &x_l, rope_q.clone(), rope_qd.clone()) {
                    *s = Some(Status::Diverged { step: step + 1, time: (step + 1) as f64 * dt, reason });
                }
            }
        }
        if all_stopped(&status) {
            break;
        }
    }
    status.into_iter().map(|s| s.unwrap_or(Status::Ok)).collect()
}
