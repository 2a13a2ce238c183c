//! [`Pack<S>`]: one f64 per sample in the lanes of a SIMD register of instruction set `S` (a
//! `pulp` token: 8 lanes on AVX-512, 4 on AVX2, 1 on the scalar fallback), and the Lie-group
//! helpers of [`crate::lie`] written on packs.
//!
//! Each helper here is its [`crate::lie`] namesake with the same expression tree (the same
//! operations on the same operands in the same order, no contraction into FMA), so a lane
//! computes the bits the generic f64 code computes for its sample. The operations are `pulp`'s
//! explicit vector instructions, not loops left to the auto-vectoriser, which vectorised loops
//! over columns of packs with gathers and spills instead of the packs themselves.
//!
//! Layout: a twist is `[P; 6]` in the crate's order `[ω; v]`, a 3-vector `[P; 3]`, a 3 × 3
//! matrix `[[P; 3]; 3]` row by row (`m[i][j]` is row i, column j).

use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

use pulp::Simd;

use crate::lie::{exp_so3, ExpCoeffs, H4, H5, SERIES_BELOW};
use crate::scalar::Real;

/// The 3 × 3 matrix with entries `$e` for `($i, $j)` = (0, 0) … (2, 2), written out: closures
/// in the kernels may be called outlined, outside the target-feature region.
macro_rules! matrix {
    (|$i:ident, $j:ident| $e:expr) => {{
        [
            [{ let ($i, $j): (usize, usize) = (0, 0); $e }, { let ($i, $j): (usize, usize) = (0, 1); $e }, { let ($i, $j): (usize, usize) = (0, 2); $e }],
            [{ let ($i, $j): (usize, usize) = (1, 0); $e }, { let ($i, $j): (usize, usize) = (1, 1); $e }, { let ($i, $j): (usize, usize) = (1, 2); $e }],
            [{ let ($i, $j): (usize, usize) = (2, 0); $e }, { let ($i, $j): (usize, usize) = (2, 1); $e }, { let ($i, $j): (usize, usize) = (2, 2); $e }],
        ]
    }};
}

/// The most lanes of f64 any instruction set has (AVX-512).
pub const MAX_LANES: usize = 8;

/// One f64 per sample, in the lanes of `S`'s register.
#[derive(Debug, Clone, Copy)]
pub struct Pack<S: Simd> {
    v: S::f64s,
    simd: S,
}

impl<S: Simd> Pack<S> {
    /// The number of lanes.
    pub const LANES: usize = S::F64_LANES;

    /// Every lane `v`.
    #[inline(always)]
    pub fn splat(simd: S, v: f64) -> Self {
        Pack { v: simd.splat_f64s(v), simd }
    }

    /// `+0.0` in every lane.
    #[inline(always)]
    pub fn zero(simd: S) -> Self {
        Self::splat(simd, 0.0)
    }

    /// The constant `v` on the same instruction set as `self`.
    #[inline(always)]
    pub fn like(self, v: f64) -> Self {
        Self::splat(self.simd, v)
    }

    /// The instruction set.
    #[inline(always)]
    pub fn simd(self) -> S {
        self.simd
    }

    /// The lanes from `x` (length [`Self::LANES`]).
    #[inline(always)]
    pub fn from_lanes(simd: S, x: &[f64]) -> Self {
        Pack { v: simd.partial_load_f64s(x), simd }
    }

    /// The lanes, as many as [`Self::LANES`].
    #[inline(always)]
    pub fn lanes(&self) -> &[f64] {
        pulp::bytemuck::cast_slice(std::slice::from_ref(&self.v))
    }

    /// The square root of every lane (correctly rounded, as `f64::sqrt`).
    #[inline(always)]
    pub fn sqrt(self) -> Self {
        Pack { v: self.simd.sqrt_f64s(self.v), simd: self.simd }
    }

    /// Lane by lane `self · b + c` with one rounding (the FMA instruction).
    #[inline(always)]
    pub fn mul_add(self, b: Self, c: Self) -> Self {
        Pack { v: self.simd.mul_add_f64s(self.v, b.v, c.v), simd: self.simd }
    }
}

