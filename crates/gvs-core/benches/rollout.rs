//! Criterion benchmarks of the kernels and rollouts on the whip20 system of `docs/benchmark.md`
//! (dt = 1 ms, T = 0.5 s). Run: `cargo bench -p gvs-core`.
//!
//! Names carry the sizes. Inputs are seeded and fixed so runs are comparable.
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use std::hint::black_box;

use gvs_core::actuation::FilteredSteps;
use gvs_core::batch::{rollout_jacobian_theta, rollout_jacobian_theta_on, rope_jacobian_theta, simulate_theta, Kernels, RolloutOptions};
use gvs_core::dynamics::{assemble, Workspace};
use gvs_core::integrate::{rollout, Prescribed};
use gvs_core::kinematics::tip_jacobian;
use gvs_core::lie::V6;
use gvs_core::rnea::{rnea, RneaWorkspace};
use gvs_core::ropes::SampleModels;
use gvs_core::scalar::Dual;
use gvs_core::{ModelDescription, WhipModel};

/// θ samples from the sampling box of `docs/benchmark.md` (Actions) by a fixed LCG (no RNG crate
/// needed).
fn thetas(batch: usize, seed: u64) -> Vec<f64> {
    let mut s = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut u = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let pi = std::f64::consts::PI;
    let mut out = Vec::with_capacity(batch * 8);
    for _ in 0..batch {
        for _ in 0..4 {
            out.push(-pi + 2.0 * pi * u());
        }
        for _ in 0..4 {
            out.push(-pi / 2.0 + 0.75 * pi * u());
        }
    }
    out
}

