//! SE(3) and se(3): poses, twists, adjoints, the exponential map and its tangent operator.
//!
//! # Conventions (used everywhere in this crate, never mixed)
//!
//! - A twist, strain or wrench is a 6-vector with the **angular part first**: `x = [ω; v]`
//!   (SoRoSim, sophus). [`V6`] stores it in that order.
//! - Poses are `g = (R, p)`, acting as `g · X = R X + p`; `g_a_from_b` maps frame b to frame a.
//! - Kinematics are body-frame: `∂g/∂X = g·ξ^` and `∂g/∂t = g·η^`.
//!
//! ```text
//! hat(x)  = [ ω^  v ]      ad(x) = [ ω^  0  ]     coadj(x) = [ ω^  v^ ] = −ad(x)ᵀ
//!           [ 0   0 ]              [ v^  ω^ ]                [ 0   ω^ ]
//! Ad_g    = [ R    0 ]     Ad_g⁻¹ = [ Rᵀ       0  ]
//!           [ p^R  R ]              [ −Rᵀp^   Rᵀ ]
//! ```
//!
//! The tangent operator `T(Ω) = Σ_k ad(Ω)^k / (k+1)!` (SoRoSim's `Texp`, the left Jacobian of
//! `exp`) satisfies `d/dt exp(Ω) = hat(T(Ω) Ω̇) exp(Ω)`. With `a = ad(Ω)` and `θ = |ω|`,
//! `T = I + f₁ a + f₂ a² + f₃ a³ + f₄ a⁴`, and every coefficient is a function of `s = θ²`.
//! Near `s = 0` they all follow from two power series in `s` (never in θ; see [`ExpCoeffs`]), so
//! duals carried through them stay exact at the straight rope, where `θ = √s` has no derivative.

use nalgebra::{Matrix3, Matrix4, SVector, Vector3};

use crate::scalar::{Dual, Real};

/// A 6-vector `[ω; v]` (twist, strain, wrench).
pub type V6<T> = SVector<T, 6>;

/// `a × b`, written out: nalgebra's generic version is not inlined for dual scalars, and this
/// is the innermost operation of the recursion.
#[inline(always)]
pub fn cross<T: Real>(a: &Vector3<T>, b: &Vector3<T>) -> Vector3<T> {
    Vector3::new(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
}

/// `M v` for 3 × 3 `M`, written out (see [`cross`]).
#[inline(always)]
pub fn mul_mv<T: Real>(m: &Matrix3<T>, v: &Vector3<T>) -> Vector3<T> {
    let row = |i: usize| m[(i, 0)] * v[0] + m[(i, 1)] * v[1] + m[(i, 2)] * v[2];
    Vector3::new(row(0), row(1), row(2))
}

/// `Mᵀ v` for 3 × 3 `M`, without forming the transpose.
#[inline(always)]
pub fn mul_mtv<T: Real>(m: &Matrix3<T>, v: &Vector3<T>) -> Vector3<T> {
    let col = |i: usize| m[(0, i)] * v[0] + m[(1, i)] * v[1] + m[(2, i)] * v[2];
    Vector3::new(col(0), col(1), col(2))
}

/// `A B` for 3 × 3 matrices, written out (see [`cross`]).
#[inline(always)]
pub fn mul_mm<T: Real>(a: &Matrix3<T>, b: &Matrix3<T>) -> Matrix3<T> {
    let e = |i: usize, j: usize| a[(i, 0)] * b[(0, j)] + a[(i, 1)] * b[(1, j)] + a[(i, 2)] * b[(2, j)];
    Matrix3::new(e(0, 0), e(0, 1), e(0, 2), e(1, 0), e(1, 1), e(1, 2), e(2, 0), e(2, 1), e(2, 2))
}

/// Skew matrix `w^` with `w^ y = w × y`.
#[inline]
pub fn hat3<T: Real>(w: &Vector3<T>) -> Matrix3<T> {
    let z = T::zero();
    Matrix3::new(z, -w[2], w[1], w[2], z, -w[0], -w[1], w[0], z)
}

/// Angular part `ω` of `[ω; v]`.
#[inline]
pub fn ang<T: Real>(x: &V6<T>) -> Vector3<T> {
    Vector3::new(x[0], x[1], x[2])
}

/// Linear part `v` of `[ω; v]`.
#[inline]
pub fn lin<T: Real>(x: &V6<T>) -> Vector3<T> {
    Vector3::new(x[3], x[4], x[5])
}

/// `[ω; v]` from its parts.
#[inline]
pub fn v6<T: Real>(w: &Vector3<T>, v: &Vector3<T>) -> V6<T> {
    V6::from([w[0], w[1], w[2], v[0], v[1], v[2]])
}

/// `ad(x) y = [ωx × ωy; ωx × vy + vx × ωy]` (the Lie bracket `[x, y]`).
#[inline]
pub fn ad<T: Real>(x: &V6<T>, y: &V6<T>) -> V6<T> {
    let (wx, vx, wy, vy) = (ang(x), lin(x), ang(y), lin(y));
    v6(&cross(&wx, &wy), &(cross(&wx, &vy) + cross(&vx, &wy)))
}

/// `coadj(x) h = [ω × hω + v × hv; ω × hv]` (= `−ad(x)ᵀ h`), for wrenches `h`.
#[inline]
pub fn coadj<T: Real>(x: &V6<T>, h: &V6<T>) -> V6<T> {
    let (w, v, hw, hv) = (ang(x), lin(x), ang(h), lin(h));
    v6(&(cross(&w, &hw) + cross(&v, &hv)), &cross(&w, &hv))
}

/// `a x` for a constant `a` (the same products as `x * T::cst(a)` on f64; on duals, without the
/// products with a constant's zero tangents).
#[inline]
pub fn scale<T: Real>(x: &V6<T>, a: f64) -> V6<T> {
    x.map(|e| e * a)
}

/// `x[r] += a`, written as one constant-index update per `r`. A store at a run-time index keeps
/// `x` in memory, and reading it back whole right after stalls store forwarding (once per
/// Magnus step in the walk); with constant indices an f64 `x` stays in registers.
#[inline(always)]
pub fn add_to_component<T: Real>(x: &mut V6<T>, r: usize, a: T) {
    debug_assert!(r < 6, "a twist has six components, got index {r}");
    match r {
        0 => x[0] += a,
        1 => x[1] += a,
        2 => x[2] += a,
        3 => x[3] += a,
        4 => x[4] += a,
        _ => x[5] += a,
    }
}

/// `a e_r`, the twist with `a` in component `r` and zeros elsewhere (see [`add_to_component`]).
#[inline(always)]
pub fn unit_v6<T: Real>(r: usize, a: T) -> V6<T> {
    let mut x = V6::zeros();
    add_to_component(&mut x, r, a);
    x
}

/// `ad(x) e_r`: column `r` of `ad(x)` (used for sparse basis columns).
#[inline]
pub fn ad_col<T: Real>(x: &V6<T>, r: usize) -> V6<T> {
    let (w, v) = (ang(x), lin(x));
    // Built from constants, not by a store at index `i` (see `add_to_component`).
    let e = |i: usize| {
        let (z, o) = (T::zero(), T::one());
        match i {
            0 => Vector3::new(o, z, z),
            1 => Vector3::new(z, o, z),
            _ => Vector3::new(z, z, o),
        }
    };
    if r < 3 {
        let er = e(r);
        v6(&cross(&w, &er), &cross(&v, &er))
    } else {
        v6(&Vector3::zeros(), &cross(&w, &e(r - 3)))
    }
}

/// A rigid transformation `g = (R, p)` ∈ SE(3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Se3<T: Real> {
    /// Rotation.
    pub r: Matrix3<T>,
    /// Translation.
    pub p: Vector3<T>,
}

