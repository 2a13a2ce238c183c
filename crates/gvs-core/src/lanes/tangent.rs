//! Exact tangents on the batch path: [`crate::tangent::rollout_tip_jacobian`] for L samples at
//! once, each lane bit for bit what the generic code gives its sample.
//!
//! The state is a dual pack per rope coordinate and rate ([`DualPack`]: a pack of values and
//! `N` packs of tangents), integrated by the same RK4 loop as the plain batch path
//! ([`rk4_lanes`]). Each right-hand side is [`crate::tangent::TangentWorkspace`]'s on every
//! lane: the f64 forward dynamics of the values ([`LaneValues`], the plain batch path's), one
//! inverse-dynamics pass on dual packs ([`rnea_lanes`], with `q̈_r` as values: its tangents in
//! are zero, as in the generic code, where they are constants) for `dID`, and the solves
//! `M_rr dq̈_r = −dID_r`, `dτ = dID_j + M_jr dq̈_r` with the f64 factor. The joint paths and
//! the final tip pose run the generic code lane by lane, on `Dual<N>`.
//!
//! A lane is one sample with a few of its parameters seeded ([`LaneChunk`]): a group holds
//! [`Pack::LANES`] samples with the same parameters, or, for a batch too small to fill its lanes,
//! fewer samples with their parameters spread over the lanes (a lone sample: one parameter per
//! lane), so that no lane is padding. The inverse dynamics runs `P` tangents at a time ([`PASS`],
//! or the one that each lane of such a group seeds), and skips a pass whose tangents of q, q̇
//! and q̈ are all zero on every lane, writing +0 for its `dID`. θ is seeded segment by
//! segment ([`crate::tangent::PathParams::seeded_param`]) and a segment's set points move
//! nothing before the segment starts, so with 4 segments the pass of segments 2 and 3 is
//! skipped over the first half of the rollout. Products with `q̈_r`'s values are scalings,
//! without the generic dual product's `0 · y` tangent terms. The generic code computes those
//! zeros, with signs that depend on the values; the bits of every nonzero result are the same
//! all the same, because a tangent is only ever added to, subtracted from or multiplied by
//! other numbers (divisions and functions take the values): a zero term leaves a nonzero sum
//! as it is whatever its sign, and a product with a zero is zero. So every lane's tip and
//! Jacobian are the generic bits, except that an entry that is exactly zero may differ in its
//! sign.

use pulp::Simd;

use crate::actuation::JointPath;
use crate::kinematics::tip_pose;
use crate::lanes::dual::DualPack;
use crate::lanes::dynamics::LaneRopes;
use crate::lanes::pack::Pack;
use crate::lanes::rnea::{rnea_lanes, RneaLanes};
use crate::lanes::rollout::{cholesky_solve_columns, joints_at, lane_full_state, rk4_lanes, LaneMask, LaneRhs, LaneValues, MAX_JOINTS};
use crate::model::WhipModel;
use crate::rollout::RolloutOptions;
use crate::scalar::Dual;
use crate::tangent::{JacobianChunk, PathParams, SeededPath, CHUNK};

/// The tangents one inverse-dynamics pass carries ([`TangentLanes`]), unless each lane seeds
/// one: four per pass retire fewer instructions than one or two, and a twist of dual packs of
/// more spills out of the registers (docs/performance.md).
const PASS: usize = 4;

/// `integrate::Prescribed` with a [`crate::tangent::TangentWorkspace`] on every lane, the
/// joints following `paths` (one per lane) with their seeded tangents, the inverse dynamics
/// `P` tangents at a time (`P` divides `N`).
struct TangentLanes<'a, S: Simd, J, const N: usize, const P: usize, const FMA: bool> {
    values: LaneValues<'a, S>,
    paths: Vec<&'a J>,
    /// The tangents that the paths seed (the first ones; the others stay zero).
    seeded: usize,
    /// `q`, `q̇` (n) and `q̈_j` (m) as dual packs.
    q: Vec<DualPack<S, N>>,
    qd: Vec<DualPack<S, N>>,
    qdd_joints: Vec<DualPack<S, N>>,
    /// The inverse dynamics on `P` tangents at a time: its buffers, its inputs `q`, `q̇` (n) and
    /// `q̈_j` (m) (`q̈_r` goes in as the values of `qdd_rope`), and its output `ID` (n).
    rnea: RneaLanes<DualPack<S, P>>,
    pass_in: [Vec<DualPack<S, P>>; 3],
    pass_tau: Vec<DualPack<S, P>>,
    /// The tangents of `ID` (n).
    tau: Vec<[Pack<S>; N]>,
    /// The f64 `q̈_r` (r) and torques (m).
    qdd_rope: Vec<Pack<S>>,
    torque: Vec<Pack<S>>,
    /// `−dID_r`, then `dq̈_r`: one pack per tangent (r).
    rhs: Vec<[Pack<S>; N]>,
}

