//! [`crate::dynamics::assemble`] for L samples at once: `M(q)` and `F(q, q̇) − K q − D q̇` of
//! every lane, each lane bit for bit what the generic f64 code gives its sample.
//!
//! The walk is the dynamics-grid walk of [`crate::kinematics`] specialised to what `assemble`
//! asks of it (a Jacobian, no accelerations, no rope scales), on packs. The Jacobian is 6 × n
//! packs (row k at `k · n`), without the padding of the generic rows; the rope steps' rank-two
//! updates touch the same columns as there (their strain group's chunks), so even the zero
//! updates of other groups' columns are the same operations. The Gram `Σ (√M_p J)ᵀ (√M_p J)`
//! sums each entry over the stacked rows in order, with the FMA of the SIMD Gram kernel
//! ([`crate::gram`]) or the plain products of its baseline path (`FMA`), so the bits are those
//! of the dispatched f64 path.

use crate::gram::CHUNK;
use crate::kinematics::MAGNUS_C;
use crate::lanes::pack::{MAX_LANES, PackNumber, ad, joint_rotation, ad_col, add6, coadj, dexp_dot_apply, exp_and_dexp, identity, mul_mtv, scale6, splat3, splat_pose, sub6, unit6, Pack, Pose, Tw};
use crate::model::{MagnusStep, WhipModel};
use pulp::Simd;

/// Scratch buffers of one L-lane evaluation; one per thread.
#[derive(Debug, Clone)]
pub struct LaneWorkspace<S: Simd> {
    /// The body Jacobian, 6 × n packs, row k at `k · n`.
    jac: Vec<Pack<S>>,
    /// `√M_p J` of every mass site stacked: (6 · sites) × n.
    rows: Vec<Pack<S>>,
    /// The upper triangle of the Gram (n × n, row-major).
    gram: Vec<Pack<S>>,
    /// `M(q)` of every lane (n × n, row-major, symmetric, full storage).
    pub mass: Vec<Pack<S>>,
    /// `F(q, q̇) − K q − D q̇` of every lane (n).
    pub force: Vec<Pack<S>>,
}

impl<S: Simd> LaneWorkspace<S> {
    /// Buffers sized for `model`.
    pub fn new(simd: S, model: &WhipModel) -> Self {
        let n = model.ndof();
        let sites = model.n_joints() + model.description.rope.points;
        let z = Pack::zero(simd);
        LaneWorkspace { jac: vec![z; 6 * n], rows: vec![z; 6 * sites * n], gram: vec![z; n * n], mass: vec![z; n * n], force: vec![z; n] }
    }
}

/// What each lane's rope changes in the walk: the Magnus step lengths, the basis values (the
/// angular rows scale with 1/L), the mass sites' inertias, the stiffness and the damping, one
/// lane per model (a batch of different ropes). Everything else the kernels read (the sizes, the
/// joints, gravity) is the same for every lane and read from the model passed beside it. Each
/// pack holds what the f64 code computes from its lane's model, with the same expressions, so
/// each lane keeps the generic bits.
#[derive(Debug, Clone)]
pub struct LaneRopes<S: Simd> {
    /// The rope steps of the dynamics grid that end at a mass point, in order.
    pub(super) steps: Vec<RopeStepLanes<S>>,
    /// `K` (r × r, row-major).
    pub(super) stiffness: Vec<Pack<S>>,
    /// `D` (r × r, row-major).
    pub(super) damping: Vec<Pack<S>>,
}

/// One rope step of [`LaneRopes`], per lane.
#[derive(Debug, Clone)]
pub(super) struct RopeStepLanes<S: Simd> {
    /// `h / 2` \[m\].
    pub(super) half_h: Pack<S>,
    /// `c h²` (`c` = [`MAGNUS_C`]).
    pub(super) ch2: Pack<S>,
    /// `2 c h²`.
    pub(super) two_ch2: Pack<S>,
    /// `Φ` at the two Zanna points, one pack per rope column.
    pub(super) phi1: Vec<Pack<S>>,
    pub(super) phi2: Vec<Pack<S>>,
    /// The same on each strain group's chunks of Jacobian columns (`MagnusStep::spread`).
    spread_phi1: Vec<Vec<Pack<S>>>,
    spread_phi2: Vec<Vec<Pack<S>>>,
    /// The diagonal spatial inertia of the mass point at its end, and its square root.
    pub(super) inertia: [Pack<S>; 6],
    sqrt_inertia: [Pack<S>; 6],
}