impl<T: Real> Se3<T> {
    /// The identity.
    pub fn identity() -> Self {
        Se3 { r: Matrix3::identity(), p: Vector3::zeros() }
    }

    /// A pure translation.
    pub fn translation(p: Vector3<T>) -> Self {
        Se3 { r: Matrix3::identity(), p }
    }

    /// Group product `self · other`.
    #[inline]
    pub fn compose(&self, other: &Self) -> Self {
        Se3 { r: mul_mm(&self.r, &other.r), p: mul_mv(&self.r, &other.p) + self.p }
    }

    /// Inverse `(Rᵀ, −Rᵀ p)`.
    pub fn inverse(&self) -> Self {
        Se3 { r: self.r.transpose(), p: -mul_mtv(&self.r, &self.p) }
    }

    /// `Ad_g x = [R ω; p × Rω + R v]`.
    #[inline]
    pub fn adj(&self, x: &V6<T>) -> V6<T> {
        let rw = mul_mv(&self.r, &ang(x));
        v6(&rw, &(cross(&self.p, &rw) + mul_mv(&self.r, &lin(x))))
    }

    /// `Ad_{g⁻¹} x = [Rᵀ ω; Rᵀ (v − p × ω)]`.
    #[inline]
    pub fn adj_inv(&self, x: &V6<T>) -> V6<T> {
        let w = ang(x);
        v6(&mul_mtv(&self.r, &w), &mul_mtv(&self.r, &(lin(x) - cross(&self.p, &w))))
    }

    /// `(Ad_{g⁻¹})ᵀ w = [R m + p × R f; R f]` for a wrench `w = [m; f]`: a wrench at the child
    /// frame of `g` expressed at its parent (the adjoint of [`Se3::adj_inv`] for the pairing of
    /// wrenches with twists).
    #[inline]
    pub fn adj_inv_transpose(&self, w: &V6<T>) -> V6<T> {
        let rm = mul_mv(&self.r, &ang(w));
        let rf = mul_mv(&self.r, &lin(w));
        v6(&(rm + cross(&self.p, &rf)), &rf)
    }

