//! [`DualPack`]: one [`Dual`] number per sample in the lanes of packs, a pack of values and `N`
//! packs of tangents, for the tangents on the batch path.
//!
//! Every operation is that of [`Dual`] on each lane, with the same products and sums in the same
//! order (`Dual`'s product is `ε·b + a·ε'`, its scaling by an f64 scales every tangent), so the
//! [`Lane`] helpers of [`crate::lanes::pack`] give each lane the bits that the generic code gives
//! its sample on `Dual<N>`. A product with an f64 per lane is [`DualPack::scale`], the mirror of
//! `Dual * f64`, never a product with a constant dual: that would add `re · 0` to every tangent,
//! which can turn a `−0` tangent into `+0`.
//!
//! A probe of `lie::dexp_dot_apply` on dual packs retired 3.7× fewer instructions per sample than
//! on `Dual<8>` on AVX2 (docs/performance.md).

use std::ops::{Add, AddAssign, Mul, MulAssign, Neg, Sub, SubAssign};

use pulp::Simd;

use crate::lanes::pack::{Coeffs, Lane, Pack, PackNumber, MAX_LANES};
use crate::lie::{ExpCoeffs, SERIES_BELOW};
use crate::scalar::Dual;

/// A [`Dual<N>`] per lane: the values and each tangent as packs.
#[derive(Debug, Clone, Copy)]
pub struct DualPack<S: Simd, const N: usize> {
    /// The values.
    pub re: Pack<S>,
    /// The derivatives along the `N` seeded directions.
    pub eps: [Pack<S>; N],
}

impl<S: Simd, const N: usize> DualPack<S, N> {
    /// The values `re`, zero tangents.
    #[inline(always)]
    pub fn constant(re: Pack<S>) -> Self {
        DualPack { re, eps: [re.like(0.0); N] }
    }

    /// Lane `l` holds `x[l]` (`x.len()` = [`Pack::LANES`]).
    pub fn from_duals(simd: S, x: &[Dual<N>]) -> Self {
        let mut re = [0.0; MAX_LANES];
        let mut eps = [[0.0; MAX_LANES]; N];
        for (l, d) in x.iter().enumerate() {
            re[l] = d.re;
            for (e, t) in eps.iter_mut().enumerate() {
                t[l] = d.eps[e];
            }
        }
        let lanes = Pack::<S>::LANES;
        DualPack { re: Pack::from_lanes(simd, &re[..lanes]), eps: eps.map(|t| Pack::from_lanes(simd, &t[..lanes])) }
    }

    /// The dual number of lane `l`.
    pub fn lane(&self, l: usize) -> Dual<N> {
        Dual { re: self.re.lanes()[l], eps: self.eps.map(|t| t.lanes()[l]) }
    }

    /// `self · a` for an f64 `a` per lane: `Dual * f64` on every lane.
    #[inline(always)]
    pub fn scale(self, a: Pack<S>) -> Self {
        let mut eps = self.eps;
        for e in &mut eps {
            *e *= a;
        }
        DualPack { re: self.re * a, eps }
    }
}

impl<S: Simd, const N: usize> AddAssign for DualPack<S, N> {
    #[inline(always)]
    fn add_assign(&mut self, o: Self) {
        self.re += o.re;
        for i in 0..N {
            self.eps[i] += o.eps[i];
        }
    }
}
impl<S: Simd, const N: usize> Add for DualPack<S, N> {
    type Output = Self;
    #[inline(always)]
    fn add(mut self, o: Self) -> Self {
        self += o;
        self
    }
}
impl<S: Simd, const N: usize> SubAssign for DualPack<S, N> {
    #[inline(always)]
    fn sub_assign(&mut self, o: Self) {
        self.re -= o.re;
        for i in 0..N {
            self.eps[i] -= o.eps[i];
        }
    }
}
impl<S: Simd, const N: usize> Sub for DualPack<S, N> {
    type Output = Self;
    #[inline(always)]
    fn sub(mut self, o: Self) -> Self {
        self -= o;
        self
    }
}
impl<S: Simd, const N: usize> Mul for DualPack<S, N> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        let mut eps = self.eps;
        for i in 0..N {
            eps[i] = self.eps[i] * o.re + self.re * o.eps[i];
        }
        DualPack { re: self.re * o.re, eps }
    }
}
impl<S: Simd, const N: usize> MulAssign for DualPack<S, N> {
    #[inline(always)]
    fn mul_assign(&mut self, o: Self) {
        *self = *self * o;
    }
}
impl<S: Simd, const N: usize> Neg for DualPack<S, N> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        let mut eps = self.eps;
        for e in &mut eps {
            *e = -*e;
        }
        DualPack { re: -self.re, eps }
    }
}
impl<S: Simd, const N: usize> Mul<f64> for DualPack<S, N> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, a: f64) -> Self {
        let mut eps = self.eps;
        for e in &mut eps {
            *e *= a;
        }
        DualPack { re: self.re * a, eps }
    }
}
impl<S: Simd, const N: usize> Add<f64> for DualPack<S, N> {
    type Output = Self;
    #[inline(always)]
    fn add(mut self, a: f64) -> Self {
        self.re += a;
        self
    }
}
impl<S: Simd, const N: usize> Sub<f64> for DualPack<S, N> {
    type Output = Self;
    #[inline(always)]
    fn sub(mut self, a: f64) -> Self {
        self.re -= a;
        self
    }
}

