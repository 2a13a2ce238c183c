//! The forward recursion over the chain of "virtual joints" (SoRoSim's `dynamicsSolver.m`):
//! revolute joints, fixed offsets, and one 4th-order Magnus step per rope sub-interval.
//!
//! At every site the recursion carries, in the body frame of that site:
//! - `g`: the world pose,
//! - `η = J q̇`: the body twist,
//! - `ψ = J̇ q̇ + J q̈`: the body acceleration (`J̇ q̇`, the velocity-product part, when no `q̈` is
//!   given),
//! - optionally `J` (6 × n, a [`Jacobian`] stored by rows): `d g = g · hat(J dq)`.
//!
//! A virtual joint with step pose `gₛ`, motion subspace `S` (its columns of `J`) and `Ṡ q̇`
//! updates them with `Aᵢ = Ad_{gₛ⁻¹}`:
//! ```text
//! ψ ← Aᵢ (ψ + S q̈ + Ṡ q̇ + ad(η) S q̇)      (uses the old η)
//! η ← Aᵢ (η + S q̇)
//! J ← Aᵢ (J + S)
//! g ← g · gₛ
//! ```
//! For a rope step from `X_a` to `X_b` with Zanna strains `ξ₁, ξ₂` (`H = (X_b − X_a) L`,
//! `c = √3/12`):
//! ```text
//! Ω  = H/2 (ξ₁ + ξ₂) + c H² ad(ξ₁) ξ₂            gₛ = exp(Ω)
//! Z  = ∂Ω/∂q = H/2 (Φ₁ + Φ₂) + c H² (ad(ξ₁) Φ₂ − ad(ξ₂) Φ₁)
//! S  = T(Ω) Z,     Ṡ q̇ = Ṫ(Ω, Ω̇) Ω̇ + T(Ω) (2 c H² ad(ξ̇₁) ξ̇₂)
//! ```
//! Besides the sites, the walk tells its [`Visitor`] every motion subspace and every frame move,
//! in order, so that a backward pass can run the chain in reverse ([`crate::rnea`]).

use std::ops::Range;

use nalgebra::Vector3;

use crate::gram::{padded_width, CHUNK};
use crate::lie::{ad, ad_col, add_to_component, dexp_dot_apply, exp_and_dexp, exp_so3, scale, unit_v6, Dexp, Se3, V6};
use crate::model::{MagnusStep, WhipModel};
use crate::ropes::{scale_linear, RopeScales};
use crate::scalar::Real;

/// `√3 / 12`, the Lie-bracket weight of the 4th-order Magnus expansion.
pub(crate) const MAGNUS_C: f64 = 0.144_337_567_297_406_4;

/// Pose and velocities of one site, in its body frame.
#[derive(Debug, Clone, Copy)]
pub struct Frame<T: Real> {
    /// World pose of the site.
    pub g: Se3<T>,
    /// Body twist `η = J q̇` [rad/s; m/s].
    pub eta: V6<T>,
    /// Body acceleration `ψ = J̇ q̇ + J q̈` (only the velocity-product part `J̇ q̇` when the walk
    /// is given no `q̈`).
    pub psi: V6<T>,
}

impl<T: Real> Frame<T> {
    /// The base: identity pose, at rest.
    pub fn base() -> Self {
        Frame { g: Se3::identity(), eta: V6::zeros(), psi: V6::zeros() }
    }
}

/// Which grid the rope part of the walk uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grid {
    /// Gauss–Legendre points: visits link centres of mass and rope mass points.
    Dynamics,
    /// Evenly spaced output points: visits each of them (X = 0 first, the tip last).
    Output,
}

/// A place the walk reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Site {
    /// Centre of mass of the link driven by joint `joint`.
    LinkCom {
        /// Joint index.
        joint: usize,
    },
    /// Rope mass point at the end of dynamics step `step`, with length weight `weight` \[m\].
    RopeMass {
        /// Step index.
        step: usize,
        /// Quadrature length weight `W L` \[m\].
        weight: f64,
    },
    /// Tip of the link driven by joint `joint` (output grid only; the last one carries the rope).
    LinkTip {
        /// Joint index.
        joint: usize,
    },
    /// Output point `index` (0 = rope base, last = tip).
    Output {
        /// Output point index.
        index: usize,
    },
}

