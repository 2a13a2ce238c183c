//! Exact derivatives against central finite differences (step 1e-6), including at the straight
//! rope (q = 0, θ = 0) where a naive |ω| derivative breaks.
mod common;

use gvs_core::batch::{self, RolloutOptions};
use gvs_core::WhipModel;

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
    let den: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    num / den.max(1e-12)
}

fn tip_at_t(model: &WhipModel, theta: &[f64], duration: f64) -> Vec<f64> {
    let opts = RolloutOptions::new(1e-3, duration, (duration / 1e-3).round() as usize).unwrap();
    let out = batch::simulate_theta(model, theta, 4, opts, Some(1)).unwrap();
    out.points[(2 * 21 - 1) * 3..2 * 21 * 3].to_vec()
}

#[test]
fn rollout_jacobian_theta_matches_finite_differences() {
    let model = WhipModel::whip20();
    let mut cases = vec![vec![0.0; 8]];
    cases.extend(common::thetas(2, 9).chunks(8).map(|c| c.to_vec()));
    for theta in &cases {
        let duration = 0.3;
        let j = batch::rollout_jacobian_theta(&model, theta, 4, 1e-3, 300, Some(1)).unwrap();
        assert!(j.status[0].is_ok());
        let h = 1e-6;
        let mut fd = vec![0.0; 24];
        for p in 0..8 {
            let (mut tp, mut tm) = (theta.clone(), theta.clone());
            tp[p] += h;
            tm[p] -= h;
            let (a, b) = (tip_at_t(&model, &tp, duration), tip_at_t(&model, &tm, duration));
            for k in 0..3 {
                fd[k * 8 + p] = (a[k] - b[k]) / (2.0 * h);
            }
        }
        let e = rel_err(&j.jac, &fd);
        assert!(e < 1e-5, "θ = {theta:?}: relative error {e:e}");
        let tip = tip_at_t(&model, theta, duration);
        assert!(rel_err(&j.tip, &tip) < 1e-14);
    }
}

#[test]
fn rollout_jacobian_joints_matches_finite_differences() {
    let model = WhipModel::whip20();
    let times: Vec<f64> = (0..6).map(|i| i as f64 * 0.04).collect();
    let u = common::uniform(12, 21);
    let knots: Vec<f64> = u.iter().enumerate().map(|(i, x)| if i < 2 { 0.0 } else { (x - 0.5) * 0.4 }).collect();
    let steps = 200;
    let opts = RolloutOptions::new(1e-3, 0.2, steps).unwrap();
    let j = batch::rollout_jacobian_joints(&model, &times, &knots, 1e-3, steps, Some(1)).unwrap();
    let tip = |v: &[f64]| {
        let out = batch::simulate_joints(&model, &times, v, None, None, opts, Some(1)).unwrap();
        out.points[(2 * 21 - 1) * 3..2 * 21 * 3].to_vec()
    };
    let h = 1e-6;
    let p = knots.len();
    let mut fd = vec![0.0; 3 * p];
    for i in 0..p {
        let (mut a, mut b) = (knots.clone(), knots.clone());
        a[i] += h;
        b[i] -= h;
        let (ta, tb) = (tip(&a), tip(&b));
        for k in 0..3 {
            fd[k * p + i] = (ta[k] - tb[k]) / (2.0 * h);
        }
    }
    let e = rel_err(&j.jac, &fd);
    assert!(e < 1e-5, "relative error {e:e}: {:?} {:?} vs {fd:?}", j.status, j.jac);
}

#[test]
fn pose_jacobians_match_finite_differences_including_the_straight_rope() {
    let model = WhipModel::whip20();
    let n = 20;
    let mut configs = vec![vec![0.0; n]];
    configs.extend(common::uniform(2 * n, 30).chunks(n).map(|c| c.iter().map(|x| (x - 0.5) * 4.0).collect::<Vec<_>>()));
    for q in &configs {
        let jp = batch::tip_position_jacobian(&model, q, None).unwrap();
        let h = 1e-6;
        let mut fd = vec![0.0; 3 * n];
        for i in 0..n {
            let (mut a, mut b) = (q.clone(), q.clone());
            a[i] += h;
            b[i] -= h;
            let (pa, pb) = (batch::tip_pose(&model, &a, None).unwrap(), batch::tip_pose(&model, &b, None).unwrap());
            for k in 0..3 {
                fd[k * n + i] = (pa[4 * k + 3] - pb[4 * k + 3]) / (2.0 * h);
            }
        }
        let e = rel_err(&jp, &fd);
        assert!(e < 1e-5, "position Jacobian relative error {e:e}");
    }
}

#[test]
fn log_error_jacobian_matches_finite_differences() {
    let model = WhipModel::whip20();
    let n = 20;
    let q: Vec<f64> = common::uniform(n, 41).iter().map(|x| (x - 0.5) * 2.0).collect();
    // A goal near the current tip pose (rotation angle well below π).
    let mut q_goal = q.clone();
    q_goal[0] += 0.3;
    q_goal[5] -= 0.5;
    let goal = batch::tip_pose(&model, &q_goal, None).unwrap();
    let (delta, jac) = batch::tip_log_error(&model, &q, &goal, None).unwrap();
    let h = 1e-6;
    let mut fd = vec![0.0; 6 * n];
    for i in 0..n {
        let (mut a, mut b) = (q.clone(), q.clone());
        a[i] += h;
        b[i] -= h;
        let (da, db) = (batch::tip_log_error(&model, &a, &goal, None).unwrap().0, batch::tip_log_error(&model, &b, &goal, None).unwrap().0);
        for k in 0..6 {
            fd[k * n + i] = (da[k] - db[k]) / (2.0 * h);
        }
    }
    assert!(delta.iter().any(|d| d.abs() > 1e-3));
    let e = rel_err(&jac, &fd);
    assert!(e < 1e-5, "log-error Jacobian relative error {e:e}");
    // At the goal itself the error vanishes.
    let (d0, _) = batch::tip_log_error(&model, &q_goal, &goal, None).unwrap();
    assert!(d0.iter().all(|d| d.abs() < 1e-10), "{d0:?}");
}
