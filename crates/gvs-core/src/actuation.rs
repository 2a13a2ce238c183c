//! Joint paths `t ↦ (q_j, q̇_j, q̈_j)` for prescribed-joint rollouts, and torque inputs.
//!
//! Both kinds are linear in their parameters (θ or knot values) with weights that depend only on
//! time, so evaluating them on dual parameters gives exact derivatives for free.

use crate::error::{Error, Result};
use crate::scalar::Real;

/// A prescribed motion of the `m` arm joints.
pub trait JointPath<T: Real> {
    /// Writes `q_j(t)`, `q̇_j(t)`, `q̈_j(t)` (each dim m).
    fn eval(&self, t: f64, q: &mut [T], qd: &mut [T], qdd: &mut [T]);
}

/// The θ action of the benchmark (paper §4.1): row `j` of θ holds joint `j`'s set points for `S`
/// equal segments of the horizon `T_h`; each joint follows the response of the critically damped
/// third-order filter `ω³ / (s + ω)³` to that piecewise-constant reference, from rest at 0.
///
/// With the reference written as steps `Δ_k = θ_k − θ_{k−1}` (θ₋₁ = 0) at `t_k = k T_h / S`, and
/// `τ = t − t_k`, `x = ω τ`, each step contributes
/// ```text
/// q   = Δ (1 − e^{−x} (1 + x + x²/2))
/// q̇   = Δ ω e^{−x} x²/2
/// q̈   = Δ ω² e^{−x} (x − x²/2)
/// ```
/// so `q(0) = q̇(0) = q̈(0) = 0` and `q`, `q̇`, `q̈` are continuous (the jerk jumps at `t_k`).
#[derive(Debug, Clone)]
pub struct FilteredSteps<T: Real> {
    /// θ, (m, S) row-major.
    theta: Vec<T>,
    m: usize,
    segments: usize,
    segment_duration: f64,
    bandwidth: f64,
}

impl<T: Real> FilteredSteps<T> {
    /// `theta` is (m, S) row-major; the `S` segments split `horizon` \[s\] equally.
    pub fn new(theta: &[T], m: usize, segments: usize, horizon: f64, bandwidth: f64) -> Self {
        debug_assert_eq!(theta.len(), m * segments);
        FilteredSteps { theta: theta.to_vec(), m, segments, segment_duration: horizon / segments as f64, bandwidth }
    }

    /// Filter response weights `(q, q̇, q̈)` at time `t` of a unit step applied at `t_k`, for every
    /// segment `k` that has started (the others are zero). One `exp` per call: the decays
    /// `e^{−ω (t − t_k)}` of consecutive steps differ by the constant factor `e^{ω Δ}`.
    fn step_responses(&self, t: f64, out: &mut [[f64; 3]]) -> usize {
        let w = self.bandwidth;
        let started = ((t / self.segment_duration).ceil() as usize).min(self.segments);
        if started == 0 {
            return 0;
        }
        // Start from the latest step (smallest τ) so the running product only grows towards
        // e^{−ω τ} ≤ 1 for the earlier ones: no overflow for long horizons.
        let latest = started - 1;
        let mut decay = (-w * (t - latest as f64 * self.segment_duration)).exp();
        let factor = (-w * self.segment_duration).exp();
        for k in (0..started).rev() {
            let x = w * (t - k as f64 * self.segment_duration);
            out[k] = [1.0 - decay * (1.0 + x + 0.5 * x * x), w * decay * 0.5 * x * x, w * w * decay * (x - 0.5 * x * x)];
            decay *= factor;
        }
        started
    }
}

impl<T: Real> JointPath<T> for FilteredSteps<T> {
    fn eval(&self, t: f64, q: &mut [T], qd: &mut [T], qdd: &mut [T]) {
        let mut weights = [[0.0; 3]; 16];
        let mut heap = Vec::new();
        let weights: &mut [[f64; 3]] = if self.segments <= 16 {
            &mut weights[..self.segments]
        } else {
            heap.resize(self.segments, [0.0; 3]);
            &mut heap
        };
        let started = self.step_responses(t, weights);
        for j in 0..self.m {
            let (mut a, mut b, mut c) = (T::zero(), T::zero(), T::zero());
            let row = &self.theta[j * self.segments..(j + 1) * self.segments];
            for k in 0..started {
                let delta = if k == 0 { row[0] } else { row[k] - row[k - 1] };
                let [wq, wqd, wqdd] = weights[k];
                a += delta * wq;
                b += delta * wqd;
                c += delta * wqdd;
            }
            q[j] = a;
            qd[j] = b;
            qdd[j] = c;
        }
    }
}