    /// The 4 × 4 homogeneous matrix.
    pub fn to_matrix(&self) -> Matrix4<T> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.r);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.p);
        m
    }

    /// Converts the scalar type (drops derivatives).
    pub fn re(&self) -> Se3<f64> {
        Se3 { r: self.r.map(|x| x.re()), p: self.p.map(|x| x.re()) }
    }
}

/// Horner evaluation of `Σ c_j s^j`.
#[inline]
fn poly<T: Real>(c: &[f64], s: T) -> T {
    let mut acc = T::cst(c[c.len() - 1]);
    for &cj in c[..c.len() - 1].iter().rev() {
        acc = acc * s + cj;
    }
    acc
}

/// Horner evaluation of `d/ds Σ c_j s^j`.
#[inline]
fn dpoly<T: Real>(c: &[f64], s: T) -> T {
    let mut acc = T::cst(c[c.len() - 1] * (c.len() - 1) as f64);
    for j in (1..c.len() - 1).rev() {
        acc = acc * s + c[j] * j as f64;
    }
    acc
}

/// `a · b` for 3-vectors, written out (see [`cross`]).
#[inline(always)]
pub fn dot3<T: Real>(a: &Vector3<T>, b: &Vector3<T>) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// A 3 × 3 matrix from its entries `e(i, j)`, unrolled.
#[inline(always)]
fn mat3<T: Real>(e: impl Fn(usize, usize) -> T) -> Matrix3<T> {
    Matrix3::new(e(0, 0), e(0, 1), e(0, 2), e(1, 0), e(1, 1), e(1, 2), e(2, 0), e(2, 1), e(2, 2))
}

/// `ω^² y = ω (ω·y) − s y` with `s = ω·ω`.
#[inline(always)]
fn hat2_apply<T: Real>(w: &Vector3<T>, s: T, y: &Vector3<T>) -> Vector3<T> {
    w * dot3(w, y) - y * s
}

/// Below this `s = θ²` the coefficients come from power series in `s`, above it from closed
/// forms in θ (whose cancellation there is below 1e-13 relative).
pub const SERIES_BELOW: f64 = 1.0;

// The two deepest functions of s = θ² as Taylor series (9 terms: for s < 1 the first omitted
// term is below 1e-20 relative):
//   h₄(s) = (cos θ − 1 + θ²/2)/θ⁴ = Σ_k (−1)^k s^k/(2k+4)!,
//   h₅(s) = (sin θ − θ + θ³/6)/θ⁵ = Σ_k (−1)^k s^k/(2k+5)!.
// Every other coefficient follows from them by products and sums only, so with no cancellation
// near s = 0 and exact duals there (see `ExpCoeffs::new`).
pub(crate) const H4: [f64; 9] = [1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0, -1.0 / 3628800.0, 1.0 / 479001600.0, -1.0 / 87178291200.0, 1.0 / 20922789888000.0, -1.0 / 6402373705728000.0, 1.0 / 2432902008176640000.0];
pub(crate) const H5: [f64; 9] = [1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0, -1.0 / 39916800.0, 1.0 / 6227020800.0, -1.0 / 1307674368000.0, 1.0 / 355687428096000.0, -1.0 / 121645100408832000.0, 1.0 / 51090942171709440000.0];

/// The exponential's coefficients from `(h₄, h₅)`: `g₃ = 1/6 − s h₅`, `g₂ = 1/2 − s h₄`,
/// `c₁ = 1 − s g₃`.
#[inline]
fn exp_from_h<T: Real>(s: T, h4: T, h5: T) -> [T; 3] {
    let g3 = T::cst(1.0 / 6.0) - s * h5;
    let g2 = T::cst(0.5) - s * h4;
    [T::one() - s * g3, g2, g3]
}

/// `(c₁, g₂, g₃) = (sin θ/θ, (1 − cos θ)/θ², (θ − sin θ)/θ³)` as functions of `s = θ²`.
#[inline]
pub fn exp_coeffs<T: Real>(s: T) -> [T; 3] {
    if s.re() < SERIES_BELOW {
        exp_from_h(s, poly(&H4, s), poly(&H5, s))
    } else {
        let t = s.sqrt();
        let (sn, cs) = t.sin_cos();
        [sn / t, (T::one() - cs) / s, (t - sn) / (s * t)]
    }
}

/// Every scalar function of `s = θ²` (θ = |ω|) that `exp(Ω)`, `T(Ω)` and `Ṫ(Ω, Ω̇)` need.
#[derive(Debug, Clone, Copy)]
pub struct ExpCoeffs<T: Real> {
    /// `s = ω·ω`.
    pub s: T,
    /// `(c₁, g₂, g₃)` of [`exp_coeffs`].
    pub exp: [T; 3],
    /// `f₁ … f₄` of `T(Ω) = I + Σ f_k ad(Ω)^k`.
    pub f: [T; 4],
    /// `df₁/ds … df₄/ds`.
    pub df: [T; 4],
}