fn bench(c: &mut Criterion) {
    let model = WhipModel::whip20();
    let n = model.ndof();
    let theta = thetas(64, 1);
    let opts = RolloutOptions::new(1e-3, 0.5, 10).unwrap();

    // One evaluation of M(q) and F(q, q̇) at a mid-rollout state.
    let batch = simulate_theta(&model, &theta[..8], 4, opts, Some(1)).unwrap();
    let q = batch.q[25 * n..26 * n].to_vec();
    let qd = batch.qd[25 * n..26 * n].to_vec();
    let mut ws = Workspace::<f64>::new(&model);
    c.bench_function("generalized_forces/n=20", |b| b.iter(|| assemble(&model, &mut ws, black_box(&q), black_box(&qd))));

    // The same evaluation on the batch path for 64 states of the recorded rollout (8 groups of
    // 8 lanes on AVX-512): the time per sample is this over 64.
    let lanes = gvs_core::lanes::lane_count();
    let frames = batch.q.len() / n;
    let states = |x: &[f64]| (0..64).flat_map(|i| x[(i % frames) * n..(i % frames + 1) * n].to_vec()).collect::<Vec<f64>>();
    let (qs, qds) = (states(&batch.q), states(&batch.qd));
    let (mut mass_l, mut force_l) = (vec![0.0; 64 * n * n], vec![0.0; 64 * n]);
    c.bench_function(&format!("generalized_forces_lanes/n=20/B=64/lanes={lanes}"), |b| {
        b.iter(|| gvs_core::lanes::mass_and_force(&model, black_box(&qs), black_box(&qds), &mut mass_l, &mut force_l))
    });

    let ld = gvs_core::gram::padded_width(n);
    let rows: Vec<f64> = (0..156 * ld).map(|i| if i % ld < n { (i % 7) as f64 * 0.1 } else { 0.0 }).collect();
    let mut gram = vec![0.0; n * n];
    c.bench_function("gram/156x20", |b| b.iter(|| gvs_core::gram::gram_upper(black_box(&rows), 156, n, &mut gram)));

    // The inverse dynamics behind the tangents: f64, and with 8 dual tangents.
    let qdd: Vec<f64> = (0..n).map(|i| 0.5 * ((i % 5) as f64 - 2.0)).collect();
    let mut id64 = RneaWorkspace::new();
    let mut tau = vec![0.0; n];
    c.bench_function("rnea/n=20", |b| b.iter(|| rnea(&model, &mut id64, black_box(&q), &qd, &qdd, &mut tau)));
    let dual = |x: &[f64], k: usize| -> Vec<Dual<8>> { x.iter().enumerate().map(|(i, &v)| Dual { re: v, eps: std::array::from_fn(|e| 0.1 * ((i + e * k) % 3) as f64) }).collect() };
    let (qx, qdx, qddx) = (dual(&q, 1), dual(&qd, 2), dual(&qdd, 3));
    let mut id8 = RneaWorkspace::new();
    let mut tau8 = vec![Dual::constant(0.0); n];
    c.bench_function("rnea/n=20/tangents=8", |b| b.iter(|| rnea(&model, &mut id8, black_box(&qx), &qdx, &qddx, &mut tau8)));

    let mut jac = vec![V6::zeros(); n];
    c.bench_function("tip_fk_jacobian/n=20", |b| b.iter(|| tip_jacobian(&model, black_box(&q), &mut jac)));
    c.bench_function("tip_fk/n=20", |b| b.iter(|| gvs_core::kinematics::tip_pose(&model, black_box(&q))));
    let mut carried = gvs_core::kinematics::Jacobian::zeros(n);
    c.bench_function("walk_dynamics_grid/jacobian", |b| {
        b.iter(|| gvs_core::kinematics::walk(&model, gvs_core::kinematics::Grid::Dynamics, black_box(&q), &qd, Some(&mut carried), |_, _, _| {}))
    });
    c.bench_function("walk_dynamics_grid/no_jacobian", |b| {
        b.iter(|| gvs_core::kinematics::walk(&model, gvs_core::kinematics::Grid::Dynamics, black_box(&q), &qd, None, |_, _, _| {}))
    });

    // One 0.5 s rollout (500 RK4 steps), no recording: the integrator alone.
    let path = FilteredSteps::new(&theta[..8], 2, 4, 0.5, model.description.actuation.filter_bandwidth);
    let x0 = vec![0.0; 2 * model.n_rope()];
    c.bench_function("rollout/T=0.5s/dt=1ms", |b| {
        b.iter(|| {
            let mut sys = Prescribed::new(&model, &mut ws, &path);
            rollout(&mut sys, &model, black_box(&x0), &opts, |_, _, _, _, _| {})
        })
    });

    // The same rollout with 8 forward-mode tangents (d/dθ).
    let mut group = c.benchmark_group("rollout_tangents");
    group.sample_size(10);
    group.bench_function("T=0.5s/tangents=8", |b| b.iter(|| rollout_jacobian_theta(&model, black_box(&theta[..8]), 4, 1e-3, 500, Some(1)).unwrap()));
    // A batch of 8 on one thread on each path: the batch path's tangents (two groups of lanes on
    // AVX2, one on AVX-512) against the generic path's, one sample at a time.
    let shared = SampleModels::shared(&model);
    for (name, kernels) in [("batch", Kernels::Batch), ("generic", Kernels::Generic)] {
        group.bench_function(format!("B=8/T=0.5s/tangents=8/{name}"), |b| {
            b.iter(|| rollout_jacobian_theta_on(kernels, &shared, black_box(&theta[..64]), 4, 1e-3, 500, Some(1)).unwrap())
        });
    }
    // d tip(t_k) / d log(L, ρ, E, η) at the 51 frames: 4 tangents, plus the tip walk per frame.
    let recorded = RolloutOptions::new(1e-3, 0.5, 10).unwrap();
    group.bench_function("T=0.5s/rope_params=4", |b| b.iter(|| rope_jacobian_theta(&shared, black_box(&theta[..8]), 4, recorded, Some(1)).unwrap()));
    group.finish();

    // Building a model, what a per-sample rope costs (`SampleModels::with_ropes`): the quadrature,
    // the basis at every Magnus and output point, K and D.
    let description = ModelDescription::default();
    c.bench_function("model_build/whip20", |b| b.iter(|| WhipModel::new(black_box(description.clone())).unwrap()));

    // A batch of 64 recorded rollouts (51 frames) on 1 and 2 threads.
    let mut group = c.benchmark_group("simulate_batch");
    group.sample_size(10);
    for threads in [1, 2] {
        group.bench_with_input(BenchmarkId::new("B=64/T=0.5s/threads", threads), &threads, |b, &t| {
            b.iter(|| simulate_theta(&model, black_box(&theta), 4, opts, Some(t)).unwrap())
        });
        // The generic path, one sample at a time per thread (the reference of the batch path,
        // and what simulate_theta runs on the baseline instruction set).
        let shared = SampleModels::shared(&model);
        group.bench_with_input(BenchmarkId::new("B=64/T=0.5s/generic/threads", threads), &threads, |b, &t| {
            b.iter(|| gvs_core::batch::simulate_theta_on(gvs_core::batch::Kernels::Generic, &shared, black_box(&theta), 4, opts, Some(t)).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
