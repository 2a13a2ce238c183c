//! Equations of motion `M(q) q̈ = F(q, q̇) − K q − D q̇ + B u`, assembled in one base-to-tip pass
//! (the "D'Alembert–Kane" single pass of SoRoSim's `dynamicsSolver.m`).
//!
//! At every mass site `p` (link centres of mass, rope Gauss points) with diagonal spatial inertia
//! `M_p` (body frame, [ω; v] order):
//! ```text
//! M += Jᵀ M_p J
//! F += Jᵀ (M_p (Ad_{g⁻¹} G − ψ) − coadj(η) M_p η),      Ad_{g⁻¹} G = [0; Rᵀ g]
//! ```
//! and `K`, `D` act on the rope coordinates only (constant matrices from the model). For the rope
//! `M_p = W_p L · ρ diag(J, I, I, A, A, A)`.
//!
//! Two actuation modes:
//! - prescribed joints ([`prescribed_accelerations`]): `q_j(t)` given; solve
//!   `M_rr q̈_r = F_r − M_rj q̈_j` and return the torques `u = M_jj q̈_j + M_jr q̈_r − F_j`;
//! - joint torques ([`torque_accelerations`]): `M q̈ = F + B u`, `B = [I; 0]`.

use crate::gram::padded_width;
use crate::kinematics::{walk, Grid, Jacobian, Site};
use crate::lie::{coadj, lin};
use crate::model::WhipModel;
use crate::scalar::{cholesky_in_place, cholesky_solve, Real};

/// Scratch buffers for one evaluation (pinocchio's `Data`); one per thread.
#[derive(Debug, Clone)]
pub struct Workspace<T: Real> {
    jac: Jacobian<T>,
    /// `√M_p J` of every mass site stacked: (6 · sites, n), row-major with row stride
    /// [`padded_width`]`(n)` (the padding stays zero).
    rows: Vec<T>,
    /// Mass matrix `M(q)` (n × n, row-major, symmetric, full storage).
    pub mass: Vec<T>,
    /// Generalised forces `F(q, q̇) − K q − D q̇` (n), without the actuation `B u`.
    pub force: Vec<T>,
    /// `Σ Jᵀ w` over the padded columns ([`padded_width`]`(n)`), summed before `force`.
    padded_force: Vec<T>,
    /// Left-hand side of the last solve, then its Cholesky factor (lower triangle).
    a: Vec<T>,
    b: Vec<T>,
}

impl<T: Real> Workspace<T> {
    /// Buffers sized for `model`.
    pub fn new(model: &WhipModel) -> Self {
        let n = model.ndof();
        let sites = model.n_joints() + model.description.rope.points;
        Workspace {
            jac: Jacobian::zeros(n),
            rows: vec![T::zero(); 6 * sites * padded_width(n)],
            mass: vec![T::zero(); n * n],
            force: vec![T::zero(); n],
            padded_force: vec![T::zero(); padded_width(n)],
            a: vec![T::zero(); n * n],
            b: vec![T::zero(); n],
        }
    }

    /// The Cholesky factor `L` of `M_rr = L Lᵀ` ((n − m) × (n − m), row-major, lower triangle)
    /// right after a successful [`prescribed_accelerations`] (the next solve overwrites it).
    pub fn rope_factor(&self, model: &WhipModel) -> &[T] {
        let r = model.n_rope();
        &self.a[..r * r]
    }
}

/// Diagonal spatial inertia of a mass site.
#[inline]
pub(crate) fn site_inertia(model: &WhipModel, site: Site) -> [f64; 6] {
    match site {
        Site::LinkCom { joint } => model.joints[joint].link.inertia,
        Site::RopeMass { weight, .. } => model.rope.mass_density.map(|m| m * weight),
        Site::Output { .. } | Site::LinkTip { .. } => unreachable!("the dynamics grid has no output sites"),
    }
}

/// Entrywise square root of [`site_inertia`] (precomputed in the model).
#[inline]
fn site_sqrt_inertia(model: &WhipModel, site: Site) -> &[f64; 6] {
    match site {
        Site::LinkCom { joint } => &model.joints[joint].link.sqrt_inertia,
        Site::RopeMass { step, .. } => &model.rope.steps[step].sqrt_inertia,
        Site::Output { .. } | Site::LinkTip { .. } => unreachable!("the dynamics grid has no output sites"),
    }
}