impl<S: Simd> LaneRopes<S> {
    /// Every lane on `model`'s rope.
    pub fn shared(simd: S, model: &WhipModel) -> Self {
        Self::of(simd, model, &[model]).expect("a model has its own structure")
    }

    /// Lane l on `models[l]`'s rope (lanes past the last model repeat it), for the kernels that
    /// read everything else from `structure`; `None` when a model differs from `structure` in
    /// more than the rope's parameters (other sizes or grids), which the kernels cannot mix.
    pub fn of(simd: S, structure: &WhipModel, models: &[&WhipModel]) -> Option<Self> {
        if models.is_empty() {
            return None;
        }
        let same_structure = |m: &WhipModel| {
            m.ndof() == structure.ndof()
                && m.rope.steps.len() == structure.rope.steps.len()
                && m.rope.steps.iter().zip(&structure.rope.steps).all(|(a, b)| {
                    (a.weight > 0.0) == (b.weight > 0.0)
                        && a.phi1.len() == b.phi1.len()
                        && a.spread.len() == b.spread.len()
                        && a.spread.iter().zip(&b.spread).all(|(x, y)| x.chunks == y.chunks && x.phi1.len() == y.phi1.len())
                })
        };
        if !models.iter().all(|m| same_structure(m)) {
            return None;
        }
        let lane = |l: usize| models[l.min(models.len() - 1)];
        let pack = |f: &dyn Fn(&WhipModel) -> f64| {
            let mut v = [0.0; MAX_LANES];
            for (l, x) in v[..Pack::<S>::LANES].iter_mut().enumerate() {
                *x = f(lane(l));
            }
            Pack::from_lanes(simd, &v[..Pack::<S>::LANES])
        };
        let steps = (0..structure.rope.steps.len())
            .filter(|&k| structure.rope.steps[k].weight > 0.0)
            .map(|k| {
                // The expressions of `advance_rope` and `assemble` on each lane's step.
                let ch2 = |m: &WhipModel| MAGNUS_C * m.rope.steps[k].h * m.rope.steps[k].h;
                let step = &structure.rope.steps[k];
                let columns = |len: usize, value: &dyn Fn(&WhipModel, usize) -> f64| (0..len).map(|c| pack(&|m| value(m, c))).collect::<Vec<_>>();
                let spread = |which: fn(&crate::model::GroupSpread) -> &Vec<f64>| {
                    (0..step.spread.len()).map(|g| columns(which(&step.spread[g]).len(), &|m, c| which(&m.rope.steps[k].spread[g])[c])).collect()
                };
                RopeStepLanes {
                    half_h: pack(&|m| 0.5 * m.rope.steps[k].h),
                    ch2: pack(&ch2),
                    two_ch2: pack(&|m| 2.0 * ch2(m)),
                    phi1: columns(step.phi1.len(), &|m, c| m.rope.steps[k].phi1[c]),
                    phi2: columns(step.phi2.len(), &|m, c| m.rope.steps[k].phi2[c]),
                    spread_phi1: spread(|s| &s.phi1),
                    spread_phi2: spread(|s| &s.phi2),
                    inertia: std::array::from_fn(|c| pack(&|m| m.rope.mass_density[c] * m.rope.steps[k].weight)),
                    sqrt_inertia: std::array::from_fn(|c| pack(&|m| m.rope.steps[k].sqrt_inertia[c])),
                }
            })
            .collect();
        let r2 = structure.rope.stiffness.len();
        Some(LaneRopes {
            steps,
            stiffness: (0..r2).map(|i| pack(&|m| m.rope.stiffness[i])).collect(),
            damping: (0..r2).map(|i| pack(&|m| m.rope.damping[i])).collect(),
        })
    }
}