impl<'a, S: Simd, J, const N: usize, const P: usize, const FMA: bool> TangentLanes<'a, S, J, N, P, FMA> {
    fn new(simd: S, model: &WhipModel, ropes: &'a LaneRopes<S>, paths: Vec<&'a J>, seeded: usize) -> Self {
        let (n, m, r) = (model.ndof(), model.n_joints(), model.n_rope());
        let z = Pack::zero(simd);
        let d = DualPack::constant(z);
        TangentLanes {
            values: LaneValues::new(simd, model, ropes),
            paths,
            seeded,
            q: vec![d; n],
            qd: vec![d; n],
            qdd_joints: vec![d; m],
            rnea: RneaLanes::new(),
            pass_in: [vec![DualPack::constant(z); n], vec![DualPack::constant(z); n], vec![DualPack::constant(z); m]],
            pass_tau: vec![DualPack::constant(z); n],
            tau: vec![[z; N]; n],
            qdd_rope: vec![z; r],
            torque: vec![z; m],
            rhs: vec![[z; N]; r],
        }
    }
}

impl<S: Simd, J: JointPath<Dual<N>>, const N: usize, const P: usize, const FMA: bool> LaneRhs<S> for TangentLanes<'_, S, J, N, P, FMA> {
    type Number = DualPack<S, N>;

    /// `Prescribed::rhs` with `TangentWorkspace::accelerations` on every lane.
    #[inline(always)]
    fn rhs(&mut self, model: &WhipModel, t: f64, x: &[DualPack<S, N>], xdot: &mut [DualPack<S, N>], torque: &mut [DualPack<S, N>]) -> LaneMask {
        let (n, m, r) = (model.ndof(), model.n_joints(), model.n_rope());
        joints_at(&self.paths, t, &mut self.q, &mut self.qd, &mut self.qdd_joints);
        self.q[m..].copy_from_slice(&x[..r]);
        self.qd[m..].copy_from_slice(&x[r..]);
        xdot[..r].copy_from_slice(&x[r..]);
        let values = &mut self.values;
        for (v, d) in values.q.iter_mut().zip(&self.q) {
            *v = d.re;
        }
        for (v, d) in values.qd.iter_mut().zip(&self.qd) {
            *v = d.re;
        }
        for (v, d) in values.qdd_joints.iter_mut().zip(&self.qdd_joints) {
            *v = d.re;
        }
        let failed = values.prescribed::<FMA>(model, &mut self.qdd_rope, &mut self.torque);
        // Every tangent of a dual is computed apart from the others, so passes over a few
        // tangents at a time give the bits of one pass over all of them, with a fraction of the
        // live registers (and of the code, inlined, to compile). Tangents no path seeds are
        // zero throughout: their passes are skipped (their `dID` stays zero). So is a pass
        // whose tangents of q, q̇ and q̈ are all zero on every lane (θ of segments that have
        // not started): its `dID` would be zeros too, whose signs no nonzero result depends on
        // (module docs).
        for first in (0..self.seeded.min(N)).step_by(P) {
            if zero_tangents::<S, N, P>(&self.q, first) && zero_tangents::<S, N, P>(&self.qd, first) && zero_tangents::<S, N, P>(&self.qdd_joints, first) {
                let zero = x[0].re.like(0.0);
                for t in self.tau.iter_mut() {
                    t[first..first + P].fill(zero);
                }
                continue;
            }
            for (dst, src) in self.pass_in.iter_mut().zip([&self.q, &self.qd, &self.qdd_joints]) {
                for (a, b) in dst.iter_mut().zip(src) {
                    *a = DualPack { re: b.re, eps: std::array::from_fn(|e| b.eps[first + e]) };
                }
            }
            let [q, qd, qdd_joints] = &self.pass_in;
            rnea_lanes(model, values.ropes, &mut self.rnea, q, qd, qdd_joints, &self.qdd_rope, &mut self.pass_tau);
            for (t, p) in self.tau.iter_mut().zip(&self.pass_tau) {
                t[first..first + P].copy_from_slice(&p.eps);
            }
        }
        // Loops, not `t.map(|x| -x)`, which was compiled outlined (as the solves' divisions).
        for (b, t) in self.rhs.iter_mut().zip(&self.tau[m..]) {
            for (x, &y) in b.iter_mut().zip(t) {
                *x = -y;
            }
        }
        cholesky_solve_columns(values.rope_factor(), r, &mut self.rhs);
        for ((a, &v), d) in xdot[r..].iter_mut().zip(&self.qdd_rope).zip(&self.rhs) {
            *a = DualPack { re: v, eps: *d };
        }
        let mass = values.mass();
        for (j, t) in torque.iter_mut().enumerate() {
            let row = &mass[j * n + m..(j + 1) * n];
            let mut eps = self.tau[j];
            for (e, te) in eps.iter_mut().enumerate() {
                // `Iterator::sum` of f64 starts from −0.0.
                let mut s = te.like(-0.0);
                for (a, b) in row.iter().zip(&self.rhs) {
                    s += *a * b[e];
                }
                *te += s;
            }
            *t = DualPack { re: self.torque[j], eps };
        }
        failed
    }
}

