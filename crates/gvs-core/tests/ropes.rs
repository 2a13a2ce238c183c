//! Per-sample ropes and rope-parameter tangents: a batch on per-sample models equals per-model
//! single calls bit for bit, on any thread count, and the exact d tip / d log p agrees with
//! centred differences of the plain f64 rollout on rebuilt models.
mod common;

use gvs_core::batch::{self, RolloutOptions};
use gvs_core::ropes::{SampleModels, N_ROPE_PARAMS, ROPE_PARAMS};
use gvs_core::{ModelDescription, WhipModel};

/// Four ropes around the benchmark's (length, density, E, η), one the benchmark's own.
fn ropes() -> Vec<f64> {
    vec![
        1.0, 1100.0, 1e6, 1e3, //
        0.8, 1400.0, 2e6, 5e2, //
        1.3, 900.0, 6e5, 2e3, //
        1.1, 1100.0, 1e6, 0.0,
    ]
}

/// The base model with rope parameter `name` set to `value`.
fn with_param(base: &ModelDescription, name: &str, value: f64) -> ModelDescription {
    let mut d = base.clone();
    match name {
        "length" => d.rope.length = value,
        "density" => d.rope.density = value,
        "youngs_modulus" => d.rope.youngs_modulus = value,
        "damping" => d.rope.damping = value,
        _ => unreachable!(),
    }
    d
}

/// The model of row `i` of [`ropes`], built directly.
fn model_of_row(base: &WhipModel, ropes: &[f64], i: usize) -> WhipModel {
    let mut d = base.description.clone();
    for (k, name) in ROPE_PARAMS.iter().enumerate() {
        d = with_param(&d, name, ropes[i * N_ROPE_PARAMS + k]);
    }
    WhipModel::new(d).unwrap()
}

