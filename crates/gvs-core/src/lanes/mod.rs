//! The batch path: kernels that advance L samples per instruction, structure of arrays across
//! samples ([`pack::Pack`]: lane l of every number is sample l), on f64 or, for exact tangents,
//! on dual numbers ([`dual::DualPack`]).
//!
//! Every lane performs the operations that the generic kernels perform for its sample, in the
//! same order, so its results are the generic results bit for bit; the generic kernels stay the
//! reference. The lane count follows the instruction set of [`crate::simd`]: 8 on AVX-512, 4 on
//! AVX2, 1 on the baseline (the scalar fallback); an AVX-512 CPU runs small batches on AVX2's 4
//! lanes as well ([`lane_counts`]).
//!
//! - [`pack`]: the lane types and the Lie-group helpers on them;
//! - [`dual`]: a `Dual<N>` per lane;
//! - [`dynamics`]: `M(q)` and `F(q, q̇)` of L samples ([`dynamics::assemble_lanes`]), each
//!   lane on its own rope ([`dynamics::LaneRopes`]);
//! - `rnea`: the inverse dynamics of L samples, on f64 or dual packs;
//! - `rollout`: RK4 rollouts of L samples with prescribed joints, which
//!   [`crate::batch::simulate_theta`] and [`crate::batch::simulate_joints`] run, or driven by
//!   joint torques, which [`crate::batch::simulate_torques`] runs ([`crate::batch::Kernels`]);
//! - `tangent`: the same rollouts with exact tangents, which the rollout Jacobians
//!   ([`crate::batch::rollout_jacobian_theta`], [`crate::batch::rollout_jacobian_joints`]) run.

pub mod dual;
pub mod dynamics;
pub mod pack;
pub(crate) mod rnea;
pub(crate) mod tangent;
pub(crate) mod rollout;

pub use rollout::MAX_JOINTS;

use crate::model::WhipModel;
use crate::simd::{simd_level, SimdLevel};
use dynamics::{assemble_lanes, LaneRopes, LaneWorkspace};
use pack::{Pack, MAX_LANES};
use pulp::Simd;

/// The lane count of the dispatched instruction set (`8`, `4` or `1`).
pub fn lane_count() -> usize {
    match simd_level() {
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512(_) => 8,
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx2(_) => 4,
        SimdLevel::Baseline => 1,
    }
}

/// A job of the lane kernels: runs with the packs of `S` and the Gram's FMA (the AVX paths) or
/// without (the baseline), as the generic f64 path does on the same CPU.
pub(crate) trait LaneJob {
    /// What the job returns.
    type Output;
    /// Runs it; inlined into the target-feature region of `S`.
    fn run<S: Simd, const FMA: bool>(self, simd: S) -> Self::Output;
}

/// `job` on the dispatched instruction set ([`crate::simd`]).
pub(crate) fn dispatch<J: LaneJob>(job: J) -> J::Output {
    dispatch_on(lane_count(), job)
}

/// The lane counts the batch path can run here, widest first: 8 and 4 on AVX-512, 4 on AVX2, 1
/// on the baseline. An AVX-512 CPU runs AVX2 as well, 4 lanes in about 0.6 of the time of 8
/// (`NARROW_GROUP_TIME`): a small batch can have more groups, on more threads, in less time.
pub fn lane_counts() -> &'static [usize] {
    match simd_level() {
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512(_) => &[8, 4],
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx2(_) => &[4],
        SimdLevel::Baseline => &[1],
    }
}

/// The time of a group of 4 lanes on AVX2 relative to one of 8 on AVX-512, on a CPU with both
/// (`examples/profile_lanes.rs` and `examples/profile_tangent.rs` on the AVX-512 Xeon with
/// `GVS_SIMD=avx2`; docs/performance.md).
pub(crate) const NARROW_GROUP_TIME: f64 = 0.6;

/// `job` on the instruction set of `lanes` lanes, one of [`lane_counts`]; every lane count gives
/// each lane the generic bits.
pub(crate) fn dispatch_on<J: LaneJob>(lanes: usize, job: J) -> J::Output {
    assert!(lane_counts().contains(&lanes), "dispatch_on: {lanes} lanes, expected one of {:?}", lane_counts());
    match simd_level() {
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512(simd) if lanes == 8 => Simd::vectorize(simd, WithFma(job)),
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512(_) => Simd::vectorize(pulp::x86::V3::try_new().expect("AVX2 on a CPU with AVX-512"), WithFma(job)),
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx2(simd) => Simd::vectorize(simd, WithFma(job)),
        SimdLevel::Baseline => job.run::<_, false>(pulp::Scalar::new()),
    }
}