/// Whether the tangents `first .. first + P` of every number of `x` are zero (of either sign)
/// on every lane.
#[inline(always)]
fn zero_tangents<S: Simd, const N: usize, const P: usize>(x: &[DualPack<S, N>], first: usize) -> bool {
    for d in x {
        for e in &d.eps[first..first + P] {
            for &v in e.lanes() {
                if v != 0.0 {
                    return false;
                }
            }
        }
    }
    true
}

/// One lane of a [`JacobianChunkGroup`]: a sample on `model` (its rope) along the joint path of
/// `params`, with the parameters at the tangent positions `cols` (at most [`CHUNK`]) seeded.
#[derive(Debug, Clone)]
pub(crate) struct LaneChunk<'a> {
    pub(crate) model: &'a WhipModel,
    pub(crate) params: PathParams<'a>,
    pub(crate) cols: std::ops::Range<usize>,
}

/// [`crate::tangent::rollout_jacobian_chunk`] of every lane of a group, at most [`Pack::LANES`]
/// of them (`structure` gives what the lanes share); `None` when the models cannot share the
/// kernels. The inverse dynamics carries [`PASS`] tangents per pass, or one where every lane
/// seeds one.
#[derive(Debug)]
pub(crate) struct JacobianChunkGroup<'a> {
    pub(crate) structure: &'a WhipModel,
    pub(crate) lanes: &'a [LaneChunk<'a>],
    pub(crate) opts: &'a RolloutOptions,
}

impl crate::lanes::LaneJob for JacobianChunkGroup<'_> {
    type Output = Option<Vec<JacobianChunk>>;

    #[inline(always)]
    fn run<S: Simd, const FMA: bool>(self, simd: S) -> Self::Output {
        // One lane never holds a lone sample's tangents spread out (nor is it instantiated
        // with the narrow pass: each instantiation of the rollout adds minutes to the build).
        if const { Pack::<S>::LANES == 1 } || self.lanes.iter().any(|lane| lane.cols.len() > 1) {
            self.run_passes_of::<S, PASS, FMA>(simd)
        } else {
            self.run_passes_of::<S, 1, FMA>(simd)
        }
    }
}