/// Checks knot times: at least two, finite, starting at 0, strictly increasing.
pub fn check_knot_times(knot_times: &[f64]) -> Result<()> {
    if knot_times.len() < 2 {
        return Err(Error::shape("knot_times", "shape (K,) with K ≥ 2", format!("K = {}", knot_times.len())));
    }
    crate::error::check_finite("knot_times", knot_times)?;
    if knot_times[0] != 0.0 {
        return Err(Error::value("knot_times", "a first knot at t = 0", knot_times[0]));
    }
    if let Some(i) = knot_times.windows(2).position(|w| w[1] <= w[0]) {
        return Err(Error::value(
            "knot_times",
            "strictly increasing times",
            format!("knot_times[{}] = {} after knot_times[{}] = {}", i + 1, knot_times[i + 1], i, knot_times[i]),
        ));
    }
    Ok(())
}

/// C² cubic splines through knots `(t_i, y_i)` for each of `m` channels, with zero slope at
/// `t = 0` and a not-a-knot end (the last two intervals share one cubic; natural end if K = 2).
/// After the last knot the value is held (`y = y_last`, `ẏ = ÿ = 0`).
///
/// Stored as second derivatives `M_i` at the knots (the "moment" form):
/// `y(t) = M_i (t_{i+1} − t)³ / 6h + M_{i+1} (t − t_i)³ / 6h + (y_i/h − M_i h/6)(t_{i+1} − t)
///  + (y_{i+1}/h − M_{i+1} h/6)(t − t_i)`.
#[derive(Debug, Clone)]
pub struct CubicSpline<T: Real> {
    times: Vec<f64>,
    /// Knot values (K, m) row-major.
    values: Vec<T>,
    /// Second derivatives at the knots (K, m) row-major.
    moments: Vec<T>,
    m: usize,
}

impl<T: Real> CubicSpline<T> {
    /// `values` is (K, m) row-major; `times` must pass [`check_knot_times`].
    pub fn new(times: &[f64], values: &[T], m: usize) -> Self {
        let k = times.len();
        debug_assert_eq!(values.len(), k * m);
        let h: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        let mut moments = vec![T::zero(); k * m];
        for ch in 0..m {
            let y = |i: usize| values[i * m + ch];
            let slope = |i: usize| (y(i + 1) - y(i)) * (1.0 / h[i]);
            let sol = if k == 2 {
                // Clamped start (ẏ(0) = 0), natural end (M_1 = 0): 2 h₀ M₀ = 6 (slope₀ − 0).
                vec![slope(0) * (3.0 / h[0]), T::zero()]
            } else {
                // Tridiagonal system for M_0 … M_{K−2}; M_{K−1} from not-a-knot afterwards:
                // M_{K−1} = M_{K−2} + ρ (M_{K−2} − M_{K−3}), ρ = h_{K−2}/h_{K−3}.
                let n = k - 1;
                let mut sub = vec![0.0; n];
                let mut diag = vec![0.0; n];
                let mut sup = vec![0.0; n];
                let mut rhs = vec![T::zero(); n];
                diag[0] = 2.0 * h[0];
                sup[0] = h[0];
                rhs[0] = slope(0) * 6.0;
                for i in 1..n {
                    sub[i] = h[i - 1];
                    diag[i] = 2.0 * (h[i - 1] + h[i]);
                    if i + 1 < n {
                        sup[i] = h[i];
                    }
                    rhs[i] = (slope(i) - slope(i - 1)) * 6.0;
                }
                // Row n−1 couples to M_{K−1} = (1 + ρ) M_{n−1} − ρ M_{n−2}.
                let rho = h[k - 2] / h[k - 3];
                let last = n - 1;
                diag[last] += h[last] * (1.0 + rho);
                sub[last] -= h[last] * rho;
                let mut x = thomas(&sub, &diag, &sup, rhs);
                let end = x[last] * (1.0 + rho) - x[last - 1] * rho;
                x.push(end);
                x
            };
            for i in 0..k {
                moments[i * m + ch] = sol[i];
            }
        }
        CubicSpline { times: times.to_vec(), values: values.to_vec(), moments, m }
    }
}

