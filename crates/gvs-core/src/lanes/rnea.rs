//! [`crate::rnea::rnea`] for L samples at once, on f64 packs or dual packs: the inverse
//! dynamics `τ = M(q) q̈ − F(q, q̇) + K q + D q̇` of every lane, each lane bit for bit what the
//! generic code gives its sample on the lane's scalar (`f64` or `Dual<N>`).
//!
//! The generic `rnea` records the walk's events (sites, moves, subspaces) and replays them
//! backwards. On the batch path the chain's shape is the model's, the same for every lane, so
//! both passes are written out in chain order: per joint its rotation and its link's wrench,
//! per rope mass point its step's pose, `T(Ω)`, strains and wrench; the backward pass visits
//! them in reverse with the operations the event replay performs. Constants of the chain
//! (axes, offsets, gravity) are constant lane numbers, as the generic code's `T::cst`; the
//! constants of each lane's rope are f64 scalings ([`PackNumber::times`]), as its `T * f64`.

use pulp::Simd;

use crate::lanes::dynamics::{zanna_strains, LaneRopes};
use crate::lanes::pack::{ad, ad_by_values, ad_of_values, add6, ang, Lane, coadj, const_pose, half_link, Frame, dexp_dot_apply, dot3, exp_and_dexp, joint_rotation, like3, mul_mtv, scale6, splat6, times6, Dexp, Pack, PackNumber, Pose, Tw};
use crate::model::WhipModel;

/// What the forward pass of a rope step keeps: the step's pose and `T(Ω)`, its Zanna strains,
/// and the wrench of the mass point at its end.
#[derive(Debug, Clone, Copy)]
struct RopeRecord<P: Lane> {
    gs: Pose<P>,
    dexp: Dexp<P>,
    xi1: Tw<P>,
    xi2: Tw<P>,
    wrench: Tw<P>,
}

/// Scratch buffers of [`rnea_lanes`]; one per group.
#[derive(Debug, Clone)]
pub(crate) struct RneaLanes<P: Lane> {
    /// Per joint: its rotation and the wrench of its link's centre of mass.
    joints: Vec<(Pose<P>, Tw<P>)>,
    /// Per rope step with a mass point, in order.
    rope: Vec<RopeRecord<P>>,
}

impl<P: Lane> RneaLanes<P> {
    /// Empty buffers (they grow to the model's size on first use).
    pub(crate) fn new() -> Self {
        RneaLanes { joints: Vec::new(), rope: Vec::new() }
    }
}

/// Values as lane numbers ([`PackNumber::from_values`]).
#[inline(always)]
fn lift6<S: Simd, P: PackNumber<S>>(x: &Tw<Pack<S>>) -> Tw<P> {
    [P::from_values(x[0]), P::from_values(x[1]), P::from_values(x[2]), P::from_values(x[3]), P::from_values(x[4]), P::from_values(x[5])]
}

/// A joint's axis as constant lane numbers (`T::cst`). Functions, not closures, here and below:
/// closures inside the kernels are outlined and lose the instruction set (docs/performance.md).
#[inline(always)]
fn joint_axis<P: Lane>(zero: P, a: &nalgebra::Vector3<f64>) -> [P; 3] {
    like3(zero, [a[0], a[1], a[2]])
}

/// The site wrench of `rnea`'s forward pass, `f = M_p (ψ − a_g) + coadj(η) M_p η` with
/// `a_g = [0; Rᵀ g]`, for the diagonal inertia `inertia` of each lane.
#[inline(always)]
fn site_wrench<S: Simd, P: PackNumber<S>>(frame: &Frame<P>, gravity: &[P; 3], inertia: &[Pack<S>; 6]) -> Tw<P> {
    let a_g = mul_mtv(&frame.g.r, gravity);
    let mut acc = frame.psi;
    let mut m_eta = frame.eta;
    for k in 0..3 {
        acc[3 + k] -= a_g[k];
    }
    for k in 0..6 {
        acc[k] = acc[k].times(inertia[k]);
        m_eta[k] = m_eta[k].times(inertia[k]);
    }
    add6(&acc, &coadj(&frame.eta, &m_eta))
}

