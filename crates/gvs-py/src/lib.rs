//! # gvs-py: the `didp._gvs` extension module
//!
//! Thin PyO3 + rust-numpy bindings of `gvs-core`. Every function extracts and checks its
//! arguments while holding the GIL (raising `ShapeError` / `InvalidValueError` / `TypeError`
//! with a message naming the argument), releases the GIL for the computation (rayon inside the
//! core), catches any panic of the core as `GvsError`, and moves the result buffers into NumPy
//! without copying. Signatures are documented in `python/didp/_gvs.pyi`; users call the typed
//! facade `didp.sim`.

mod convert;
mod error;
mod jacobian;
mod kinematics;
mod model;
mod simulate;

use pyo3::prelude::*;

/// The instruction set the simulator's kernels dispatch to in this process: "avx512", "avx2" or
/// "baseline" (the widest the CPU has, unless the environment variable `GVS_SIMD` caps it).
#[pyfunction]
fn simd_level() -> &'static str {
    gvs_core::simd::simd_level_name()
}

/// Samples per instruction of the batch path that `simulate_theta` takes on a batch sharing one
/// model: 8 (AVX-512), 4 (AVX2) or 1 (the baseline, which runs the generic path instead).
#[pyfunction]
fn lane_count() -> usize {
    gvs_core::lanes::lane_count()
}

/// Native core of didp: the GVS whip simulator (use `didp.sim`).
#[pymodule]
fn _gvs(m: &Bound<'_, PyModule>) -> PyResult<()> {
    error::register(m)?;
    m.add_class::<model::PyWhipModel>()?;
    m.add_function(wrap_pyfunction!(simulate::simulate_theta, m)?)?;
    m.add_function(wrap_pyfunction!(simulate::simulate_joints, m)?)?;
    m.add_function(wrap_pyfunction!(simulate::simulate_torques, m)?)?;
    m.add_function(wrap_pyfunction!(simulate::theta_joint_path, m)?)?;
    m.add_function(wrap_pyfunction!(kinematics::tip_pose, m)?)?;
    m.add_function(wrap_pyfunction!(kinematics::arm_points, m)?)?;
    m.add_function(wrap_pyfunction!(kinematics::mass_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(kinematics::energy, m)?)?;
    m.add_function(wrap_pyfunction!(kinematics::inverse_dynamics, m)?)?;
    m.add_function(wrap_pyfunction!(kinematics::inverse_dynamics_jacobian, m)?)?;
    m.add_function(wrap_pyfunction!(jacobian::tip_jacobian, m)?)?;
    m.add_function(wrap_pyfunction!(jacobian::tip_position_jacobian, m)?)?;
    m.add_function(wrap_pyfunction!(jacobian::tip_log_error, m)?)?;
    m.add_function(wrap_pyfunction!(jacobian::rollout_jacobian_theta, m)?)?;
    m.add_function(wrap_pyfunction!(jacobian::rollout_jacobian_joints, m)?)?;
    m.add_function(wrap_pyfunction!(simd_level, m)?)?;
    m.add_function(wrap_pyfunction!(lane_count, m)?)?;
    m.add("SIMD_ENV", gvs_core::simd::SIMD_ENV)?;
    m.add("SIMD_SETTINGS", pyo3::types::PyTuple::new(m.py(), gvs_core::simd::SIMD_SETTINGS)?)?;
    m.add_function(wrap_pyfunction!(jacobian::rope_jacobian_theta, m)?)?;
    m.add_function(wrap_pyfunction!(jacobian::rope_jacobian_joints, m)?)?;
    // The column order of `ropes` and of the rope-parameter tangents, from the core.
    m.add("ROPE_PARAMS", pyo3::types::PyTuple::new(m.py(), gvs_core::ropes::ROPE_PARAMS)?)?;
    m.add("KERNELS", pyo3::types::PyTuple::new(m.py(), gvs_core::batch::Kernels::NAMES)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
