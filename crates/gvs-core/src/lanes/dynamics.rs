//! [`crate::dynamics::assemble`] for L samples at once: `M(q)` and `F(q, q̇) − K q − D q̇` of
//! every lane, each lane bit for bit what the generic f64 code gives its sample.
//!
//! The walk is the dynamics-grid walk of [`crate::kinematics`] specialised to what `assemble`
//! asks of it (a Jacobian, no accelerations, no rope scales), on packs. The Jacobian is 6 × n
//! packs (row k at `k · n`), without the padding of the generic rows. A rope step's rank-two
//! update touches each strain group's own columns only, where the generic kernel sweeps the
//! whole chunks that hold them and adds `a·0 + b·0` to the other groups' columns there: for
//! finite `a`, `b` that can change the sign of a zero entry of `J` and nothing else, and `M`,
//! `F` do not see it (see `advance_rope`, also for strains so large that a, b overflow). The Gram `Σ (√M_p J)ᵀ (√M_p J)`
//! sums each entry over the stacked rows in order, with the FMA of the SIMD Gram kernel
//! ([`crate::gram`]) or the plain products of its baseline path (`FMA`), so the bits are those
//! of the dispatched f64 path.

use crate::kinematics::MAGNUS_C;
use crate::lanes::pack::{half_link, Frame, MAX_LANES, PackNumber, ad, joint_rotation, ad_col, add6, coadj, const_pose, dexp_dot_apply, exp_and_dexp, mul_mtv, scale6, splat3, splat6, sub6, unit6, Pack, Pose, Tw};
use crate::model::WhipModel;
use pulp::Simd;