/// Writes `τ = M(q) q̈ − F(q, q̇) + K q + D q̇` (n) of every lane for `q`, `qd` (n each) and
/// `q̈` = (`qdd_joints` (m), `qdd_rope` (r)), lane l on its rope of `ropes` and everything else
/// from `model`: [`crate::rnea::rnea`] of each lane on its scalar (no rope scales), the rope's
/// accelerations being f64 values, constants of that scalar. That is what the tangent rollouts
/// ask (lanes/tangent.rs): their `q̈_r` is the forward dynamics' f64 solution, whose tangents are
/// solved for from this `dID`, not fed into it. On dual packs the products with those values
/// are scalings ([`PackNumber::times`], [`ad_of_values`]): the generic bits but for the sign of
/// a zero tangent.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn rnea_lanes<S: Simd, P: PackNumber<S>>(model: &WhipModel, ropes: &LaneRopes<S>, ws: &mut RneaLanes<P>, q: &[P], qd: &[P], qdd_joints: &[P], qdd_rope: &[Pack<S>], tau: &mut [P]) {
    let (n, m) = (model.ndof(), model.n_joints());
    assert!(
        q.len() == n && qd.len() == n && qdd_joints.len() == m && qdd_rope.len() == n - m && tau.len() == n,
        "rnea_lanes: expected q, qd and tau of {n} numbers, qdd_joints of {m}, qdd_rope of {}",
        n - m
    );
    let zero = q[0].like(0.0);
    let c = |v: f64| zero.like(v);
    let gravity = [c(model.gravity[0]), c(model.gravity[1]), c(model.gravity[2])];
    let mut frame = Frame::base(zero);
    ws.joints.clear();
    ws.rope.clear();
    for (i, joint) in model.joints.iter().enumerate() {
        let axis = joint_axis(zero, &joint.axis);
        let s = [axis[0], axis[1], axis[2], zero, zero, zero];
        let gs = Pose { r: joint_rotation::<S, P>(&joint.axis, q[i]), p: [zero; 3] };
        frame.advance(&gs, &scale6(&s, qd[i]), &scale6(&s, qdd_joints[i]));
        let half = half_link(zero, joint.link.length);
        frame.advance_fixed(&half);
        let inertia = splat6(zero.simd(), &joint.link.inertia);
        ws.joints.push((gs, site_wrench(&frame, &gravity, &inertia)));
        frame.advance_fixed(&half);
    }
    let attachment = const_pose(zero, &model.rope_attachment);
    frame.advance_fixed(&attachment);
    let (qr, qdr) = (&q[m..], &qd[m..]);
    let x = &model.rope.xi_star;
    let reference: Tw<P> = [c(x[0]), c(x[1]), c(x[2]), c(x[3]), c(x[4]), c(x[5])];
    for lanes in &ropes.steps {
        // kinematics::advance_rope with accelerations, without a Jacobian.
        let (half_h, ch2) = (lanes.half_h, lanes.ch2);
        let [phi1_q, phi2_q] = zanna_strains(model, lanes, qr);
        let (xi1, xi2) = (add6(&phi1_q, &reference), add6(&phi2_q, &reference));
        let [xid1, xid2] = zanna_strains(model, lanes, qdr);
        let omega = add6(&times6(&add6(&xi1, &xi2), half_h), &times6(&ad(&xi1, &xi2), ch2));
        let omega_dot = add6(&times6(&add6(&xid1, &xid2), half_h), &times6(&add6(&ad(&xid1, &xi2), &ad(&xi1, &xid2)), ch2));
        // The strain accelerations are values: f64 packs, scaling the lane numbers they meet.
        let [xidd1, xidd2] = zanna_strains(model, lanes, qdd_rope);
        let half_h_xidd = lift6::<S, P>(&scale6(&add6(&xidd1, &xidd2), half_h));
        let z_acc = add6(
            &times6(&ad(&xid1, &xid2), lanes.two_ch2),
            &add6(&half_h_xidd, &times6(&add6(&ad_of_values(&xidd1, &xi2), &ad_by_values(&xi1, &xidd2)), ch2)),
        );
        let (gs, dexp, coeffs) = exp_and_dexp(&omega);
        let s_qd = dexp.apply(&omega_dot);
        let sd_qd = add6(&dexp_dot_apply(&omega, &omega_dot, &coeffs, &omega_dot), &dexp.apply(&z_acc));
        frame.advance(&gs, &s_qd, &sd_qd);
        let wrench = site_wrench(&frame, &gravity, &lanes.inertia);
        ws.rope.push(RopeRecord { gs, dexp, xi1, xi2, wrench });
    }
    // The backward pass: the composite wrench of everything beyond, carried to the base.
    tau.fill(zero);
    let mut w = [zero; 6];
    let groups = &model.rope.basis.groups;
    for (record, lanes) in ws.rope.iter().zip(&ropes.steps).rev() {
        w = add6(&w, &record.wrench);
        w = record.gs.adj_inv_transpose(&w);
        // Sᵀ W = Zᵀ T(Ω)ᵀ W, as in `rnea`.
        let y = record.dexp.apply_transpose(&w);
        let (c1, c2) = (coadj(&record.xi1, &y), coadj(&record.xi2, &y));
        for g in groups {
            let half = y[g.row].times(lanes.half_h);
            let (alpha, beta) = (half + c2[g.row].times(lanes.ch2), half - c1[g.row].times(lanes.ch2));
            // Sliced to the group's columns, all to one length, so that the entries need no
            // checks (as the assembly's rank-two update).
            let (phi1, phi2) = (&lanes.phi1[g.cols.clone()], &lanes.phi2[g.cols.clone()]);
            let tau_g = &mut tau[m + g.cols.start..m + g.cols.end];
            for c in 0..phi1.len() {
                tau_g[c] += alpha.times(phi1[c]) + beta.times(phi2[c]);
            }
        }
    }
    w = attachment.adj_inv_transpose(&w);
    for (i, (gs, wrench)) in ws.joints.iter().enumerate().rev() {
        let half = half_link(zero, model.joints[i].link.length);
        w = half.adj_inv_transpose(&w);
        w = add6(&w, wrench);
        w = half.adj_inv_transpose(&w);
        w = gs.adj_inv_transpose(&w);
        tau[i] += dot3(&joint_axis(zero, &model.joints[i].axis), &ang(&w));
    }
    let r = model.n_rope();
    for ((t, k_row), d_row) in tau[m..].iter_mut().zip(ropes.stiffness.chunks_exact(r)).zip(ropes.damping.chunks_exact(r)) {
        for (((&x, &xd), &k), &d) in qr.iter().zip(qdr).zip(k_row).zip(d_row) {
            *t += x.times(k) + xd.times(d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lanes::dual::DualPack;
    use crate::lanes::{LaneJob, WithFma};
    use crate::rnea::{rnea, RneaWorkspace};
    use crate::ropes::SampleModels;
    use crate::scalar::Dual;
    use crate::testing::uniform;

    /// Tangents per dual: every tangent is computed apart from the others, so two of them check
    /// the code that the rollouts run on any number.
    const N: usize = 2;

    /// Duals with values `re` and tangents drawn from `seed`.
    fn seeded(re: &[f64], seed: u64) -> Vec<Dual<N>> {
        let eps = uniform(re.len() * N, seed, 1.0);
        re.iter().enumerate().map(|(i, &v)| Dual { re: v, eps: std::array::from_fn(|e| eps[i * N + e]) }).collect()
    }

    fn dual_bits(d: Dual<N>) -> Vec<u64> {
        std::iter::once(d.re).chain(d.eps).map(f64::to_bits).collect()
    }

    /// `rnea_lanes` of lane l on `models[l]` at `(q, qd, qdd)[l]`, on f64 packs and on dual
    /// packs with the tangents of `duals`: `(τ on f64, τ on duals)` of every lane.
    struct Rnea<'a> {
        structure: &'a WhipModel,
        models: &'a [&'a WhipModel],
        states: &'a [[Vec<f64>; 3]],
        duals: &'a [[Vec<Dual<N>>; 3]],
    }

    /// Per lane: its `τ` on f64 packs and on dual packs.
    type LaneTaus = Vec<(Vec<f64>, Vec<Dual<N>>)>;

    impl LaneJob for Rnea<'_> {
        type Output = LaneTaus;
        fn run<S: Simd, const FMA: bool>(self, simd: S) -> Self::Output {
            let Rnea { structure, models, states, duals } = self;
            let (n, m) = (structure.ndof(), structure.n_joints());
            let ropes = LaneRopes::of(simd, structure, models).unwrap();
            let lanes = Pack::<S>::LANES;
            let f64s = |k: usize| (0..n).map(|i| Pack::from_lanes(simd, &(0..lanes).map(|l| states[l][k][i]).collect::<Vec<_>>())).collect::<Vec<_>>();
            let mut tau = vec![Pack::zero(simd); n];
            let qdd = f64s(2);
            rnea_lanes(structure, &ropes, &mut RneaLanes::new(), &f64s(0), &f64s(1), &qdd[..m], &qdd[m..], &mut tau);
            let dual_packs = |k: usize| (0..n).map(|i| DualPack::from_duals(simd, &(0..lanes).map(|l| duals[l][k][i]).collect::<Vec<_>>())).collect::<Vec<_>>();
            let mut tau_d = vec![DualPack::<S, N>::constant(Pack::zero(simd)); n];
            // The rope's accelerations as values: `duals` seeds no tangents there.
            rnea_lanes(structure, &ropes, &mut RneaLanes::new(), &dual_packs(0), &dual_packs(1), &dual_packs(2)[..m], &qdd[m..], &mut tau_d);
            (0..lanes).map(|l| (tau.iter().map(|t| t.lanes()[l]).collect(), tau_d.iter().map(|t| t.lane(l)).collect())).collect()
        }
    }

    /// `rnea_lanes` on f64 and on dual packs against the generic `rnea` of every lane on its own
    /// rope, bit for bit, at configurations whose rope steps take either branch of the
    /// exponential's coefficients.
    fn check(lanes: usize, run: &dyn Fn(Rnea<'_>) -> LaneTaus) {
        let model = WhipModel::whip20();
        let rows = [[1.0, 1100.0, 1e6, 1e3], [0.8, 1400.0, 2e6, 5e2], [1.3, 900.0, 6e5, 2e3], [1.1, 1100.0, 1e6, 0.0]];
        let ropes: Vec<f64> = (0..lanes).flat_map(|l| rows[l % rows.len()]).collect();
        let models = SampleModels::with_ropes(&model, Some(&ropes), lanes).unwrap();
        let owned: Vec<_> = (0..lanes).map(|l| models.get(l)).collect();
        let refs: Vec<&WhipModel> = owned.iter().map(|m| &**m).collect();
        let n = model.ndof();
        for scale in [0.05, 1.0, 4.0] {
            let states: Vec<[Vec<f64>; 3]> = (0..lanes as u64).map(|l| [uniform(n, 1 + 31 * l, scale), uniform(n, 2 + 31 * l, 2.0 * scale), uniform(n, 3 + 31 * l, 5.0)]).collect();
            let mut duals: Vec<[Vec<Dual<N>>; 3]> = states.iter().enumerate().map(|(l, s)| std::array::from_fn(|k| seeded(&s[k], (10 * (k + 1) + l) as u64))).collect();
            // `rnea_lanes` takes the rope's accelerations as values.
            for d in &mut duals {
                for x in &mut d[2][model.n_joints()..] {
                    *x = Dual::constant(x.re);
                }
            }
            let got = run(Rnea { structure: models.structure(), models: &refs, states: &states, duals: &duals });
            for (l, (tau, tau_d)) in got.iter().enumerate() {
                let mut want = vec![0.0; n];
                rnea(refs[l], &mut RneaWorkspace::new(), &states[l][0], &states[l][1], &states[l][2], &mut want);
                assert_eq!(tau.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), want.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), "f64, lane {l}, scale {scale}");
                let mut want = vec![Dual::constant(0.0); n];
                rnea(refs[l], &mut RneaWorkspace::new(), &duals[l][0], &duals[l][1], &duals[l][2], &mut want);
                for i in 0..n {
                    assert_eq!(dual_bits(tau_d[i]), dual_bits(want[i]), "Dual<{N}>, lane {l}, τ[{i}], scale {scale}");
                }
            }
        }
    }

    #[test]
    fn rnea_on_lanes_gives_the_generic_bits_of_every_lane_on_every_instruction_set() {
        check(1, &|job| job.run::<_, false>(pulp::Scalar::new()));
        #[cfg(target_arch = "x86_64")]
        {
            if let Some(simd) = pulp::x86::V3::try_new() {
                check(4, &|job| pulp::Simd::vectorize(simd, WithFma(job)));
            }
            if let Some(simd) = pulp::x86::V4::try_new() {
                check(8, &|job| pulp::Simd::vectorize(simd, WithFma(job)));
            }
        }
    }
}
