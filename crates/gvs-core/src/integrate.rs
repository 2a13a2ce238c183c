//! Fixed-step classic RK4 rollouts with per-sample divergence detection.
//!
//! Two first-order systems `ẋ = f(t, x)`:
//! - [`Prescribed`]: the joints follow a [`JointPath`] evaluated analytically at every stage time;
//!   the state is the rope only, `x = [q_r; q̇_r]`; the joint torques are an output.
//! - [`TorqueDriven`]: joint torques `u(t)` are given; the state is everything, `x = [q; q̇]`.

use crate::actuation::JointPath;
use crate::dynamics::{prescribed_accelerations, torque_accelerations, NotPositiveDefinite, Workspace};
use crate::model::WhipModel;
use crate::rollout::{RolloutOptions, Status};
use crate::scalar::Real;

/// A first-order system with the full generalised state and the joint torques as outputs.
pub trait System<T: Real> {
    /// State dimension.
    fn dim(&self) -> usize;
    /// `ẋ = f(t, x)`; also writes the joint torques at `(t, x)` into `torque` (dim m).
    fn rhs(&mut self, t: f64, x: &[T], xdot: &mut [T], torque: &mut [T]) -> Result<(), NotPositiveDefinite>;
    /// The full `q`, `q̇` (dim n each) at `(t, x)`.
    fn full_state(&self, t: f64, x: &[T], q: &mut [T], qd: &mut [T]);
    /// Index ranges of the rope coordinates and rates inside `x`.
    fn rope_ranges(&self) -> (std::ops::Range<usize>, std::ops::Range<usize>);
}

/// The algorithm behind [`Prescribed`]: from the full `q`, `q̇` (dim n) and the joint
/// accelerations `qdd_joints` (dim m) to the rope accelerations `qdd_rope` (dim n − m) and the
/// joint torques `torque` (dim m). A [`Workspace`] runs [`prescribed_accelerations`];
/// [`crate::tangent::TangentWorkspace`] adds exact tangents through the inverse dynamics.
pub trait PrescribedDynamics<T: Real> {
    /// Writes `qdd_rope` and `torque`.
    fn accelerations(&mut self, model: &WhipModel, q: &[T], qd: &[T], qdd_joints: &[T], qdd_rope: &mut [T], torque: &mut [T]) -> Result<(), NotPositiveDefinite>;
}

impl<T: Real> PrescribedDynamics<T> for Workspace<T> {
    fn accelerations(&mut self, model: &WhipModel, q: &[T], qd: &[T], qdd_joints: &[T], qdd_rope: &mut [T], torque: &mut [T]) -> Result<(), NotPositiveDefinite> {
        prescribed_accelerations(model, self, q, qd, qdd_joints, qdd_rope, torque)
    }
}

/// Prescribed joints, passive rope: `x = [q_r; q̇_r]`.
#[derive(Debug)]
pub struct Prescribed<'a, T: Real, P: JointPath<T>, W: PrescribedDynamics<T> = Workspace<T>> {
    model: &'a WhipModel,
    ws: &'a mut W,
    path: &'a P,
    q: Vec<T>,
    qd: Vec<T>,
    qdd_j: Vec<T>,
}

impl<'a, T: Real, P: JointPath<T>, W: PrescribedDynamics<T>> Prescribed<'a, T, P, W> {
    /// A system for `model` whose joints follow `path`.
    pub fn new(model: &'a WhipModel, ws: &'a mut W, path: &'a P) -> Self {
        let n = model.ndof();
        Prescribed { model, ws, path, q: vec![T::zero(); n], qd: vec![T::zero(); n], qdd_j: vec![T::zero(); model.n_joints()] }
    }
}