impl<T: Real> ExpCoeffs<T> {
    /// The coefficients at `s`. Series branch: `f₁ = (4g₂ − c₁)/2`, `f₂ = (5g₃ − g₂)/2`,
    /// `f₃ = (g₃ − 2h₄)/2`, `f₄ = (h₄ − 3h₅)/2` and their `s`-derivatives by the chain rule;
    /// closed branch: SoRoSim's `variable_expmap_gTgTgd.m`.
    ///
    /// They are scalar functions of `s`, so a dual `s` goes through [`Real::lift`]: one f64 pass
    /// with a single tangent, then the chain rule for every tangent of `s`.
    pub fn new(s: T) -> Self {
        let [c1, g2, g3, f1, f2, f3, f4, d1, d2, d3, d4] = T::lift(s, coefficients::<f64>, coefficients::<Dual<1>>);
        ExpCoeffs { s, exp: [c1, g2, g3], f: [f1, f2, f3, f4], df: [d1, d2, d3, d4] }
    }
}

/// `[c₁, g₂, g₃, f₁, f₂, f₃, f₄, f₁', f₂', f₃', f₄']` at `s` (see [`ExpCoeffs::new`]).
fn coefficients<T: Real>(s: T) -> [T; 11] {
    if s.re() < SERIES_BELOW {
        let (h4, h5) = (poly(&H4, s), poly(&H5, s));
        let (dh4, dh5) = (dpoly(&H4, s), dpoly(&H5, s));
        let [c1, g2, g3] = exp_from_h(s, h4, h5);
        let dg3 = -(h5 + s * dh5);
        let dg2 = -(h4 + s * dh4);
        let dc1 = -(g3 + s * dg3);
        [
            c1,
            g2,
            g3,
            (g2 * 4.0 - c1) * 0.5,
            (g3 * 5.0 - g2) * 0.5,
            (g3 - h4 * 2.0) * 0.5,
            (h4 - h5 * 3.0) * 0.5,
            (dg2 * 4.0 - dc1) * 0.5,
            (dg3 * 5.0 - dg2) * 0.5,
            (dg3 - dh4 * 2.0) * 0.5,
            (dh4 - dh5 * 3.0) * 0.5,
        ]
    } else {
        let t = s.sqrt();
        let (sn, cs) = t.sin_cos();
        let t2 = s;
        let t3 = s * t;
        let t4 = s * s;
        let t5 = t4 * t;
        let t6 = t4 * s;
        // df_k/dθ from the closed forms; df/ds = (df/dθ) / (2θ).
        let u3 = (T::cst(8.0) - t2) * cs + t * sn * 5.0 - 8.0;
        let u4 = (T::cst(15.0) - t2) * sn - t * cs * 7.0 - t * 8.0;
        let inv2t = T::one() / (t * 2.0);
        [
            sn / t,
            (T::one() - cs) / s,
            (t - sn) / t3,
            (T::cst(4.0) - cs * 4.0 - t * sn) / (t2 * 2.0),
            (t * 4.0 - sn * 5.0 + t * cs) / (t3 * 2.0),
            (T::cst(2.0) - cs * 2.0 - t * sn) / (t4 * 2.0),
            (t * 2.0 - sn * 3.0 + t * cs) / (t5 * 2.0),
            u3 / (t3 * 2.0) * inv2t,
            u4 / (t4 * 2.0) * inv2t,
            u3 / (t5 * 2.0) * inv2t,
            u4 / (t6 * 2.0) * inv2t,
        ]
    }
}

/// Rodrigues: `exp(ω^) = I + c₁ ω^ + g₂ ω^²`, with `ω^² = ωωᵀ − sI`.
#[inline]
fn rodrigues<T: Real>(w: &Vector3<T>, s: T, c1: T, g2: T) -> Matrix3<T> {
    let wh = hat3(w);
    let diag = T::one() - g2 * s;
    mat3(|i, j| wh[(i, j)] * c1 + w[i] * w[j] * g2 + if i == j { diag } else { T::zero() })
}

/// Rotation `exp(w^)` (Rodrigues).
pub fn exp_so3<T: Real>(w: &Vector3<T>) -> Matrix3<T> {
    let s = dot3(w, w);
    let [c1, g2, _] = exp_coeffs(s);
    rodrigues(w, s, c1, g2)
}

/// `exp(hat(Ω))` from its coefficients: `R = I + c₁ ω^ + g₂ ω^²`, `p = (I + g₂ ω^ + g₃ ω^²) v`.
#[inline]
fn exp_se3_with<T: Real>(x: &V6<T>, s: T, [c1, g2, g3]: [T; 3]) -> Se3<T> {
    let (w, v) = (ang(x), lin(x));
    let p = v + cross(&w, &v) * g2 + hat2_apply(&w, s, &v) * g3;
    Se3 { r: rodrigues(&w, s, c1, g2), p }
}