impl<S: Simd, const N: usize> PackNumber<S> for DualPack<S, N> {
    type Scalar = Dual<N>;
    #[inline(always)]
    fn times(self, a: Pack<S>) -> Self {
        self.scale(a)
    }
    #[inline(always)]
    fn simd(&self) -> S {
        self.re.simd()
    }
    #[inline(always)]
    fn lane(&self, l: usize) -> Dual<N> {
        DualPack::lane(self, l)
    }
    #[inline(always)]
    fn from_scalars(simd: S, x: &[Dual<N>]) -> Self {
        Self::from_duals(simd, x)
    }
    #[inline(always)]
    fn from_values(v: Pack<S>) -> Self {
        Self::constant(v)
    }
}

impl<S: Simd, const N: usize> Lane for DualPack<S, N> {
    #[inline(always)]
    fn like(self, v: f64) -> Self {
        Self::constant(self.re.like(v))
    }

    /// `Real::lift` on every lane: each lane's coefficients and their derivatives by `s` from
    /// the generic code on a one-tangent dual at the lane's value, then every tangent of `s`
    /// times the derivative (`Dual::chain`).
    ///
    /// When every lane takes the series branch, the one-tangent duals are the lanes of a
    /// `DualPack<S, 1>`, which mirrors `Dual<1>`, so that branch runs on packs.
    #[inline(always)]
    fn exp_coeffs(s: Self) -> Coeffs<Self> {
        if s.re.lanes().iter().all(|&x| x < SERIES_BELOW) {
            let c = Coeffs::series(DualPack { re: s.re, eps: [s.re.like(1.0)] });
            let mut out = Coeffs { s, exp: [s; 3], f: [s; 4], df: [s; 4] };
            for (dst, src) in out.exp.iter_mut().zip(&c.exp).chain(out.f.iter_mut().zip(&c.f)).chain(out.df.iter_mut().zip(&c.df)) {
                *dst = chained(&s, src.re, src.eps[0]);
            }
            return out;
        }
        let mut value = [[0.0; MAX_LANES]; 11];
        let mut slope = [[0.0; MAX_LANES]; 11];
        for (l, &sl) in s.re.lanes().iter().enumerate() {
            let c = ExpCoeffs::<Dual<1>>::new(Dual::variable(sl, 0));
            for (k, d) in c.exp.iter().chain(&c.f).chain(&c.df).enumerate() {
                value[k][l] = d.re;
                slope[k][l] = d.eps[0];
            }
        }
        let (simd, lanes) = (s.re.simd(), Pack::<S>::LANES);
        let mut out = Coeffs { s, exp: [s; 3], f: [s; 4], df: [s; 4] };
        let slots = out.exp.iter_mut().chain(&mut out.f).chain(&mut out.df);
        for ((dst, v), d) in slots.zip(&value).zip(&slope) {
            *dst = chained(&s, Pack::from_lanes(simd, &v[..lanes]), Pack::from_lanes(simd, &d[..lanes]));
        }
        out
    }
}

