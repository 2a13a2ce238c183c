//! Ropes that differ per sample: the rope parameters a batch may override ([`ROPE_PARAMS`]),
//! the per-sample models built from them ([`SampleModels`]), and how those parameters scale the
//! precomputed rope tables ([`RopeScales`]), which the rope-parameter tangents differentiate.
//!
//! # How the parameters enter the model
//!
//! Every rope table of [`crate::model::RopeModel`] is a constant times powers of the four
//! parameters (L length, ρ density, E Young's modulus, η damping; `Es`, `Gs` the section
//! stiffness and damping diagonals of `build_rope`, `G = E / (2 (1 + ν))` ∝ E):
//! ```text
//! inertia of a rope mass site   W_p L ρ (J, I, I, A, A, A)       ∝ ρ L
//! stiffness K = Σ W_p L Φᵀ Es Φ  Φ ∝ 1/L on angular rows          ∝ E / L (angular rows), E L (linear rows)
//! damping   D = Σ W_p L Φᵀ Gs Φ                                   ∝ η / L, η L
//! one Magnus step               H ξ = H (Φ q + ξ*),  H ∝ L        angular part L-free, linear part ∝ L
//! ```
//! With `S_s = diag(1, 1, 1, s, s, s)`, an automorphism of se(3) (`S_s ad(a) b = ad(S_s a) S_s b`,
//! and `exp(S_s Ω)` is `exp(Ω)` with its translation scaled by `s`), a rope `s` times as long at
//! the same `q` has, on the same material grid, the Zanna strains `S_s ξ`, the Magnus exponent
//! `S_s Ω` and `∂Ω/∂q = S_s Z`: it is the stored rope with the linear parts of its strains
//! (and of their rates and accelerations) multiplied by `s`, and the columns of `Z` that act on
//! linear strain rows multiplied by `s`.
//!
//! So a walk and an inverse-dynamics pass see every rope parameter through four factors, all 1
//! for the model as built: [`RopeScales`]. Seeded as duals (value 1, tangents along the
//! log-parameters, [`RopeScales::log_parameter_tangents`]) they give the exact explicit
//! derivatives `∂ID/∂log p` and `∂tip/∂log p` with the f64 tables unchanged, so the f64 kernels
//! and their bits are untouched (they pass no scales).
//!
//! With the joints prescribed only the rope rows of the inverse dynamics decide the motion, and
//! they are homogeneous of degree one in (ρ, E, η): `ID_r = ρ (inertial + bias + gravity terms of
//! the rope sites) + (∝ E) K q + (∝ η) D q̇` (the links sit before the rope, so no link inertia
//! enters a rope row). Scaling all three by one factor leaves `q̈_r` unchanged, so
//! `d/dlog ρ + d/dlog E + d/dlog η = 0` for the rope's motion and the tip (only E/ρ, η/ρ and L
//! matter), though not for the joint torques, which carry the links' unscaled inertia. It holds
//! exactly in exact arithmetic; in floating point the summed tangent is driven only by the
//! residual `ID_r(q̈_r)` of the f64 solve (relative ≈ 1e-16), and stays near 1e-14 of a column
//! over a 0.5 s rollout (`tests/ropes.rs`).

use std::borrow::Cow;

use crate::error::{Error, Result};
use crate::lie::V6;
use crate::model::{RopeDescription, WhipModel};
use crate::scalar::{Dual, Real};

/// The rope parameters a batch may set per sample, in the order of the columns of `ropes` (B, 4)
/// and of the rope-parameter tangents: length `L` \[m\], density `ρ` [kg/m³], Young's modulus
/// `E` \[Pa\] and Kelvin–Voigt damping `η` [Pa·s] (the fields of [`RopeDescription`]).
pub const ROPE_PARAMS: [&str; 4] = ["length", "density", "youngs_modulus", "damping"];

/// Number of rope parameters, [`ROPE_PARAMS`]`.len()`.
pub const N_ROPE_PARAMS: usize = ROPE_PARAMS.len();

