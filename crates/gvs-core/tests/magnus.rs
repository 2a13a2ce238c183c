//! The rope kinematics converge at 4th order in the Magnus step length.
use gvs_core::batch;
use gvs_core::{ModelDescription, WhipModel};

fn tip_with_steps(q: &[f64], steps: usize) -> [f64; 3] {
    let mut d = ModelDescription::default();
    d.rope.output_points = 2;
    d.rope.output_substeps = steps;
    let model = WhipModel::new(d).unwrap();
    let pose = batch::tip_pose(&model, q, None).unwrap();
    [pose[3], pose[7], pose[11]]
}

#[test]
fn magnus_tip_error_falls_at_fourth_order() {
    // A strongly varying curvature field: every Legendre mode excited, ~2 turns of bending.
    let mut q = vec![0.0; 20];
    for k in 0..9 {
        q[2 + k] = 3.0 * (1.0 - 0.1 * k as f64) * if k % 2 == 0 { 1.0 } else { -1.0 };
        q[11 + k] = 2.0 * (0.5 + 0.05 * k as f64);
    }
    let exact = tip_with_steps(&q, 1024);
    let err = |s: usize| {
        let t = tip_with_steps(&q, s);
        (0..3).map(|k| (t[k] - exact[k]).powi(2)).sum::<f64>().sqrt()
    };
    let errors: Vec<f64> = [16, 32, 64].iter().map(|&s| err(s)).collect();
    for w in errors.windows(2) {
        let ratio = w[0] / w[1];
        assert!(ratio > 13.0 && ratio < 20.0, "errors {errors:?}: ratio {ratio} is not ≈ 2⁴");
    }
}