macro_rules! lanewise {
    ($trait:ident, $method:ident, $simd_method:ident, $assign:ident, $assign_method:ident) => {
        impl<S: Simd> $trait for Pack<S> {
            type Output = Self;
            #[inline(always)]
            fn $method(self, o: Self) -> Self {
                Pack { v: self.simd.$simd_method(self.v, o.v), simd: self.simd }
            }
        }
        impl<S: Simd> $trait<f64> for Pack<S> {
            type Output = Self;
            #[inline(always)]
            fn $method(self, o: f64) -> Self {
                Pack { v: self.simd.$simd_method(self.v, self.simd.splat_f64s(o)), simd: self.simd }
            }
        }
        impl<S: Simd> $assign for Pack<S> {
            #[inline(always)]
            fn $assign_method(&mut self, o: Self) {
                *self = $trait::$method(*self, o);
            }
        }
        impl<S: Simd> $assign<f64> for Pack<S> {
            #[inline(always)]
            fn $assign_method(&mut self, o: f64) {
                *self = $trait::$method(*self, o);
            }
        }
    };
}
lanewise!(Add, add, add_f64s, AddAssign, add_assign);
lanewise!(Sub, sub, sub_f64s, SubAssign, sub_assign);
lanewise!(Mul, mul, mul_f64s, MulAssign, mul_assign);

impl<S: Simd> Div for Pack<S> {
    type Output = Self;
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        Pack { v: self.simd.div_f64s(self.v, o.v), simd: self.simd }
    }
}

impl<S: Simd> Neg for Pack<S> {
    type Output = Self;
    /// Flips the sign bit, as f64 negation does. Not `Simd::neg_f64s`: that is only
    /// `#[inline]`, so it is called out of the target-feature region, and its XOR and splat with
    /// it (7 % of a rollout on AVX2).
    #[inline(always)]
    fn neg(self) -> Self {
        Pack { v: self.simd.xor_f64s(self.v, self.simd.splat_f64s(-0.0)), simd: self.simd }
    }
}

/// What the Lie-group helpers below compute on: one number per sample in each of L lanes, with
/// the operations of the generic scalar it mirrors, in the same order. [`Pack`] mirrors `f64`;
/// [`crate::lanes::dual::DualPack`] mirrors [`crate::scalar::Dual`].
pub trait Lane:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
{
    /// The constant `v` in every lane (on the same instruction set as `self`).
    fn like(self, v: f64) -> Self;
    /// [`ExpCoeffs`] at `s`, every lane as the generic code computes its sample's.
    fn exp_coeffs(s: Self) -> Coeffs<Self>;
}

impl<S: Simd> Lane for Pack<S> {
    #[inline(always)]
    fn like(self, v: f64) -> Self {
        Pack::like(self, v)
    }

    /// On packs when every lane takes the series branch (s below [`SERIES_BELOW`], the common
    /// case along a rope), else lane by lane by the f64 code itself.
    #[inline(always)]
    fn exp_coeffs(s: Self) -> Coeffs<Self> {
        if s.lanes().iter().all(|&x| x < SERIES_BELOW) {
            return Coeffs::series(s);
        }
        // Lane by lane into [coefficient][lane] buffers, loaded as packs at the end.
        let mut table = [[0.0; MAX_LANES]; 11];
        for (l, &sl) in s.lanes().iter().enumerate() {
            let c = ExpCoeffs::new(sl);
            for (k, v) in c.exp.iter().chain(&c.f).chain(&c.df).enumerate() {
                table[k][l] = *v;
            }
        }
        let simd = s.simd();
        let lanes = Pack::<S>::LANES;
        let [exp, f, df] = [0..3, 3..7, 7..11].map(|ks| {
            let mut out = [s; 4];
            for (o, k) in out.iter_mut().zip(ks) {
                *o = Pack::from_lanes(simd, &table[k][..lanes]);
            }
            out
        });
        Coeffs { s, exp: [exp[0], exp[1], exp[2]], f, df }
    }
}

/// A [`Lane`] number on the packs of `S` whose lanes are the generic code's scalars: `f64` for
/// [`Pack`], `Dual<N>` for [`crate::lanes::dual::DualPack`]. What the kernels need beside the
/// operators: the per-lane f64 scaling (the generic `T * f64` with a constant of each lane's
/// rope) and lane-by-lane access for the steps that run the generic code per lane.
pub trait PackNumber<S: Simd>: Lane {
    /// The generic scalar of one lane.
    type Scalar: Real;
    /// `self · a` for an f64 per lane, as the generic `T * f64` on every lane.
    fn times(self, a: Pack<S>) -> Self;
    /// The instruction set.
    fn simd(&self) -> S;
    /// Lane `l`.
    fn lane(&self, l: usize) -> Self::Scalar;
    /// Lane `l` holds `x[l]` (`x.len()` = [`Pack::LANES`]).
    fn from_scalars(simd: S, x: &[Self::Scalar]) -> Self;
    /// The values `v`, with zero tangents if the number has any (`T::cst` of each lane's value).
    fn from_values(v: Pack<S>) -> Self;
}