/// Pose, twist and acceleration of the walk's current site (as [`crate::kinematics::Frame`]).
#[derive(Clone, Copy)]
struct LaneFrame<S: Simd> {
    g: Pose<Pack<S>>,
    eta: Tw<Pack<S>>,
    psi: Tw<Pack<S>>,
}

/// `J[:, ..k] ← Ad_{g⁻¹} J[:, ..k]`, the arithmetic of `kinematics::adj_inv_rows`.
#[inline(always)]
fn adj_inv_columns<S: Simd>(jac: &mut [Pack<S>], n: usize, g: &Pose<Pack<S>>, k: usize) {
    let r = &g.r;
    let p = &g.p;
    let (w0, rest) = jac.split_at_mut(n);
    let (w1, rest) = rest.split_at_mut(n);
    let (w2, rest) = rest.split_at_mut(n);
    let (v0, rest) = rest.split_at_mut(n);
    let (v1, v2) = rest.split_at_mut(n);
    for c in 0..k {
        let (a0, a1, a2) = (w0[c], w1[c], w2[c]);
        let y0 = v0[c] - (p[1] * a2 - p[2] * a1);
        let y1 = v1[c] - (p[2] * a0 - p[0] * a2);
        let y2 = v2[c] - (p[0] * a1 - p[1] * a0);
        w0[c] = r[0][0] * a0 + r[1][0] * a1 + r[2][0] * a2;
        w1[c] = r[0][1] * a0 + r[1][1] * a1 + r[2][1] * a2;
        w2[c] = r[0][2] * a0 + r[1][2] * a1 + r[2][2] * a2;
        v0[c] = r[0][0] * y0 + r[1][0] * y1 + r[2][0] * y2;
        v1[c] = r[0][1] * y0 + r[1][1] * y1 + r[2][1] * y2;
        v2[c] = r[0][2] * y0 + r[1][2] * y1 + r[2][2] * y2;
    }
}

/// `kinematics::advance_joint_common` with `S q̈ + Ṡ q̇` = `sd_qd`.
#[inline(always)]
fn advance<S: Simd>(frame: &mut LaneFrame<S>, jac: &mut [Pack<S>], n: usize, n_active: usize, gs: &Pose<Pack<S>>, s_qd: &Tw<Pack<S>>, sd_qd: &Tw<Pack<S>>) {
    frame.psi = gs.adj_inv(&add6(&add6(&frame.psi, sd_qd), &ad(&frame.eta, s_qd)));
    frame.eta = gs.adj_inv(&add6(&frame.eta, s_qd));
    adj_inv_columns(jac, n, gs, n_active);
    frame.g = frame.g.compose(gs);
}

/// `kinematics::advance_fixed`: across a constant offset.
#[inline(always)]
fn advance_fixed<S: Simd>(frame: &mut LaneFrame<S>, jac: &mut [Pack<S>], n: usize, n_active: usize, g_off: &Pose<Pack<S>>) {
    frame.psi = g_off.adj_inv(&frame.psi);
    frame.eta = g_off.adj_inv(&frame.eta);
    adj_inv_columns(jac, n, g_off, n_active);
    frame.g = frame.g.compose(g_off);
}

/// `kinematics::zanna_strains`: `Φ₁ x`, `Φ₂ x` of rope coordinates x (f64 or dual packs), each
/// lane with its rope's basis values.
#[inline(always)]
pub(super) fn zanna_strains<S: Simd, P: PackNumber<S>>(model: &WhipModel, step: &RopeStepLanes<S>, x: &[P]) -> [Tw<P>; 2] {
    let z = x[0].like(0.0);
    let mut out = [[z; 6]; 2];
    for g in &model.rope.basis.groups {
        let (mut a, mut b) = (z, z);
        for c in g.cols.clone() {
            a += x[c].times(step.phi1[c]);
            b += x[c].times(step.phi2[c]);
        }
        out[0][g.row] += a;
        out[1][g.row] += b;
    }
    out
}