/// Fills `ws.mass` with `M(q)` and `ws.force` with `F(q, q̇) − K q − D q̇`.
pub fn assemble<T: Real>(model: &WhipModel, ws: &mut Workspace<T>, q: &[T], qd: &[T]) {
    let n = model.ndof();
    let ld = padded_width(n);
    let m = model.n_joints();
    let gravity = model.gravity.map(T::cst);
    let Workspace { jac, rows, mass, force, padded_force, .. } = ws;
    padded_force.fill(T::zero());
    let mut site_index = 0;
    walk(model, Grid::Dynamics, q, qd, Some(jac), |site, frame, j| {
        let inertia = site_inertia(model, site);
        let sqrt_inertia = site_sqrt_inertia(model, site);
        // Wrench w = M_p (a_g − ψ) − coadj(η) M_p η, with a_g = [0; Rᵀ g].
        let a_g = crate::lie::mul_mtv(&frame.g.r, &gravity);
        let mut acc = -frame.psi;
        for k in 0..3 {
            acc[3 + k] += a_g[k];
        }
        let mut m_eta = frame.eta;
        for k in 0..6 {
            acc[k] *= T::cst(inertia[k]);
            m_eta[k] *= T::cst(inertia[k]);
        }
        let w = acc - coadj(&frame.eta, &m_eta);
        // Row k of √M_p J into the Gram rows, and F += Jᵀ w, in one pass over J's rows.
        let block = &mut rows[6 * site_index * ld..6 * (site_index + 1) * ld];
        T::vectorize(
            #[inline(always)]
            || {
                for (k, row) in block.chunks_exact_mut(ld).enumerate() {
                    let (sqrt_m, wk) = (T::cst(sqrt_inertia[k]), w[k]);
                    for ((r, f), &x) in row.iter_mut().zip(padded_force.iter_mut()).zip(j.padded_row(k)) {
                        *r = x * sqrt_m;
                        *f += x * wk;
                    }
                }
            },
        );
        site_index += 1;
    });
    force.copy_from_slice(&padded_force[..n]);
    mass.fill(T::zero());
    T::gram_accumulate(&rows[..6 * site_index * ld], 6 * site_index, n, mass);
    for i in 0..n {
        for j in 0..i {
            mass[i * n + j] = mass[j * n + i];
        }
    }
    let r = model.n_rope();
    let (k_mat, d_mat) = (&model.rope.stiffness, &model.rope.damping);
    let (qr, qdr) = (&q[m..], &qd[m..]);
    for ((f, k_row), d_row) in force[m..].iter_mut().zip(k_mat.chunks_exact(r)).zip(d_mat.chunks_exact(r)) {
        let mut s = T::zero();
        for (((&x, &xd), &k), &d) in qr.iter().zip(qdr).zip(k_row).zip(d_row) {
            s += x * k + xd * d;
        }
        *f -= s;
    }
}

/// The mass matrix is not positive definite (the state has left the physical domain).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NotPositiveDefinite;

/// Prescribed-joint forward dynamics: given `q`, `q̇` (dim n) and the joint accelerations
/// `qdd_joints` (dim m), writes the rope accelerations `qdd_rope` (dim n − m) and the joint
/// torques that realise the motion `torque` (dim m) [N·m].
pub fn prescribed_accelerations<T: Real>(
    model: &WhipModel,
    ws: &mut Workspace<T>,
    q: &[T],
    qd: &[T],
    qdd_joints: &[T],
    qdd_rope: &mut [T],
    torque: &mut [T],
) -> Result<(), NotPositiveDefinite> {
    assemble(model, ws, q, qd);
    let n = model.ndof();
    let m = model.n_joints();
    let r = n - m;
    let Workspace { mass, force, a, b, .. } = ws;
    for i in 0..r {
        let row = &mass[(m + i) * n..(m + i + 1) * n];
        let mut s = force[m + i];
        for j in 0..m {
            s -= row[j] * qdd_joints[j];
        }
        b[i] = s;
        a[i * r..(i + 1) * r].copy_from_slice(&row[m..]);
    }
    if !cholesky_in_place(&mut a[..r * r], r) {
        return Err(NotPositiveDefinite);
    }
    cholesky_solve(&a[..r * r], r, &mut b[..r]);
    qdd_rope.copy_from_slice(&b[..r]);
    for j in 0..m {
        let row = &mass[j * n..(j + 1) * n];
        let mut s = -force[j];
        for k in 0..m {
            s += row[k] * qdd_joints[k];
        }
        for k in 0..r {
            s += row[m + k] * qdd_rope[k];
        }
        torque[j] = s;
    }
    Ok(())
}