impl<S: Simd> PackNumber<S> for Pack<S> {
    type Scalar = f64;
    #[inline(always)]
    fn times(self, a: Pack<S>) -> Self {
        self * a
    }
    #[inline(always)]
    fn simd(&self) -> S {
        self.simd
    }
    #[inline(always)]
    fn lane(&self, l: usize) -> f64 {
        self.lanes()[l]
    }
    #[inline(always)]
    fn from_scalars(simd: S, x: &[f64]) -> Self {
        Pack::from_lanes(simd, x)
    }
    #[inline(always)]
    fn from_values(v: Pack<S>) -> Self {
        v
    }
}

/// `x a`, component by component, for an f64 per lane ([`PackNumber::times`]; `lie::scale`).
#[inline(always)]
pub fn times6<S: Simd, P: PackNumber<S>>(x: &Tw<P>, a: Pack<S>) -> Tw<P> {
    [x[0].times(a), x[1].times(a), x[2].times(a), x[3].times(a), x[4].times(a), x[5].times(a)]
}

/// The constant pose `g` on the lanes of `x` (`kinematics`' `pose_cst`: constant entries).
#[inline(always)]
pub fn const_pose<P: Lane>(x: P, g: &crate::lie::Se3<f64>) -> Pose<P> {
    Pose { r: matrix!(|i, j| x.like(g.r[(i, j)])), p: like3(x, [g.p[0], g.p[1], g.p[2]]) }
}

/// A 3-vector of lane numbers.
pub type V3<P> = [P; 3];
/// A twist or wrench of lane numbers, `[ω; v]`.
pub type Tw<P> = [P; 6];
/// A 3 × 3 matrix of lane numbers, row by row.
pub type M3<P> = [[P; 3]; 3];

/// The rotation `exp(axis q)` of a revolute joint, lane by lane by the generic code (whose
/// exponential branches on the angle): `exp_so3(axis.map(T::cst) · q)`.
#[inline(always)]
pub(crate) fn joint_rotation<S: Simd, P: PackNumber<S>>(axis: &nalgebra::Vector3<f64>, angle: P) -> M3<P> {
    let zero = <P::Scalar as num_traits::Zero>::zero();
    let mut entries = [[[zero; MAX_LANES]; 3]; 3];
    let lanes = Pack::<S>::LANES;
    for l in 0..lanes {
        let rotation = exp_so3(&(axis.map(P::Scalar::cst) * angle.lane(l)));
        for (a, row) in entries.iter_mut().enumerate() {
            for (b, x) in row.iter_mut().enumerate() {
                x[l] = rotation[(a, b)];
            }
        }
    }
    let simd = angle.simd();
    let mut r = [[angle; 3]; 3];
    for (row, values) in r.iter_mut().zip(&entries) {
        for (x, lane_values) in row.iter_mut().zip(values) {
            *x = P::from_scalars(simd, &lane_values[..lanes]);
        }
    }
    r
}

/// A pose of lane numbers: rotation and translation.
#[derive(Debug, Clone, Copy)]
pub struct Pose<P> {
    /// Rotation (row by row).
    pub r: M3<P>,
    /// Translation \[m\].
    pub p: V3<P>,
}

/// The constant `v` in every lane of a 3-vector.
#[inline(always)]
pub fn splat3<S: Simd>(simd: S, v: [f64; 3]) -> V3<Pack<S>> {
    [Pack::splat(simd, v[0]), Pack::splat(simd, v[1]), Pack::splat(simd, v[2])]
}

/// The constant `v` in every lane of a 6-vector. Written out, not `v.map(..)`: that closure was
/// called outlined, its splats outside the target-feature region.
#[inline(always)]
pub fn splat6<S: Simd>(simd: S, v: &[f64; 6]) -> Tw<Pack<S>> {
    [Pack::splat(simd, v[0]), Pack::splat(simd, v[1]), Pack::splat(simd, v[2]), Pack::splat(simd, v[3]), Pack::splat(simd, v[4]), Pack::splat(simd, v[5])]
}

