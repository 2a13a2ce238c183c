//! Inverse dynamics by the recursive Newton–Euler algorithm (pinocchio's `rnea`):
//! ```text
//! τ = ID(q, q̇, q̈) = M(q) q̈ − F(q, q̇) + K q + D q̇      (the generalised force that realises q̈)
//! ```
//! in the notation of [`crate::dynamics`], in two passes and without the Jacobian:
//! - forward ([`walk_with`] with `q̈`): at every mass site the body acceleration
//!   `ψ = J q̈ + J̇ q̇` and the site wrench `f_p = M_p (ψ − Ad_{g⁻¹} G) + coadj(η) M_p η`;
//! - backward: the composite wrench `W` of all sites beyond a point, carried to the parent frame
//!   by `(Ad_{g⁻¹})ᵀ` across every move and projected on every motion subspace, `τ_S += Sᵀ W`.
//!
//! `Σ_p J_pᵀ f_p` is the same sum the one-pass assembly forms with `J`, regrouped per virtual
//! joint, so it costs O(sites · (6 + n)) instead of O(sites · 6n). Run on [`crate::scalar::Dual`]
//! numbers, it gives the tangents of the forward dynamics cheaply: differentiating
//! `ID(q, q̇, q̈(q, q̇)) = B u` gives `M dq̈ = −dID|_{q̈ fixed}` ([`crate::tangent`]).

use nalgebra::Vector3;

use crate::dynamics::site_inertia;
use crate::kinematics::{walk_with, Frame, Grid, Jacobian, Site, Visitor, MAGNUS_C};
use crate::lie::{coadj, dexp_transpose_apply, dot3, mul_mtv, Dexp, Se3, V6};
use crate::model::WhipModel;
use crate::ropes::RopeScales;
use crate::scalar::Real;

/// What the forward pass met, in order; each kind's data sits in its own list of
/// [`RneaWorkspace`] and is replayed backwards.
#[derive(Debug, Clone, Copy)]
enum Event {
    /// A mass site (its wrench in `wrenches`).
    Site,
    /// The frame moved (the pose in `moves`).
    Moved,
    /// A revolute joint (in `joints`).
    Joint,
    /// A rope step (in `rope_steps`).
    Rope,
}

/// A rope step of the dynamics grid: `T(Ω)`'s blocks and the Zanna strains.
#[derive(Debug, Clone, Copy)]
struct RopeStep<T: Real> {
    step: usize,
    a: nalgebra::Matrix3<T>,
    b: nalgebra::Matrix3<T>,
    xi1: V6<T>,
    xi2: V6<T>,
}

/// Scratch buffers of [`rnea`]; reuse one per thread.
///
/// Each kind of event has its own list, so that an event takes the room of its own data: one
/// list of an enum of them would give a site wrench (6 scalars) the room of a rope step (30),
/// several kilobytes per event on duals.
#[derive(Debug, Clone)]
pub struct RneaWorkspace<T: Real> {
    events: Vec<Event>,
    /// `f_p` (body frame) of every mass site.
    wrenches: Vec<V6<T>>,
    /// Every pose the frame moved by.
    moves: Vec<Se3<T>>,
    /// Every revolute joint: `S = [axis; 0]` in column `col`.
    joints: Vec<(usize, Vector3<T>)>,
    rope_steps: Vec<RopeStep<T>>,
}

impl<T: Real> RneaWorkspace<T> {
    /// Empty buffers (they grow to the model's size on first use).
    pub fn new() -> Self {
        RneaWorkspace { events: Vec::new(), wrenches: Vec::new(), moves: Vec::new(), joints: Vec::new(), rope_steps: Vec::new() }
    }

    fn clear(&mut self) {
        self.events.clear();
        self.wrenches.clear();
        self.moves.clear();
        self.joints.clear();
        self.rope_steps.clear();
    }
}

impl<T: Real> Default for RneaWorkspace<T> {
    fn default() -> Self {
        Self::new()
    }
}

/// The forward pass: records the chain and the site wrenches.
struct Recorder<'a, T: Real> {
    model: &'a WhipModel,
    gravity: Vector3<T>,
    scales: Option<&'a RopeScales<T>>,
    ws: &'a mut RneaWorkspace<T>,
}