/// What a [`walk`] reports, in chain order. Only [`Visitor::site`] is required; a closure
/// `|site, frame, jac| …` is a visitor that sees the sites alone.
///
/// The other events describe the chain itself: every virtual joint first reports its motion
/// subspace `S` (the columns it adds to `J`, in the frame before the move), then every joint,
/// fixed offset and rope step reports the move `g` of the frame. Replayed backwards they give
/// `Σ_sites Jᵀ f` without forming `J` ([`crate::rnea`]).
pub trait Visitor<T: Real> {
    /// A site of the grid with its frame and (if requested) the Jacobian.
    fn site(&mut self, site: Site, frame: &Frame<T>, jac: &Jacobian<T>);
    /// Revolute joint `col`: `S = [axis; 0]` in column `col`.
    fn joint_subspace(&mut self, _col: usize, _axis: &Vector3<T>) {}
    /// Rope step `step` (an index into the grid's step list) with its tangent operator `T(Ω)`
    /// and Zanna strains `ξ₁`, `ξ₂`: `S = T(Ω) Z` as in the module documentation.
    fn rope_subspace(&mut self, _step: usize, _dexp: &Dexp<T>, _xi1: &V6<T>, _xi2: &V6<T>) {}
    /// The frame moves by `g`: twists transform by `Ad_{g⁻¹}`.
    fn moved(&mut self, _g: &Se3<T>) {}
}

impl<T: Real, F: FnMut(Site, &Frame<T>, &Jacobian<T>)> Visitor<T> for F {
    fn site(&mut self, site: Site, frame: &Frame<T>, jac: &Jacobian<T>) {
        self(site, frame, jac)
    }
}

/// The body Jacobian carried by the walk: 6 × n, stored row by row (`row(i)[c]` is component `i`
/// of column `c`) with the row stride [`padded_width`]`(n)` and zeros past column `n`, so that the
/// updates of all columns are whole-chunk, vectorisable loops.
#[derive(Debug, Clone)]
pub struct Jacobian<T: Real> {
    n: usize,
    ld: usize,
    data: Vec<T>,
}

impl<T: Real> Jacobian<T> {
    /// The zero Jacobian with `n` columns.
    pub fn zeros(n: usize) -> Self {
        let ld = padded_width(n);
        Jacobian { n, ld, data: vec![T::zero(); 6 * ld] }
    }

    /// Number of columns `n`.
    pub fn ncols(&self) -> usize {
        self.n
    }

    /// Row `i` (component `i` of every column), length `n`.
    #[inline]
    pub fn row(&self, i: usize) -> &[T] {
        &self.data[i * self.ld..i * self.ld + self.n]
    }

    /// Row `i` with its zero padding, length [`padded_width`]`(n)`.
    #[inline]
    pub fn padded_row(&self, i: usize) -> &[T] {
        &self.data[i * self.ld..(i + 1) * self.ld]
    }

    /// Column `c` as a twist.
    pub fn column(&self, c: usize) -> V6<T> {
        V6::from_fn(|i, _| self.data[i * self.ld + c])
    }

    /// The six rows restricted to the columns `cols` (which may reach into the padding).
    #[inline]
    fn rows_mut(&mut self, cols: Range<usize>) -> [&mut [T]; 6] {
        let mut rows = self.data.chunks_exact_mut(self.ld).map(|r| &mut r[cols.clone()]);
        std::array::from_fn(|_| rows.next().expect("a Jacobian has six rows"))
    }

    /// `J[:, c] += x`.
    #[inline]
    fn add_to_column(&mut self, c: usize, x: &V6<T>) {
        for i in 0..6 {
            self.data[i * self.ld + c] += x[i];
        }
    }

    /// `J[:, ..k] ← Ad_{g⁻¹} J[:, ..k]`: `[ω; v] ← [Rᵀω; Rᵀ(v − p × ω)]` for every column. With
    /// every column active the padding is transformed too (it stays zero), in whole chunks.
    #[inline]
    fn adj_inv_in_place(&mut self, g: &Se3<T>, k: usize) {
        match k {
            0 => {}
            k if k == self.n => {
                let rows = self.rows_mut(0..self.ld);
                T::vectorize(
                    #[inline(always)]
                    || adj_inv_rows(g, rows),
                );
            }
            k => adj_inv_rows(g, self.rows_mut(0..k)),
        }
    }
}