/// Torque-driven forward dynamics: `q̈ = M⁻¹ (F + B u)` with joint torques `u` (dim m).
pub fn torque_accelerations<T: Real>(
    model: &WhipModel,
    ws: &mut Workspace<T>,
    q: &[T],
    qd: &[T],
    u: &[T],
    qdd: &mut [T],
) -> Result<(), NotPositiveDefinite> {
    assemble(model, ws, q, qd);
    let n = model.ndof();
    let Workspace { mass, force, a, .. } = ws;
    a.copy_from_slice(mass);
    qdd.copy_from_slice(force);
    for (j, &uj) in u.iter().enumerate() {
        qdd[j] += uj;
    }
    if !cholesky_in_place(a, n) {
        return Err(NotPositiveDefinite);
    }
    cholesky_solve(a, n, qdd);
    Ok(())
}

/// Total energy: kinetic `½ q̇ᵀ M q̇` + gravitational `−Σ m_p g·p_p` + elastic `½ q_rᵀ K q_r`
/// \[J\], evaluated on the same quadrature as the dynamics.
pub fn energy(model: &WhipModel, q: &[f64], qd: &[f64]) -> f64 {
    let mut kinetic = 0.0;
    let mut potential = 0.0;
    walk(model, Grid::Dynamics, q, qd, None, |site, frame, _| {
        let inertia = site_inertia(model, site);
        for k in 0..6 {
            kinetic += 0.5 * inertia[k] * frame.eta[k] * frame.eta[k];
        }
        potential -= inertia[3] * model.gravity.dot(&frame.g.p);
    });
    let m = model.n_joints();
    let r = model.n_rope();
    let k_mat = &model.rope.stiffness;
    let mut elastic = 0.0;
    for a in 0..r {
        for b in 0..r {
            elastic += 0.5 * q[m + a] * k_mat[a * r + b] * q[m + b];
        }
    }
    kinetic + potential + elastic
}