/// Position of `name` in [`ROPE_PARAMS`] (a bug if absent: names are compile-time constants).
fn param_index(name: &str) -> usize {
    ROPE_PARAMS.iter().position(|&p| p == name).expect("a name of ROPE_PARAMS")
}

/// The field of `rope` that parameter `name` of [`ROPE_PARAMS`] sets.
fn field<'a>(rope: &'a mut RopeDescription, name: &str) -> &'a mut f64 {
    match name {
        "length" => &mut rope.length,
        "density" => &mut rope.density,
        "youngs_modulus" => &mut rope.youngs_modulus,
        "damping" => &mut rope.damping,
        _ => unreachable!("ROPE_PARAMS names a field of RopeDescription: {name}"),
    }
}

/// Checks one row of `ropes` with the domains of [`WhipModel::new`] (damping may be 0),
/// naming the row and the field.
fn check_row(i: usize, row: &[f64]) -> Result<()> {
    for (name, &v) in ROPE_PARAMS.iter().zip(row) {
        let (ok, expected) = match *name {
            "damping" => (v.is_finite() && v >= 0.0, "a finite number ≥ 0"),
            _ => (v.is_finite() && v > 0.0, "a finite positive number"),
        };
        if !ok {
            return Err(Error::value(format!("ropes[{i}].{name}"), expected, v));
        }
    }
    Ok(())
}

/// The model of every sample of a batch: one shared model, or a base model with per-sample rope
/// parameters. Per-sample models differ only in the values of [`ROPE_PARAMS`], so they share the
/// base's structure (coordinates, grids, output points) and one workspace serves them all.
///
/// A per-sample model is built when its sample runs ([`SampleModels::get`]), on the worker
/// thread: about 40 µs (`cargo bench -p gvs-core -- model_build`), 0.13 % of a 0.5 s rollout,
/// and memory for one model per thread instead of about 50 kB per sample for the batch.
#[derive(Debug, Clone)]
pub struct SampleModels<'a>(Models<'a>);

#[derive(Debug, Clone)]
enum Models<'a> {
    Shared(&'a WhipModel),
    /// `ropes` (B, 4) row-major, every row checked.
    PerSample { base: &'a WhipModel, ropes: Vec<f64> },
}

impl<'a> SampleModels<'a> {
    /// `model` for every sample.
    pub fn shared(model: &'a WhipModel) -> Self {
        SampleModels(Models::Shared(model))
    }

    /// `base` for every sample when `ropes` is `None`; else sample `i` gets `base` with its rope's
    /// [`ROPE_PARAMS`] set to row `i` of `ropes` (`batch` rows of 4, row-major). Every row is
    /// checked here with the domains of [`WhipModel::new`], so that a bad row is reported, by
    /// row and field, before anything runs.
    pub fn with_ropes(base: &'a WhipModel, ropes: Option<&[f64]>, batch: usize) -> Result<Self> {
        let Some(ropes) = ropes else { return Ok(Self::shared(base)) };
        let k = N_ROPE_PARAMS;
        if ropes.len() != batch * k {
            return Err(Error::shape("ropes", format!("shape (B, {k}) with B = {batch} (columns {ROPE_PARAMS:?})"), format!("{} values", ropes.len())));
        }
        for (i, row) in ropes.chunks_exact(k).enumerate() {
            check_row(i, row)?;
        }
        Ok(SampleModels(Models::PerSample { base, ropes: ropes.to_vec() }))
    }

    /// The model of sample `i`: the shared one, or built by [`WhipModel::new`] on a copy of the
    /// base description with row `i`'s rope parameters.
    pub fn get(&self, i: usize) -> Cow<'a, WhipModel> {
        match &self.0 {
            Models::Shared(m) => Cow::Borrowed(*m),
            Models::PerSample { base, ropes } => {
                let mut description = base.description.clone();
                for (name, &v) in ROPE_PARAMS.iter().zip(&ropes[i * N_ROPE_PARAMS..(i + 1) * N_ROPE_PARAMS]) {
                    *field(&mut description.rope, name) = v;
                }
                // The base is valid and the row passed the same checks as `WhipModel::new` makes.
                Cow::Owned(WhipModel::new(description).expect("a row checked by SampleModels::with_ropes builds"))
            }
        }
    }

    /// A model with the structure every sample shares (sizes, grids): the shared or base model.
    pub fn structure(&self) -> &'a WhipModel {
        match &self.0 {
            Models::Shared(m) => m,
            Models::PerSample { base, .. } => base,
        }
    }

    /// Checks that there is a model for each of `batch` samples.
    pub(crate) fn check_batch(&self, batch: usize) -> Result<()> {
        match &self.0 {
            Models::PerSample { ropes, .. } if ropes.len() != batch * N_ROPE_PARAMS => Err(Error::shape(
                "ropes",
                format!("shape (B, {N_ROPE_PARAMS}) with B = {batch}"),
                format!("{} rows", ropes.len() / N_ROPE_PARAMS),
            )),
            _ => Ok(()),
        }
    }
}

