//! Batched entry points: thread-count independence, shapes, error messages, consistency between
//! the actuation modes.
mod common;

use gvs_core::batch::{self, RolloutOptions};
use gvs_core::WhipModel;

#[test]
fn results_are_identical_on_one_and_two_threads() {
    let model = WhipModel::whip20();
    let theta = common::thetas(6, 3);
    let opts = RolloutOptions::new(1e-3, 0.3, 10).unwrap();
    let a = batch::simulate_theta(&model, &theta, 4, opts, Some(1)).unwrap();
    let b = batch::simulate_theta(&model, &theta, 4, opts, Some(2)).unwrap();
    assert_eq!(a, b);
    let ja = batch::rollout_jacobian_theta(&model, &theta[..16], 4, 1e-3, 200, Some(1)).unwrap();
    let jb = batch::rollout_jacobian_theta(&model, &theta[..16], 4, 1e-3, 200, Some(2)).unwrap();
    assert_eq!(ja, jb);
}

/// A Jacobian batch too small to fill its lanes and threads spreads each sample's tangents
/// over several rollouts or lanes (`tangent::HALF` columns each, or one per lane): batches of 1
/// to 9 samples, every path and 1 to 3 threads, all the bits of `tangent::rollout_tip_jacobian`
/// (each sample alone, in chunks of 8 tangents).
#[test]
fn jacobians_split_across_threads_keep_their_bits() {
    use gvs_core::batch::Kernels;
    use gvs_core::ropes::SampleModels;
    use gvs_core::tangent::{rollout_tip_jacobian, PathParams};
    let model = WhipModel::whip20();
    let models = SampleModels::shared(&model);
    // θ of 4 segments (8 parameters: one chunk, or two halves) and of 6 (12: a chunk and a
    // partial one of 4 columns, or three halves).
    let theta4 = common::thetas(9, 5);
    let theta6: Vec<f64> = common::uniform(9 * 12, 6).iter().map(|u| 1.5 * (2.0 * u - 1.0)).collect();
    for (segments, theta) in [(4, &theta4), (6, &theta6)] {
        for b in [1, 2, 5, 9] {
            let theta = &theta[..2 * segments * b];
            // The reference: each sample alone, its chunks of 8 tangents one after the other.
            let opts = RolloutOptions::new(1e-3, 120.0 * 1e-3, 120).unwrap();
            let per_sample: Vec<_> = theta.chunks(2 * segments).map(|t| rollout_tip_jacobian(&model, PathParams::Theta { theta: t, segments }, &opts)).collect();
            let want = batch::TipJacobian {
                tip: per_sample.iter().flat_map(|s| s.1).collect(),
                jac: per_sample.iter().flat_map(|s| s.2.iter().copied()).collect(),
                status: per_sample.iter().map(|s| s.0.clone()).collect(),
            };
            for kernels in [Kernels::Generic, Kernels::Auto, Kernels::Batch] {
                for threads in [1, 2, 3] {
                    let got = batch::rollout_jacobian_theta_on(kernels, &models, theta, segments, 1e-3, 120, Some(threads)).unwrap();
                    let case = format!("{segments} segments, B = {b}, {kernels:?}, {threads} threads");
                    assert_eq!(got.status, want.status, "{case}");
                    let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&got.tip), bits(&want.tip), "tips, {case}");
                    assert_eq!(bits(&got.jac), bits(&want.jac), "Jacobians, {case}");
                }
            }
        }
    }
}

#[test]
fn shapes_and_frames() {
    let model = WhipModel::whip20();
    let theta = common::thetas(3, 4);
    let opts = RolloutOptions::new(1e-3, 0.5, 10).unwrap();
    let out = batch::simulate_theta(&model, &theta, 4, opts, None).unwrap();
    assert_eq!(out.t.len(), 51);
    assert!((out.t[50] - 0.5).abs() < 1e-12);
    assert_eq!(out.q.len(), 3 * 51 * 20);
    assert_eq!(out.points.len(), 3 * 51 * 21 * 3);
    assert!(out.status.iter().all(|s| s.is_ok()));
    // The last output point is the tip pose of the recorded q.
    let q_end = &out.q[(51 - 1) * 20..51 * 20];
    let pose = batch::tip_pose(&model, q_end, None).unwrap();
    let tip = &out.points[(51 * 21 - 1) * 3..51 * 21 * 3];
    for k in 0..3 {
        assert!((pose[4 * k + 3] - tip[k]).abs() < 1e-14);
    }
    // At t = 0 everything is at rest, the rope hanging straight.
    assert!(out.q[..20].iter().all(|&v| v == 0.0));
    assert!((out.points[20 * 3 + 2] + 1.0).abs() < 1e-14);
}

