//! A probe for the tangents on the batch path: `lie::dexp_dot_apply` (`Ṫ(Ω, Ω̇) y`, 16 % of a
//! tangent rollout's instructions) on `Dual<8>`, one sample per call, against the same
//! expression tree on a dual pack (one pack of values and 8 packs of tangents, L samples per
//! call, the widest instruction set). It asserts that every lane has the generic bits, then
//! runs ITERS calls: `exp_dual_pack generic|pack ITERS`, under `valgrind --tool=callgrind` for
//! instructions or `/usr/bin/time` for seconds (docs/performance.md).
use std::hint::black_box;
use std::ops::{Add, Mul, Sub};

use gvs_core::lanes::pack::Pack;
use gvs_core::lie::{dexp_dot_apply, ExpCoeffs, V6};
use gvs_core::scalar::Dual;
use pulp::{Simd, WithSimd};

const N: usize = 8;

#[derive(Clone, Copy)]
struct Dp<S: Simd> {
    re: Pack<S>,
    eps: [Pack<S>; N],
}
impl<S: Simd> Add for Dp<S> {
    type Output = Self;
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        let mut eps = self.eps;
        for i in 0..N {
            eps[i] = self.eps[i] + o.eps[i];
        }
        Dp { re: self.re + o.re, eps }
    }
}
impl<S: Simd> Sub for Dp<S> {
    type Output = Self;
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        let mut eps = self.eps;
        for i in 0..N {
            eps[i] = self.eps[i] - o.eps[i];
        }
        Dp { re: self.re - o.re, eps }
    }
}
impl<S: Simd> Mul for Dp<S> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        let mut eps = self.eps;
        for i in 0..N {
            eps[i] = self.eps[i] * o.re + self.re * o.eps[i];
        }
        Dp { re: self.re * o.re, eps }
    }
}
impl<S: Simd> Mul<f64> for Dp<S> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, o: f64) -> Self {
        let mut eps = self.eps;
        for e in eps.iter_mut() {
            *e *= o;
        }
        Dp { re: self.re * o, eps }
    }
}