/// `exp(hat(Ω))` for `Ω = [ω; v]`.
pub fn exp_se3<T: Real>(x: &V6<T>) -> Se3<T> {
    let s = dot3(&ang(x), &ang(x));
    exp_se3_with(x, s, exp_coeffs(s))
}

/// `exp(hat(Ω))` and `T(Ω)`, sharing their coefficients (one Magnus step needs both).
pub fn exp_and_dexp<T: Real>(x: &V6<T>) -> (Se3<T>, Dexp<T>) {
    let coeffs = ExpCoeffs::new(dot3(&ang(x), &ang(x)));
    (exp_se3_with(x, coeffs.s, coeffs.exp), Dexp::with_coeffs(x, coeffs))
}

/// `T(Ω)` in block form `[[A, 0], [B, A]]` (every power of `ad(Ω)` has this shape).
///
/// With `W = ω^`, `V = v^`, `s = ω·ω`, `c = ω·v`, the lower blocks of `ad(Ω)^k` reduce to
/// `V₂ = VW + WV = ωvᵀ + vωᵀ − 2cI`, `V₃ = −sV − 2cW`, `V₄ = −sV₂ − 2cW²`, and `W³ = −sW`,
/// `W⁴ = −sW²`, so with `α = f₁ − s f₃`, `β = f₂ − s f₄`:
/// ```text
/// A = I + α W + β W²,     B = α V + β V₂ − 2c (f₃ W + f₄ W²).
/// ```
#[derive(Debug, Clone, Copy)]
pub struct Dexp<T: Real> {
    /// Diagonal block `A`.
    pub a: Matrix3<T>,
    /// Lower-left block `B`.
    pub b: Matrix3<T>,
    /// The coefficients it was built from.
    pub coeffs: ExpCoeffs<T>,
}

impl<T: Real> Dexp<T> {
    /// `T(Ω)` for `Ω = [ω; v]`.
    pub fn new(x: &V6<T>) -> Self {
        Self::with_coeffs(x, ExpCoeffs::new(dot3(&ang(x), &ang(x))))
    }

    fn with_coeffs(x: &V6<T>, coeffs: ExpCoeffs<T>) -> Self {
        let (w, v) = (ang(x), lin(x));
        let (wh, vh) = (hat3(&w), hat3(&v));
        let s = coeffs.s;
        let c = dot3(&w, &v);
        let [f1, f2, f3, f4] = coeffs.f;
        let (alpha, beta) = (f1 - s * f3, f2 - s * f4);
        let (k3, k4) = (c * f3 * 2.0, c * f4 * 2.0);
        let (a_diag, b_diag) = (T::one() - beta * s, k4 * s - beta * c * 2.0);
        let delta = |i: usize, j: usize, d: T| if i == j { d } else { T::zero() };
        let a = mat3(|i, j| wh[(i, j)] * alpha + w[i] * w[j] * beta + delta(i, j, a_diag));
        let b = mat3(|i, j| {
            vh[(i, j)] * alpha + (w[i] * v[j] + v[i] * w[j]) * beta - wh[(i, j)] * k3 - w[i] * w[j] * k4 + delta(i, j, b_diag)
        });
        Dexp { a, b, coeffs }
    }

    /// `T(Ω) z`.
    #[inline]
    pub fn apply(&self, z: &V6<T>) -> V6<T> {
        let zw = ang(z);
        v6(&mul_mv(&self.a, &zw), &(mul_mv(&self.b, &zw) + mul_mv(&self.a, &lin(z))))
    }

    /// `T(Ω)ᵀ w = [Aᵀ w_ω + Bᵀ w_v; Aᵀ w_v]` (a wrench pulled back through `T`).
    #[inline]
    pub fn apply_transpose(&self, w: &V6<T>) -> V6<T> {
        dexp_transpose_apply(&self.a, &self.b, w)
    }

    /// The full 6 × 6 matrix (tests and diagnostics).
    pub fn matrix(&self) -> nalgebra::SMatrix<T, 6, 6> {
        let mut m = nalgebra::SMatrix::<T, 6, 6>::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.a);
        m.fixed_view_mut::<3, 3>(3, 0).copy_from(&self.b);
        m.fixed_view_mut::<3, 3>(3, 3).copy_from(&self.a);
        m
    }
}

/// [`Dexp::apply_transpose`] from the blocks `A`, `B` alone (what a recorded step keeps).
#[inline]
pub fn dexp_transpose_apply<T: Real>(a: &Matrix3<T>, b: &Matrix3<T>, w: &V6<T>) -> V6<T> {
    let wv = lin(w);
    v6(&(mul_mtv(a, &ang(w)) + mul_mtv(b, &wv)), &mul_mtv(a, &wv))
}