/// A job as `pulp` runs it: a trait method, not a closure, because `pulp` must inline the work
/// into its target-feature region, and a closure as large as a lane kernel was called outlined,
/// compiled without the features.
struct WithFma<J>(J);

impl<J: LaneJob> pulp::WithSimd for WithFma<J> {
    type Output = J::Output;
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> J::Output {
        self.0.run::<S, true>(simd)
    }
}

/// `M(q)` (B × n × n) and `F(q, q̇) − K q − D q̇` (B × n) of B samples (`q`, `qd`: B × n,
/// row-major) on the batch path, [`lane_count`] at a time; a last, partial group of lanes is
/// filled with copies of its last sample, whose results are dropped.
pub fn mass_and_force(model: &WhipModel, q: &[f64], qd: &[f64], mass: &mut [f64], force: &mut [f64]) {
    dispatch(MassAndForce { model, q, qd, mass, force })
}

/// [`mass_and_force`]'s arguments.
pub(crate) struct MassAndForce<'a> {
    pub(crate) model: &'a WhipModel,
    pub(crate) q: &'a [f64],
    pub(crate) qd: &'a [f64],
    pub(crate) mass: &'a mut [f64],
    pub(crate) force: &'a mut [f64],
}

impl LaneJob for MassAndForce<'_> {
    type Output = ();
    #[inline(always)]
    fn run<S: Simd, const FMA: bool>(self, simd: S) {
        let MassAndForce { model, q, qd, mass, force } = self;
        let n = model.ndof();
        let batch = q.len() / n;
        assert!(q.len() == batch * n && qd.len() == q.len() && mass.len() == batch * n * n && force.len() == batch * n, "mass_and_force: buffer sizes do not match B × n");
        let lanes = Pack::<S>::LANES;
        let mut ws = LaneWorkspace::new(simd, model);
        let ropes = LaneRopes::shared(simd, model);
        let (mut qp, mut qdp) = (vec![Pack::zero(simd); n], vec![Pack::zero(simd); n]);
        for b0 in (0..batch).step_by(lanes) {
            let (q_rows, qd_rows): (Vec<&[f64]>, Vec<&[f64]>) = q.chunks(n).zip(qd.chunks(n)).skip(b0).take(lanes).unzip();
            gather(&q_rows, &mut qp);
            gather(&qd_rows, &mut qdp);
            assemble_lanes::<S, FMA>(model, &ropes, &mut ws, &qp, &qdp);
            for l in 0..lanes.min(batch - b0) {
                let b = b0 + l;
                for (dst, src) in mass[b * n * n..(b + 1) * n * n].iter_mut().zip(&ws.mass) {
                    *dst = src.lanes()[l];
                }
                for (dst, src) in force[b * n..(b + 1) * n].iter_mut().zip(&ws.force) {
                    *dst = src.lanes()[l];
                }
            }
        }
    }
}