/// Scratch buffers of one L-lane evaluation; one per thread.
#[derive(Debug, Clone)]
pub struct LaneWorkspace<S: Simd> {
    /// The body Jacobian, 6 × n packs, row k at `k · n`.
    jac: Vec<Pack<S>>,
    /// `√M_p J` of the mass sites not yet in the Gram, stacked: 6 × n per site, room for
    /// [`GRAM_SITES`] sites, or the links' and the first rope site's if they are more.
    rows: Vec<Pack<S>>,
    /// The upper triangle of the Gram (n × n, row-major), summed over the rows so far.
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
        let z = Pack::zero(simd);
        let sites = GRAM_SITES.max(model.n_joints() + 1);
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
                && m.rope.basis.groups == structure.rope.basis.groups
                && m.rope.steps.len() == structure.rope.steps.len()
                && m.rope.steps.iter().zip(&structure.rope.steps).all(|(a, b)| (a.weight > 0.0) == (b.weight > 0.0) && a.phi1.len() == b.phi1.len())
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
                RopeStepLanes {
                    half_h: pack(&|m| 0.5 * m.rope.steps[k].h),
                    ch2: pack(&ch2),
                    two_ch2: pack(&|m| 2.0 * ch2(m)),
                    phi1: columns(step.phi1.len(), &|m, c| m.rope.steps[k].phi1[c]),
                    phi2: columns(step.phi2.len(), &|m, c| m.rope.steps[k].phi2[c]),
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

/// [`Frame::advance`] with the Jacobian's first `n_active` columns carried along
/// (`kinematics::advance_joint_common`).
#[inline(always)]
fn advance<S: Simd>(frame: &mut Frame<Pack<S>>, jac: &mut [Pack<S>], n: usize, n_active: usize, gs: &Pose<Pack<S>>, s_qd: &Tw<Pack<S>>, sd_qd: &Tw<Pack<S>>) {
    frame.advance(gs, s_qd, sd_qd);
    adj_inv_columns(jac, n, gs, n_active);
}

/// [`Frame::advance_fixed`] with the Jacobian's first `n_active` columns carried along
/// (`kinematics::advance_fixed`).
#[inline(always)]
fn advance_fixed<S: Simd>(frame: &mut Frame<Pack<S>>, jac: &mut [Pack<S>], n: usize, n_active: usize, g_off: &Pose<Pack<S>>) {
    frame.advance_fixed(g_off);
    adj_inv_columns(jac, n, g_off, n_active);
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
fn advance_rope<S: Simd>(model: &WhipModel, frame: &mut Frame<Pack<S>>, jac: &mut [Pack<S>], lanes: &RopeStepLanes<S>, qr: &[Pack<S>], qdr: &[Pack<S>]) {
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
    // Each group's own columns only. The generic kernel also adds `a·0 + b·0` to the other
    // columns of the chunks it sweeps; for finite a, b that adds ±0, which leaves every entry
    // but a zero as it is and may flip a zero's sign. A zero's sign cannot reach `M` or `F`:
    // their sums start from +0, and `+0 + (±0 · y)` is +0. a and b overflow only for strains
    // of about 1e150 and more (the model's limits stop a rollout at |q_r| = 500); there the
    // generic `a·0` turns the other columns NaN and this kernel leaves them, so `M` and `F`
    // may differ in which of their non-finite entries are NaN.
    //
    // Column by column, each column's six entries one after the other: a group owns only a few
    // columns, and six fixed rows per column leave no short inner loop. The rows and the basis
    // values are sliced to the group's columns, all to one length, so that the entries need no
    // checks.
    let m = model.n_joints();
    let mut rope_rows = jac[..6 * n].chunks_exact_mut(n);
    let mut rows: [&mut [Pack<S>]; 6] = std::array::from_fn(|_| &mut rope_rows.next().expect("six rows")[m..]);
    for g in &model.rope.basis.groups {
        let half_e = unit6(g.row, half_h);
        let a = dexp.apply(&sub6(&half_e, &scale6(&ad_col(&xi2, g.row), ch2)));
        let b = dexp.apply(&add6(&half_e, &scale6(&ad_col(&xi1, g.row), ch2)));
        let (phi1, phi2) = (&lanes.phi1[g.cols.clone()], &lanes.phi2[g.cols.clone()]);
        let group_rows = rows.each_mut().map(|row| &mut row[g.cols.clone()]);
        for c in 0..phi1.len() {
            let (f1, f2) = (phi1[c], phi2[c]);
            for i in 0..6 {
                group_rows[i][c] += a[i] * f1 + b[i] * f2;
            }
        }
    }
    advance(frame, jac, n, n, &gs, &s_qd, &sd_qd);
}

/// A mass site with diagonal inertia `inertia` and its square root: adds `Jᵀ w` to `force` and
/// writes its rows `√M_p J` (6 × n) into slot `slot` of the stack of Gram rows.
#[inline(always)]
fn visit_mass_site<S: Simd>(ws: &mut LaneWorkspace<S>, n: usize, slot: usize, frame: &Frame<Pack<S>>, gravity: [f64; 3], inertia: &[Pack<S>; 6], sqrt_inertia: &[Pack<S>; 6]) {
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
    // Column by column, so that each force entry stays in a register over its six terms (added
    // in the order of the rows, as the generic path adds them); rows sliced to n entries so that
    // the loads and stores need no checks.
    let force = &mut force[..n];
    let jac_rows: [&[Pack<S>]; 6] = std::array::from_fn(|k| &jac[k * n..][..n]);
    let mut site_rows = rows[6 * slot * n..6 * (slot + 1) * n].chunks_exact_mut(n);
    let gram_rows: [&mut [Pack<S>]; 6] = std::array::from_fn(|_| &mut site_rows.next().expect("six rows")[..n]);
    for (j, f) in force.iter_mut().enumerate() {
        let mut sum = *f;
        for k in 0..6 {
            let x = jac_rows[k][j];
            gram_rows[k][j] = x * sqrt_inertia[k];
            sum += x * w[k];
        }
        *f = sum;
    }
}

/// Adds `Σ_r a_rᵀ a_r` over the `m` rows of `rows` (m × n) to the upper triangle of `gram`, each
/// entry's terms in the order of the rows, so that over all the mass sites' rows each entry is
/// summed in order from +0 as in the SIMD Gram kernel ([`crate::gram`]). The entries are
/// held in registers in blocks while the rows stream past: 4 × 4 on the diagonal (its
/// upper triangle), and off it 4 × `width` ([`gram_block_width`], 1 to 4; a band's last block
/// may be narrower). How the entries are blocked does not change their bits.
///
/// The first `link_rows` rows are the arm links' and vanish from column `links` on (a link moves
/// with the joints before it only), so the blocks whose columns all lie there skip them. Their
/// terms there are `x · 0 = ±0` for finite x, and adding ±0 leaves a sum from +0 as it is (such
/// a sum is never −0 in round-to-nearest but by underflow, where `M`'s `+0 + x` erases the
/// sign). Where x is not finite, a joint angle is not, and the rope rows' joint columns, which
/// the links' poses carry, make the entry NaN either way.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gram_upper<S: Simd, const FMA: bool>(rows: &[Pack<S>], m: usize, n: usize, gram: &mut [Pack<S>], link_rows: usize, links: usize, width: usize) {
    assert!((1..=4).contains(&width) && link_rows <= m, "gram_upper: width {width} (1 to 4), link_rows {link_rows} (at most m = {m})");
    let skip = |j0: usize| if j0 >= links { link_rows } else { 0 };
    const B: usize = 4;
    let z = rows[0].like(0.0);
    let at = |row: &[Pack<S>], c: usize| if c < n { row[c] } else { z };
    for i0 in (0..n).step_by(B) {
        if i0 + B > n {
            // A last, partial band: one block with zeros beyond the last column.
            let mut acc = load_block::<S, B>(gram, n, i0, i0, z);
            for row in rows[skip(i0) * n..m * n].chunks_exact(n) {
                gram_block_add::<S, FMA, B>(&mut acc, &[at(row, i0), at(row, i0 + 1), at(row, i0 + 2), at(row, i0 + 3)], [at(row, i0), at(row, i0 + 1), at(row, i0 + 2), at(row, i0 + 3)]);
            }
            store_block(gram, n, i0, i0, &acc);
            continue;
        }
        // The whole block on the diagonal: its upper triangle only, 10 entries of 16.
        const UPPER: usize = B * (B + 1) / 2;
        let mut acc = [z; UPPER];
        let mut k = 0;
        for ii in 0..B {
            for jj in ii..B {
                acc[k] = gram[(i0 + ii) * n + i0 + jj];
                k += 1;
            }
        }
        for row in rows[skip(i0) * n..m * n].chunks_exact(n) {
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
        let mut j0 = i0 + B;
        while j0 < n {
            let w = width.min(n - j0);
            match w {
                4 => gram_band_block::<S, FMA, 4>(rows, m, skip(j0), n, i0, j0, gram),
                3 => gram_band_block::<S, FMA, 3>(rows, m, skip(j0), n, i0, j0, gram),
                2 => gram_band_block::<S, FMA, 2>(rows, m, skip(j0), n, i0, j0, gram),
                _ => gram_band_block::<S, FMA, 1>(rows, m, skip(j0), n, i0, j0, gram),
            }
            j0 += w;
        }
    }
}

/// The width of the Gram's off-diagonal blocks on `S`: 4 where there are 32 vector registers
/// (AVX-512), 3 where there are 16 (AVX2, the baseline): 12 accumulators and the 3 packs of a
/// row they share, the other 4 read by the FMAs themselves. A 4 × 4 block's 16 accumulators
/// and 8 operands spill there, and the spilled accumulators' chains then run through memory.
#[inline(always)]
fn gram_block_width<S: Simd>() -> usize {
    if Pack::<S>::LANES == 8 {
        4
    } else {
        3
    }
}

/// The 4 × `W` block of the Gram at rows `i0..i0 + 4`, columns `j0..j0 + W` (i0 + 4 ≤ j0,
/// j0 + W ≤ n) over rows `skip..m`: fixed-size slices, no checks per load.
#[inline(always)]
fn gram_band_block<S: Simd, const FMA: bool, const W: usize>(rows: &[Pack<S>], m: usize, skip: usize, n: usize, i0: usize, j0: usize, gram: &mut [Pack<S>]) {
    let mut acc: [[Pack<S>; W]; 4] = std::array::from_fn(|ii| gram[(i0 + ii) * n + j0..][..W].try_into().expect("W columns"));
    for row in rows[skip * n..m * n].chunks_exact(n) {
        let b: [Pack<S>; W] = row[j0..j0 + W].try_into().expect("W columns");
        gram_block_add::<S, FMA, W>(&mut acc, &row[i0..i0 + 4], b);
    }
    for (ii, acc_i) in acc.iter().enumerate() {
        gram[(i0 + ii) * n + j0..][..W].copy_from_slice(acc_i);
    }
}

/// A block's accumulators from `gram` at `(i0, j0)`: the entries on or above the diagonal and
/// inside the matrix, `z` elsewhere.
#[inline(always)]
fn load_block<S: Simd, const W: usize>(gram: &[Pack<S>], n: usize, i0: usize, j0: usize, z: Pack<S>) -> [[Pack<S>; W]; 4] {
    let mut acc = [[z; W]; 4];
    for (ii, acc_i) in acc.iter_mut().enumerate() {
        for (jj, x) in acc_i.iter_mut().enumerate() {
            let (i, j) = (i0 + ii, j0 + jj);
            if i < n && j < n && j >= i {
                *x = gram[i * n + j];
            }
        }
    }
    acc
}

/// A block's accumulators into `gram` at `(i0, j0)`, the entries on or above the diagonal and
/// inside the matrix only.
#[inline(always)]
fn store_block<S: Simd, const W: usize>(gram: &mut [Pack<S>], n: usize, i0: usize, j0: usize, acc: &[[Pack<S>; W]; 4]) {
    for (ii, acc_i) in acc.iter().enumerate() {
        for (jj, &x) in acc_i.iter().enumerate() {
            let (i, j) = (i0 + ii, j0 + jj);
            if i < n && j < n && j >= i {
                gram[i * n + j] = x;
            }
        }
    }
}

/// One row's terms `acc[i][j] += a[i] b[j]` of a 4 × `W` block of the Gram. A function, not a
/// closure: a closure this size may be called outlined, compiled without the target features.
#[inline(always)]
fn gram_block_add<S: Simd, const FMA: bool, const W: usize>(acc: &mut [[Pack<S>; W]; 4], a: &[Pack<S>], b: [Pack<S>; W]) {
    for (acc_i, &ai) in acc.iter_mut().zip(a) {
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

/// How many mass sites' rows wait in [`LaneWorkspace`] before the rope's walk adds them to
/// the Gram (the links' rows wait for the first rope site): 24 rows of n = 20 packs are 15 kB
/// on AVX2, which stay in the L1 cache from the walk that writes them to the Gram that reads
/// them once per block of entries, where the rows of all sites would stream from L2 once per
/// block.
pub const GRAM_SITES: usize = 4;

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
    ws.gram.fill(z);
    // The mass sites whose rows wait in `ws.rows` ([`GRAM_SITES`]), and how many of them are
    // the links'.
    let (mut waiting, mut links_waiting) = (0, m);
    let mut frame = Frame::base(z);
    for (i, joint) in model.joints.iter().enumerate() {
        let axis = splat3(simd, [joint.axis[0], joint.axis[1], joint.axis[2]]);
        let s = [axis[0], axis[1], axis[2], z, z, z];
        let gs = Pose { r: joint_rotation::<S, Pack<S>>(&joint.axis, q[i]), p: [z; 3] };
        for (k, sk) in s.iter().enumerate() {
            ws.jac[k * n + i] += *sk;
        }
        let s_qd = [s[0] * qd[i], s[1] * qd[i], s[2] * qd[i], s[3] * qd[i], s[4] * qd[i], s[5] * qd[i]];
        advance(&mut frame, &mut ws.jac, n, i + 1, &gs, &s_qd, &[z; 6]);
        let half = half_link(z, joint.link.length);
        advance_fixed(&mut frame, &mut ws.jac, n, i + 1, &half);
        let link = &joint.link;
        visit_mass_site(ws, n, waiting, &frame, gravity, &splat6(simd, &link.inertia), &splat6(simd, &link.sqrt_inertia));
        waiting += 1;
        advance_fixed(&mut frame, &mut ws.jac, n, i + 1, &half);
    }
    advance_fixed(&mut frame, &mut ws.jac, n, m, &const_pose(z, &model.rope_attachment));
    let (qr, qdr) = (&q[m..], &qd[m..]);
    let mut steps = ropes.steps.iter().peekable();
    assert!(steps.peek().is_some(), "assemble_lanes: the rope has no mass sites");
    while let Some(lanes) = steps.next() {
        advance_rope(model, &mut frame, &mut ws.jac, lanes, qr, qdr);
        visit_mass_site(ws, n, waiting, &frame, gravity, &lanes.inertia, &lanes.sqrt_inertia);
        waiting += 1;
        // One call site of the Gram kernel, which is inlined for each instruction set.
        if waiting >= GRAM_SITES || steps.peek().is_none() {
            gram_upper::<S, FMA>(&ws.rows, 6 * waiting, n, &mut ws.gram, 6 * links_waiting, m, gram_block_width::<S>());
            (waiting, links_waiting) = (0, 0);
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lanes::{LaneJob, WithFma};
    use crate::testing::uniform;

    /// [`gram_upper`] over `m` random rows of `n` columns, the first `link_rows` of them zero from
    /// column `links` on, against each lane's entries summed as one chain over the rows in order
    /// from +0 (FMA or plain products as `FMA` says): the same bits for every block width, the
    /// rows in one call or in chunks, the links' rows skipped or not.
    struct GramBlocking {
        m: usize,
        n: usize,
        link_rows: usize,
        links: usize,
    }

    impl LaneJob for GramBlocking {
        type Output = ();
        fn run<S: Simd, const FMA: bool>(self, simd: S) {
            let GramBlocking { m, n, link_rows, links } = self;
            let lanes = Pack::<S>::LANES;
            let values = uniform(m * n * lanes, 11, 2.0);
            let entry = |r: usize, c: usize, l: usize| if r < link_rows && c >= links { 0.0 } else { values[(r * n + c) * lanes + l] };
            let rows: Vec<Pack<S>> = (0..m * n)
                .map(|k| Pack::from_lanes(simd, &(0..lanes).map(|l| entry(k / n, k % n, l)).collect::<Vec<_>>()))
                .collect();
            let chain = |i: usize, j: usize, l: usize| {
                (0..m).fold(0.0_f64, |x, r| if FMA { entry(r, i, l).mul_add(entry(r, j, l), x) } else { x + entry(r, i, l) * entry(r, j, l) })
            };
            for width in 1..=4 {
                // The links' rows in the first call, as in `assemble_lanes`; then chunks of `chunk`.
                for (chunk, skip_links) in [(m, false), (m, true), (5, true), (7, true)] {
                    let mut gram = vec![Pack::zero(simd); n * n];
                    let first = (link_rows + 3).min(m);
                    gram_upper::<S, FMA>(&rows[..first * n], first, n, &mut gram, if skip_links { link_rows } else { 0 }, links, width);
                    let mut r0 = first;
                    while r0 < m {
                        let r1 = (r0 + chunk).min(m);
                        gram_upper::<S, FMA>(&rows[r0 * n..r1 * n], r1 - r0, n, &mut gram, 0, links, width);
                        r0 = r1;
                    }
                    for i in 0..n {
                        for j in i..n {
                            for l in 0..lanes {
                                let (got, want) = (gram[i * n + j].lanes()[l], chain(i, j, l));
                                assert_eq!(got.to_bits(), want.to_bits(), "entry ({i}, {j}), lane {l}, width {width}, chunk {chunk}, links skipped {skip_links}: {got} against {want}");
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn gram_blocking_and_chunks_keep_the_bits() {
        // n = 20 (the model's) and 7 (a last, partial band); 2 links of 6 rows each.
        for n in [20, 7] {
            let job = || GramBlocking { m: 30, n, link_rows: 12, links: 2 };
            #[cfg(target_arch = "x86_64")]
            {
                if let Some(simd) = pulp::x86::V4::try_new() {
                    Simd::vectorize(simd, WithFma(job()));
                }
                if let Some(simd) = pulp::x86::V3::try_new() {
                    Simd::vectorize(simd, WithFma(job()));
                }
            }
            job().run::<_, true>(pulp::Scalar::new());
            job().run::<_, false>(pulp::Scalar::new());
        }
    }
}