impl<T: Real> Visitor<T> for Recorder<'_, T> {
    fn site(&mut self, site: Site, frame: &Frame<T>, _: &Jacobian<T>) {
        let inertia = site_inertia(self.model, site);
        // f = M_p (ψ − a_g) + coadj(η) M_p η with a_g = [0; Rᵀ g].
        let a_g = mul_mtv(&frame.g.r, &self.gravity);
        let mut acc = frame.psi;
        let mut m_eta = frame.eta;
        for k in 0..3 {
            acc[3 + k] -= a_g[k];
        }
        for k in 0..6 {
            acc[k] = acc[k] * inertia[k];
            m_eta[k] = m_eta[k] * inertia[k];
        }
        let f = acc + coadj(&frame.eta, &m_eta);
        // A site wrench is linear in the site's inertia, so a scaled rope inertia scales it.
        let f = match (self.scales, site) {
            (Some(s), Site::RopeMass { .. }) => f * s.inertia,
            _ => f,
        };
        self.ws.wrenches.push(f);
        self.ws.events.push(Event::Site);
    }

    fn joint_subspace(&mut self, col: usize, axis: &Vector3<T>) {
        self.ws.joints.push((col, *axis));
        self.ws.events.push(Event::Joint);
    }

    fn rope_subspace(&mut self, step: usize, dexp: &Dexp<T>, xi1: &V6<T>, xi2: &V6<T>) {
        self.ws.rope_steps.push(RopeStep { step, a: dexp.a, b: dexp.b, xi1: *xi1, xi2: *xi2 });
        self.ws.events.push(Event::Rope);
    }

    fn moved(&mut self, g: &Se3<T>) {
        self.ws.moves.push(*g);
        self.ws.events.push(Event::Moved);
    }
}

/// Writes `τ = M(q) q̈ − F(q, q̇) + K q + D q̇` (dim n) for `q`, `q̇`, `q̈` (dim n each): the
/// joint torques and rope forces that produce the accelerations `q̈` (zero rope entries for an
/// acceleration the rope follows freely).
pub fn rnea<T: Real>(model: &WhipModel, ws: &mut RneaWorkspace<T>, q: &[T], qd: &[T], qdd: &[T], tau: &mut [T]) {
    rnea_scaled(model, ws, q, qd, qdd, None, tau);
}