#[test]
fn a_per_sample_batch_equals_single_model_calls_bit_for_bit_on_any_thread_count() {
    let base = WhipModel::whip20();
    let ropes = ropes();
    let b = ropes.len() / N_ROPE_PARAMS;
    let theta = common::thetas(b, 17);
    let models = SampleModels::with_ropes(&base, Some(&ropes), b).unwrap();
    let opts = RolloutOptions::new(1e-3, 0.2, 10).unwrap();
    let batch1 = batch::simulate_theta_models(&models, &theta, 4, opts, Some(1)).unwrap();
    let batch2 = batch::simulate_theta_models(&models, &theta, 4, opts, Some(2)).unwrap();
    assert_eq!(batch1, batch2);
    let jac1 = batch::rollout_jacobian_theta_models(&models, &theta, 4, 1e-3, 100, Some(1)).unwrap();
    assert_eq!(jac1, batch::rollout_jacobian_theta_models(&models, &theta, 4, 1e-3, 100, Some(2)).unwrap());
    let rope1 = batch::rope_jacobian_theta(&models, &theta, 4, opts, Some(1)).unwrap();
    assert_eq!(rope1, batch::rope_jacobian_theta(&models, &theta, 4, opts, Some(2)).unwrap());

    let times: Vec<f64> = (0..5).map(|k| k as f64 * 0.05).collect();
    let knots: Vec<f64> = common::uniform(b * 5 * 2, 3).iter().map(|u| u - 0.5).collect();
    let joints1 = batch::simulate_joints_models(&models, &times, &knots, None, None, opts, Some(1)).unwrap();
    assert_eq!(joints1, batch::simulate_joints_models(&models, &times, &knots, None, None, opts, Some(2)).unwrap());
    let knots_jac1 = batch::rollout_jacobian_joints_models(&models, &times, &knots, 1e-3, 100, Some(1)).unwrap();
    assert_eq!(knots_jac1, batch::rollout_jacobian_joints_models(&models, &times, &knots, 1e-3, 100, Some(2)).unwrap());
    let knots_rope1 = batch::rope_jacobian_joints(&models, &times, &knots, opts, Some(1)).unwrap();
    assert_eq!(knots_rope1, batch::rope_jacobian_joints(&models, &times, &knots, opts, Some(2)).unwrap());
    let torques: Vec<f64> = knots.iter().map(|x| 3.0 * x).collect();
    let torque1 = batch::simulate_torques_models(&models, &times, &torques, None, None, opts, Some(1)).unwrap();
    assert_eq!(torque1, batch::simulate_torques_models(&models, &times, &torques, None, None, opts, Some(2)).unwrap());

    let (f, n, p) = (opts.n_frames(), base.ndof(), base.n_points());
    for i in 0..b {
        let model = model_of_row(&base, &ropes, i);
        let th = &theta[i * 8..(i + 1) * 8];
        let one = batch::simulate_theta(&model, th, 4, opts, Some(1)).unwrap();
        assert_eq!(one.q, batch1.q[i * f * n..(i + 1) * f * n], "sample {i}");
        assert_eq!(one.points, batch1.points[i * f * p * 3..(i + 1) * f * p * 3], "sample {i}");
        let j = batch::rollout_jacobian_theta(&model, th, 4, 1e-3, 100, Some(1)).unwrap();
        assert_eq!(j.jac, jac1.jac[i * 24..(i + 1) * 24], "sample {i}");
        let r = batch::rope_jacobian_theta(&SampleModels::shared(&model), th, 4, opts, Some(1)).unwrap();
        assert_eq!((r.tip, r.jac), (rope1.tip[i * f * 3..(i + 1) * f * 3].to_vec(), rope1.jac[i * f * 12..(i + 1) * f * 12].to_vec()));
        let kv = &knots[i * 10..(i + 1) * 10];
        let s = batch::simulate_joints(&model, &times, kv, None, None, opts, Some(1)).unwrap();
        assert_eq!(s.q, joints1.q[i * f * n..(i + 1) * f * n], "sample {i}");
        let j = batch::rollout_jacobian_joints(&model, &times, kv, 1e-3, 100, Some(1)).unwrap();
        assert_eq!(j.jac, knots_jac1.jac[i * 30..(i + 1) * 30], "sample {i}");
        let r = batch::rope_jacobian_joints(&SampleModels::shared(&model), &times, kv, opts, Some(1)).unwrap();
        assert_eq!(r.jac, knots_rope1.jac[i * f * 12..(i + 1) * f * 12], "sample {i}");
        let tips_s: Vec<f64> = (0..f).flat_map(|k| s.points[(k * p + p - 1) * 3..(k * p + p) * 3].to_vec()).collect();
        assert_eq!(tips_s, knots_rope1.tip[i * f * 3..(i + 1) * f * 3], "sample {i}");
        let t = batch::simulate_torques(&model, &times, &torques[i * 10..(i + 1) * 10], None, None, opts, Some(1)).unwrap();
        assert_eq!(t.q, torque1.q[i * f * n..(i + 1) * f * n], "sample {i}");
        // The tangent rollout's values are those of the plain rollout.
        let tips: Vec<f64> = (0..f).flat_map(|k| one.points[(k * p + p - 1) * 3..(k * p + p) * 3].to_vec()).collect();
        assert_eq!(tips, rope1.tip[i * f * 3..(i + 1) * f * 3], "sample {i}");
    }
    // Row 0 is the base rope: the same bits as the shared model.
    let shared = batch::simulate_theta(&base, &theta[..8], 4, opts, Some(1)).unwrap();
    assert_eq!(shared.q, batch1.q[..f * n]);
}

#[test]
fn rope_errors_name_the_row_the_field_and_the_batch() {
    let base = WhipModel::whip20();
    let mut ropes = ropes();
    ropes[3 * 4 + 1] = -1.0;
    let e = SampleModels::with_ropes(&base, Some(&ropes), 4).unwrap_err().to_string();
    assert_eq!(e, "ropes[3].density: expected a finite positive number, got -1");
    let models = SampleModels::with_ropes(&base, Some(&self::ropes()), 4).unwrap();
    let opts = RolloutOptions::new(1e-3, 0.01, 1).unwrap();
    let e = batch::simulate_theta_models(&models, &common::thetas(3, 1), 4, opts, None).unwrap_err().to_string();
    assert!(e.contains("ropes") && e.contains("B = 3") && e.contains("4 rows"), "{e}");
}