impl<T: Real, P: JointPath<T>, W: PrescribedDynamics<T>> System<T> for Prescribed<'_, T, P, W> {
    fn dim(&self) -> usize {
        2 * self.model.n_rope()
    }

    fn rhs(&mut self, t: f64, x: &[T], xdot: &mut [T], torque: &mut [T]) -> Result<(), NotPositiveDefinite> {
        let m = self.model.n_joints();
        let r = self.model.n_rope();
        self.path.eval(t, &mut self.q[..m], &mut self.qd[..m], &mut self.qdd_j);
        self.q[m..].copy_from_slice(&x[..r]);
        self.qd[m..].copy_from_slice(&x[r..]);
        xdot[..r].copy_from_slice(&x[r..]);
        self.ws.accelerations(self.model, &self.q, &self.qd, &self.qdd_j, &mut xdot[r..], torque)
    }

    fn full_state(&self, t: f64, x: &[T], q: &mut [T], qd: &mut [T]) {
        let m = self.model.n_joints();
        let r = self.model.n_rope();
        let mut qdd = vec![T::zero(); m];
        self.path.eval(t, &mut q[..m], &mut qd[..m], &mut qdd);
        q[m..].copy_from_slice(&x[..r]);
        qd[m..].copy_from_slice(&x[r..]);
    }

    fn rope_ranges(&self) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let r = self.model.n_rope();
        (0..r, r..2 * r)
    }
}

/// Joint torques as inputs: `x = [q; q̇]`, `u(t)` from a [`JointPath`] whose "position" channel
/// is the torque [N·m].
#[derive(Debug)]
pub struct TorqueDriven<'a, T: Real, P: JointPath<T>> {
    model: &'a WhipModel,
    ws: &'a mut Workspace<T>,
    input: &'a P,
    scratch: [Vec<T>; 2],
}

impl<'a, T: Real, P: JointPath<T>> TorqueDriven<'a, T, P> {
    /// A system for `model` driven by the torques `input`.
    pub fn new(model: &'a WhipModel, ws: &'a mut Workspace<T>, input: &'a P) -> Self {
        let m = model.n_joints();
        TorqueDriven { model, ws, input, scratch: [vec![T::zero(); m], vec![T::zero(); m]] }
    }
}

impl<T: Real, P: JointPath<T>> System<T> for TorqueDriven<'_, T, P> {
    fn dim(&self) -> usize {
        2 * self.model.ndof()
    }

    fn rhs(&mut self, t: f64, x: &[T], xdot: &mut [T], torque: &mut [T]) -> Result<(), NotPositiveDefinite> {
        let n = self.model.ndof();
        let [a, b] = &mut self.scratch;
        self.input.eval(t, torque, a, b);
        xdot[..n].copy_from_slice(&x[n..]);
        torque_accelerations(self.model, self.ws, &x[..n], &x[n..], torque, &mut xdot[n..])
    }

    fn full_state(&self, _t: f64, x: &[T], q: &mut [T], qd: &mut [T]) {
        let n = self.model.ndof();
        q.copy_from_slice(&x[..n]);
        qd.copy_from_slice(&x[n..]);
    }

    fn rope_ranges(&self) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let (n, m) = (self.model.ndof(), self.model.n_joints());
        (m..n, n + m..2 * n)
    }
}

/// Why a state counts as diverged, if it does.
fn divergence<T: Real, S: System<T>>(sys: &S, model: &WhipModel, x: &[T]) -> Option<String> {
    let (rq, rqd) = sys.rope_ranges();
    divergence_of(model, x, rq, rqd)
}

/// Why the state `x` counts as diverged, if it does, with its rope coordinates and rates at
/// `rq` and `rqd` (shared with the batch path, [`crate::lanes`]).
pub(crate) fn divergence_of<T: Real>(model: &WhipModel, x: &[T], rq: std::ops::Range<usize>, rqd: std::ops::Range<usize>) -> Option<String> {
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Some(format!("non-finite state (component {i})"));
    }
    let limits = &model.description.limits;
    let max_q = x[rq].iter().fold(0.0f64, |a, v| a.max(v.re().abs()));
    if max_q > limits.max_abs_q {
        return Some(format!("|rope coordinate| = {max_q:.4e} exceeds limits.max_abs_q = {:e}", limits.max_abs_q));
    }
    let max_qd = x[rqd].iter().fold(0.0f64, |a, v| a.max(v.re().abs()));
    if max_qd > limits.max_abs_qd {
        return Some(format!("|rope rate| = {max_qd:.4e} exceeds limits.max_abs_qd = {:e}", limits.max_abs_qd));
    }
    None
}