impl JacobianChunkGroup<'_> {
    /// The group with `P` tangents per inverse-dynamics pass.
    #[inline(always)]
    fn run_passes_of<S: Simd, const P: usize, const FMA: bool>(self, simd: S) -> Option<Vec<JacobianChunk>> {
        let JacobianChunkGroup { structure, lanes: chunks, opts } = self;
        let models: Vec<&WhipModel> = chunks.iter().map(|c| c.model).collect();
        let ropes = LaneRopes::of(simd, structure, &models)?;
        let (m, r) = (structure.n_joints(), structure.n_rope());
        let lanes = Pack::<S>::LANES;
        let reported = chunks.len();
        let seeded = chunks.iter().map(|c| c.cols.len()).max().unwrap_or(0);
        assert!(
            (1..=lanes).contains(&reported) && m <= MAX_JOINTS && seeded <= CHUNK && chunks.iter().all(|c| c.cols.end <= c.params.len() && c.model.ndof() == structure.ndof()),
            "JacobianChunkGroup: expected 1 to {lanes} lanes of at most {CHUNK} seeded parameters each, at most {MAX_JOINTS} joints"
        );
        let lane = |l: usize| &chunks[l.min(reported - 1)];
        let horizon = opts.steps as f64 * opts.dt;
        let last = opts.n_frames() - 1;
        let paths: Vec<SeededPath<CHUNK>> = (0..lanes).map(|l| SeededPath::new(lane(l).model, lane(l).params, lane(l).cols.clone(), horizon)).collect();
        let mut sys = TangentLanes::<S, SeededPath<CHUNK>, CHUNK, P, FMA>::new(simd, structure, &ropes, paths.iter().collect(), seeded);
        let x0 = vec![DualPack::constant(Pack::zero(simd)); 2 * r];
        let zero = Dual::constant(0.0);
        let mut q_end = vec![vec![zero; structure.ndof()]; reported];
        let mut qd = vec![zero; structure.ndof()];
        let status = rk4_lanes(structure, &mut sys, x0, reported, opts, |status, frame, t, x, _| {
            if frame != last {
                return;
            }
            for (l, q) in q_end.iter_mut().enumerate() {
                if status[l].is_none() {
                    lane_full_state(&paths[l], t, x, l, q, &mut qd);
                }
            }
        });
        Some(status.into_iter().zip(chunks).zip(&q_end).map(|((st, c), q)| {
            let tip = if st.is_ok() { tip_pose(c.model, q).p } else { nalgebra::Vector3::repeat(Dual::constant(f64::NAN)) };
            JacobianChunk::new(&c.params, c.cols.clone(), st, &tip)
        }).collect())
    }
}