/// tip(t_k) (F, 3) of the plain f64 rollout of `theta` on `model`.
fn tips(model: &WhipModel, theta: &[f64], opts: RolloutOptions) -> Vec<f64> {
    let out = batch::simulate_theta(model, theta, 4, opts, Some(1)).unwrap();
    let p = model.n_points();
    (0..opts.n_frames()).flat_map(|k| out.points[(k * p + p - 1) * 3..(k * p + p) * 3].to_vec()).collect()
}

/// Centred differences of tip(t_k) by log p (F, 3, 4), step `h` in log p.
fn finite_differences(model: &WhipModel, theta: &[f64], opts: RolloutOptions, h: f64) -> Vec<f64> {
    let f = opts.n_frames();
    let mut fd = vec![0.0; f * 3 * N_ROPE_PARAMS];
    let d = &model.description;
    let values = [d.rope.length, d.rope.density, d.rope.youngs_modulus, d.rope.damping];
    for (k, name) in ROPE_PARAMS.iter().enumerate() {
        let at = |s: f64| tips(&WhipModel::new(with_param(d, name, values[k] * s)).unwrap(), theta, opts);
        let (plus, minus) = (at(h.exp()), at((-h).exp()));
        for i in 0..3 * f {
            fd[i * N_ROPE_PARAMS + k] = (plus[i] - minus[i]) / (2.0 * h);
        }
    }
    fd
}

/// max over the parameters of ‖exact − fd‖ / ‖fd‖ over all frames and components.
fn worst_column_error(exact: &[f64], fd: &[f64]) -> [f64; N_ROPE_PARAMS] {
    std::array::from_fn(|k| {
        let col = |v: &[f64]| v.iter().skip(k).step_by(N_ROPE_PARAMS).copied().collect::<Vec<_>>();
        let (a, b) = (col(exact), col(fd));
        let num = a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
        num / b.iter().map(|y| y * y).sum::<f64>().sqrt().max(1e-300)
    })
}

#[test]
fn rope_jacobian_matches_finite_differences_on_each_samples_rope() {
    // Step h = 1e-4 in log p: the study below measures the truncation error falling as h² (6.7e-8
    // for the length at 1e-4, 6.7e-6 at 1e-3) and rounding taking over below 1e-5 (errors grow
    // again as 1/h). At 1e-4 the FD error is truncation, ≤ 8e-8 here, and does not depend on the
    // rounding of the instruction set; 1e-6 leaves a margin of 15 over it.
    let base = WhipModel::whip20();
    let ropes = ropes();
    let b = ropes.len() / N_ROPE_PARAMS;
    let theta = common::thetas(b, 9);
    let models = SampleModels::with_ropes(&base, Some(&ropes), b).unwrap();
    let opts = RolloutOptions::new(1e-3, 0.3, 30).unwrap();
    let exact = batch::rope_jacobian_theta(&models, &theta, 4, opts, Some(2)).unwrap();
    let per = opts.n_frames() * 3 * N_ROPE_PARAMS;
    // The last row is undamped: its η column is 0 and is skipped.
    for i in 0..b {
        let fd = finite_differences(&models.get(i), &theta[i * 8..(i + 1) * 8], opts, 1e-4);
        let e = worst_column_error(&exact.jac[i * per..(i + 1) * per], &fd);
        let checked = if ropes[i * N_ROPE_PARAMS + 3] == 0.0 { 3 } else { 4 };
        println!("sample {i}: relative errors {ROPE_PARAMS:?} = {:?}", e.map(|x| format!("{x:.2e}")));
        for k in 0..checked {
            assert!(e[k] < 1e-6, "sample {i}, d tip / d log {}: relative error {:e}", ROPE_PARAMS[k], e[k]);
        }
        if checked == 3 {
            assert!(exact.jac[i * per..(i + 1) * per].iter().skip(3).step_by(N_ROPE_PARAMS).all(|&x| x == 0.0));
        }
    }
}