/// Solves a tridiagonal system (sub-, main and super-diagonal; real coefficients) for a
/// right-hand side of any scalar type. Diagonally dominant here, so no pivoting.
fn thomas<T: Real>(sub: &[f64], diag: &[f64], sup: &[f64], mut rhs: Vec<T>) -> Vec<T> {
    let n = diag.len();
    let mut c = vec![0.0; n];
    let mut d = diag[0];
    c[0] = sup[0] / d;
    rhs[0] = rhs[0] * (1.0 / d);
    for i in 1..n {
        d = diag[i] - sub[i] * c[i - 1];
        c[i] = sup[i] / d;
        let prev = rhs[i - 1];
        rhs[i] = (rhs[i] - prev * sub[i]) * (1.0 / d);
    }
    for i in (0..n - 1).rev() {
        let next = rhs[i + 1];
        rhs[i] -= next * c[i];
    }
    rhs
}

impl<T: Real> JointPath<T> for CubicSpline<T> {
    fn eval(&self, t: f64, q: &mut [T], qd: &mut [T], qdd: &mut [T]) {
        let k = self.times.len();
        let m = self.m;
        if t >= self.times[k - 1] {
            for j in 0..m {
                q[j] = self.values[(k - 1) * m + j];
                qd[j] = T::zero();
                qdd[j] = T::zero();
            }
            return;
        }
        // Interval i with t_i ≤ t < t_{i+1}.
        let i = self.times.partition_point(|&x| x <= t).saturating_sub(1).min(k - 2);
        let (t0, t1) = (self.times[i], self.times[i + 1]);
        let h = t1 - t0;
        let (a, b) = (t1 - t, t - t0);
        for j in 0..m {
            let (y0, y1) = (self.values[i * m + j], self.values[(i + 1) * m + j]);
            let (m0, m1) = (self.moments[i * m + j], self.moments[(i + 1) * m + j]);
            let c0 = y0 * (1.0 / h) - m0 * (h / 6.0);
            let c1 = y1 * (1.0 / h) - m1 * (h / 6.0);
            q[j] = m0 * (a * a * a / (6.0 * h)) + m1 * (b * b * b / (6.0 * h)) + c0 * a + c1 * b;
            qd[j] = m1 * (b * b / (2.0 * h)) - m0 * (a * a / (2.0 * h)) + c1 - c0;
            qdd[j] = m0 * (a / h) + m1 * (b / h);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn eval1<P: JointPath<f64>>(p: &P, m: usize, t: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let (mut a, mut b, mut c) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
        p.eval(t, &mut a, &mut b, &mut c);
        (a, b, c)
    }

    #[test]
    fn filter_starts_at_rest_and_is_continuous() {
        let theta = [1.0, -2.0, 0.5, 3.0, -0.4, 0.2, 0.9, -1.0];
        let p = FilteredSteps::new(&theta, 2, 4, 0.5, 10.0);
        let (q, qd, qdd) = eval1(&p, 2, 0.0);
        assert!(q.iter().chain(&qd).chain(&qdd).all(|&v| v == 0.0));
        // Continuity of q, q̇, q̈ across each switching time.
        for k in 1..4 {
            let tk = 0.125 * k as f64;
            let (a, b) = (eval1(&p, 2, tk - 1e-9), eval1(&p, 2, tk + 1e-9));
            for j in 0..2 {
                assert!((a.0[j] - b.0[j]).abs() < 1e-7);
                assert!((a.1[j] - b.1[j]).abs() < 1e-6);
                assert!((a.2[j] - b.2[j]).abs() < 1e-5);
            }
        }
        // q̇ and q̈ are the derivatives of q.
        for t in [0.05, 0.2, 0.33, 0.49] {
            let h = 1e-6;
            let (qp, qdp, _) = eval1(&p, 2, t + h);
            let (qm, qdm, _) = eval1(&p, 2, t - h);
            let (_, qd, qdd) = eval1(&p, 2, t);
            for j in 0..2 {
                assert_relative_eq!((qp[j] - qm[j]) / (2.0 * h), qd[j], epsilon = 1e-7);
                assert_relative_eq!((qdp[j] - qdm[j]) / (2.0 * h), qdd[j], epsilon = 1e-6);
            }
        }
    }

    #[test]
    fn filter_is_linear_in_theta_and_settles_on_the_set_point() {
        let a = [0.3, -1.0, 2.0, 0.1, 0.0, 0.5, -0.5, 1.0];
        let b = [1.0, 0.2, -0.3, 0.7, 0.4, -1.1, 0.6, 0.0];
        let ab: Vec<f64> = a.iter().zip(&b).map(|(x, y)| 2.0 * x - 3.0 * y).collect();
        let (pa, pb, pab) = (
            FilteredSteps::new(&a, 2, 4, 0.5, 10.0),
            FilteredSteps::new(&b, 2, 4, 0.5, 10.0),
            FilteredSteps::new(&ab, 2, 4, 0.5, 10.0),
        );
        for t in [0.01, 0.1, 0.3, 0.5] {
            let (x, y, z) = (eval1(&pa, 2, t), eval1(&pb, 2, t), eval1(&pab, 2, t));
            for j in 0..2 {
                assert_relative_eq!(z.0[j], 2.0 * x.0[j] - 3.0 * y.0[j], epsilon = 1e-14);
                assert_relative_eq!(z.2[j], 2.0 * x.2[j] - 3.0 * y.2[j], epsilon = 1e-12);
            }
        }
        // A single long segment: the joint converges to its set point.
        let p = FilteredSteps::new(&[1.5], 1, 1, 10.0, 10.0);
        assert_relative_eq!(eval1(&p, 1, 5.0).0[0], 1.5, epsilon = 1e-12);
    }

    #[test]
    fn spline_interpolates_with_zero_start_slope_and_c2_continuity() {
        let times = [0.0, 0.1, 0.25, 0.3, 0.5];
        let values = [0.0, 1.0, 0.5, -0.2, 0.3, 0.8, 0.0, 0.0, 1.0, -1.0];
        let s = CubicSpline::new(&times, &values, 2);
        for (i, &t) in times.iter().enumerate() {
            let (q, _, _) = eval1(&s, 2, t);
            assert_relative_eq!(q[0], values[2 * i], epsilon = 1e-12);
            assert_relative_eq!(q[1], values[2 * i + 1], epsilon = 1e-12);
        }
        assert!(eval1(&s, 2, 0.0).1.iter().all(|v| v.abs() < 1e-12));
        // Across each interior knot q̇ and q̈ agree to rounding (a wrong spline jumps by O(1) to
        // O(100) here: q̈ reaches ~300).
        for &t in &times[1..4] {
            let (a, b) = (eval1(&s, 2, t - 1e-10), eval1(&s, 2, t + 1e-10));
            for j in 0..2 {
                assert!((a.1[j] - b.1[j]).abs() < 1e-6, "q̇ jumps at {t}: {} vs {}", a.1[j], b.1[j]);
                assert!((a.2[j] - b.2[j]).abs() < 1e-4, "q̈ jumps at {t}: {} vs {}", a.2[j], b.2[j]);
            }
        }
        // Held after the last knot.
        let (q, qd, qdd) = eval1(&s, 2, 0.7);
        assert_eq!((q[0], q[1], qd[0], qdd[1]), (1.0, -1.0, 0.0, 0.0));
    }

    #[test]
    fn spline_reproduces_cubics_with_zero_start_slope() {
        // y = t² − 2t³ has y'(0) = 0; clamped start + not-a-knot end reproduce any such cubic.
        let f = |t: f64| (t * t - 2.0 * t * t * t, 2.0 * t - 6.0 * t * t, 2.0 - 12.0 * t);
        for times in [vec![0.0, 0.3, 1.0], vec![0.0, 0.1, 0.35, 0.6, 0.7, 1.0]] {
            let values: Vec<f64> = times.iter().map(|&t| f(t).0).collect();
            let s = CubicSpline::new(&times, &values, 1);
            for t in [0.05, 0.2, 0.5, 0.77, 0.99] {
                let (q, qd, qdd) = eval1(&s, 1, t);
                let (y, yd, ydd) = f(t);
                assert_relative_eq!(q[0], y, epsilon = 1e-12);
                assert_relative_eq!(qd[0], yd, epsilon = 1e-11);
                assert_relative_eq!(qdd[0], ydd, epsilon = 1e-10);
            }
        }
    }

    #[test]
    fn knot_time_errors_name_the_problem() {
        assert!(check_knot_times(&[0.0]).unwrap_err().to_string().contains("K ≥ 2"));
        assert!(check_knot_times(&[0.1, 0.2]).unwrap_err().to_string().contains("t = 0"));
        let e = check_knot_times(&[0.0, 0.2, 0.2]).unwrap_err().to_string();
        assert!(e.contains("strictly increasing"), "{e}");
        assert!(check_knot_times(&[0.0, f64::NAN]).is_err());
    }
}