/// The rope parameters seen by one walk or inverse-dynamics pass, relative to the model's own,
/// as the factors its tables are multiplied by (module documentation). All are 1 for the model
/// as built; passes without scales read the tables directly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RopeScales<T> {
    /// `s = L / L_model`: multiplies the linear parts of the Zanna strains, rates and
    /// accelerations, and the columns of `∂Ω/∂q` on linear strain rows.
    pub length: T,
    /// `ρ L / (ρ L)_model`: multiplies the inertia of every rope mass site.
    pub inertia: T,
    /// Multiplies the rows of `K` by strain row (index = the row of [`crate::basis::STRAIN_NAMES`]):
    /// `(E / E_model) (L / L_model)^∓1`, `−` on angular rows, `+` on linear ones.
    pub stiffness: [T; 6],
    /// The same for `D` with `η`.
    pub damping: [T; 6],
}

impl RopeScales<Dual<N_ROPE_PARAMS>> {
    /// The model's own parameters (every factor 1) with tangent `k` along `log ROPE_PARAMS[k]`:
    /// duals through which a pass yields `∂/∂log p` of its outputs at fixed `(q, q̇, q̈)`.
    pub fn log_parameter_tangents() -> Self {
        let e = |name: &str| Dual::<N_ROPE_PARAMS>::variable(0.0, param_index(name)).eps;
        let (l, rho, youngs, eta) = (e("length"), e("density"), e("youngs_modulus"), e("damping"));
        let factor = |eps: [f64; N_ROPE_PARAMS]| Dual { re: 1.0, eps };
        let plus = |a: [f64; N_ROPE_PARAMS], b: [f64; N_ROPE_PARAMS]| std::array::from_fn(|k| a[k] + b[k]);
        let minus = |a: [f64; N_ROPE_PARAMS], b: [f64; N_ROPE_PARAMS]| std::array::from_fn(|k| a[k] - b[k]);
        // Rows 0..3 are angular (curvature and torsion: Φ carries 1/L), rows 3..6 linear.
        let per_row = |p: [f64; N_ROPE_PARAMS]| std::array::from_fn(|row| factor(if row < 3 { minus(p, l) } else { plus(p, l) }));
        RopeScales { length: factor(l), inertia: factor(plus(rho, l)), stiffness: per_row(youngs), damping: per_row(eta) }
    }
}