/// Lane l of `out[i]` ← `rows[l][i]`, for as many `out` as the rows are long; lanes past the
/// last row repeat it.
#[inline(always)]
pub(crate) fn gather<S: Simd>(rows: &[&[f64]], out: &mut [Pack<S>]) {
    let mut lane = [0.0; MAX_LANES];
    for (i, p) in out.iter_mut().enumerate() {
        for (l, v) in lane[..Pack::<S>::LANES].iter_mut().enumerate() {
            *v = rows[l.min(rows.len() - 1)][i];
        }
        *p = Pack::from_lanes(p.simd(), &lane[..Pack::<S>::LANES]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{assemble, Workspace};
    use crate::testing::uniform;

    /// The generic f64 `M` and `F` of each sample.
    fn generic(model: &WhipModel, q: &[f64], qd: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let n = model.ndof();
        let mut ws = Workspace::new(model);
        let (mut mass, mut force) = (Vec::new(), Vec::new());
        for (qs, qds) in q.chunks_exact(n).zip(qd.chunks_exact(n)) {
            assemble(model, &mut ws, qs, qds);
            mass.extend_from_slice(&ws.mass);
            force.extend_from_slice(&ws.force);
        }
        (mass, force)
    }

    /// A ragged batch (not a multiple of any lane count) of configurations of the given sizes
    /// in turn: large ones take the closed-form branch of the exp coefficients in some steps,
    /// so groups of lanes mix the branches; small ones keep every lane on the series. Velocities
    /// of size `qd_scale`.
    fn samples(model: &WhipModel, batch: usize, scales: &[f64], qd_scale: f64) -> (Vec<f64>, Vec<f64>) {
        let n = model.ndof();
        let mut q = Vec::new();
        for b in 0..batch {
            q.extend(uniform(n, 100 + b as u64, scales[b % scales.len()]));
        }
        (q, uniform(batch * n, 7, qd_scale))
    }

    /// The bit patterns of `x`, so that assertions compare bits (and NaN equals NaN).
    fn bits(x: &[f64]) -> Vec<u64> {
        x.iter().map(|v| v.to_bits()).collect()
    }

    /// A batch evaluation: `(q, qd, mass, force)`.
    type Evaluation<'a> = &'a dyn Fn(&[f64], &[f64], &mut [f64], &mut [f64]);

    fn assert_same_bits(model: &WhipModel, run: Evaluation<'_>) {
        for scales in [&[0.01, 0.5, 2.0, 6.0, 30.0][..], &[0.01, 0.1][..]] {
            assert_same_bits_on(model, run, scales, 3.0);
        }
        // The straight rope, q = ±0 (a zero times a negative draw is −0), moving or at rest: its
        // Jacobian has many exact zeros, whose signs the batch path's rope steps may leave
        // otherwise than the generic kernel (`dynamics::advance_rope`), never `M`'s or `F`'s.
        assert_same_bits_on(model, run, &[0.0], 3.0);
        assert_same_bits_on(model, run, &[0.0], 0.0);
    }

    fn assert_same_bits_on(model: &WhipModel, run: Evaluation<'_>, scales: &[f64], qd_scale: f64) {
        let n = model.ndof();
        let batch = 13;
        let (q, qd) = samples(model, batch, scales, qd_scale);
        let (mass_ref, force_ref) = generic(model, &q, &qd);
        let (mut mass, mut force) = (vec![0.0; batch * n * n], vec![0.0; batch * n]);
        run(&q, &qd, &mut mass, &mut force);
        for b in 0..batch {
            assert_eq!(bits(&force[b * n..(b + 1) * n]), bits(&force_ref[b * n..(b + 1) * n]), "F of sample {b}");
            assert_eq!(bits(&mass[b * n * n..(b + 1) * n * n]), bits(&mass_ref[b * n * n..(b + 1) * n * n]), "M of sample {b}");
        }
    }

    #[test]
    fn the_dispatched_batch_path_gives_the_generic_bits() {
        for model in [WhipModel::whip20(), crate::testing::many_strains_model()] {
            assert_same_bits(&model, &|q, qd, m, f| mass_and_force(&model, q, qd, m, f));
        }
    }

    #[test]
    fn every_instruction_set_gives_the_generic_bits() {
        // The generic Gram uses FMA on the AVX paths, plain products on the baseline: each lane
        // width runs with the FMA choice of the path it would be dispatched on.
        let model = WhipModel::whip20();
        let run = |evaluation: Evaluation<'_>| assert_same_bits(&model, evaluation);
        #[cfg(target_arch = "x86_64")]
        {
            let fma = !matches!(simd_level(), SimdLevel::Baseline);
            if let (Some(simd), true) = (pulp::x86::V4::try_new(), fma) {
                run(&|q, qd, m, f| Simd::vectorize(simd, WithFma(MassAndForce { model: &model, q, qd, mass: m, force: f })));
            }
            if let (Some(simd), true) = (pulp::x86::V3::try_new(), fma) {
                run(&|q, qd, m, f| Simd::vectorize(simd, WithFma(MassAndForce { model: &model, q, qd, mass: m, force: f })));
            }
            if fma {
                run(&|q, qd, m, f| MassAndForce { model: &model, q, qd, mass: m, force: f }.run::<_, true>(pulp::Scalar::new()));
            }
        }
        if matches!(simd_level(), SimdLevel::Baseline) {
            run(&|q, qd, m, f| MassAndForce { model: &model, q, qd, mass: m, force: f }.run::<_, false>(pulp::Scalar::new()));
        }
    }

    /// Rollouts of a ragged batch of θ, one of them far outside the sampling box so that it
    /// stops early, on both paths: the same frames and statuses, bit for bit, for any thread
    /// count.
    #[test]
    fn theta_rollouts_on_the_batch_path_are_the_generic_ones() {
        use crate::batch::{simulate_theta_on, Kernels};
        use crate::ropes::SampleModels;
        use crate::RolloutOptions;
        // Tight limits on the rope rates make the faster samples stop early, at different steps.
        let description = crate::ModelDescription::from_json(r#"{"limits": {"max_abs_qd": 80.0}}"#).unwrap();
        let model = WhipModel::new(description).unwrap();
        let batch = 11;
        let theta = uniform(batch * 8, 5, 1.5);
        let opts = RolloutOptions::new(1e-3, 0.12, 10).unwrap();
        let reference = simulate_theta_on(Kernels::Generic, &SampleModels::shared(&model), &theta, 4, opts, Some(1)).unwrap();
        let stopped = reference.status.iter().filter(|s| matches!(s, crate::Status::Diverged { .. })).count();
        assert!(0 < stopped && stopped < batch, "{:?}", reference.status);
        for threads in [1, 2] {
            let lanes = simulate_theta_on(Kernels::Batch, &SampleModels::shared(&model), &theta, 4, opts, Some(threads)).unwrap();
            assert_same_rollouts(&lanes, &reference, &format!("{threads} threads"));
        }
    }

    /// θ rollouts of a ragged batch of different ropes (length, density, stiffness, damping;
    /// one the model's own) on both paths: each lane on its own rope, the same bits.
    #[test]
    fn mixed_rope_rollouts_on_the_batch_path_are_the_generic_ones() {
        use crate::batch::{simulate_joints_on, simulate_theta_on, Kernels};
        use crate::ropes::SampleModels;
        use crate::RolloutOptions;
        let model = WhipModel::whip20();
        let rows = [[1.0, 1100.0, 1e6, 1e3], [0.8, 1400.0, 2e6, 5e2], [1.3, 900.0, 6e5, 2e3], [1.1, 1100.0, 1e6, 0.0], [0.9, 1200.0, 1.5e6, 8e2]];
        let batch = 11;
        let ropes: Vec<f64> = (0..batch).flat_map(|i| rows[i % rows.len()]).collect();
        let models = SampleModels::with_ropes(&model, Some(&ropes), batch).unwrap();
        // One group can hold them all (else the group would fall back to the generic path).
        let owned: Vec<_> = (0..rows.len()).map(|i| models.get(i)).collect();
        let refs: Vec<&WhipModel> = owned.iter().map(|m| &**m).collect();
        assert!(dynamics::LaneRopes::of(pulp::Scalar::new(), models.structure(), &refs).is_some());
        let theta = uniform(batch * 8, 21, 1.2);
        let opts = RolloutOptions::new(1e-3, 0.1, 10).unwrap();
        let reference = simulate_theta_on(Kernels::Generic, &models, &theta, 4, opts, Some(1)).unwrap();
        for threads in [1, 2] {
            let lanes = simulate_theta_on(Kernels::Batch, &models, &theta, 4, opts, Some(threads)).unwrap();
            assert_same_rollouts(&lanes, &reference, &format!("θ, {threads} threads"));
        }
        let times = [0.0, 0.2, 0.4];
        let mut knots = uniform(batch * 6, 22, 0.8);
        for row in knots.chunks_mut(6) {
            row[..2].fill(0.0);
        }
        let generic = simulate_joints_on(Kernels::Generic, &models, &times, &knots, (None, None), opts, Some(1)).unwrap();
        let lanes = simulate_joints_on(Kernels::Batch, &models, &times, &knots, (None, None), opts, Some(2)).unwrap();
        assert_same_rollouts(&lanes, &generic, "joints");
    }

    /// Torque-driven rollouts of a ragged batch of mixed ropes, each from its own state (some
    /// thrown hard enough to stop early), on both paths: the same frames and statuses, bit for
    /// bit, for any thread count.
    #[test]
    fn torque_rollouts_on_the_batch_path_are_the_generic_ones() {
        use crate::batch::{simulate_torques_on, Kernels};
        use crate::ropes::SampleModels;
        use crate::RolloutOptions;
        let description = crate::ModelDescription::from_json(r#"{"limits": {"max_abs_qd": 60.0}}"#).unwrap();
        let model = WhipModel::new(description).unwrap();
        let rows = [[1.0, 1100.0, 1e6, 1e3], [0.8, 1400.0, 2e6, 5e2], [1.3, 900.0, 6e5, 2e3]];
        let (batch, n) = (7, model.ndof());
        let ropes: Vec<f64> = (0..batch).flat_map(|i| rows[i % rows.len()]).collect();
        let models = SampleModels::with_ropes(&model, Some(&ropes), batch).unwrap();
        let times = [0.0, 0.05, 0.1];
        // Sample i's torques up to 0.1 · 2.2^i N·m: the last ones throw hard enough to stop.
        let torques: Vec<f64> = uniform(batch * times.len() * 2, 31, 1.0).iter().enumerate().map(|(k, u)| u * 0.1 * 2.2f64.powi((k / (2 * times.len())) as i32)).collect();
        let (mut q0, mut qd0) = (vec![0.0; batch * n], vec![0.0; batch * n]);
        for i in 0..batch {
            q0[i * n] = 0.2 * i as f64;
            qd0[i * n + 3] = 1.0 - 0.3 * i as f64;
        }
        let opts = RolloutOptions::new(1e-3, 0.12, 10).unwrap();
        let state = (Some(&q0[..]), Some(&qd0[..]));
        let reference = simulate_torques_on(Kernels::Generic, &models, &times, &torques, state, opts, Some(1)).unwrap();
        let stopped = reference.status.iter().filter(|s| matches!(s, crate::Status::Diverged { .. })).count();
        assert!(0 < stopped && stopped < batch, "{:?}", reference.status);
        for threads in [1, 2] {
            let lanes = simulate_torques_on(Kernels::Batch, &models, &times, &torques, state, opts, Some(threads)).unwrap();
            assert_same_rollouts(&lanes, &reference, &format!("{threads} threads"));
        }
    }

    /// Frames and statuses equal bit for bit.
    fn assert_same_rollouts(a: &crate::batch::RolloutBatch, b: &crate::batch::RolloutBatch, what: &str) {
        assert_eq!(a.status, b.status, "{what}");
        for (name, x, y) in [("q", &a.q, &b.q), ("qd", &a.qd, &b.qd), ("torque", &a.torque, &b.torque), ("points", &a.points, &b.points), ("points_vel", &a.points_vel, &b.points_vel)] {
            assert_eq!(bits(x), bits(y), "{name}, {what}");
        }
    }

    /// Joint-spline rollouts of a ragged batch, each rope starting from its own state (some
    /// swinging hard enough to stop early), on both paths: the same bits for any thread count.
    #[test]
    fn joint_rollouts_on_the_batch_path_are_the_generic_ones() {
        use crate::batch::{simulate_joints_on, Kernels};
        use crate::ropes::SampleModels;
        use crate::RolloutOptions;
        let description = crate::ModelDescription::from_json(r#"{"limits": {"max_abs_qd": 60.0}}"#).unwrap();
        let model = WhipModel::new(description).unwrap();
        let (batch, r) = (7, model.n_rope());
        let times = [0.0, 0.2, 0.4];
        // Every path starts at the rest pose (the rope hangs from an arm at rest there).
        let mut knots = uniform(batch * times.len() * 2, 9, 0.8);
        for row in knots.chunks_mut(times.len() * 2) {
            row[..2].fill(0.0);
        }
        // Bent and swinging in the lowest bending coordinates, a different amount per sample.
        let (mut rope_q0, mut rope_qd0) = (vec![0.0; batch * r], vec![0.0; batch * r]);
        for i in 0..batch {
            rope_q0[i * r] = 0.3 * i as f64;
            rope_qd0[i * r + 1] = 2.0 - 0.6 * i as f64;
        }
        let opts = RolloutOptions::new(1e-3, 0.12, 10).unwrap();
        let shared = SampleModels::shared(&model);
        let state = (Some(&rope_q0[..]), Some(&rope_qd0[..]));
        let reference = simulate_joints_on(Kernels::Generic, &shared, &times, &knots, state, opts, Some(1)).unwrap();
        let stopped = reference.status.iter().filter(|s| matches!(s, crate::Status::Diverged { .. })).count();
        assert!(0 < stopped && stopped < batch, "{:?}", reference.status);
        for threads in [1, 2] {
            let lanes = simulate_joints_on(Kernels::Batch, &shared, &times, &knots, state, opts, Some(threads)).unwrap();
            assert_same_rollouts(&lanes, &reference, &format!("{threads} threads"));
        }
    }
}