/// `Ṫ(Ω, Ω̇) y`: the time derivative of the tangent operator along `Ω̇`, applied to `y`.
///
/// The time derivative of the block form of [`Dexp`], applied to vectors: with `ṡ = 2ω·ω̇`,
/// `ċ = ω̇·v + ω·v̇`, `ḟ_k = f_k'(s) ṡ`, `α̇ = ḟ₁ − ṡf₃ − sḟ₃`, `β̇ = ḟ₂ − ṡf₄ − sḟ₄`,
/// `κ₃ = 2cf₃`, `κ₄ = 2cf₄`:
/// ```text
/// Ȧ y = α̇ ω×y + α ω̇×y + β̇ W²y + β (W²)˙y,        W²y = ω(ω·y) − sy
/// Ḃ y = α̇ v×y + α v̇×y + β̇ V₂y + β V̇₂y − κ̇₃ ω×y − κ₃ ω̇×y − κ̇₄ W²y − κ₄ (W²)˙y
/// Ṫ y = [Ȧ y_ω; Ḃ y_ω + Ȧ y_v]
/// ```
/// Products and sums only: no division by θ.
pub fn dexp_dot_apply<T: Real>(x: &V6<T>, xd: &V6<T>, coeffs: &ExpCoeffs<T>, y: &V6<T>) -> V6<T> {
    let (w, v, wd, vd) = (ang(x), lin(x), ang(xd), lin(xd));
    let s = coeffs.s;
    let [_, _, f3, f4] = coeffs.f;
    let sd = dot3(&w, &wd) * 2.0;
    let c = dot3(&w, &v);
    let cd = dot3(&wd, &v) + dot3(&w, &vd);
    let fd = coeffs.df.map(|d| d * sd);
    let (alpha, beta) = (coeffs.f[0] - s * f3, coeffs.f[1] - s * f4);
    let alpha_d = fd[0] - sd * f3 - s * fd[2];
    let beta_d = fd[1] - sd * f4 - s * fd[3];
    let (k3, k4) = (c * f3 * 2.0, c * f4 * 2.0);
    let k3_d = (cd * f3 + c * fd[2]) * 2.0;
    let k4_d = (cd * f4 + c * fd[3]) * 2.0;
    let a_dot = |z: &Vector3<T>| {
        let w2z_dot = wd * dot3(&w, z) + w * dot3(&wd, z) - z * sd;
        cross(&w, z) * alpha_d + cross(&wd, z) * alpha + hat2_apply(&w, s, z) * beta_d + w2z_dot * beta
    };
    let (yw, yv) = (ang(y), lin(y));
    let wy = dot3(&w, &yw);
    let wdy = dot3(&wd, &yw);
    let w2y = w * wy - yw * s;
    let w2y_dot = wd * wy + w * wdy - yw * sd;
    let v2y = w * dot3(&v, &yw) + v * wy - yw * (c * 2.0);
    let v2y_dot = wd * dot3(&v, &yw) + w * dot3(&vd, &yw) + vd * wy + v * wdy - yw * (cd * 2.0);
    let b_dot_y = cross(&v, &yw) * alpha_d + cross(&vd, &yw) * alpha + v2y * beta_d + v2y_dot * beta
        - cross(&w, &yw) * k3_d
        - cross(&wd, &yw) * k3
        - w2y * k4_d
        - w2y_dot * k4;
    v6(&a_dot(&yw), &(b_dot_y + a_dot(&yv)))
}