/// `x ← S_s x`: the linear part of a twist or strain multiplied by `s`.
#[inline]
pub(crate) fn scale_linear<T: Real>(x: &mut V6<T>, s: T) {
    for k in 3..6 {
        x[k] *= s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rope_params_name_fields_of_the_description_in_order() {
        let mut rope = RopeDescription::default();
        for (k, name) in ROPE_PARAMS.iter().enumerate() {
            *field(&mut rope, name) = k as f64 + 0.5;
        }
        assert_eq!((rope.length, rope.density, rope.youngs_modulus, rope.damping), (0.5, 1.5, 2.5, 3.5));
    }

    #[test]
    fn bad_rows_are_named_by_row_and_field() {
        let base = WhipModel::whip20();
        let mut ropes = [1.0, 1100.0, 1e6, 1e3].repeat(4);
        ropes[3 * 4 + 1] = -1.0;
        let e = SampleModels::with_ropes(&base, Some(&ropes), 4).unwrap_err().to_string();
        assert_eq!(e, "ropes[3].density: expected a finite positive number, got -1");
        ropes[3 * 4 + 1] = 1100.0;
        ropes[4 + 3] = f64::NAN;
        let e = SampleModels::with_ropes(&base, Some(&ropes), 4).unwrap_err().to_string();
        assert_eq!(e, "ropes[1].damping: expected a finite number ≥ 0, got NaN");
        ropes[4 + 3] = 0.0; // an undamped rope is a valid model
        assert!(SampleModels::with_ropes(&base, Some(&ropes), 4).is_ok());
        let e = SampleModels::with_ropes(&base, Some(&ropes), 3).unwrap_err().to_string();
        assert!(e.starts_with("ropes: expected shape (B, 4) with B = 3") && e.ends_with("got 16 values"), "{e}");
    }

    #[test]
    fn a_row_with_the_base_parameters_rebuilds_the_base_model() {
        let base = WhipModel::whip20();
        let models = SampleModels::with_ropes(&base, Some(&[1.0, 1100.0, 1e6, 1e3, 2.0, 1100.0, 1e6, 1e3]), 2).unwrap();
        assert_eq!(*models.get(0), base);
        assert_eq!(models.get(1).rope.length, 2.0);
        assert_eq!(models.structure().ndof(), base.ndof());
    }

    #[test]
    fn scaled_tables_have_the_power_laws_of_the_module_documentation() {
        // The tables of a model built with every parameter scaled by e^{±h} against the factors'
        // tangents: each table entry is c · L^a ρ^b E^c η^d, so its log-derivatives are exact
        // integers, which the centred differences of the rebuilt tables reproduce.
        // whip20 has angular strain rows only; the other model has linear ones too.
        for base in [WhipModel::whip20(), crate::testing::many_strains_model()] {
            power_laws(&base);
        }
    }

    fn power_laws(base: &WhipModel) {
        let scales = RopeScales::log_parameter_tangents();
        let h = 1e-4;
        for (k, name) in ROPE_PARAMS.iter().enumerate() {
            let build = |f: f64| {
                let mut d = base.description.clone();
                *field(&mut d.rope, name) *= f;
                WhipModel::new(d).unwrap()
            };
            let (p, m) = (build(h.exp()), build((-h).exp()));
            let dlog = |a: f64, b: f64, x: f64| if x == 0.0 { 0.0 } else { (a.ln() - b.ln()) / (2.0 * h) };
            let (sp, sm, s0) = (&p.rope.steps[3], &m.rope.steps[3], &base.rope.steps[3]);
            assert!((dlog(sp.h, sm.h, s0.h) - scales.length.eps[k]).abs() < 1e-9, "{name}: H");
            let inertia = |s: &crate::model::MagnusStep| s.sqrt_inertia[3].powi(2);
            assert!((dlog(inertia(sp), inertia(sm), 1.0) - scales.inertia.eps[k]).abs() < 1e-9, "{name}: site inertia");
            for (a, col) in base.rope.basis.columns.iter().enumerate() {
                let n = base.n_rope();
                let (kp, km) = (p.rope.stiffness[a * n + a], m.rope.stiffness[a * n + a]);
                assert!((dlog(kp, km, 1.0) - scales.stiffness[col.row].eps[k]).abs() < 1e-9, "{name}: K[{a}][{a}]");
                let (dp, dm) = (p.rope.damping[a * n + a], m.rope.damping[a * n + a]);
                assert!((dlog(dp, dm, 1.0) - scales.damping[col.row].eps[k]).abs() < 1e-9, "{name}: D[{a}][{a}]");
            }
        }
    }
}