#[inline(always)]
fn add3<P: Lane>(a: &V3<P>, b: &V3<P>) -> V3<P> {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[inline(always)]
fn sub3<P: Lane>(a: &V3<P>, b: &V3<P>) -> V3<P> {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline(always)]
fn scale3<P: Lane>(a: &V3<P>, s: P) -> V3<P> {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// The angular part `ω` of a twist.
#[inline(always)]
pub fn ang<P: Lane>(x: &Tw<P>) -> V3<P> {
    [x[0], x[1], x[2]]
}

#[inline(always)]
fn lin<P: Lane>(x: &Tw<P>) -> V3<P> {
    [x[3], x[4], x[5]]
}

#[inline(always)]
fn tw<P: Lane>(w: &V3<P>, v: &V3<P>) -> Tw<P> {
    [w[0], w[1], w[2], v[0], v[1], v[2]]
}

/// `a + b`, component by component.
#[inline(always)]
pub fn add6<P: Lane>(a: &Tw<P>, b: &Tw<P>) -> Tw<P> {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3], a[4] + b[4], a[5] + b[5]]
}

/// `a − b`, component by component.
#[inline(always)]
pub fn sub6<P: Lane>(a: &Tw<P>, b: &Tw<P>) -> Tw<P> {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2], a[3] - b[3], a[4] - b[4], a[5] - b[5]]
}

/// `a s`, lane by lane.
#[inline(always)]
pub fn scale6<P: Lane>(a: &Tw<P>, s: P) -> Tw<P> {
    [a[0] * s, a[1] * s, a[2] * s, a[3] * s, a[4] * s, a[5] * s]
}

/// [`crate::lie::cross`].
#[inline(always)]
pub fn cross<P: Lane>(a: &V3<P>, b: &V3<P>) -> V3<P> {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// [`crate::lie::dot3`].
#[inline(always)]
pub fn dot3<P: Lane>(a: &V3<P>, b: &V3<P>) -> P {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// [`crate::lie::mul_mv`]: `m v`.
#[inline(always)]
pub fn mul_mv<P: Lane>(m: &M3<P>, v: &V3<P>) -> V3<P> {
    [m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2], m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2], m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2]]
}

/// [`crate::lie::mul_mtv`]: `mᵀ v`.
#[inline(always)]
pub fn mul_mtv<P: Lane>(m: &M3<P>, v: &V3<P>) -> V3<P> {
    [m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2], m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2], m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2]]
}

/// [`crate::lie::mul_mm`]: `a b`.
#[inline(always)]
fn mul_mm<P: Lane>(a: &M3<P>, b: &M3<P>) -> M3<P> {
    matrix!(|i, j| a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j])
}

/// [`crate::lie::hat3`].
#[inline(always)]
fn hat3<P: Lane>(w: &V3<P>) -> M3<P> {
    let z = w[0].like(0.0);
    [[z, -w[2], w[1]], [w[2], z, -w[0]], [-w[1], w[0], z]]
}

/// [`crate::lie::ad`]: `ad(x) y`.
#[inline(always)]
pub fn ad<P: Lane>(x: &Tw<P>, y: &Tw<P>) -> Tw<P> {
    let (wx, vx, wy, vy) = (ang(x), lin(x), ang(y), lin(y));
    tw(&cross(&wx, &wy), &add3(&cross(&wx, &vy), &cross(&vx, &wy)))
}

/// [`ad`] of values `x` (f64 packs) and lane numbers `y`: `ad` of `x` lifted to constants
/// ([`PackNumber::from_values`]) in fewer operations, each product `x_i y_j` as
/// `y_j.times(x_i)`. For finite values the bits are `ad`'s but for the sign of a zero tangent:
/// a dual product's tangent `0 · y_j + x_i ε_j` drops the `0 · y_j` (±0, or NaN where `y_j`
/// is not finite).
#[inline(always)]
pub fn ad_of_values<S: Simd, P: PackNumber<S>>(x: &Tw<Pack<S>>, y: &Tw<P>) -> Tw<P> {
    let (wx, vx, wy, vy) = (ang(x), lin(x), ang(y), lin(y));
    tw(&cross_of_values(&wx, &wy), &add3(&cross_of_values(&wx, &vy), &cross_of_values(&vx, &wy)))
}

