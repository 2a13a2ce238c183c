//! RK4 rollouts of a group of samples with prescribed joints on the batch path:
//! [`crate::integrate::rollout`] of [`crate::integrate::Prescribed`] for every lane at once,
//! with the same operations in the same order, so each lane's frames and status are the
//! generic ones bit for bit.
//!
//! Lanes are independent: a lane whose mass matrix stops being positive definite, or whose
//! state diverges, gets the status the generic rollout would have returned at that point and
//! records nothing more; its lane keeps computing (its numbers are never read again) until every
//! lane has stopped or the horizon is reached.

use pulp::Simd;

use crate::actuation::JointPath;
use crate::integrate::divergence_of;
use crate::lanes::dynamics::{assemble_lanes, LaneRopes, LaneWorkspace};
use crate::lanes::pack::{Pack, MAX_LANES};
use crate::model::WhipModel;
use crate::rollout::{RolloutOptions, Status};

/// The most joints a batch-path rollout takes (its joint-path buffers are fixed arrays); a model
/// with more runs the generic path.
pub const MAX_JOINTS: usize = 8;

/// Per-lane flags, bit l for lane l.
type LaneMask = u32;

/// Scratch buffers of a group's right-hand side; one per group.
struct LaneSystem<'r, S: Simd> {
    ws: LaneWorkspace<S>,
    ropes: &'r LaneRopes<S>,
    /// `M_rr`, then its Cholesky factor (r × r).
    a: Vec<Pack<S>>,
    /// The right-hand side, then `q̈_r` (r).
    b: Vec<Pack<S>>,
    q: Vec<Pack<S>>,
    qd: Vec<Pack<S>>,
    qdd_joints: Vec<Pack<S>>,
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

/// `scalar::cholesky_solve` on every lane.
#[inline(always)]
fn cholesky_solve_lanes<S: Simd>(l: &[Pack<S>], n: usize, b: &mut [Pack<S>]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= b[k] * l[i * n + k];
        }
        b[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= b[k] * l[k * n + i];
        }
        b[i] = s / l[i * n + i];
    }
}

impl<'r, S: Simd> LaneSystem<'r, S> {
    fn new(simd: S, model: &WhipModel, ropes: &'r LaneRopes<S>) -> Self {
        let (n, m, r) = (model.ndof(), model.n_joints(), model.n_rope());
        let z = Pack::zero(simd);
        LaneSystem { ws: LaneWorkspace::new(simd, model), ropes, a: vec![z; r * r], b: vec![z; r], q: vec![z; n], qd: vec![z; n], qdd_joints: vec![z; m] }
    }

    /// The joints of every lane at `t` into `q[..m]`, `qd[..m]` and `qdd_joints`.
    #[inline(always)]
    fn joints_at<P: JointPath<f64>>(&mut self, paths: &[&P], t: f64) {
        let m = self.qdd_joints.len();
        let simd = self.q[0].simd();
        let mut values = [[[0.0; MAX_LANES]; MAX_JOINTS]; 3];
        for (l, path) in paths.iter().enumerate() {
            let (mut q, mut qd, mut qdd) = ([0.0; MAX_JOINTS], [0.0; MAX_JOINTS], [0.0; MAX_JOINTS]);
            path.eval(t, &mut q[..m], &mut qd[..m], &mut qdd[..m]);
            for j in 0..m {
                values[0][j][l] = q[j];
                values[1][j][l] = qd[j];
                values[2][j][l] = qdd[j];
            }
        }
        let lanes = Pack::<S>::LANES;
        for j in 0..m {
            self.q[j] = Pack::from_lanes(simd, &values[0][j][..lanes]);
            self.qd[j] = Pack::from_lanes(simd, &values[1][j][..lanes]);
            self.qdd_joints[j] = Pack::from_lanes(simd, &values[2][j][..lanes]);
        }
    }