/// One rope step of the dynamics grid (`kinematics::advance_rope` with a Jacobian, no `q̈`, no
/// rope scales).
#[inline(always)]
fn advance_rope<S: Simd>(model: &WhipModel, frame: &mut LaneFrame<S>, jac: &mut [Pack<S>], step: &MagnusStep, lanes: &RopeStepLanes<S>, qr: &[Pack<S>], qdr: &[Pack<S>]) {
    let n = model.ndof();
    let (half_h, ch2) = (lanes.half_h, lanes.ch2);
    let x = &model.rope.xi_star;
    let c = |v: f64| qr[0].like(v);
    let reference: Tw<Pack<S>> = [c(x[0]), c(x[1]), c(x[2]), c(x[3]), c(x[4]), c(x[5])];
    let [phi1_q, phi2_q] = zanna_strains(model, lanes, qr);
    let (xi1, xi2) = (add6(&phi1_q, &reference), add6(&phi2_q, &reference));
    let [xid1, xid2] = zanna_strains(model, lanes, qdr);
    let omega = add6(&scale6(&add6(&xi1, &xi2), half_h), &scale6(&ad(&xi1, &xi2), ch2));
    let omega_dot = add6(&scale6(&add6(&xid1, &xid2), half_h), &scale6(&add6(&ad(&xid1, &xi2), &ad(&xi1, &xid2)), ch2));
    let z_acc = scale6(&ad(&xid1, &xid2), lanes.two_ch2);
    let (gs, dexp, coeffs) = exp_and_dexp(&omega);
    let s_qd = dexp.apply(&omega_dot);
    let sd_qd = add6(&dexp_dot_apply(&omega, &omega_dot, &coeffs, &omega_dot), &dexp.apply(&z_acc));
    for (((g, spread), phi1), phi2) in model.rope.basis.groups.iter().zip(&step.spread).zip(&lanes.spread_phi1).zip(&lanes.spread_phi2) {
        let half_e = unit6(g.row, half_h);
        let a = dexp.apply(&sub6(&half_e, &scale6(&ad_col(&xi2, g.row), ch2)));
        let b = dexp.apply(&add6(&half_e, &scale6(&ad_col(&xi1, g.row), ch2)));
        let first = spread.chunks.start * CHUNK;
        let last = (spread.chunks.end * CHUNK).min(n);
        for (i, (ai, bi)) in a.iter().zip(&b).enumerate() {
            let row = &mut jac[i * n + first..i * n + last];
            for ((x, &f1), &f2) in row.iter_mut().zip(phi1).zip(phi2) {
                *x += *ai * f1 + *bi * f2;
            }
        }
    }
    advance(frame, jac, n, n, &gs, &s_qd, &sd_qd);
}

/// Mass site number `site` with diagonal inertia `inertia` and its square root: adds `Jᵀ w` to
/// `force` and writes its rows `√M_p J` (6 × n) into the stack of Gram rows.
#[inline(always)]
fn visit_mass_site<S: Simd>(ws: &mut LaneWorkspace<S>, n: usize, site: usize, frame: &LaneFrame<S>, gravity: [f64; 3], inertia: &[Pack<S>; 6], sqrt_inertia: &[Pack<S>; 6]) {
    let a_g = mul_mtv(&frame.g.r, &splat3(frame.eta[0].simd(), gravity));
    let mut acc = [-frame.psi[0], -frame.psi[1], -frame.psi[2], -frame.psi[3], -frame.psi[4], -frame.psi[5]];
    for k in 0..3 {
        acc[3 + k] += a_g[k];
    }
    let mut m_eta = frame.eta;
    for k in 0..6 {
        acc[k] *= inertia[k];
        m_eta[k] *= inertia[k];
    }
    let w = sub6(&acc, &coadj(&frame.eta, &m_eta));
    let LaneWorkspace { jac, rows, force, .. } = ws;
    let block = &mut rows[6 * site * n..6 * (site + 1) * n];
    for (k, rrow) in block.chunks_exact_mut(n).enumerate() {
        for ((r, f), &x) in rrow.iter_mut().zip(force.iter_mut()).zip(&jac[k * n..(k + 1) * n]) {
            *r = x * sqrt_inertia[k];
            *f += x * w[k];
        }
    }
}