/// World linear velocity of a frame (`R η_v`), for diagnostics.
pub fn world_velocity<T: Real>(frame: &crate::kinematics::Frame<T>) -> nalgebra::Vector3<T> {
    frame.g.r * lin(&frame.eta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    use crate::testing::uniform as lcg;

    /// `M(q)` and `F(q, q̇)` on each path: the generic `assemble`, then the batch path
    /// ([`crate::lanes::mass_and_force`], the sample in every lane). The physics checks below
    /// run on both.
    fn on_both_paths(model: &WhipModel, q: &[f64], qd: &[f64]) -> [(&'static str, Vec<f64>, Vec<f64>); 2] {
        let n = model.ndof();
        let mut ws = Workspace::new(model);
        assemble(model, &mut ws, q, qd);
        let (mut mass, mut force) = (vec![0.0; n * n], vec![0.0; n]);
        crate::lanes::mass_and_force(model, q, qd, &mut mass, &mut force);
        [("generic", ws.mass.clone(), ws.force.clone()), ("batch", mass, force)]
    }

    fn eigenvalues(a: &[f64], n: usize) -> Vec<f64> {
        let m = nalgebra::DMatrix::from_row_slice(n, n, a);
        let mut e: Vec<f64> = m.symmetric_eigen().eigenvalues.iter().copied().collect();
        e.sort_by(f64::total_cmp);
        e
    }

    #[test]
    fn mass_matrix_is_symmetric_positive_definite() {
        let model = WhipModel::whip20();
        let n = model.ndof();
        for seed in 0..5 {
            let q = lcg(n, seed, 2.0);
            let qd = lcg(n, seed + 100, 3.0);
            for (path, mass, _) in on_both_paths(&model, &q, &qd) {
                for i in 0..n {
                    for j in 0..n {
                        assert_eq!(mass[i * n + j], mass[j * n + i], "{path}");
                    }
                }
                let e = eigenvalues(&mass, n);
                assert!(e[0] > 0.0, "{path}: smallest eigenvalue {}", e[0]);
            }
        }
    }

    #[test]
    fn stiffness_is_symmetric_positive_semidefinite() {
        let model = WhipModel::whip20();
        let r = model.n_rope();
        let k = &model.rope.stiffness;
        for a in 0..r {
            for b in 0..r {
                assert_eq!(k[a * r + b], k[b * r + a]);
            }
        }
        assert!(eigenvalues(k, r)[0] >= -1e-12 * eigenvalues(k, r)[r - 1]);
        let d = &model.rope.damping;
        assert!(eigenvalues(d, r)[0] >= -1e-12 * eigenvalues(d, r)[r - 1]);
    }

    #[test]
    fn hanging_rope_at_rest_is_an_equilibrium() {
        let model = WhipModel::whip20();
        let n = model.ndof();
        let mut ws = Workspace::new(&model);
        let zero = vec![0.0; n];
        // Joint 2 carries the gravity torque of link 2 and the rope: −(m₂ g L₂/2 + m_rope g L₂)
        // about +y... with z up and the arm along +x, gravity pulls the tip down: τ_y = +m g x.
        let m2 = model.joints[1].link.mass;
        let r = model.description.rope.radius;
        let m_rope = 1100.0 * std::f64::consts::PI * r * r * 1.0;
        let expected = 9.81 * (m2 * 0.2 + m_rope * 0.4);
        for (path, _, force) in on_both_paths(&model, &zero, &zero) {
            let scale = force.iter().fold(0.0f64, |a, f| a.max(f.abs()));
            for a in 2..n {
                assert!(force[a].abs() < 1e-12 * scale.max(1.0), "{path}: rope force {a}: {}", force[a]);
            }
            assert_relative_eq!(force[1], expected, max_relative = 1e-12);
            assert!(force[0].abs() < 1e-14, "{path}");
        }
        // In prescribed mode with q̈_j = 0 the rope stays at rest.
        let mut qdd = vec![1.0; n - 2];
        let mut tau = vec![0.0; 2];
        prescribed_accelerations(&model, &mut ws, &zero, &zero, &[0.0, 0.0], &mut qdd, &mut tau).unwrap();
        assert!(qdd.iter().all(|a| a.abs() < 1e-10), "{qdd:?}");
        assert_relative_eq!(tau[1], -expected, max_relative = 1e-12);
    }

    #[test]
    fn gravity_force_is_minus_the_gradient_of_the_potential() {
        // With q̇ = 0, F(q, 0) − (−K q) is the gravity force −∂V_g/∂q.
        let model = WhipModel::whip20();
        let n = model.ndof();
        let q = lcg(n, 3, 1.0);
        let zero = vec![0.0; n];
        let elastic_free = |q: &[f64]| {
            let m = 2;
            let r = n - m;
            let k = &model.rope.stiffness;
            let mut el = 0.0;
            for a in 0..r {
                for b in 0..r {
                    el += 0.5 * q[m + a] * k[a * r + b] * q[m + b];
                }
            }
            energy(&model, q, &zero) - el
        };
        for i in 0..n {
            let h = 1e-6;
            let (qp, qm) = crate::testing::perturbed(&q, i, h);
            let grad = (elastic_free(&qp) - elastic_free(&qm)) / (2.0 * h);
            let mut kq = 0.0;
            if i >= 2 {
                for b in 0..n - 2 {
                    kq += model.rope.stiffness[(i - 2) * (n - 2) + b] * q[2 + b];
                }
            }
            for (_, _, force) in on_both_paths(&model, &q, &zero) {
                assert_relative_eq!(force[i] + kq, -grad, epsilon = 1e-7, max_relative = 1e-6);
            }
        }
    }

    #[test]
    fn kinetic_energy_matches_mass_matrix() {
        let model = WhipModel::whip20();
        let n = model.ndof();
        let q = lcg(n, 5, 1.0);
        let qd = lcg(n, 6, 2.0);
        let zero = vec![0.0; n];
        for (_, mass, _) in on_both_paths(&model, &q, &qd) {
            let mut ke = 0.0;
            for i in 0..n {
                for j in 0..n {
                    ke += 0.5 * qd[i] * mass[i * n + j] * qd[j];
                }
            }
            assert_relative_eq!(energy(&model, &q, &qd) - energy(&model, &q, &zero), ke, max_relative = 1e-12);
        }
    }

    #[test]
    fn prescribed_torques_fed_back_reproduce_the_accelerations() {
        let model = WhipModel::whip20();
        let n = model.ndof();
        let mut ws = Workspace::new(&model);
        let q = lcg(n, 9, 1.5);
        let qd = lcg(n, 10, 3.0);
        let qdd_j = [2.5, -1.2];
        let mut qdd_r = vec![0.0; n - 2];
        let mut tau = vec![0.0; 2];
        prescribed_accelerations(&model, &mut ws, &q, &qd, &qdd_j, &mut qdd_r, &mut tau).unwrap();
        let mut qdd = vec![0.0; n];
        torque_accelerations(&model, &mut ws, &q, &qd, &tau, &mut qdd).unwrap();
        assert_relative_eq!(qdd[0], qdd_j[0], max_relative = 1e-9);
        assert_relative_eq!(qdd[1], qdd_j[1], max_relative = 1e-9);
        for k in 0..n - 2 {
            assert_relative_eq!(qdd[2 + k], qdd_r[k], epsilon = 1e-8, max_relative = 1e-8);
        }
    }
}