/// `f(s)` as a dual from its value `value` and derivative `slope` at `s`'s values: every tangent
/// of `s` times `slope` (`Dual::chain`). A function, not a closure: closures inside the kernels
/// are outlined and lose the instruction set (docs/performance.md).
#[inline(always)]
fn chained<S: Simd, const N: usize>(s: &DualPack<S, N>, value: Pack<S>, slope: Pack<S>) -> DualPack<S, N> {
    let mut eps = s.eps;
    for e in &mut eps {
        *e *= slope;
    }
    DualPack { re: value, eps }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lanes::pack::{ad, coadj, dexp_dot_apply, exp_and_dexp, Tw};
    use crate::lie::{self, V6};
    use crate::testing::uniform;

    const N: usize = 8;

    /// L twists of duals with values drawn at `scale` (rotation angles on both sides of the
    /// series threshold when `scale` is large) and random tangents.
    fn twists(lanes: usize, seed: u64, scale: f64) -> Vec<V6<Dual<N>>> {
        let re = uniform(6 * lanes, seed, scale);
        let eps = uniform(6 * lanes * N, seed + 100, 1.0);
        (0..lanes).map(|l| V6::from_fn(|k, _| Dual { re: re[6 * l + k], eps: std::array::from_fn(|e| eps[(6 * l + k) * N + e]) })).collect()
    }

    fn pack<S: Simd>(simd: S, x: &[V6<Dual<N>>]) -> Tw<DualPack<S, N>> {
        std::array::from_fn(|k| DualPack::from_duals(simd, &x.iter().map(|t| t[k]).collect::<Vec<_>>()))
    }

    fn bits(d: Dual<N>) -> Vec<u64> {
        std::iter::once(d.re).chain(d.eps).map(f64::to_bits).collect()
    }

    fn assert_lanes(what: &str, got: &[DualPack<impl Simd, N>], want: impl Fn(usize) -> Vec<Dual<N>>) {
        let lanes = got[0].re.lanes().len();
        for l in 0..lanes {
            let w = want(l);
            assert_eq!(got.len(), w.len());
            for (k, (g, w)) in got.iter().zip(&w).enumerate() {
                assert_eq!(bits(g.lane(l)), bits(*w), "{what}: lane {l}, entry {k}");
            }
        }
    }

    fn check<S: Simd>(simd: S) {
        let lanes = Pack::<S>::LANES;
        for (seed, scale) in [(1, 0.4), (2, 3.0), (3, 1.5)] {
            let (xs, xds, ys) = (twists(lanes, seed, scale), twists(lanes, seed + 10, 2.0), twists(lanes, seed + 20, 1.0));
            let (x, xd, y) = (pack(simd, &xs), pack(simd, &xds), pack(simd, &ys));
            let (g, t, c) = exp_and_dexp(&x);
            let generic: Vec<_> = xs.iter().map(lie::exp_and_dexp).collect();
            let flat = |m: &[[DualPack<S, N>; 3]; 3]| m.iter().flatten().copied().collect::<Vec<_>>();
            assert_lanes("exp R", &flat(&g.r), |l| generic[l].0.r.transpose().iter().copied().collect());
            assert_lanes("exp p", &g.p, |l| generic[l].0.p.iter().copied().collect());
            assert_lanes("T(Ω) A", &flat(&t.a), |l| generic[l].1.a.transpose().iter().copied().collect());
            assert_lanes("T(Ω) B", &flat(&t.b), |l| generic[l].1.b.transpose().iter().copied().collect());
            assert_lanes("T(Ω) z", &t.apply(&y), |l| generic[l].1.apply(&ys[l]).iter().copied().collect());
            assert_lanes("Ṫ(Ω, Ω̇) y", &dexp_dot_apply(&x, &xd, &c, &y), |l| {
                lie::dexp_dot_apply(&xs[l], &xds[l], &generic[l].1.coeffs, &ys[l]).iter().copied().collect()
            });
            assert_lanes("ad", &ad(&x, &y), |l| lie::ad(&xs[l], &ys[l]).iter().copied().collect());
            assert_lanes("coadj", &coadj(&x, &y), |l| lie::coadj(&xs[l], &ys[l]).iter().copied().collect());
            assert_lanes("Ad⁻¹", &g.adj_inv(&y), |l| generic[l].0.adj_inv(&ys[l]).iter().copied().collect());
            assert_lanes("compose p", &g.compose(&g).p, |l| generic[l].0.compose(&generic[l].0).p.iter().copied().collect());
        }
    }

    #[test]
    fn dual_pack_helpers_give_the_generic_dual_bits_on_every_instruction_set() {
        check(pulp::Scalar::new());
        #[cfg(target_arch = "x86_64")]
        {
            if let Some(simd) = pulp::x86::V3::try_new() {
                check(simd);
            }
            if let Some(simd) = pulp::x86::V4::try_new() {
                check(simd);
            }
        }
    }
}
