//! # gvs-core
//!
//! A Geometric Variable Strain (GVS) simulator of a two-joint robot arm whipping a rope in 3D:
//! Lie-group kinematics with 4th-order Magnus integration of the strain field, reduced Cosserat
//! dynamics assembled in one base-to-tip pass, fixed-step RK4 rollouts in parallel, and exact
//! forward-mode derivatives from the same kernels run on dual numbers.
//!
//! Module map (one concept each). Each module imports only those listed above it, so the
//! dependency graph runs one way: nothing below [`batch`] imports it.
//! - [`error`]: the crate's [`Error`] and input checks.
//! - `simd` (crate-private): the run-time choice of SIMD instruction set, shared by
//!   [`scalar`] and [`gram`].
//! - [`gram`]: the `AᵀA` kernel of the mass matrix and its padded row layout.
//! - [`scalar`]: `f64` and the multi-tangent [`scalar::Dual`].
//! - [`lie`]: SE(3)/se(3), exp, tangent operator. Conventions are stated there.
//! - [`basis`]: Legendre strain bases and Gauss–Legendre quadrature.
//! - [`model`]: the serialisable description and the precomputed [`WhipModel`].
//! - [`ropes`]: per-sample rope parameters ([`ropes::ROPE_PARAMS`], [`ropes::SampleModels`]) and
//!   how they scale the model's tables ([`ropes::RopeScales`]).
//! - [`kinematics`]: the forward recursion (poses, twists, Jacobians).
//! - [`dynamics`]: mass matrix, generalised forces, forward dynamics, energy.
//! - [`rnea`]: inverse dynamics without the Jacobian (the backbone of the tangents).
//! - [`actuation`]: joint paths: θ filter and C² cubic splines.
//! - [`rollout`]: what a rollout is asked to do ([`RolloutOptions`]) and how it ended ([`Status`]).
//! - [`integrate`]: RK4 rollouts with divergence detection.
//! - [`tangent`]: derivatives of poses and rollouts.
//! - [`lanes`]: the batch path, L samples per instruction with the generic f64 bits.
//! - [`batch`]: batched parallel entry points on flat buffers.
#![deny(missing_docs)]

pub mod actuation;
pub mod basis;
pub mod batch;
pub mod dynamics;
pub mod error;
pub mod gram;
pub mod integrate;
pub mod kinematics;
pub mod lanes;
pub mod lie;
pub mod model;
pub mod rnea;
pub mod rollout;
pub mod ropes;
pub mod scalar;
pub mod simd;
pub mod tangent;

pub use batch::RolloutBatch;
pub use error::{Error, Result};
pub use model::{ModelDescription, WhipModel};
pub use rollout::{RolloutOptions, Status};

/// Deterministic test inputs shared by the unit tests.
#[cfg(test)]
pub(crate) mod testing {
    /// `n` numbers uniform in `[−scale, scale)` from a fixed LCG (no RNG crate, stable streams).
    pub(crate) fn uniform(n: usize, seed: u64, scale: f64) -> Vec<f64> {
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * scale
            })
            .collect()
    }

    /// A non-default model with all six kinds of strain rows but one (torsion, both bendings,
    /// stretch and one shear), unequal orders and few points: generic code must not assume
    /// the benchmark's two bending strains.
    pub(crate) fn many_strains_model() -> crate::WhipModel {
        let d = crate::ModelDescription::from_json(
            r#"{"rope": {"points": 10, "strains": ["torsion", "bend_y", "bend_z", "stretch", "shear_y"], "order": [2, 3, 3, 1, 1]}}"#,
        )
        .expect("a valid description");
        crate::WhipModel::new(d).expect("a valid model")
    }

    /// `(q + h eᵢ, q − h eᵢ)`, the two points of a centred difference along coordinate `i`.
    pub(crate) fn perturbed(q: &[f64], i: usize, h: f64) -> (Vec<f64>, Vec<f64>) {
        let (mut qp, mut qm) = (q.to_vec(), q.to_vec());
        qp[i] += h;
        qm[i] -= h;
        (qp, qm)
    }
}