/// [`Jacobian::adj_inv_in_place`] on row slices of equal length. The rows are separate slices so
/// the compiler knows they do not alias and can vectorise across columns.
#[inline(always)]
fn adj_inv_rows<T: Real>(g: &Se3<T>, [w0, w1, w2, v0, v1, v2]: [&mut [T]; 6]) {
    let k = w0.len();
    let r = |i: usize, j: usize| g.r[(i, j)];
    let (r00, r01, r02, r10, r11, r12, r20, r21, r22) = (r(0, 0), r(0, 1), r(0, 2), r(1, 0), r(1, 1), r(1, 2), r(2, 0), r(2, 1), r(2, 2));
    let (p0, p1, p2) = (g.p[0], g.p[1], g.p[2]);
    // Equal lengths, stated once, so the loop below runs without bounds checks.
    let (w1, w2, v0, v1, v2) = (&mut w1[..k], &mut w2[..k], &mut v0[..k], &mut v1[..k], &mut v2[..k]);
    for c in 0..k {
        let (a0, a1, a2) = (w0[c], w1[c], w2[c]);
        let y0 = v0[c] - (p1 * a2 - p2 * a1);
        let y1 = v1[c] - (p2 * a0 - p0 * a2);
        let y2 = v2[c] - (p0 * a1 - p1 * a0);
        w0[c] = r00 * a0 + r10 * a1 + r20 * a2;
        w1[c] = r01 * a0 + r11 * a1 + r21 * a2;
        w2[c] = r02 * a0 + r12 * a1 + r22 * a2;
        v0[c] = r00 * y0 + r10 * y1 + r20 * y2;
        v1[c] = r01 * y0 + r11 * y1 + r21 * y2;
        v2[c] = r02 * y0 + r12 * y1 + r22 * y2;
    }
}

/// Converts a constant pose to scalar type `T`.
fn pose_cst<T: Real>(g: &Se3<f64>) -> Se3<T> {
    Se3 { r: g.r.map(T::cst), p: g.p.map(T::cst) }
}

/// Moves every quantity across a fixed offset `g_off` (no coordinates of its own).
fn advance_fixed<T: Real>(frame: &mut Frame<T>, jac: &mut Jacobian<T>, n_active: usize, g_off: &Se3<T>, visitor: &mut impl Visitor<T>) {
    frame.psi = g_off.adj_inv(&frame.psi);
    frame.eta = g_off.adj_inv(&frame.eta);
    jac.adj_inv_in_place(g_off, n_active);
    frame.g = frame.g.compose(g_off);
    visitor.moved(g_off);
}

/// A virtual joint: step pose `gs`, `S q̇` = `s_qd`, `S q̈ + Ṡ q̇` = `sd_qd`; its motion-subspace
/// columns have already been added to `jac`, and the first `n_active` columns are transported.
#[inline]
fn advance_joint_common<T: Real>(
    frame: &mut Frame<T>,
    jac: &mut Jacobian<T>,
    n_active: usize,
    gs: &Se3<T>,
    s_qd: &V6<T>,
    sd_qd: &V6<T>,
    visitor: &mut impl Visitor<T>,
) {
    frame.psi = gs.adj_inv(&(frame.psi + sd_qd + ad(&frame.eta, s_qd)));
    frame.eta = gs.adj_inv(&(frame.eta + s_qd));
    jac.adj_inv_in_place(gs, n_active);
    frame.g = frame.g.compose(gs);
    visitor.moved(gs);
}

/// `Φ₁ x`, `Φ₂ x` at the two Zanna points of `step` for rope coordinates (or rates) `x`, one dot
/// product per strain group.
#[inline]
fn zanna_strains<T: Real>(model: &WhipModel, step: &MagnusStep, x: &[T]) -> [V6<T>; 2] {
    let mut out = [V6::zeros(), V6::zeros()];
    for g in &model.rope.basis.groups {
        let cols = g.cols.clone();
        let (mut a, mut b) = (T::zero(), T::zero());
        for ((&p1, &p2), &xc) in step.phi1[cols.clone()].iter().zip(&step.phi2[cols.clone()]).zip(&x[cols]) {
            a += xc * p1;
            b += xc * p2;
        }
        add_to_component(&mut out[0], g.row, a);
        add_to_component(&mut out[1], g.row, b);
    }
    out
}

/// Rope coordinates, rates and (optionally) accelerations for one walk, and the length scale
/// `s` of [`RopeScales::length`] when the walk differentiates the rope's parameters.
#[derive(Clone, Copy)]
struct RopeState<'a, T> {
    q: &'a [T],
    qd: &'a [T],
    qdd: Option<&'a [T]>,
    length_scale: Option<T>,
}