#[test]
fn errors_name_the_argument_expected_and_given() {
    let model = WhipModel::whip20();
    let opts = RolloutOptions::new(1e-3, 0.5, 1).unwrap();
    let e = batch::simulate_theta(&model, &[0.0; 7], 4, opts, None).unwrap_err().to_string();
    assert!(e.contains("theta") && e.contains("(B, 2, 4)") && e.contains("7 values"), "{e}");
    let mut theta = vec![0.0; 8];
    theta[3] = f64::NAN;
    let e = batch::simulate_theta(&model, &theta, 4, opts, None).unwrap_err().to_string();
    assert!(e.contains("theta") && e.contains("finite") && e.contains("NaN"), "{e}");
    let e = RolloutOptions::new(0.0, 0.5, 1).unwrap_err().to_string();
    assert!(e.contains("dt") && e.contains("> 0"), "{e}");
    let e = RolloutOptions::new(1e-3, 0.5005, 1).unwrap_err().to_string();
    assert!(e.contains("duration") && e.contains("whole number"), "{e}");
    let e = RolloutOptions::new(1e-3, 0.5, 7).unwrap_err().to_string();
    assert!(e.contains("record_every"), "{e}");
    let e = batch::simulate_theta(&model, &[0.0; 8], 4, opts, Some(0)).unwrap_err().to_string();
    assert!(e.contains("threads"), "{e}");
    let e = batch::tip_pose(&model, &[0.0; 19], None).unwrap_err().to_string();
    assert!(e.contains("q") && e.contains("(B, 20)"), "{e}");
}

#[test]
fn joint_spline_replays_a_theta_rollout() {
    // Feed the joint angles of a θ rollout, at every step, as spline knots: same tip(T).
    let model = WhipModel::whip20();
    let theta = common::thetas(2, 5);
    let opts = RolloutOptions::new(1e-3, 0.5, 1).unwrap();
    let a = batch::simulate_theta(&model, &theta, 4, opts, None).unwrap();
    let f = opts.n_frames();
    let mut knots = Vec::new();
    for b in 0..2 {
        for k in 0..f {
            knots.extend_from_slice(&a.q[(b * f + k) * 20..(b * f + k) * 20 + 2]);
        }
    }
    let s = batch::simulate_joints(&model, &a.t, &knots, None, None, opts, None).unwrap();
    for b in 0..2 {
        let i = ((b * f + f - 1) * 21 + 20) * 3;
        let d: f64 = (0..3).map(|c| (a.points[i + c] - s.points[i + c]).powi(2)).sum::<f64>().sqrt();
        assert!(d < 1e-3, "sample {b}: tip(T) differs by {d} m");
    }
}

#[test]
fn torque_mode_replays_the_prescribed_torques() {
    // The joint torques a θ rollout needs, fed back as inputs, reproduce its motion, on both
    // paths.
    use gvs_core::batch::Kernels;
    use gvs_core::ropes::SampleModels;
    let model = WhipModel::whip20();
    let theta = common::thetas(1, 6);
    let opts = RolloutOptions::new(1e-3, 0.3, 1).unwrap();
    let a = batch::simulate_theta(&model, &theta, 4, opts, None).unwrap();
    for kernels in [Kernels::Generic, Kernels::Batch] {
        let s = batch::simulate_torques_on(kernels, &SampleModels::shared(&model), &a.t, &a.torque, (None, None), opts, None).unwrap();
        let f = opts.n_frames();
        for k in [f / 2, f - 1] {
            for j in 0..2 {
                let (x, y) = (a.q[k * 20 + j], s.q[k * 20 + j]);
                assert!((x - y).abs() < 1e-3, "{kernels:?}, frame {k} joint {j}: {x} vs {y}");
            }
            let i = (k * 21 + 20) * 3;
            let d: f64 = (0..3).map(|c| (a.points[i + c] - s.points[i + c]).powi(2)).sum::<f64>().sqrt();
            assert!(d < 5e-3, "{kernels:?}, frame {k}: tip differs by {d} m");
        }
    }
}

#[test]
fn inverse_dynamics_batch_and_its_jacobian() {
    let model = WhipModel::whip20();
    let n = model.ndof();
    let b = 2;
    let at = |k: usize, scale: f64| -> Vec<f64> { (0..b * n).map(|i| scale * ((i * 7 + k * 13) as f64 * 0.37).sin()).collect() };
    let (q, qd, qdd) = (at(0, 0.3), at(1, 2.0), at(2, 20.0));
    let tau = batch::inverse_dynamics(&model, &q, &qd, &qdd, Some(2)).unwrap();
    let (tau2, jac) = batch::inverse_dynamics_jacobian(&model, &q, &qd, &qdd, Some(1)).unwrap();
    assert_eq!(tau.len(), b * n);
    assert_eq!(jac.len(), b * n * 3 * n);
    for (a, c) in tau.iter().zip(&tau2) {
        assert!((a - c).abs() <= 1e-12 * a.abs().max(1.0));
    }
    // ID is linear in q̈ with the mass matrix as its coefficient.
    let mass = batch::mass_matrix(&model, &q, None).unwrap();
    let scale = mass.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for s in 0..b {
        for r in 0..n {
            for c in 0..n {
                let d = jac[(s * n + r) * 3 * n + 2 * n + c] - mass[(s * n + r) * n + c];
                assert!(d.abs() <= 1e-10 * scale, "sample {s}, row {r}, column {c}: {d}");
            }
        }
    }
    // Bad input names the argument.
    let err = batch::inverse_dynamics(&model, &q, &qd[..n], &qdd, None).unwrap_err();
    assert!(err.to_string().contains("qd"), "{err}");
}