/// [`ad`] of lane numbers `x` and values `y` (f64 packs), as [`ad_of_values`]: each product
/// `x_i y_j` as `x_i.times(y_j)`.
#[inline(always)]
pub fn ad_by_values<S: Simd, P: PackNumber<S>>(x: &Tw<P>, y: &Tw<Pack<S>>) -> Tw<P> {
    let (wx, vx, wy, vy) = (ang(x), lin(x), ang(y), lin(y));
    tw(&cross_by_values(&wx, &wy), &add3(&cross_by_values(&wx, &vy), &cross_by_values(&vx, &wy)))
}

/// [`cross`] of values `a` and lane numbers `b` ([`ad_of_values`]).
#[inline(always)]
fn cross_of_values<S: Simd, P: PackNumber<S>>(a: &V3<Pack<S>>, b: &V3<P>) -> V3<P> {
    [b[2].times(a[1]) - b[1].times(a[2]), b[0].times(a[2]) - b[2].times(a[0]), b[1].times(a[0]) - b[0].times(a[1])]
}

/// [`cross`] of lane numbers `a` and values `b` ([`ad_by_values`]).
#[inline(always)]
fn cross_by_values<S: Simd, P: PackNumber<S>>(a: &V3<P>, b: &V3<Pack<S>>) -> V3<P> {
    [a[1].times(b[2]) - a[2].times(b[1]), a[2].times(b[0]) - a[0].times(b[2]), a[0].times(b[1]) - a[1].times(b[0])]
}

/// [`crate::lie::coadj`]: `ad(x)ᵀ h`.
#[inline(always)]
pub fn coadj<P: Lane>(x: &Tw<P>, h: &Tw<P>) -> Tw<P> {
    let (w, v, hw, hv) = (ang(x), lin(x), ang(h), lin(h));
    tw(&add3(&cross(&w, &hw), &cross(&v, &hv)), &cross(&w, &hv))
}

/// [`crate::lie::ad_col`]: `ad(x) e_r`, built from the constant unit vector as there.
#[inline(always)]
pub fn ad_col<P: Lane>(x: &Tw<P>, r: usize) -> Tw<P> {
    let (w, v) = (ang(x), lin(x));
    let unit = |i: usize| {
        let mut u = [0.0; 3];
        u[i] = 1.0;
        u
    };
    if r < 3 {
        let er = like3(w[0], unit(r));
        tw(&cross(&w, &er), &cross(&v, &er))
    } else {
        tw(&like3(w[0], [0.0; 3]), &cross(&w, &like3(w[0], unit(r - 3))))
    }
}

/// The constant 3-vector `u` on the lanes of `x`.
#[inline(always)]
pub(crate) fn like3<P: Lane>(x: P, u: [f64; 3]) -> V3<P> {
    [x.like(u[0]), x.like(u[1]), x.like(u[2])]
}

/// [`crate::lie::unit_v6`]: `a e_r`, as `0 + a` in component r.
#[inline(always)]
pub fn unit6<P: Lane>(r: usize, a: P) -> Tw<P> {
    let mut x = [a.like(0.0); 6];
    x[r] += a;
    x
}

impl<P: Lane> Pose<P> {
    /// [`crate::lie::Se3::compose`]: `self · other`.
    #[inline(always)]
    pub fn compose(&self, other: &Self) -> Self {
        Pose { r: mul_mm(&self.r, &other.r), p: add3(&mul_mv(&self.r, &other.p), &self.p) }
    }

    /// [`crate::lie::Se3::adj_inv_transpose`]: `(Ad_{g⁻¹})ᵀ w`, a wrench carried to the parent
    /// frame.
    #[inline(always)]
    pub fn adj_inv_transpose(&self, w: &Tw<P>) -> Tw<P> {
        let rm = mul_mv(&self.r, &ang(w));
        let rf = mul_mv(&self.r, &lin(w));
        tw(&add3(&rm, &cross(&self.p, &rf)), &rf)
    }

    /// [`crate::lie::Se3::adj_inv`]: `Ad_{g⁻¹} x`.
    #[inline(always)]
    pub fn adj_inv(&self, x: &Tw<P>) -> Tw<P> {
        let w = ang(x);
        tw(&mul_mtv(&self.r, &w), &mul_mtv(&self.r, &sub3(&lin(x), &cross(&self.p, &w))))
    }
}