/// One 4th-order Magnus step of the rope (number `index` of its grid); every column of `J` is
/// active along the rope, and the step's [`crate::model::GroupSpread`]s place the rope's.
#[allow(clippy::too_many_arguments)]
fn advance_rope<T: Real>(
    model: &WhipModel,
    frame: &mut Frame<T>,
    jac: &mut Jacobian<T>,
    index: usize,
    step: &MagnusStep,
    rope: RopeState<'_, T>,
    with_jacobian: bool,
    visitor: &mut impl Visitor<T>,
) {
    let h = step.h;
    let ch2 = MAGNUS_C * h * h;
    let reference: V6<T> = model.rope.xi_star.map(T::cst).into();
    let [phi1_q, phi2_q] = zanna_strains(model, step, rope.q);
    let (mut xi1, mut xi2) = (phi1_q + reference, phi2_q + reference);
    let [mut xid1, mut xid2] = zanna_strains(model, step, rope.qd);
    // A rope s times as long, on the same grid: the strains S_s ξ (crate::ropes).
    if let Some(s) = rope.length_scale {
        for x in [&mut xi1, &mut xi2, &mut xid1, &mut xid2] {
            scale_linear(x, s);
        }
    }
    // Products with the step's constants are scalings by f64 (`scale`): on duals, a product
    // with a constant's zero tangents would cost a full dual product for the same values.
    let omega = scale(&(xi1 + xi2), 0.5 * h) + scale(&ad(&xi1, &xi2), ch2);
    let omega_dot = scale(&(xid1 + xid2), 0.5 * h) + scale(&(ad(&xid1, &xi2) + ad(&xi1, &xid2)), ch2);
    // Ż q̇ (the part of Ω̈ quadratic in q̇), plus Z q̈ when accelerations are given.
    let mut z_acc = scale(&ad(&xid1, &xid2), 2.0 * ch2);
    if let Some(qdd) = rope.qdd {
        let [mut xidd1, mut xidd2] = zanna_strains(model, step, qdd);
        if let Some(s) = rope.length_scale {
            scale_linear(&mut xidd1, s);
            scale_linear(&mut xidd2, s);
        }
        z_acc += scale(&(xidd1 + xidd2), 0.5 * h) + scale(&(ad(&xidd1, &xi2) + ad(&xi1, &xidd2)), ch2);
    }
    let (gs, dexp) = exp_and_dexp(&omega);
    let s_qd = dexp.apply(&omega_dot);
    let sd_qd = dexp_dot_apply(&omega, &omega_dot, &dexp.coeffs, &omega_dot) + dexp.apply(&z_acc);
    visitor.rope_subspace(index, &dexp, &xi1, &xi2);
    // Its columns would need S_s on the linear rows too; no caller differentiates the Jacobian
    // by the rope's parameters, so that is refused rather than left wrong.
    assert!(!(with_jacobian && rope.length_scale.is_some()), "walk_with: a Jacobian walk with rope scales is not supported");
    if with_jacobian {
        // S[:, c] = T(Ω) Z[:, c]. Column c of Φ is φ_c e_r (one strain row r), so
        // Z[:, c] = φ₂ c H² ad(ξ₁) e_r − φ₁ c H² ad(ξ₂) e_r + (φ₁ + φ₂) H/2 e_r and, T being
        // linear, S[:, c] = a φ₁ + b φ₂ with a = T(H/2 e_r − c H² ad(ξ₂) e_r) and
        // b = T(H/2 e_r + c H² ad(ξ₁) e_r), two vectors per strain group.
        for (g, spread) in model.rope.basis.groups.iter().zip(&step.spread) {
            let half_e = unit_v6(g.row, T::cst(0.5 * h));
            let a = dexp.apply(&(half_e - scale(&ad_col(&xi2, g.row), ch2)));
            let b = dexp.apply(&(half_e + scale(&ad_col(&xi1, g.row), ch2)));
            // Whole chunks: the spread Φ is zero on the other groups' columns there.
            let rows = jac.rows_mut(spread.chunks.start * CHUNK..spread.chunks.end * CHUNK);
            let (p1, p2) = (&spread.phi1[..], &spread.phi2[..]);
            T::vectorize(
                #[inline(always)]
                || {
                    for (i, row) in rows.into_iter().enumerate() {
                        let (ai, bi) = (a[i], b[i]);
                        for ((x, &f1), &f2) in row.iter_mut().zip(p1).zip(p2) {
                            *x += ai * f1 + bi * f2;
                        }
                    }
                },
            );
        }
    }
    let n_active = if with_jacobian { jac.ncols() } else { 0 };
    advance_joint_common(frame, jac, n_active, &gs, &s_qd, &sd_qd, visitor);
}

