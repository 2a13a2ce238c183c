"""The simulator: a typed NumPy facade over the native GVS core (``didp._gvs``).

The system ("whip20", docs/benchmark.md): a two-joint arm (joint 1 about world z, joint 2 about the first
link's y) holding a 1 m rope modelled as a Kirchhoff rod with a Legendre bending-strain basis.
Generalised coordinates ``Q ∈ R^20 = [q1, q2, 18 rope modes]``. All units SI, world z up,
twists and Jacobian rows ``[ω; v]`` (angular first).

Shapes used below: ``B`` batch, ``n = model.ndof`` (20), ``m = model.n_joints`` (2),
``r = model.n_rope`` (18), ``P = model.n_points`` (21 material points, the last is the tip),
``S`` θ segments (4), ``K`` knots, ``F`` recorded frames (``steps // record_every + 1``).

Every array argument may be anything NumPy turns into float64 (lists, arrays of any dtype that
is real, any layout). Every output is a float64 array that owns the core's buffer (no copy).
Errors: :class:`didp.ShapeError` for wrong shapes, :class:`didp.InvalidValueError` for
non-finite or out-of-domain values and bad model descriptions, ``TypeError`` for arguments of the
wrong kind; each message names the argument, what was expected and what was given. The GIL is
released while the core computes, and results do not depend on ``threads``.

The kernels run the widest SIMD instruction set the CPU has (AVX-512, else AVX2 with FMA, else
the baseline); :func:`simd_level` says which. The environment variable ``GVS_SIMD`` (``avx512``,
``avx2`` or ``baseline``, read once per process) caps it, to run an AVX2-only CPU's path on a
wider one. The two FMA paths give the same bits; the baseline differs at rounding level.
Rollouts (:func:`simulate`, :func:`simulate_joints`, :func:`simulate_torques`) and the rollout
Jacobians (:func:`rollout_jacobian`, :func:`rollout_jacobian_joints`) run on the batch
path, :func:`lane_count` samples per instruction (each on its own rope), each sample's results
the generic path's bit for bit (``kernels=`` forces either path).

Example::

    import numpy as np
    from didp import sim

    theta = sim.sample_theta(8, rng=0)          # (8, 2, 4), the benchmark's θ box
    r = sim.simulate(theta)                     # 0.5 s at dt = 1 ms
    r.tip[:, -1]                                # (8, 3) tip positions at T
"""

from __future__ import annotations

import os

from didp import _gvs
from didp._gvs import InvalidValueError
from didp.sim._inputs import KERNELS
from didp.sim.configuration import arm_points, energy, mass_matrix, tip_pose
from didp.sim.derivatives import (inverse_dynamics, inverse_dynamics_jacobian, rollout_jacobian,
                                  rollout_jacobian_joints, rope_jacobian, rope_jacobian_joints,
                                  tip_jacobian, tip_log_error, tip_position_jacobian)
from didp.sim.model import ROPE_PARAMS, WhipModel, default_model
from didp.sim.rollouts import (THETA_HIGH, THETA_LOW, Rollout, sample_theta, simulate,
                               simulate_joints, simulate_torques, theta_joint_path)

__all__ = [
    "KERNELS",
    "ROPE_PARAMS",
    "THETA_HIGH",
    "THETA_LOW",
    "Rollout",
    "WhipModel",
    "default_model",
    "energy",
    "inverse_dynamics",
    "inverse_dynamics_jacobian",
    "mass_matrix",
    "rollout_jacobian",
    "rollout_jacobian_joints",
    "rope_jacobian",
    "rope_jacobian_joints",
    "sample_theta",
    "simulate",
    "simulate_joints",
    "lane_count",
    "simd_level",
    "simulate_torques",
    "theta_joint_path",
    "tip_jacobian",
    "tip_log_error",
    "tip_pose",
    "tip_position_jacobian",
]


def _check_simd_setting() -> None:
    """Rejects a ``GVS_SIMD`` that names no instruction set, before any kernel runs (the core
    would ignore it silently)."""
    value = os.environ.get(_gvs.SIMD_ENV)
    if value is not None and value.strip().lower() not in _gvs.SIMD_SETTINGS:
        raise InvalidValueError(f"{_gvs.SIMD_ENV}: expected {', '.join(_gvs.SIMD_SETTINGS[:-1])} "
                                f"or {_gvs.SIMD_SETTINGS[-1]} (or unset), got {value!r}")


_check_simd_setting()


def simd_level() -> str:
    """The instruction set the simulator's kernels dispatch to in this process: ``"avx512"``,
    ``"avx2"`` or ``"baseline"`` (the widest the CPU has, unless ``GVS_SIMD`` caps it)."""
    return _gvs.simd_level()


def lane_count() -> int:
    """How many samples :func:`simulate` and :func:`simulate_joints` advance per instruction (the
    batch path, each lane on its sample's rope, bit for bit the generic results): 8 on AVX-512,
    4 on AVX2; 1 means the generic path (the baseline instruction set)."""
    return _gvs.lane_count()