/// Integrates `sys` from `x0` with classic RK4 (`opts.steps` steps of `opts.dt`), calling
/// `on_frame(frame, t, q, q̇, torque)` at `t = 0`, every `record_every` steps and at the end.
/// Stops at the first diverged state and reports it; frames after it are not called.
pub fn rollout<T: Real, S: System<T>>(
    sys: &mut S,
    model: &WhipModel,
    x0: &[T],
    opts: &RolloutOptions,
    mut on_frame: impl FnMut(usize, f64, &[T], &[T], &[T]),
) -> Status {
    let d = sys.dim();
    let n = model.ndof();
    let m = model.n_joints();
    let dt = opts.dt;
    let mut x = x0.to_vec();
    let mut k = [vec![T::zero(); d], vec![T::zero(); d], vec![T::zero(); d], vec![T::zero(); d]];
    let mut stage = vec![T::zero(); d];
    let mut torque = vec![T::zero(); m];
    let mut scratch_torque = vec![T::zero(); m];
    let (mut q, mut qd) = (vec![T::zero(); n], vec![T::zero(); n]);
    let not_pd = |step: usize| Status::Diverged { step, time: step as f64 * dt, reason: "mass matrix not positive definite".into() };
    let half = 0.5 * dt;
    for step in 0..opts.steps {
        let t = step as f64 * dt;
        let [k1, k2, k3, k4] = &mut k;
        if sys.rhs(t, &x, k1, &mut torque).is_err() {
            return not_pd(step);
        }
        if step % opts.record_every == 0 {
            sys.full_state(t, &x, &mut q, &mut qd);
            on_frame(step / opts.record_every, t, &q, &qd, &torque);
        }
        for i in 0..d {
            stage[i] = x[i] + k1[i] * half;
        }
        if sys.rhs(t + 0.5 * dt, &stage, k2, &mut scratch_torque).is_err() {
            return not_pd(step + 1);
        }
        for i in 0..d {
            stage[i] = x[i] + k2[i] * half;
        }
        if sys.rhs(t + 0.5 * dt, &stage, k3, &mut scratch_torque).is_err() {
            return not_pd(step + 1);
        }
        for i in 0..d {
            stage[i] = x[i] + k3[i] * dt;
        }
        if sys.rhs(t + dt, &stage, k4, &mut scratch_torque).is_err() {
            return not_pd(step + 1);
        }
        let sixth = dt / 6.0;
        for i in 0..d {
            x[i] += (k1[i] + (k2[i] + k3[i]) * 2.0 + k4[i]) * sixth;
        }
        if let Some(reason) = divergence(sys, model, &x) {
            return Status::Diverged { step: step + 1, time: (step + 1) as f64 * dt, reason };
        }
    }
    let t_end = opts.steps as f64 * dt;
    let [k1, ..] = &mut k;
    if sys.rhs(t_end, &x, k1, &mut torque).is_err() {
        return not_pd(opts.steps);
    }
    sys.full_state(t_end, &x, &mut q, &mut qd);
    on_frame(opts.steps / opts.record_every, t_end, &q, &qd, &torque);
    Status::Ok
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::actuation::{CubicSpline, FilteredSteps};
    use crate::batch::{simulate_joints_on, Kernels};
    use crate::dynamics::energy;
    use crate::ropes::SampleModels;
    use crate::model::ModelDescription;

    fn undamped() -> WhipModel {
        let mut d = ModelDescription::default();
        d.rope.damping = 0.0;
        WhipModel::new(d).unwrap()
    }

    /// The lowest vibration modes of the hanging rope (joints locked): generalised eigenvectors
    /// of `K_eff v = λ M_rr v` with `K_eff = −∂F_r/∂q_r` at the rest state, lowest first.
    fn hanging_modes(model: &WhipModel) -> Vec<nalgebra::DVector<f64>> {
        let (n, m, r) = (model.ndof(), model.n_joints(), model.n_rope());
        let mut ws = Workspace::new(model);
        let zero = vec![0.0; n];
        crate::dynamics::assemble(model, &mut ws, &zero, &zero);
        let mass = nalgebra::DMatrix::from_fn(r, r, |i, j| ws.mass[(m + i) * n + m + j]);
        let mut k_eff = nalgebra::DMatrix::zeros(r, r);
        for j in 0..r {
            let h = 1e-6;
            let mut qp = zero.clone();
            qp[m + j] = h;
            crate::dynamics::assemble(model, &mut ws, &qp, &zero);
            let fp = ws.force.clone();
            qp[m + j] = -h;
            crate::dynamics::assemble(model, &mut ws, &qp, &zero);
            for i in 0..r {
                k_eff[(i, j)] = -(fp[m + i] - ws.force[m + i]) / (2.0 * h);
            }
        }
        let k_eff = (&k_eff + k_eff.transpose()) * 0.5;
        let l = mass.cholesky().unwrap().l();
        let l_inv = l.clone().try_inverse().unwrap();
        let eig = (&l_inv * k_eff * l_inv.transpose()).symmetric_eigen();
        let mut order: Vec<usize> = (0..r).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
        order.iter().map(|&i| l_inv.transpose() * eig.eigenvectors.column(i)).collect()
    }

    /// Energies of every frame of a rope swinging from `x0` (2r) with the joints held at
    /// `held` (the spline through two equal knots), on `kernels`.
    fn held_swing_energies(model: &WhipModel, held: [f64; 2], x0: &[f64], opts: RolloutOptions, kernels: Kernels) -> Vec<f64> {
        let r = model.n_rope();
        let knots = [held, held].concat();
        let out = simulate_joints_on(kernels, &SampleModels::shared(model), &[0.0, 0.5], &knots, (Some(&x0[..r]), Some(&x0[r..])), opts, Some(1)).unwrap();
        assert!(out.status[0].is_ok(), "{kernels:?}: {}", out.status[0]);
        let n = model.ndof();
        out.q.chunks(n).zip(out.qd.chunks(n)).map(|(q, qd)| energy(model, q, qd)).collect()
    }

    /// Relative energy drift of a rope swinging in its two lowest modes with the joints held:
    /// max over the frames of |E(t) − E(0)| / (E(0) − E_rest).
    fn energy_drift(model: &WhipModel, dt: f64, kernels: Kernels) -> f64 {
        // Joint 1 turns about the vertical, so the straight hanging rope stays the equilibrium.
        let modes = hanging_modes(model);
        let r = model.n_rope();
        let mut x0 = vec![0.0; 2 * r];
        // Displace along the lowest mode (strongly: large, nonlinear swings) and give the next one a velocity.
        let (a, b) = (&modes[0], &modes[1]);
        let (sa, sb) = (1.0 / a.amax(), 5.0 / b.amax());
        for i in 0..r {
            x0[i] = sa * a[i];
            x0[r + i] = sb * b[i];
        }
        let energies = held_swing_energies(model, [0.4, 0.0], &x0, RolloutOptions::new(dt, 0.5, 1).unwrap(), kernels);
        let zero = vec![0.0; model.ndof()];
        let mut rest = zero.clone();
        rest[0] = 0.4;
        let e_rest = energy(model, &rest, &zero);
        let e0 = energies[0] - e_rest;
        assert!(e0 > 1e-3, "the swing must carry energy: {e0}");
        energies.iter().map(|e| (e - energies[0]).abs() / e0).fold(0.0, f64::max)
    }

    #[test]
    fn undamped_energy_is_conserved_at_rk4_order() {
        let model = undamped();
        for kernels in [Kernels::Generic, Kernels::Batch] {
            let drifts: Vec<f64> = [1e-3, 5e-4, 2.5e-4].iter().map(|&dt| energy_drift(&model, dt, kernels)).collect();
            assert!(drifts[0] <= 1e-6, "{kernels:?}: relative drift {:e} at dt = 1 ms", drifts[0]);
            // RK4 is 4th order: each halving of dt divides the drift by at least ≈ 2⁴ (12 leaves
            // room for the pre-asymptotic regime; seen here: ≈ 29 and 31).
            for w in drifts.windows(2) {
                assert!(w[0] / w[1] > 12.0, "{kernels:?}: drifts {drifts:?} do not shrink at 4th order");
            }
        }
    }

    #[test]
    fn damping_dissipates_energy() {
        let model = WhipModel::whip20();
        let mut x0 = vec![0.0; 36];
        x0[0] = 1.0;
        for kernels in [Kernels::Generic, Kernels::Batch] {
            let e = held_swing_energies(&model, [0.0, 0.0], &x0, RolloutOptions::new(1e-3, 0.3, 10).unwrap(), kernels);
            assert!(e.windows(2).all(|w| w[1] <= w[0] + 1e-12), "{kernels:?}: {e:?}");
        }
    }

    #[test]
    fn the_hanging_rope_stays_at_rest_with_the_joints_held() {
        // The equilibrium of `dynamics` along a whole rollout: joint 1 turns about the vertical.
        let model = WhipModel::whip20();
        for kernels in [Kernels::Generic, Kernels::Batch] {
            let out = simulate_joints_on(kernels, &SampleModels::shared(&model), &[0.0, 0.5], &[0.7, 0.0, 0.7, 0.0], (None, None), RolloutOptions::new(1e-3, 0.5, 50).unwrap(), Some(1)).unwrap();
            let (n, m) = (model.ndof(), model.n_joints());
            let worst = out.q.chunks(n).chain(out.qd.chunks(n)).flat_map(|x| &x[m..]).fold(0.0f64, |a, v| a.max(v.abs()));
            assert!(worst < 1e-12, "{kernels:?}: the rope moved by {worst:e}");
        }
    }

    #[test]
    fn torque_mode_fed_the_prescribed_torques_follows_the_same_motion() {
        let model = WhipModel::whip20();
        let theta = [0.8, -0.5, 1.2, 0.3, -0.4, 0.2, -0.6, 0.1];
        let path = FilteredSteps::new(&theta, 2, 4, 0.2, 10.0);
        let dt = 1e-4;
        let opts = RolloutOptions::new(dt, 0.2, 1).unwrap();
        let mut ws = Workspace::new(&model);
        let (mut times, mut torques, mut finals) = (Vec::new(), Vec::new(), Vec::new());
        let mut sys = Prescribed::new(&model, &mut ws, &path);
        let st = rollout(&mut sys, &model, &vec![0.0; 36], &opts, |_, t, q, qd, tau| {
            times.push(t);
            torques.extend_from_slice(tau);
            finals = [q.to_vec(), qd.to_vec()].concat();
        });
        assert!(st.is_ok());
        let spline = CubicSpline::new(&times, &torques, 2);
        let mut ws2 = Workspace::new(&model);
        let mut sys2 = TorqueDriven::new(&model, &mut ws2, &spline);
        let mut last = Vec::new();
        let st = rollout(&mut sys2, &model, &vec![0.0; 40], &opts, |_, _, q, qd, _| last = [q.to_vec(), qd.to_vec()].concat());
        assert!(st.is_ok());
        // Joint angles agree to the spline's interpolation error of the torque history.
        for j in 0..2 {
            assert!((last[j] - finals[j]).abs() < 1e-5, "joint {j}: {} vs {}", last[j], finals[j]);
        }
    }

    #[test]
    fn divergence_is_reported_not_panicked() {
        let mut d = ModelDescription::default();
        d.limits.max_abs_q = 1e-3;
        let model = WhipModel::new(d).unwrap();
        let theta = [2.0, 2.0, 2.0, 2.0, 0.5, 0.5, 0.5, 0.5];
        let path = FilteredSteps::new(&theta, 2, 4, 0.5, 10.0);
        let mut ws = Workspace::new(&model);
        let mut sys = Prescribed::new(&model, &mut ws, &path);
        let opts = RolloutOptions::new(1e-3, 0.5, 1).unwrap();
        let mut frames = 0;
        let st = rollout(&mut sys, &model, &vec![0.0; 36], &opts, |_, _, _, _, _| frames += 1);
        match st {
            Status::Diverged { step, reason, .. } => {
                assert!(reason.contains("max_abs_q"), "{reason}");
                assert_eq!(frames, step); // frames 0..step-1 were recorded
            }
            Status::Ok => panic!("expected divergence"),
        }
    }
}