/// Walks the chain base → tip at configuration `q` (dim n) with rates `qd` (dim n), calling
/// `visit(site, frame, jac)` at each site of `grid`. With `jac = Some(buffer)` (n columns) the
/// Jacobian is accumulated and passed to `visit`; the buffer is overwritten. Without it `visit`
/// gets an empty Jacobian.
pub fn walk<T: Real>(
    model: &WhipModel,
    grid: Grid,
    q: &[T],
    qd: &[T],
    jac: Option<&mut Jacobian<T>>,
    mut visit: impl FnMut(Site, &Frame<T>, &Jacobian<T>),
) {
    walk_with(model, grid, q, qd, None, jac, None, &mut visit);
}

/// [`walk`] with accelerations and a full [`Visitor`]: with `qdd = Some(q̈)` (dim n),
/// [`Frame::psi`] is the body acceleration `J̇ q̇ + J q̈`. With `scales`, the rope is that of
/// the model with its parameters scaled ([`RopeScales`]; only the length changes the
/// kinematics), which is only supported without a Jacobian.
#[allow(clippy::too_many_arguments)]
pub fn walk_with<T: Real>(
    model: &WhipModel,
    grid: Grid,
    q: &[T],
    qd: &[T],
    qdd: Option<&[T]>,
    jac: Option<&mut Jacobian<T>>,
    scales: Option<&RopeScales<T>>,
    visitor: &mut impl Visitor<T>,
) {
    let m = model.n_joints();
    let mut empty = Jacobian::zeros(0);
    let with_jacobian = jac.is_some();
    let jac: &mut Jacobian<T> = match jac {
        Some(j) => {
            j.data.fill(T::zero());
            j
        }
        None => &mut empty,
    };
    let mut frame = Frame::base();
    for (i, joint) in model.joints.iter().enumerate() {
        let axis: Vector3<T> = joint.axis.map(T::cst);
        let s = V6::from([axis[0], axis[1], axis[2], T::zero(), T::zero(), T::zero()]);
        let gs = Se3 { r: exp_so3(&(axis * q[i])), p: Vector3::zeros() };
        let n_active = if with_jacobian {
            jac.add_to_column(i, &s);
            i + 1
        } else {
            0
        };
        visitor.joint_subspace(i, &axis);
        let s_qdd = qdd.map_or_else(V6::zeros, |a| s * a[i]);
        advance_joint_common(&mut frame, jac, n_active, &gs, &(s * qd[i]), &s_qdd, visitor);
        let half = Se3::translation(Vector3::new(T::cst(0.5 * joint.link.length), T::zero(), T::zero()));
        advance_fixed(&mut frame, jac, n_active, &half, visitor);
        if grid == Grid::Dynamics {
            visitor.site(Site::LinkCom { joint: i }, &frame, jac);
        }
        advance_fixed(&mut frame, jac, n_active, &half, visitor);
        if grid == Grid::Output {
            visitor.site(Site::LinkTip { joint: i }, &frame, jac);
        }
    }
    let n_active = if with_jacobian { m } else { 0 };
    advance_fixed(&mut frame, jac, n_active, &pose_cst(&model.rope_attachment), visitor);
    let rope = RopeState { q: &q[m..], qd: &qd[m..], qdd: qdd.map(|a| &a[m..]), length_scale: scales.map(|s| s.length) };
    match grid {
        Grid::Dynamics => {
            // The last step (to the massless tip) is never visited: skip it.
            for (k, step) in model.rope.steps.iter().enumerate().filter(|(_, s)| s.weight > 0.0) {
                advance_rope(model, &mut frame, jac, k, step, rope, with_jacobian, visitor);
                visitor.site(Site::RopeMass { step: k, weight: step.weight }, &frame, jac);
            }
        }
        Grid::Output => {
            visitor.site(Site::Output { index: 0 }, &frame, jac);
            let sub = model.description.rope.output_substeps;
            for (k, step) in model.rope.output_steps.iter().enumerate() {
                advance_rope(model, &mut frame, jac, k, step, rope, with_jacobian, visitor);
                if (k + 1) % sub == 0 {
                    visitor.site(Site::Output { index: (k + 1) / sub }, &frame, jac);
                }
            }
        }
    }
}