#[test]
fn rope_jacobian_of_joint_splines_matches_finite_differences() {
    // As above, for a joint path given as spline knots. This faster motion has a larger third
    // derivative: the FD error was measured at 1.6e-4 / 1.5e-5 / 1.6e-6 / 1.5e-7 / 1.7e-8 for
    // h = 1e-3 / 3e-4 / 1e-4 / 3e-5 / 1e-5 (the length column, the largest; exactly h²), with
    // rounding ≈ 1e-8 at 1e-5 and growing as 1/h below. h = 2e-5: truncation ≈ 7e-8, rounding
    // ≈ 5e-9, 1e-6 a margin of 15.
    let model = WhipModel::new(with_param(&ModelDescription::default(), "length", 0.9)).unwrap();
    let times: Vec<f64> = (0..6).map(|i| i as f64 * 0.04).collect();
    let knots: Vec<f64> = common::uniform(12, 5).iter().enumerate().map(|(i, x)| if i < 2 { 0.0 } else { (x - 0.5) * 0.8 }).collect();
    let opts = RolloutOptions::new(1e-3, 0.2, 50).unwrap();
    let exact = batch::rope_jacobian_joints(&SampleModels::shared(&model), &times, &knots, opts, Some(1)).unwrap();
    assert!(exact.status[0].is_ok(), "{}", exact.status[0]);
    let p = model.n_points();
    let tips = |m: &WhipModel| -> Vec<f64> {
        let out = batch::simulate_joints(m, &times, &knots, None, None, opts, Some(1)).unwrap();
        (0..opts.n_frames()).flat_map(|k| out.points[(k * p + p - 1) * 3..(k * p + p) * 3].to_vec()).collect()
    };
    let d = &model.description;
    let values = [d.rope.length, d.rope.density, d.rope.youngs_modulus, d.rope.damping];
    let h: f64 = 2e-5;
    let mut fd = vec![0.0; exact.jac.len()];
    for (k, name) in ROPE_PARAMS.iter().enumerate() {
        let (plus, minus) = (tips(&WhipModel::new(with_param(d, name, values[k] * h.exp())).unwrap()), tips(&WhipModel::new(with_param(d, name, values[k] * (-h).exp())).unwrap()));
        for i in 0..plus.len() {
            fd[i * N_ROPE_PARAMS + k] = (plus[i] - minus[i]) / (2.0 * h);
        }
    }
    let e = worst_column_error(&exact.jac, &fd);
    println!("joint spline: relative errors {ROPE_PARAMS:?} = {:?}", e.map(|x| format!("{x:.2e}")));
    assert!(e.iter().all(|&x| x < 1e-6), "{e:?}");
}

#[test]
fn only_the_ratios_to_the_density_matter_with_prescribed_joints() {
    // ID_r is homogeneous of degree 1 in (ρ, E, η), so scaling all three leaves the motion
    // unchanged: the three columns sum to zero up to the rounding of the linearised solve, whose
    // residual ID_r(q̈_r) ≈ 1e-16 relative drives the summed tangent (seen: 4e-14 of the columns).
    let base = WhipModel::whip20();
    let opts = RolloutOptions::new(1e-3, 0.5, 50).unwrap();
    let theta = common::thetas(3, 23);
    let exact = batch::rope_jacobian_theta(&SampleModels::shared(&base), &theta, 4, opts, Some(2)).unwrap();
    let (mut worst, mut scale) = (0.0f64, 0.0f64);
    for row in exact.jac.chunks_exact(N_ROPE_PARAMS) {
        worst = worst.max((row[1] + row[2] + row[3]).abs());
        scale = scale.max(row[1].abs()).max(row[2].abs());
    }
    println!("|Σ ρ, E, η columns| ≤ {worst:.3e} m against columns up to {scale:.3e} m");
    assert!(scale > 1e-2 && worst < 1e-11 * scale, "{worst:e} against {scale:e}");
}

#[test]
#[ignore = "a study: prints the FD error against the step (cargo test --release --test ropes -- --ignored --nocapture)"]
fn finite_difference_step_study() {
    let base = WhipModel::whip20();
    let opts = RolloutOptions::new(1e-3, 0.3, 30).unwrap();
    for theta in common::thetas(2, 9).chunks(8) {
        let exact = batch::rope_jacobian_theta(&SampleModels::shared(&base), theta, 4, opts, Some(1)).unwrap();
        for h in [1e-3, 1e-4, 1e-5, 1e-6, 1e-7] {
            let e = worst_column_error(&exact.jac, &finite_differences(&base, theta, opts, h));
            println!("h = {h:e}: relative errors {ROPE_PARAMS:?} = {:?}", e.map(|x| format!("{x:.2e}")));
        }
    }
}