/// The lanes of a batch of `b` samples of `p` parameters seeded `width` at a time: (sample,
/// tangent positions) in the order of the positions, then of the samples, so that consecutive
/// lanes mostly seed the same positions (the passes of segments that have not started are then
/// skipped on all of them) and every sample's chunks come in the order of their columns.
pub(crate) fn lane_chunks(b: usize, p: usize, width: usize) -> impl Iterator<Item = (usize, std::ops::Range<usize>)> {
    crate::tangent::chunks(p, width).flat_map(move |cols| (0..b).map(move |i| (i, cols.clone())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lanes::{LaneJob, WithFma};
    use crate::ropes::SampleModels;
    use crate::simd::{simd_level, SimdLevel};
    use crate::tangent::{rollout_tip_jacobian, TipJacobianOfSample, HALF};
    use crate::testing::uniform;

    fn bits(x: &[f64]) -> Vec<u64> {
        x.iter().map(|v| v.to_bits()).collect()
    }

    /// A batch's lanes ([`lane_chunks`]) `lanes` at a time through `run`, its parameters
    /// seeded `width` at a time for every width a batch may choose (so that a group mixes
    /// samples and tangent positions), against the generic Jacobian of each sample: the same
    /// status and bits.
    fn assert_generic_bits(models: &SampleModels<'_>, params: &[PathParams<'_>], opts: &RolloutOptions, lanes: usize, run: &dyn Fn(JacobianChunkGroup<'_>) -> Option<Vec<JacobianChunk>>) {
        let structure = models.structure();
        let (b, p) = (params.len(), params[0].len());
        let owned: Vec<_> = (0..b).map(|i| models.get(i)).collect();
        for width in [CHUNK, HALF, 1] {
            let tasks: Vec<LaneChunk<'_>> = lane_chunks(b, p, width).map(|(i, cols)| LaneChunk { model: &owned[i], params: params[i], cols }).collect();
            let samples: Vec<usize> = lane_chunks(b, p, width).map(|(i, _)| i).collect();
            let mut got: Vec<TipJacobianOfSample> = (0..b).map(|_| TipJacobianOfSample::unfinished(p)).collect();
            for (group, members) in tasks.chunks(lanes).zip(samples.chunks(lanes)) {
                let chunk = run(JacobianChunkGroup { structure, lanes: group, opts }).expect("one structure");
                members.iter().zip(chunk).for_each(|(&i, c)| got[i].record(c));
            }
            for (i, sample) in got.into_iter().enumerate() {
                let (status, tip, jac) = sample.into_parts();
                let (want_status, want_tip, want_jac) = rollout_tip_jacobian(&owned[i], params[i], opts);
                assert_eq!(status, want_status, "sample {i}, chunks of {width}");
                assert_eq!(bits(&tip), bits(&want_tip), "tip of sample {i}, chunks of {width}");
                assert_eq!(bits(&jac), bits(&want_jac), "Jacobian of sample {i}, chunks of {width}");
            }
        }
    }

    /// θ of 6 segments (12 parameters: a full chunk of tangents and a partial one, three half
    /// chunks, or one at a time, groups of lanes then mixing samples and parameters) and
    /// spline knots, on a ragged batch of mixed ropes where fast samples stop early at different
    /// steps:
    /// each lane's tip, Jacobian and status are the generic ones bit for bit, on every
    /// instruction set the CPU has and the scalar fallback.
    #[test]
    fn tip_jacobians_on_the_batch_path_are_the_generic_ones_on_every_instruction_set() {
        let description = crate::ModelDescription::from_json(r#"{"limits": {"max_abs_qd": 35.0}}"#).unwrap();
        let model = WhipModel::new(description).unwrap();
        let rows = [[1.0, 1100.0, 1e6, 1e3], [0.8, 1400.0, 2e6, 5e2], [1.3, 900.0, 6e5, 2e3]];
        let batch = 9;
        let ropes: Vec<f64> = (0..batch).flat_map(|i| rows[i % rows.len()]).collect();
        let models = SampleModels::with_ropes(&model, Some(&ropes), batch).unwrap();
        let opts = RolloutOptions::new(1e-3, 0.1, 100).unwrap();
        let segments = 6;
        let theta = uniform(batch * 2 * segments, 41, 1.5);
        let thetas: Vec<PathParams<'_>> = theta.chunks(2 * segments).map(|t| PathParams::Theta { theta: t, segments }).collect();
        let times = [0.0, 0.05, 0.1];
        let mut knots = uniform(batch * 6, 42, 0.8);
        for row in knots.chunks_mut(6) {
            row[..2].fill(0.0);
        }
        let splines: Vec<PathParams<'_>> = knots.chunks(6).map(|v| PathParams::Knots { times: &times, values: v }).collect();
        let stopped = thetas.iter().enumerate().filter(|(i, p)| !rollout_tip_jacobian(&models.get(*i), **p, &opts).0.is_ok()).count();
        assert!(0 < stopped && stopped < batch, "{stopped} of {batch} θ rollouts stopped early");
        let check = |lanes: usize, run: &dyn Fn(JacobianChunkGroup<'_>) -> Option<Vec<JacobianChunk>>| {
            assert_generic_bits(&models, &thetas, &opts, lanes, run);
            assert_generic_bits(&models, &splines, &opts, lanes, run);
        };
        #[cfg(target_arch = "x86_64")]
        {
            if let Some(simd) = pulp::x86::V4::try_new() {
                check(8, &|job| pulp::Simd::vectorize(simd, WithFma(job)));
            }
            if let Some(simd) = pulp::x86::V3::try_new() {
                check(4, &|job| pulp::Simd::vectorize(simd, WithFma(job)));
            }
        }
        // The Gram's FMA as the generic path on this CPU.
        if matches!(simd_level(), SimdLevel::Baseline) {
            check(1, &|job| job.run::<_, false>(pulp::Scalar::new()));
        } else {
            check(1, &|job| job.run::<_, true>(pulp::Scalar::new()));
        }
    }
}