/// Pose, twist and acceleration of the walk's current site, on lane numbers (as
/// [`crate::kinematics::Frame`]): `g`, `η` and `ψ = η̇` in the site's body frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Frame<P> {
    pub(crate) g: Pose<P>,
    pub(crate) eta: Tw<P>,
    pub(crate) psi: Tw<P>,
}

impl<P: Lane> Frame<P> {
    /// The base of the chain: the identity pose, at rest, on the lanes of `zero`.
    #[inline(always)]
    pub(crate) fn base(zero: P) -> Self {
        Frame { g: const_pose(zero, &crate::lie::Se3::identity()), eta: [zero; 6], psi: [zero; 6] }
    }

    /// Across a joint or a rope step of relative pose `gs` (`kinematics::advance_joint_common`),
    /// with `S q̇` = `s_qd` and `S q̈ + Ṡ q̇` = `sd_qd`.
    #[inline(always)]
    pub(crate) fn advance(&mut self, gs: &Pose<P>, s_qd: &Tw<P>, sd_qd: &Tw<P>) {
        self.psi = gs.adj_inv(&add6(&add6(&self.psi, sd_qd), &ad(&self.eta, s_qd)));
        self.eta = gs.adj_inv(&add6(&self.eta, s_qd));
        self.g = self.g.compose(gs);
    }

    /// Across the constant offset `g_off` (`kinematics::advance_fixed`).
    #[inline(always)]
    pub(crate) fn advance_fixed(&mut self, g_off: &Pose<P>) {
        self.psi = g_off.adj_inv(&self.psi);
        self.eta = g_off.adj_inv(&self.eta);
        self.g = self.g.compose(g_off);
    }
}

/// The constant offset from a joint to its link's centre of mass, half the link's `length` [m]
/// along x.
#[inline(always)]
pub(crate) fn half_link<P: Lane>(zero: P, length: f64) -> Pose<P> {
    const_pose(zero, &crate::lie::Se3::translation(nalgebra::Vector3::new(0.5 * length, 0.0, 0.0)))
}

/// [`ExpCoeffs`] of every lane, as packs: each lane's are computed by the f64 code itself,
/// whose series/closed-form branch depends on the lane's own s.
#[derive(Debug, Clone, Copy)]
pub struct Coeffs<P: Lane> {
    /// `s = ω·ω`.
    pub s: P,
    /// `[c₁, g₂, g₃]` of exp.
    pub exp: [P; 3],
    /// `f₁ … f₄` of `T(Ω)`.
    pub f: [P; 4],
    /// Their derivatives by s.
    pub df: [P; 4],
}

impl<P: Lane> Coeffs<P> {
    /// The coefficients at `s`, lane by lane, as `ExpCoeffs::new` computes them
    /// ([`Lane::exp_coeffs`]).
    #[inline(always)]
    pub fn new(s: P) -> Self {
        P::exp_coeffs(s)
    }

    /// The series branch of `lie::coefficients`, operation for operation.
    #[inline(always)]
    pub(crate) fn series(s: P) -> Self {
        let (h4, h5) = (poly(&H4, s), poly(&H5, s));
        let (dh4, dh5) = (dpoly(&H4, s), dpoly(&H5, s));
        let g3 = s.like(1.0 / 6.0) - s * h5;
        let g2 = s.like(0.5) - s * h4;
        let c1 = s.like(1.0) - s * g3;
        let dg3 = -(h5 + s * dh5);
        let dg2 = -(h4 + s * dh4);
        let dc1 = -(g3 + s * dg3);
        Coeffs {
            s,
            exp: [c1, g2, g3],
            f: [(g2 * 4.0 - c1) * 0.5, (g3 * 5.0 - g2) * 0.5, (g3 - h4 * 2.0) * 0.5, (h4 - h5 * 3.0) * 0.5],
            df: [(dg2 * 4.0 - dc1) * 0.5, (dg3 * 5.0 - dg2) * 0.5, (dg3 - dh4 * 2.0) * 0.5, (dh4 - dh5 * 3.0) * 0.5],
        }
    }
}

/// `lie::poly`: Σ c_j s^j by Horner.
#[inline(always)]
fn poly<P: Lane>(c: &[f64], s: P) -> P {
    let mut acc = s.like(c[c.len() - 1]);
    for &cj in c[..c.len() - 1].iter().rev() {
        acc = acc * s + cj;
    }
    acc
}