/// `log` of a pose: the twist `[ω; v]` with `exp_se3(log_se3(g)) = g`, for rotation angles
/// below π.
pub fn log_se3(g: &Se3<f64>) -> V6<f64> {
    let r = &g.r;
    let cos_t = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let t = cos_t.acos();
    let vee = Vector3::new(r[(2, 1)] - r[(1, 2)], r[(0, 2)] - r[(2, 0)], r[(1, 0)] - r[(0, 1)]);
    let w = if t < 1e-6 {
        vee * (0.5 + t * t / 12.0)
    } else if t > std::f64::consts::PI - 1e-6 {
        // Near π: ω from the symmetric part, sign fixed by the antisymmetric one.
        let b = (r + r.transpose()) * 0.5 - Matrix3::identity() * cos_t;
        let mut axis = Vector3::new(b[(0, 0)].max(0.0).sqrt(), b[(1, 1)].max(0.0).sqrt(), b[(2, 2)].max(0.0).sqrt());
        let i = axis.imax();
        for j in 0..3 {
            if j != i && b[(i, j)] < 0.0 {
                axis[j] = -axis[j];
            }
        }
        if axis.dot(&vee) < 0.0 {
            axis = -axis;
        }
        axis.normalize() * t
    } else {
        vee * (t / (2.0 * t.sin()))
    };
    // p = V v with V = I + g₂ ω^ + g₃ ω^²  →  v = V⁻¹ p.
    let [_, g2, g3] = exp_coeffs(w.dot(&w));
    let wh = hat3(&w);
    let vmat = Matrix3::identity() + wh * g2 + wh * wh * g3;
    let v = vmat.lu().solve(&g.p).expect("V is invertible for angles below 2π");
    v6(&w, &v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scalar::Dual;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn twist() -> impl Strategy<Value = V6<f64>> {
        proptest::array::uniform6(-2.0f64..2.0).prop_map(V6::from)
    }

    fn vee4(m: &Matrix4<f64>) -> V6<f64> {
        V6::from([m[(2, 1)], m[(0, 2)], m[(1, 0)], m[(0, 3)], m[(1, 3)], m[(2, 3)]])
    }

    fn hat4(x: &V6<f64>) -> Matrix4<f64> {
        let mut m = Matrix4::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&hat3(&ang(x)));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&lin(x));
        m
    }

    fn ad_matrix(x: &V6<f64>) -> nalgebra::SMatrix<f64, 6, 6> {
        let mut m = nalgebra::SMatrix::<f64, 6, 6>::zeros();
        for r in 0..6 {
            m.set_column(r, &ad_col(x, r));
        }
        m
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn exp_log_round_trip(x in twist()) {
            let x = if ang(&x).norm() > 3.0 { x * (3.0 / ang(&x).norm()) } else { x };
            let back = log_se3(&exp_se3(&x));
            assert_relative_eq!(back, x, epsilon = 1e-9);
        }

        #[test]
        fn exp_matches_matrix_series_and_inverse(x in twist()) {
            let g = exp_se3(&x).to_matrix();
            // Matrix exponential by scaling and squaring of the Taylor series.
            let h = hat4(&x) / 1024.0;
            let mut e = Matrix4::identity();
            let mut term = Matrix4::identity();
            for k in 1..20 { term = term * h / k as f64; e += term; }
            for _ in 0..10 { e = e * e; }
            assert_relative_eq!(g, e, epsilon = 1e-10);
            let ginv = exp_se3(&(-x));
            assert_relative_eq!(ginv.compose(&exp_se3(&x)).to_matrix(), Matrix4::identity(), epsilon = 1e-12);
        }

        #[test]
        fn adjoint_laws(x in twist(), y in twist(), z in twist()) {
            let g = exp_se3(&z);
            let gm = g.to_matrix();
            let ginv = g.inverse().to_matrix();
            // Ad_g x = vee(g x^ g⁻¹), and Ad_{g⁻¹} undoes it.
            assert_relative_eq!(g.adj(&x), vee4(&(gm * hat4(&x) * ginv)), epsilon = 1e-12);
            assert_relative_eq!(g.adj_inv(&g.adj(&x)), x, epsilon = 1e-12);
            // ad(x) y = [x, y] = vee(x^ y^ − y^ x^), antisymmetric.
            let br = hat4(&x) * hat4(&y) - hat4(&y) * hat4(&x);
            assert_relative_eq!(ad(&x, &y), vee4(&br), epsilon = 1e-12);
            assert_relative_eq!(ad(&x, &y), -ad(&y, &x), epsilon = 1e-12);
            // Ad_g ad(x) Ad_g⁻¹ = ad(Ad_g x).
            assert_relative_eq!(g.adj(&ad(&x, &g.adj_inv(&y))), ad(&g.adj(&x), &y), epsilon = 1e-11);
            // (Ad_{g⁻¹})ᵀ is the transpose: ⟨w, Ad_{g⁻¹} x⟩ = ⟨(Ad_{g⁻¹})ᵀ w, x⟩ for a wrench w = y.
            assert_relative_eq!(y.dot(&g.adj_inv(&x)), g.adj_inv_transpose(&y).dot(&x), epsilon = 1e-10, max_relative = 1e-12);
            // coadj(x) = −ad(x)ᵀ.
            assert_relative_eq!(coadj(&x, &y), -(ad_matrix(&x).transpose() * y), epsilon = 1e-12);
        }

        #[test]
        fn dexp_against_finite_differences(x in twist(), d in twist()) {
            // (exp(Ω + εδ) exp(Ω)⁻¹ − I)/ε → hat(T(Ω) δ)
            let h = 1e-6;
            let gp = exp_se3(&(x + d * h)).to_matrix();
            let gm = exp_se3(&(x - d * h)).to_matrix();
            let g_inv = exp_se3(&x).inverse().to_matrix();
            let fd = vee4(&((gp - gm) * g_inv / (2.0 * h)));
            assert_relative_eq!(Dexp::new(&x).apply(&d), fd, epsilon = 1e-7, max_relative = 1e-7);
            assert_relative_eq!(Dexp::new(&x).apply_transpose(&d), Dexp::new(&x).matrix().transpose() * d, epsilon = 1e-14, max_relative = 1e-14);
            // Matrix form equals the series Σ ad^k/(k+1)!.
            let a = ad_matrix(&x);
            let mut t = nalgebra::SMatrix::<f64, 6, 6>::identity();
            let mut p = nalgebra::SMatrix::<f64, 6, 6>::identity();
            let mut fact = 1.0;
            for k in 1..40 { p *= a; fact *= (k + 1) as f64; t += p / fact; }
            assert_relative_eq!(Dexp::new(&x).matrix(), t, epsilon = 1e-10, max_relative = 1e-10);
        }

        #[test]
        fn dexp_dot_against_finite_differences(x in twist(), xd in twist(), y in twist()) {
            let h = 1e-6;
            let tp = Dexp::new(&(x + xd * h)).apply(&y);
            let tm = Dexp::new(&(x - xd * h)).apply(&y);
            let fd = (tp - tm) / (2.0 * h);
            let an = dexp_dot_apply(&x, &xd, &Dexp::new(&x).coeffs, &y);
            assert_relative_eq!(an, fd, epsilon = 1e-7, max_relative = 1e-6);
        }
    }

    #[test]
    fn component_updates_equal_indexed_ones() {
        let x = V6::new(1.0, -2.0, 3.0, -4.0, 5.0, -6.0);
        for r in 0..6 {
            let (mut by_match, mut by_index) = (x, x);
            add_to_component(&mut by_match, r, 0.25);
            by_index[r] += 0.25;
            assert_eq!(by_match, by_index);
            let mut e = V6::zeros();
            e[r] = 0.5;
            assert_eq!(unit_v6(r, 0.5), e);
            assert_eq!(ad_col(&x, r), ad(&x, &V6::from_fn(|i, _| if i == r { 1.0 } else { 0.0 })));
        }
    }

    #[test]
    fn series_and_closed_forms_agree_at_the_switch() {
        let lo = ExpCoeffs::<f64>::new(SERIES_BELOW * (1.0 - 1e-12));
        let hi = ExpCoeffs::<f64>::new(SERIES_BELOW * (1.0 + 1e-12));
        for k in 0..4 {
            assert_relative_eq!(lo.f[k], hi.f[k], max_relative = 1e-12);
            assert_relative_eq!(lo.df[k], hi.df[k], max_relative = 1e-9);
        }
        for k in 0..3 {
            assert_relative_eq!(lo.exp[k], hi.exp[k], max_relative = 1e-12);
            assert_relative_eq!(exp_coeffs::<f64>(SERIES_BELOW * (1.0 - 1e-12))[k], hi.exp[k], max_relative = 1e-12);
        }
        // Far from the switch on both sides the two forms describe the same functions: compare
        // with the closed forms in θ and with centred differences for the derivatives.
        for s in [0.05, 0.3, 0.7, 1.5, 4.0] {
            let t: f64 = f64::sqrt(s);
            let c = ExpCoeffs::<f64>::new(s);
            let closed = [
                (4.0 - 4.0 * t.cos() - t * t.sin()) / (2.0 * s),
                (4.0 * t - 5.0 * t.sin() + t * t.cos()) / (2.0 * s * t),
                (2.0 - 2.0 * t.cos() - t * t.sin()) / (2.0 * s * s),
                (2.0 * t - 3.0 * t.sin() + t * t.cos()) / (2.0 * s * s * t),
            ];
            // The closed forms lose digits as s → 0 (f₄'s numerator cancels to ~θ⁵/60 from
            // terms ~θ): the tolerance follows that rounding error, not the series.
            let tol = f64::max(1e-12, 1e-13 / (s * s));
            for k in 0..4 {
                assert_relative_eq!(c.f[k], closed[k], max_relative = tol);
                // The centred difference is good to ~1e-10 absolute (rounding of f ≈ 0.5 over h).
                let h = 1e-6;
                let fd = (ExpCoeffs::<f64>::new(s + h).f[k] - ExpCoeffs::<f64>::new(s - h).f[k]) / (2.0 * h);
                assert_relative_eq!(c.df[k], fd, max_relative = 1e-6, epsilon = 1e-9);
            }
            assert_relative_eq!(c.exp[0], t.sin() / t, max_relative = 1e-12);
            assert_relative_eq!(c.exp[1], (1.0 - t.cos()) / s, max_relative = tol);
            assert_relative_eq!(c.exp[2], (t - t.sin()) / (s * t), max_relative = tol);
        }
    }

    #[test]
    fn derivatives_through_exp_are_exact_at_zero() {
        // d/dε exp(ε δ) at ε = 0 is hat(δ): the dual path must give it exactly at the straight
        // configuration, where θ = |ω| is not differentiable.
        let delta = V6::from([0.3, -0.2, 0.5, 0.1, 0.7, -0.4]);
        let x: V6<Dual<1>> = delta.map(|d| Dual { re: 0.0, eps: [d] });
        let g = exp_se3(&x);
        let dg = Se3 { r: g.r.map(|v| v.eps[0]), p: g.p.map(|v| v.eps[0]) };
        assert_relative_eq!(dg.r, hat3(&ang(&delta)), epsilon = 1e-15);
        assert_relative_eq!(dg.p, lin(&delta), epsilon = 1e-15);
        let t = Dexp::new(&x);
        // dT/dε at 0 = ad(δ)/2.
        let e = V6::from([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]).map(Dual::<1>::constant);
        let dte = t.apply(&e).map(|v| v.eps[0]);
        assert_relative_eq!(dte, ad(&delta, &V6::from([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])) * 0.5, epsilon = 1e-15);
    }
}