    /// `Prescribed::rhs` of every lane: `ẋ` and the joint torques at `(t, x)`; returns the lanes
    /// whose `M_rr` was not positive definite.
    #[inline(always)]
    fn rhs<P: JointPath<f64>, const FMA: bool>(&mut self, model: &WhipModel, paths: &[&P], t: f64, x: &[Pack<S>], xdot: &mut [Pack<S>], torque: &mut [Pack<S>]) -> LaneMask {
        let (n, m, r) = (model.ndof(), model.n_joints(), model.n_rope());
        self.joints_at(paths, t);
        self.q[m..].copy_from_slice(&x[..r]);
        self.qd[m..].copy_from_slice(&x[r..]);
        xdot[..r].copy_from_slice(&x[r..]);
        // dynamics::prescribed_accelerations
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
        cholesky_solve_lanes(&self.a, r, &mut self.b);
        let qdd_rope = &mut xdot[r..];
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
    mut on_frame: impl FnMut(FrameOfLane<'_>),
) -> Vec<Status> {
    let (n, m, r) = (model.ndof(), model.n_joints(), model.n_rope());
    let lanes = Pack::<S>::LANES;
    let reported = paths.len().min(lanes);
    let d = 2 * r;
    assert!(
        reported >= 1 && m <= MAX_JOINTS && x0.len() == paths.len() && x0.iter().all(|x| x.len() == d),
        "rollout_lanes: expected 1 to {lanes} paths, at most {MAX_JOINTS} joints and an x0 of 2 × {r} per path"
    );
    let lane_paths: Vec<&P> = (0..lanes).map(|l| &paths[l.min(reported - 1)]).collect();
    let dt = opts.dt;
    let z = Pack::zero(simd);
    let mut sys = LaneSystem::new(simd, model, ropes);
    let mut x = vec![z; d];
    crate::lanes::gather(x0, &mut x);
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
    let lane_of = |xs: &[Pack<S>], l: usize, out: &mut Vec<f64>| {
        out.clear();
        out.extend(xs.iter().map(|p| p.lanes()[l]));
    };
    let (mut q_l, mut qd_l, mut tau_l, mut x_l) = (vec![0.0; n], vec![0.0; n], Vec::new(), Vec::new());
    let mut record = |status: &[Option<Status>], frame: usize, t: f64, x: &[Pack<S>], torque: &[Pack<S>]| {
        for (l, path) in lane_paths.iter().enumerate().take(reported) {
            if status[l].is_some() {
                continue;
            }
            // Prescribed::full_state
            let mut qdd = [0.0; MAX_JOINTS];
            path.eval(t, &mut q_l[..m], &mut qd_l[..m], &mut qdd[..m]);
            for i in 0..r {
                q_l[m + i] = x[i].lanes()[l];
                qd_l[m + i] = x[r + i].lanes()[l];
            }
            lane_of(torque, l, &mut tau_l);
            on_frame((l, frame, t, &q_l, &qd_l, &tau_l));
        }
    };
    let half = 0.5 * dt;
    for step in 0..opts.steps {
        let t = step as f64 * dt;
        let [k1, k2, k3, k4] = &mut k;
        let failed = sys.rhs::<P, FMA>(model, &lane_paths, t, &x, k1, &mut torque);
        stop(&mut status, failed, &|| not_pd(step));
        if step % opts.record_every == 0 {
            record(&status, step / opts.record_every, t, &x, &torque);
        }
        for i in 0..d {
            stage[i] = x[i] + k1[i] * half;
        }
        let failed = sys.rhs::<P, FMA>(model, &lane_paths, t + 0.5 * dt, &stage, k2, &mut scratch_torque);
        stop(&mut status, failed, &|| not_pd(step + 1));
        for i in 0..d {
            stage[i] = x[i] + k2[i] * half;
        }
        let failed = sys.rhs::<P, FMA>(model, &lane_paths, t + 0.5 * dt, &stage, k3, &mut scratch_torque);
        stop(&mut status, failed, &|| not_pd(step + 1));
        for i in 0..d {
            stage[i] = x[i] + k3[i] * dt;
        }
        let failed = sys.rhs::<P, FMA>(model, &lane_paths, t + dt, &stage, k4, &mut scratch_torque);
        stop(&mut status, failed, &|| not_pd(step + 1));
        let sixth = dt / 6.0;
        for i in 0..d {
            x[i] += (k1[i] + (k2[i] + k3[i]) * 2.0 + k4[i]) * sixth;
        }
        for (l, s) in status.iter_mut().enumerate() {
            if s.is_none() {
                lane_of(&x, l, &mut x_l);
                if let Some(reason) = divergence_of(model, &x_l, 0..r, r..2 * r) {
                    *s = Some(Status::Diverged { step: step + 1, time: (step + 1) as f64 * dt, reason });
                }
            }
        }
        if all_stopped(&status) {
            break;
        }
    }
    if !all_stopped(&status) {
        let t_end = opts.steps as f64 * dt;
        let [k1, ..] = &mut k;
        let failed = sys.rhs::<P, FMA>(model, &lane_paths, t_end, &x, k1, &mut torque);
        stop(&mut status, failed, &|| not_pd(opts.steps));
        record(&status, opts.steps / opts.record_every, t_end, &x, &torque);
    }
    status.into_iter().map(|s| s.unwrap_or(Status::Ok)).collect()
}