/// `lie::dpoly`: its derivative by s.
#[inline(always)]
fn dpoly<P: Lane>(c: &[f64], s: P) -> P {
    let mut acc = s.like(c[c.len() - 1] * (c.len() - 1) as f64);
    for j in (1..c.len() - 1).rev() {
        acc = acc * s + c[j] * j as f64;
    }
    acc
}

/// [`crate::lie::Dexp`] on packs: `T(Ω) = [[A, 0], [B, A]]`.
#[derive(Debug, Clone, Copy)]
pub struct Dexp<P: Lane> {
    /// Diagonal block.
    pub a: M3<P>,
    /// Lower-left block.
    pub b: M3<P>,
}

impl<P: Lane> Dexp<P> {
    /// [`crate::lie::Dexp::apply`]: `T(Ω) z`.
    #[inline(always)]
    pub fn apply(&self, z: &Tw<P>) -> Tw<P> {
        let zw = ang(z);
        tw(&mul_mv(&self.a, &zw), &add3(&mul_mv(&self.b, &zw), &mul_mv(&self.a, &lin(z))))
    }

    /// [`crate::lie::dexp_transpose_apply`]: `T(Ω)ᵀ w`.
    #[inline(always)]
    pub fn apply_transpose(&self, w: &Tw<P>) -> Tw<P> {
        let wv = lin(w);
        tw(&add3(&mul_mtv(&self.a, &ang(w)), &mul_mtv(&self.b, &wv)), &mul_mtv(&self.a, &wv))
    }
}

/// [`crate::lie::exp_and_dexp`]: `exp(Ω)`, `T(Ω)` and the coefficients they share.
#[inline(always)]
pub fn exp_and_dexp<P: Lane>(x: &Tw<P>) -> (Pose<P>, Dexp<P>, Coeffs<P>) {
    let (w, v) = (ang(x), lin(x));
    let coeffs = Coeffs::new(dot3(&w, &w));
    let s = coeffs.s;
    let [c1, g2, g3] = coeffs.exp;
    // exp_se3_with: p = v + (ω × v) g₂ + ω^² v g₃, R by Rodrigues.
    let hat2 = sub3(&scale3(&w, dot3(&w, &v)), &scale3(&v, s));
    let p = add3(&add3(&v, &scale3(&cross(&w, &v), g2)), &scale3(&hat2, g3));
    let wh = hat3(&w);
    let z = s.like(0.0);
    let diag = s.like(1.0) - g2 * s;
    let r = matrix!(|i, j| wh[i][j] * c1 + w[i] * w[j] * g2 + if i == j { diag } else { z });
    // Dexp::with_coeffs
    let c = dot3(&w, &v);
    let vh = hat3(&v);
    let [f1, f2, f3, f4] = coeffs.f;
    let (alpha, beta) = (f1 - s * f3, f2 - s * f4);
    let (k3, k4) = (c * f3 * 2.0, c * f4 * 2.0);
    let (a_diag, b_diag) = (s.like(1.0) - beta * s, k4 * s - beta * c * 2.0);
    let a = matrix!(|i, j| wh[i][j] * alpha + w[i] * w[j] * beta + if i == j { a_diag } else { z });
    let b = matrix!(|i, j| vh[i][j] * alpha + (w[i] * v[j] + v[i] * w[j]) * beta - wh[i][j] * k3 - w[i] * w[j] * k4 + if i == j { b_diag } else { z });
    (Pose { r, p }, Dexp { a, b }, coeffs)
}

/// `Ȧ z` of [`dexp_dot_apply`] (`lie`'s closure `a_dot`), a function called directly: a
/// closure may be called outlined, outside the target-feature region.
#[inline(always)]
fn a_dot<P: Lane>(w: &V3<P>, wd: &V3<P>, s: P, sd: P, [alpha, alpha_d, beta, beta_d]: [P; 4], z: &V3<P>) -> V3<P> {
    let hat2_apply = sub3(&scale3(w, dot3(w, z)), &scale3(z, s));
    let w2z_dot = sub3(&add3(&scale3(wd, dot3(w, z)), &scale3(w, dot3(wd, z))), &scale3(z, sd));
    add3(&add3(&add3(&scale3(&cross(w, z), alpha_d), &scale3(&cross(wd, z), alpha)), &scale3(&hat2_apply, beta_d)), &scale3(&w2z_dot, beta))
}