/// Pose of the rope tip (`X = 1` on the output grid) at configuration `q`.
pub fn tip_pose<T: Real>(model: &WhipModel, q: &[T]) -> Se3<T> {
    tip_pose_scaled(model, q, None)
}

/// [`tip_pose`] of the model with its rope parameters scaled by `scales` ([`RopeScales`]).
pub fn tip_pose_scaled<T: Real>(model: &WhipModel, q: &[T], scales: Option<&RopeScales<T>>) -> Se3<T> {
    let qd = vec![T::zero(); q.len()];
    let mut tip = Se3::identity();
    let last = model.n_points() - 1;
    let mut visit = |site, frame: &Frame<T>, _: &Jacobian<T>| {
        if site == (Site::Output { index: last }) {
            tip = frame.g;
        }
    };
    walk_with(model, Grid::Output, q, &qd, None, None, scales, &mut visit);
    tip
}

/// World positions and linear velocities of the output points: `points[i] = p_i`,
/// `velocities[i] = R_i η_v,i`.
pub fn output_points<T: Real>(model: &WhipModel, q: &[T], qd: &[T], points: &mut [Vector3<T>], velocities: &mut [Vector3<T>]) {
    walk(model, Grid::Output, q, qd, None, |site, frame, _| {
        if let Site::Output { index } = site {
            points[index] = frame.g.p;
            velocities[index] = crate::lie::mul_mv(&frame.g.r, &crate::lie::lin(&frame.eta));
        }
    });
}

/// World positions of the arm: the base (origin) and the tip of every link (m + 1 points).
pub fn arm_points<T: Real>(model: &WhipModel, q: &[T]) -> Vec<Vector3<T>> {
    let qd = vec![T::zero(); q.len()];
    let mut points = vec![Vector3::zeros()];
    walk(model, Grid::Output, q, &qd, None, |site, frame, _| {
        if let Site::LinkTip { .. } = site {
            points.push(frame.g.p);
        }
    });
    points
}