/// [`rnea`] of the model with its rope parameters scaled by `scales` ([`RopeScales`]): on duals
/// seeded by [`RopeScales::log_parameter_tangents`], the tangents of `τ` hold `∂ID/∂log p` at
/// fixed `(q, q̇, q̈)` (plus whatever `q`, `q̇`, `q̈` carry).
pub fn rnea_scaled<T: Real>(model: &WhipModel, ws: &mut RneaWorkspace<T>, q: &[T], qd: &[T], qdd: &[T], scales: Option<&RopeScales<T>>, tau: &mut [T]) {
    let m = model.n_joints();
    ws.clear();
    let mut recorder = Recorder { model, gravity: model.gravity.map(T::cst), scales, ws };
    walk_with(model, Grid::Dynamics, q, qd, Some(qdd), None, scales, &mut recorder);
    tau.fill(T::zero());
    let groups = &model.rope.basis.groups;
    let mut w = V6::zeros();
    let (mut wrenches, mut moves) = (ws.wrenches.iter().rev(), ws.moves.iter().rev());
    let (mut joints, mut rope_steps) = (ws.joints.iter().rev(), ws.rope_steps.iter().rev());
    let recorded = "the forward pass recorded every event it listed";
    for event in ws.events.iter().rev() {
        match event {
            Event::Site => w += wrenches.next().expect(recorded),
            Event::Moved => w = moves.next().expect(recorded).adj_inv_transpose(&w),
            Event::Joint => {
                let (col, axis) = joints.next().expect(recorded);
                tau[*col] += dot3(axis, &crate::lie::ang(&w));
            }
            Event::Rope => {
                let RopeStep { step, a, b, xi1, xi2 } = rope_steps.next().expect(recorded);
                // Sᵀ W = Zᵀ y with y = T(Ω)ᵀ W. Column c of Z (strain row r) is
                // φ₁ (H/2 e_r − cH² ad(ξ₂) e_r) + φ₂ (H/2 e_r + cH² ad(ξ₁) e_r), and
                // (ad(ξ) e_r)·y = (ad(ξ)ᵀ y)_r = −coadj(ξ, y)_r.
                let step = &model.rope.steps[*step];
                let y = dexp_transpose_apply(a, b, &w);
                let ch2 = MAGNUS_C * step.h * step.h;
                let (c1, c2) = (coadj(xi1, &y), coadj(xi2, &y));
                for g in groups {
                    let half = y[g.row] * (0.5 * step.h);
                    let (mut alpha, mut beta) = (half + c2[g.row] * ch2, half - c1[g.row] * ch2);
                    // ∂Ω/∂q of a scaled rope is S_s Z: its columns on linear rows carry s.
                    if let (Some(s), true) = (scales, g.row >= 3) {
                        alpha *= s.length;
                        beta *= s.length;
                    }
                    let cols = g.cols.clone();
                    for ((t, &f1), &f2) in tau[m + cols.start..m + cols.end].iter_mut().zip(&step.phi1[cols.clone()]).zip(&step.phi2[cols]) {
                        *t += alpha * f1 + beta * f2;
                    }
                }
            }
        }
    }
    let r = model.n_rope();
    let (k_mat, d_mat) = (&model.rope.stiffness, &model.rope.damping);
    let rows = k_mat.chunks_exact(r).zip(d_mat.chunks_exact(r));
    match scales {
        None => {
            for (t, (k_row, d_row)) in tau[m..].iter_mut().zip(rows) {
                for (((&x, &xd), &k), &d) in q[m..].iter().zip(&qd[m..]).zip(k_row).zip(d_row) {
                    *t += x * k + xd * d;
                }
            }
        }
        Some(s) => {
            // K and D are block diagonal by strain row, so a factor per row of the rope
            // coordinate scales them.
            for ((t, (k_row, d_row)), column) in tau[m..].iter_mut().zip(rows).zip(&model.rope.basis.columns) {
                let (mut kq, mut dqd) = (T::zero(), T::zero());
                for (((&x, &xd), &k), &d) in q[m..].iter().zip(&qd[m..]).zip(k_row).zip(d_row) {
                    kq += x * k;
                    dqd += xd * d;
                }
                *t += kq * s.stiffness[column.row] + dqd * s.damping[column.row];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{assemble, Workspace};
    use crate::scalar::Dual;
    use crate::testing::uniform;

    #[test]
    fn rnea_equals_mass_matrix_times_acceleration_minus_forces() {
        for model in [WhipModel::whip20(), crate::testing::many_strains_model()] {
            check_against_assembly(&model);
        }
    }

    fn check_against_assembly(model: &WhipModel) {
        let n = model.ndof();
        let mut ws = Workspace::new(model);
        let mut id = RneaWorkspace::new();
        for (seed, scale) in [(1, 0.0), (2, 1.0), (3, 2.5)] {
            let q = uniform(n, seed, scale);
            let qd = uniform(n, seed + 10, 2.0 * scale);
            let qdd = uniform(n, seed + 20, 5.0);
            assemble(model, &mut ws, &q, &qd);
            let mut tau = vec![0.0; n];
            rnea(model, &mut id, &q, &qd, &qdd, &mut tau);
            let expected: Vec<f64> = (0..n).map(|i| (0..n).map(|j| ws.mass[i * n + j] * qdd[j]).sum::<f64>() - ws.force[i]).collect();
            let scale = expected.iter().fold(0.0f64, |a, x| a.max(x.abs()));
            for i in 0..n {
                assert!((tau[i] - expected[i]).abs() <= 1e-12 * scale, "τ[{i}] = {} vs {} (scale {scale})", tau[i], expected[i]);
            }
        }
    }

    #[test]
    fn dual_rnea_agrees_with_finite_differences() {
        // d τ along one direction in (q, q̇, q̈) at once, at a bent state and at the straight rope.
        let model = WhipModel::whip20();
        let n = model.ndof();
        let mut id64 = RneaWorkspace::new();
        let mut id = RneaWorkspace::<Dual<1>>::new();
        for (seed, scale) in [(4, 0.0), (5, 1.5)] {
            let (q, qd, qdd) = (uniform(n, seed, scale), uniform(n, seed + 1, 2.0), uniform(n, seed + 2, 4.0));
            let dir: Vec<f64> = uniform(3 * n, seed + 3, 1.0);
            let seeded = |x: &[f64], d: &[f64]| -> Vec<Dual<1>> { x.iter().zip(d).map(|(&v, &e)| Dual { re: v, eps: [e] }).collect() };
            let mut tau = vec![Dual::constant(0.0); n];
            rnea(&model, &mut id, &seeded(&q, &dir[..n]), &seeded(&qd, &dir[n..2 * n]), &seeded(&qdd, &dir[2 * n..]), &mut tau);
            let at = |h: f64, id64: &mut RneaWorkspace<f64>| {
                let shift = |x: &[f64], d: &[f64]| -> Vec<f64> { x.iter().zip(d).map(|(v, e)| v + h * e).collect() };
                let mut out = vec![0.0; n];
                rnea(&model, id64, &shift(&q, &dir[..n]), &shift(&qd, &dir[n..2 * n]), &shift(&qdd, &dir[2 * n..]), &mut out);
                out
            };
            let h = 1e-6;
            let (tp, tm) = (at(h, &mut id64), at(-h, &mut id64));
            let scale = tau.iter().fold(1.0f64, |a, t| a.max(t.eps[0].abs()));
            for i in 0..n {
                let fd = (tp[i] - tm[i]) / (2.0 * h);
                assert!((tau[i].eps[0] - fd).abs() <= 1e-6 * scale, "dτ[{i}] = {} vs {fd}", tau[i].eps[0]);
            }
        }
    }

    #[test]
    fn scaled_rnea_tangents_are_the_derivatives_by_the_log_rope_parameters() {
        // ∂ID/∂log p at fixed (q, q̇, q̈) against centred differences of the f64 inverse
        // dynamics of models rebuilt with p e^{±h}: every table is rebuilt from the description,
        // so this checks the power laws and the S_s strain scaling of crate::ropes together.
        use crate::ropes::{RopeScales, N_ROPE_PARAMS, ROPE_PARAMS};
        for model in [WhipModel::whip20(), crate::testing::many_strains_model()] {
            let n = model.ndof();
            let scales = RopeScales::log_parameter_tangents();
            let mut id = RneaWorkspace::<Dual<N_ROPE_PARAMS>>::new();
            let mut id64 = RneaWorkspace::new();
            for (seed, scale) in [(7, 0.0), (8, 1.5)] {
                let (q, qd, qdd) = (uniform(n, seed, scale), uniform(n, seed + 1, 2.0), uniform(n, seed + 2, 4.0));
                let constant = |x: &[f64]| -> Vec<Dual<N_ROPE_PARAMS>> { x.iter().map(|&v| Dual::constant(v)).collect() };
                let mut tau = vec![Dual::constant(0.0); n];
                rnea_scaled(&model, &mut id, &constant(&q), &constant(&qd), &constant(&qdd), Some(&scales), &mut tau);
                let mut plain = vec![0.0; n];
                rnea(&model, &mut id64, &q, &qd, &qdd, &mut plain);
                // Unit factors leave the values as they are, but for the regrouped K q + D q̇ sums.
                for (t, p) in tau.iter().zip(&plain) {
                    assert!((t.re - p).abs() <= 1e-14 * p.abs().max(1.0), "{} vs {p}", t.re);
                }
                let h = 1e-5;
                for (k, name) in ROPE_PARAMS.iter().enumerate() {
                    let at = |f: f64, id64: &mut RneaWorkspace<f64>| {
                        let mut d = model.description.clone();
                        let v = match *name {
                            "length" => &mut d.rope.length,
                            "density" => &mut d.rope.density,
                            "youngs_modulus" => &mut d.rope.youngs_modulus,
                            _ => &mut d.rope.damping,
                        };
                        *v *= f;
                        let mut out = vec![0.0; n];
                        rnea(&WhipModel::new(d).unwrap(), id64, &q, &qd, &qdd, &mut out);
                        out
                    };
                    let (tp, tm) = (at(h.exp(), &mut id64), at((-h).exp(), &mut id64));
                    let scale = tau.iter().fold(1e-12f64, |a, t| a.max(t.eps[k].abs()));
                    for i in 0..n {
                        let fd = (tp[i] - tm[i]) / (2.0 * h);
                        assert!((tau[i].eps[k] - fd).abs() <= 1e-6 * scale, "{name}: ∂τ[{i}] = {} vs {fd} (scale {scale})", tau[i].eps[k]);
                    }
                }
            }
        }
    }
}