/// [`crate::lie::dexp_dot_apply`]: `Ṫ(Ω, Ω̇) y`.
#[inline(always)]
pub fn dexp_dot_apply<P: Lane>(x: &Tw<P>, xd: &Tw<P>, coeffs: &Coeffs<P>, y: &Tw<P>) -> Tw<P> {
    let (w, v, wd, vd) = (ang(x), lin(x), ang(xd), lin(xd));
    let s = coeffs.s;
    let [_, _, f3, f4] = coeffs.f;
    let sd = dot3(&w, &wd) * 2.0;
    let c = dot3(&w, &v);
    let cd = dot3(&wd, &v) + dot3(&w, &vd);
    let fd = [coeffs.df[0] * sd, coeffs.df[1] * sd, coeffs.df[2] * sd, coeffs.df[3] * sd];
    let (alpha, beta) = (coeffs.f[0] - s * f3, coeffs.f[1] - s * f4);
    let alpha_d = fd[0] - sd * f3 - s * fd[2];
    let beta_d = fd[1] - sd * f4 - s * fd[3];
    let (k3, k4) = (c * f3 * 2.0, c * f4 * 2.0);
    let k3_d = (cd * f3 + c * fd[2]) * 2.0;
    let k4_d = (cd * f4 + c * fd[3]) * 2.0;
    let a_coeffs = [alpha, alpha_d, beta, beta_d];
    let (yw, yv) = (ang(y), lin(y));
    let wy = dot3(&w, &yw);
    let wdy = dot3(&wd, &yw);
    let w2y = sub3(&scale3(&w, wy), &scale3(&yw, s));
    let w2y_dot = sub3(&add3(&scale3(&wd, wy), &scale3(&w, wdy)), &scale3(&yw, sd));
    let v2y = sub3(&add3(&scale3(&w, dot3(&v, &yw)), &scale3(&v, wy)), &scale3(&yw, c * 2.0));
    let v2y_dot = sub3(
        &add3(&add3(&add3(&scale3(&wd, dot3(&v, &yw)), &scale3(&w, dot3(&vd, &yw))), &scale3(&vd, wy)), &scale3(&v, wdy)),
        &scale3(&yw, cd * 2.0),
    );
    let b_dot_y = sub3(
        &sub3(
            &sub3(
                &sub3(
                    &add3(&add3(&add3(&scale3(&cross(&v, &yw), alpha_d), &scale3(&cross(&vd, &yw), alpha)), &scale3(&v2y, beta_d)), &scale3(&v2y_dot, beta)),
                    &scale3(&cross(&w, &yw), k3_d),
                ),
                &scale3(&cross(&wd, &yw), k3),
            ),
            &scale3(&w2y, k4_d),
        ),
        &scale3(&w2y_dot, k4),
    );
    tw(&a_dot(&w, &wd, s, sd, a_coeffs, &yw), &add3(&b_dot_y, &a_dot(&w, &wd, s, sd, a_coeffs, &yv)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coefficients_of_mixed_and_series_lanes_are_the_f64_ones() {
        // Lanes below and above the series threshold (and exactly at it), on the scalar set.
        let simd = pulp::Scalar::new();
        for s in [0.0, 1e-9, 0.3, 0.999, SERIES_BELOW, 1.5, 40.0] {
            let c = Coeffs::new(Pack::splat(simd, s));
            let f = ExpCoeffs::new(s);
            let got: Vec<f64> = c.exp.iter().chain(&c.f).chain(&c.df).map(|p| p.lanes()[0]).collect();
            let want: Vec<f64> = f.exp.iter().chain(&f.f).chain(&f.df).copied().collect();
            assert_eq!(got.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), want.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), "s = {s}");
        }
        #[cfg(target_arch = "x86_64")]
        if let Some(simd) = pulp::x86::V3::try_new() {
            // A pack mixing the branches takes the lane-by-lane path.
            let s = [0.2, 3.0, 0.7, 1.0];
            let c = Coeffs::new(Pack::from_lanes(simd, &s));
            for (l, &sl) in s.iter().enumerate() {
                let f = ExpCoeffs::new(sl);
                assert_eq!(c.f[2].lanes()[l].to_bits(), f.f[2].to_bits(), "lane {l}");
                assert_eq!(c.df[3].lanes()[l].to_bits(), f.df[3].to_bits(), "lane {l}");
            }
        }
    }
}