/// Tip pose and its body-frame Jacobian (6 × n columns): `d g_tip = g_tip · hat(J dq)`.
pub fn tip_jacobian<T: Real>(model: &WhipModel, q: &[T], jac: &mut [V6<T>]) -> Se3<T> {
    let qd = vec![T::zero(); q.len()];
    let mut tip = Se3::identity();
    let last = model.n_points() - 1;
    let mut carried = Jacobian::zeros(q.len());
    // The tip is the last site, so the buffer holds the tip Jacobian when the walk returns.
    walk(model, Grid::Output, q, &qd, Some(&mut carried), |site, frame, _| {
        if site == (Site::Output { index: last }) {
            tip = frame.g;
        }
    });
    for (c, col) in jac.iter_mut().enumerate() {
        *col = carried.column(c);
    }
    tip
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lie::{hat3, lin};
    use approx::assert_relative_eq;

    use crate::testing::uniform as random_q;

    #[test]
    fn straight_rope_hangs_down_from_the_arm_tip() {
        let model = WhipModel::whip20();
        let q = vec![0.0; model.ndof()];
        let tip = tip_pose(&model, &q);
        assert_relative_eq!(tip.p, Vector3::new(0.7, 0.0, -1.0), epsilon = 1e-14);
        // Rotating joint 1 by 90° swings the arm to +y.
        let mut q1 = q.clone();
        q1[0] = std::f64::consts::FRAC_PI_2;
        assert_relative_eq!(tip_pose(&model, &q1).p, Vector3::new(0.0, 0.7, -1.0), epsilon = 1e-14);
    }

    #[test]
    fn arm_points_follow_the_joint_axes() {
        let model = WhipModel::whip20();
        let mut q = vec![0.0; model.ndof()];
        q[0] = std::f64::consts::FRAC_PI_2;
        q[1] = std::f64::consts::FRAC_PI_2; // about local y: link 2 points down
        let p = arm_points(&model, &q);
        assert_eq!(p.len(), 3);
        assert_relative_eq!(p[1], Vector3::new(0.0, 0.3, 0.0), epsilon = 1e-14);
        assert_relative_eq!(p[2], Vector3::new(0.0, 0.3, -0.4), epsilon = 1e-14);
    }

    #[test]
    fn constant_curvature_bends_into_a_circular_arc() {
        // q_0 = κ L on bend_y (P_0 = 1): the rope lies on a circle of radius 1/κ in its x–z plane.
        let model = WhipModel::whip20();
        let mut q = vec![0.0; model.ndof()];
        let kappa = 2.0;
        q[2] = kappa * 1.0;
        let tip = tip_pose(&model, &q);
        // Rope frame: x down; bending about local y (world y) with curvature κ.
        let (s, c) = (kappa * 1.0_f64).sin_cos();
        let local = Vector3::new(s / kappa, 0.0, -(1.0 - c) / kappa);
        let expected = Vector3::new(0.7, 0.0, 0.0) + model.rope_attachment.r * local;
        assert_relative_eq!(tip.p, expected, epsilon = 1e-12);
    }

    #[test]
    fn twist_and_jacobian_agree_with_finite_differences() {
        for model in [WhipModel::whip20(), crate::testing::many_strains_model()] {
            jacobian_against_finite_differences(&model);
        }
    }

    fn jacobian_against_finite_differences(model: &WhipModel) {
        let n = model.ndof();
        for (seed, scale) in [(1, 0.0), (2, 1.0), (3, 3.0)] {
            let q = random_q(n, seed, scale);
            let mut jac = vec![V6::zeros(); n];
            let g = tip_jacobian(model, &q, &mut jac);
            let ginv = g.inverse();
            for i in 0..n {
                let h = 1e-6;
                let (qp, qm) = crate::testing::perturbed(&q, i, h);
                let (gp, gm) = (tip_pose(model, &qp), tip_pose(model, &qm));
                // g⁻¹ dg = hat(J_i): rotation part R⁻¹ dR = ω^, translation R⁻¹ dp = v.
                let dr = ginv.r * (gp.r - gm.r) / (2.0 * h);
                let dp = ginv.r * (gp.p - gm.p) / (2.0 * h);
                let col = jac[i];
                assert_relative_eq!(dr, hat3(&crate::lie::ang(&col)), epsilon = 1e-7);
                assert_relative_eq!(dp, lin(&col), epsilon = 1e-7);
            }
        }
    }

    #[test]
    fn body_twist_is_jacobian_times_rates() {
        let model = WhipModel::whip20();
        let n = model.ndof();
        let q = random_q(n, 7, 2.0);
        let qd = random_q(n, 8, 5.0);
        let mut jac = Jacobian::zeros(n);
        let mut checked = 0;
        walk(&model, Grid::Dynamics, &q, &qd, Some(&mut jac), |_, frame, j| {
            let mut eta = V6::zeros();
            for (c, &r) in qd.iter().enumerate() {
                eta += j.column(c) * r;
            }
            assert_relative_eq!(frame.eta, eta, epsilon = 1e-10);
            checked += 1;
        });
        assert_eq!(checked, 2 + model.description.rope.points);
    }

    #[test]
    fn psi_is_the_time_derivative_of_the_jacobian_times_rates() {
        // ψ = J̇ q̇: compare with (J(q + h q̇) − J(q − h q̇)) q̇ / 2h at every mass point.
        let model = WhipModel::whip20();
        let n = model.ndof();
        let q = random_q(n, 11, 1.5);
        let qd = random_q(n, 12, 3.0);
        let collect = |q: &[f64]| {
            let mut out = Vec::new();
            let mut jac = Jacobian::zeros(n);
            walk(&model, Grid::Dynamics, q, &qd, Some(&mut jac), |_, frame, j| out.push((frame.psi, (0..n).map(|c| j.column(c)).collect::<Vec<_>>())));
            out
        };
        let h = 1e-6;
        let qp: Vec<f64> = q.iter().zip(&qd).map(|(a, b)| a + h * b).collect();
        let qm: Vec<f64> = q.iter().zip(&qd).map(|(a, b)| a - h * b).collect();
        let (c0, cp, cm) = (collect(&q), collect(&qp), collect(&qm));
        for k in 0..c0.len() {
            let mut fd = V6::zeros();
            for i in 0..n {
                fd += (cp[k].1[i] - cm[k].1[i]) * (qd[i] / (2.0 * h));
            }
            assert_relative_eq!(c0[k].0, fd, epsilon = 1e-6, max_relative = 1e-6);
        }
    }
}