/// The upper triangle of `Σ_r a_rᵀ a_r` over the `m` rows of `rows` (m × n) into `gram`, each
/// entry summed over the rows in order from +0 (as the SIMD Gram kernel, [`crate::gram`]), in
/// 4 × 4 blocks of entries held in registers while the rows stream past (on the diagonal, the
/// block's upper triangle).
#[inline(always)]
fn gram_upper<S: Simd, const FMA: bool>(rows: &[Pack<S>], m: usize, n: usize, gram: &mut [Pack<S>]) {
    const B: usize = 4;
    let z = rows[0].like(0.0);
    let at = |row: &[Pack<S>], c: usize| if c < n { row[c] } else { z };
    for i0 in (0..n).step_by(B) {
        if i0 + B <= n {
            // The whole block on the diagonal: its upper triangle only, 10 entries of 16.
            const UPPER: usize = B * (B + 1) / 2;
            let mut acc = [z; UPPER];
            for row in rows.chunks_exact(n).take(m) {
                let a = [row[i0], row[i0 + 1], row[i0 + 2], row[i0 + 3]];
                let mut k = 0;
                for ii in 0..B {
                    for jj in ii..B {
                        acc[k] = gram_add::<S, FMA>(a[ii], a[jj], acc[k]);
                        k += 1;
                    }
                }
            }
            let mut k = 0;
            for ii in 0..B {
                for jj in ii..B {
                    gram[(i0 + ii) * n + i0 + jj] = acc[k];
                    k += 1;
                }
            }
        }
        let first = if i0 + B <= n { i0 + B } else { i0 };
        for j0 in (first..n).step_by(B) {
            let mut acc = [[z; B]; B];
            if j0 + B <= n {
                // A whole block (i0 < j0): fixed-size slices, no checks per load.
                for row in rows.chunks_exact(n).take(m) {
                    let (a, b) = (&row[i0..i0 + B], &row[j0..j0 + B]);
                    gram_block_add::<S, FMA>(&mut acc, [a[0], a[1], a[2], a[3]], [b[0], b[1], b[2], b[3]]);
                }
            } else {
                for row in rows.chunks_exact(n).take(m) {
                    gram_block_add::<S, FMA>(&mut acc, [at(row, i0), at(row, i0 + 1), at(row, i0 + 2), at(row, i0 + 3)], [at(row, j0), at(row, j0 + 1), at(row, j0 + 2), at(row, j0 + 3)]);
                }
            }
            for (ii, acc_i) in acc.iter().enumerate() {
                for (jj, &x) in acc_i.iter().enumerate() {
                    let (i, j) = (i0 + ii, j0 + jj);
                    if i < n && j < n && j >= i {
                        gram[i * n + j] = x;
                    }
                }
            }
        }
    }
}

/// One row's terms `acc[i][j] += a[i] b[j]` of a 4 × 4 block of the Gram. A function, not a
/// closure: a closure this size may be called outlined, compiled without the target features.
#[inline(always)]
fn gram_block_add<S: Simd, const FMA: bool>(acc: &mut [[Pack<S>; 4]; 4], a: [Pack<S>; 4], b: [Pack<S>; 4]) {
    for (acc_i, &ai) in acc.iter_mut().zip(&a) {
        for (x, &bj) in acc_i.iter_mut().zip(&b) {
            *x = gram_add::<S, FMA>(ai, bj, *x);
        }
    }
}

/// One term `x + a b` of a Gram entry, fused as in the SIMD Gram kernel or not as in its
/// baseline path.
#[inline(always)]
fn gram_add<S: Simd, const FMA: bool>(a: Pack<S>, b: Pack<S>, x: Pack<S>) -> Pack<S> {
    if FMA {
        a.mul_add(b, x)
    } else {
        x + a * b
    }
}

