//! # gvs-core
//!
//! A Geometric Variable Strain (GVS) simulator of a two-joint robot arm whipping a rope in 3D:
//! Lie-group kinematics with 4th-order Magnus integration of the strain field, reduced Cosserat
//! dynamics assembled in one base-to-tip pass, fixed-step RK4 rollouts in parallel, and exact
//! forward-mode derivatives from the same kernels run on dual numbers.
//!
//! Module map (one concept each):
//! - [`lie`]: SE(3)/se(3), exp, tangent operator. Conventions are stated there.
//! - [`scalar`]: `f64` and the multi-tangent [`scalar::Dual`].
//! - [`basis`]: Legendre strain bases and Gauss–Legendre quadrature.
//! - [`model`]: the serialisable description and the precomputed [`WhipModel`].
//! - [`kinematics`]: the forward recursion (poses, twists, Jacobians).
//! - [`dynamics`]: mass matrix, generalised forces, forward dynamics, energy.
//! - [`actuation`]: joint paths: θ filter and C² cubic splines.
//! - [`integrate`]: RK4 rollouts with divergence detection.
//! - [`tangent`]: derivatives of poses and rollouts.
//! - [`batch`]: batched parallel entry points on flat buffers.
#![deny(missing_docs)]

pub mod actuation;
pub mod basis;
pub mod batch;
pub mod dynamics;
pub mod error;
pub mod integrate;
pub mod kinematics;
pub mod lie;
pub mod model;
pub mod scalar;
pub mod tangent;

pub use batch::{RolloutBatch, RolloutOptions, Status};
pub use error::{Error, Result};
pub use model::{ModelDescription, WhipModel};