type V3<T> = [T; 3];
#[inline(always)]
fn dot<T: Copy + Add<Output = T> + Mul<Output = T>>(a: &V3<T>, b: &V3<T>) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline(always)]
fn cross<T: Copy + Sub<Output = T> + Mul<Output = T>>(a: &V3<T>, b: &V3<T>) -> V3<T> {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
#[inline(always)]
fn sc<T: Copy + Mul<Output = T>>(a: &V3<T>, s: T) -> V3<T> {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline(always)]
fn ad3<T: Copy + Add<Output = T>>(a: &V3<T>, b: &V3<T>) -> V3<T> {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline(always)]
fn sb3<T: Copy + Sub<Output = T>>(a: &V3<T>, b: &V3<T>) -> V3<T> {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

struct C<T> {
    s: T,
    f: [T; 4],
    df: [T; 4],
}

#[inline(always)]
fn ddot<T: Copy + Add<Output = T> + Sub<Output = T> + Mul<Output = T> + Mul<f64, Output = T>>(x: &[T; 6], xd: &[T; 6], co: &C<T>, y: &[T; 6]) -> [T; 6] {
    let (w, v, wd, vd) = ([x[0], x[1], x[2]], [x[3], x[4], x[5]], [xd[0], xd[1], xd[2]], [xd[3], xd[4], xd[5]]);
    let s = co.s;
    let [_, _, f3, f4] = co.f;
    let sd = dot(&w, &wd) * 2.0;
    let c = dot(&w, &v);
    let cd = dot(&wd, &v) + dot(&w, &vd);
    let fd = [co.df[0] * sd, co.df[1] * sd, co.df[2] * sd, co.df[3] * sd];
    let (alpha, beta) = (co.f[0] - s * f3, co.f[1] - s * f4);
    let alpha_d = fd[0] - sd * f3 - s * fd[2];
    let beta_d = fd[1] - sd * f4 - s * fd[3];
    let (k3, k4) = (c * f3 * 2.0, c * f4 * 2.0);
    let k3_d = (cd * f3 + c * fd[2]) * 2.0;
    let k4_d = (cd * f4 + c * fd[3]) * 2.0;
    let (yw, yv) = ([y[0], y[1], y[2]], [y[3], y[4], y[5]]);
    let wy = dot(&w, &yw);
    let wdy = dot(&wd, &yw);
    let w2y = sb3(&sc(&w, wy), &sc(&yw, s));
    let w2y_dot = sb3(&ad3(&sc(&wd, wy), &sc(&w, wdy)), &sc(&yw, sd));
    let v2y = sb3(&ad3(&sc(&w, dot(&v, &yw)), &sc(&v, wy)), &sc(&yw, c * 2.0));
    let v2y_dot = sb3(&ad3(&ad3(&ad3(&sc(&wd, dot(&v, &yw)), &sc(&w, dot(&vd, &yw))), &sc(&vd, wy)), &sc(&v, wdy)), &sc(&yw, cd * 2.0));
    let b = sb3(
        &sb3(&sb3(&sb3(&ad3(&ad3(&ad3(&sc(&cross(&v, &yw), alpha_d), &sc(&cross(&vd, &yw), alpha)), &sc(&v2y, beta_d)), &sc(&v2y_dot, beta)), &sc(&cross(&w, &yw), k3_d)), &sc(&cross(&wd, &yw), k3)), &sc(&w2y, k4_d)),
        &sc(&w2y_dot, k4),
    );
    let aw = a_dot(&w, &wd, s, sd, [alpha, alpha_d, beta, beta_d], &yw);
    let bv = ad3(&b, &a_dot(&w, &wd, s, sd, [alpha, alpha_d, beta, beta_d], &yv));
    [aw[0], aw[1], aw[2], bv[0], bv[1], bv[2]]
}

#[inline(always)]
fn a_dot<T: Copy + Add<Output = T> + Sub<Output = T> + Mul<Output = T>>(w: &V3<T>, wd: &V3<T>, s: T, sd: T, [alpha, alpha_d, beta, beta_d]: [T; 4], z: &V3<T>) -> V3<T> {
    let w2z_dot = sb3(&ad3(&sc(wd, dot(w, z)), &sc(w, dot(wd, z))), &sc(z, sd));
    let h2 = sb3(&sc(w, dot(w, z)), &sc(z, s));
    ad3(&ad3(&ad3(&sc(&cross(w, z), alpha_d), &sc(&cross(wd, z), alpha)), &sc(&h2, beta_d)), &sc(&w2z_dot, beta))
}

fn duals(seed: u64, scale: f64) -> [Dual<N>; 6] {
    let mut x = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut r = || {
        x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * scale
    };
    std::array::from_fn(|_| Dual { re: r(), eps: std::array::from_fn(|_| r()) })
}

struct Job {
    iters: usize,
    pack: bool,
}
impl WithSimd for Job {
    type Output = f64;
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> f64 {
        let l = S::F64_LANES;
        let samples: Vec<_> = (0..l).map(|k| (duals(3 * k as u64, 0.6), duals(3 * k as u64 + 1, 1.0), duals(3 * k as u64 + 2, 1.0))).collect();
        let coeffs: Vec<ExpCoeffs<Dual<N>>> = samples.iter().map(|(x, _, _)| ExpCoeffs::new(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])).collect();
        if !self.pack {
            for _ in 0..self.iters {
                for (k, (x, xd, y)) in samples.iter().enumerate() {
                    let r = dexp_dot_apply(&V6::from(black_box(*x)), &V6::from(black_box(*xd)), &black_box(coeffs[k]), &V6::from(black_box(*y)));
                    black_box(r);
                }
            }
            return 0.0;
        }
        let gather = |f: &dyn Fn(usize) -> Dual<N>| -> Dp<S> {
            let re: Vec<f64> = (0..l).map(|k| f(k).re).collect();
            Dp { re: Pack::from_lanes(simd, &re), eps: std::array::from_fn(|e| Pack::from_lanes(simd, &(0..l).map(|k| f(k).eps[e]).collect::<Vec<_>>())) }
        };
        let x: [Dp<S>; 6] = std::array::from_fn(|i| gather(&|k| samples[k].0[i]));
        let xd: [Dp<S>; 6] = std::array::from_fn(|i| gather(&|k| samples[k].1[i]));
        let y: [Dp<S>; 6] = std::array::from_fn(|i| gather(&|k| samples[k].2[i]));
        let co = C { s: gather(&|k| coeffs[k].s), f: std::array::from_fn(|i| gather(&|k| coeffs[k].f[i])), df: std::array::from_fn(|i| gather(&|k| coeffs[k].df[i])) };
        // bits against the generic function
        let r = ddot(&x, &xd, &co, &y);
        for k in 0..l {
            let g = dexp_dot_apply(&V6::from(samples[k].0), &V6::from(samples[k].1), &coeffs[k], &V6::from(samples[k].2));
            for i in 0..6 {
                assert_eq!(g[i].re.to_bits(), r[i].re.lanes()[k].to_bits());
                for e in 0..N {
                    assert_eq!(g[i].eps[e].to_bits(), r[i].eps[e].lanes()[k].to_bits());
                }
            }
        }
        for _ in 0..self.iters {
            let cb = C { s: black_box(co.s), f: black_box(co.f), df: black_box(co.df) };
            let r = ddot(&black_box(x), &black_box(xd), &cb, &black_box(y));
            black_box(r);
        }
        0.0
    }
}

fn main() {
    let pack = std::env::args().nth(1).as_deref() == Some("pack");
    let iters: usize = std::env::args().nth(2).map_or(100_000, |a| a.parse().unwrap());
    pulp::Arch::new().dispatch(Job { iters, pack });
    println!("{} calls on the {} path, lanes with the generic bits", iters, if pack { "dual-pack" } else { "generic" });
}