/// Fills `ws.mass` with `M(q)` and `ws.force` with `F(q, q̇) − K q − D q̇` for the L samples
/// whose coordinates are the lanes of `q`, `qd` (n packs each): the f64
/// [`crate::dynamics::assemble`] of each lane, with the Gram's FMA (`FMA = true`, as the AVX
/// paths) or without (as the baseline path).
#[inline(always)]
pub fn assemble_lanes<S: Simd, const FMA: bool>(model: &WhipModel, ropes: &LaneRopes<S>, ws: &mut LaneWorkspace<S>, q: &[Pack<S>], qd: &[Pack<S>]) {
    let n = model.ndof();
    let m = model.n_joints();
    assert!(q.len() == n && qd.len() == n, "assemble_lanes: expected q, qd of {n} packs, got {} and {}", q.len(), qd.len());
    let gravity = [model.gravity[0], model.gravity[1], model.gravity[2]];
    let simd = q[0].simd();
    let z = Pack::zero(simd);
    ws.jac.fill(z);
    ws.force.fill(z);
    let mut frame = LaneFrame { g: identity(simd), eta: [z; 6], psi: [z; 6] };
    for (i, joint) in model.joints.iter().enumerate() {
        let axis = splat3(simd, [joint.axis[0], joint.axis[1], joint.axis[2]]);
        let s = [axis[0], axis[1], axis[2], z, z, z];
        let gs = Pose { r: joint_rotation::<S, Pack<S>>(&joint.axis, q[i]), p: [z; 3] };
        for (k, sk) in s.iter().enumerate() {
            ws.jac[k * n + i] += *sk;
        }
        let s_qd = [s[0] * qd[i], s[1] * qd[i], s[2] * qd[i], s[3] * qd[i], s[4] * qd[i], s[5] * qd[i]];
        advance(&mut frame, &mut ws.jac, n, i + 1, &gs, &s_qd, &[z; 6]);
        let half = splat_pose(simd, &crate::lie::Se3::translation(nalgebra::Vector3::new(0.5 * joint.link.length, 0.0, 0.0)));
        advance_fixed(&mut frame, &mut ws.jac, n, i + 1, &half);
        let link = &joint.link;
        visit_mass_site(ws, n, i, &frame, gravity, &link.inertia.map(|x| Pack::splat(simd, x)), &link.sqrt_inertia.map(|x| Pack::splat(simd, x)));
        advance_fixed(&mut frame, &mut ws.jac, n, i + 1, &half);
    }
    advance_fixed(&mut frame, &mut ws.jac, n, m, &splat_pose(simd, &model.rope_attachment));
    let (qr, qdr) = (&q[m..], &qd[m..]);
    let mut site = m;
    for (step, lanes) in model.rope.steps.iter().filter(|s| s.weight > 0.0).zip(&ropes.steps) {
        advance_rope(model, &mut frame, &mut ws.jac, step, lanes, qr, qdr);
        visit_mass_site(ws, n, site, &frame, gravity, &lanes.inertia, &lanes.sqrt_inertia);
        site += 1;
    }
    gram_upper::<S, FMA>(&ws.rows, 6 * site, n, &mut ws.gram);
    for i in 0..n {
        for j in i..n {
            ws.mass[i * n + j] = z + ws.gram[i * n + j];
        }
        for j in 0..i {
            ws.mass[i * n + j] = ws.mass[j * n + i];
        }
    }
    let r = model.n_rope();
    let (k_mat, d_mat) = (&ropes.stiffness, &ropes.damping);
    for ((f, k_row), d_row) in ws.force[m..].iter_mut().zip(k_mat.chunks_exact(r)).zip(d_mat.chunks_exact(r)) {
        let mut s = z;
        for (((&x, &xd), &k), &d) in qr.iter().zip(qdr).zip(k_row).zip(d_row) {
            s += x * k + xd * d;
        }
        *f -= s;
    }
}
