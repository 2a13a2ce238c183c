"""Type stubs of the native extension ``didp._gvs`` (the single source of truth for its signatures).

Users call the typed facade :mod:`didp.sim`; this module is its engine. Conventions:

- Every array argument is a ``numpy.ndarray`` of dtype float64 (any memory layout); other types
  raise ``TypeError`` naming the argument. Shapes are checked (``ShapeError``) and values must be
  finite (``InvalidValueError``).
- ``B`` is the batch size, ``n`` = ``model.ndof`` (20), ``m`` = ``model.n_joints`` (2),
  ``r`` = ``model.n_rope`` (18), ``P`` = ``model.n_points`` (21), ``S`` the number of θ segments,
  ``K`` the number of knots, ``F`` the number of recorded frames (``steps // record_every + 1``).
- ``threads``: ``None`` uses the process's default pool (all cores, or ``RAYON_NUM_THREADS``; a
  forked child starts its own), ``k >= 1`` a pool of ``k`` threads. Results do not depend on it.
  The GIL is released during every computation.
- ``python -m mypy.stubtest didp._gvs`` checks this file against the built module (a test does).
- Outputs own their buffers (moved from Rust, no copy). All units SI; twists are ``[ω; v]``.
"""

from typing import TypedDict, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "SIMD_ENV",
    "SIMD_SETTINGS",
    "lane_count",
    "simd_level",
    "GvsError",
    "ShapeError",
    "InvalidValueError",
    "DivergenceError",
    "WhipModel",
    "simulate_theta",
    "simulate_joints",
    "simulate_torques",
    "theta_joint_path",
    "tip_pose",
    "arm_points",
    "mass_matrix",
    "energy",
    "inverse_dynamics",
    "inverse_dynamics_jacobian",
    "tip_jacobian",
    "tip_position_jacobian",
    "tip_log_error",
    "rollout_jacobian_theta",
    "rollout_jacobian_joints",
    "rope_jacobian_theta",
    "rope_jacobian_joints",
    "ROPE_PARAMS",
    "KERNELS",
    "__version__",
]

__version__: str
#: The rope parameters a batch may set per sample (``ropes`` (B, 4) columns) and the columns of
#: the rope-parameter tangents: ("length", "density", "youngs_modulus", "damping").
ROPE_PARAMS: tuple[str, ...]
KERNELS: tuple[str, ...]  # the values of simulate_theta's and simulate_joints' kernels=

_F64 = npt.NDArray[np.float64]

class GvsError(Exception):
    """Base class of every error raised by the gvs simulator."""

class ShapeError(GvsError, ValueError):
    """An array argument has the wrong number of dimensions or the wrong sizes."""

class InvalidValueError(GvsError, ValueError):
    """A non-finite or out-of-domain value, or an invalid model description."""

class DivergenceError(GvsError):
    """A rollout diverged where the caller asked for divergence to be an error."""

@final
class WhipModel:
    """A validated, precomputed whip model (immutable). ``WhipModel()`` is whip20."""

    def __init__(self) -> None: ...
    @staticmethod
    def from_json(json: str) -> WhipModel:
        """Parses a (possibly partial) JSON description; unknown keys raise InvalidValueError."""
    @staticmethod
    def default_json() -> str:
        """Canonical JSON of the default description."""
    def to_json(self) -> str:
        """Canonical JSON (every key present, fixed key order)."""
    @property
    def ndof(self) -> int: ...
    @property
    def n_joints(self) -> int: ...
    @property
    def n_rope(self) -> int: ...
    @property
    def n_points(self) -> int: ...
    @property
    def name(self) -> str: ...
    def __eq__(self, other: object, /) -> bool: ...

class _RolloutDict(TypedDict):
    t: _F64  # (F,) [s]
    q: _F64  # (B, F, n)
    qd: _F64  # (B, F, n)
    torque: _F64  # (B, F, m) [N·m]
    points: _F64  # (B, F, P, 3) [m]
    points_vel: _F64  # (B, F, P, 3) [m/s]
    ok: npt.NDArray[np.bool_]  # (B,)
    status: list[str]  # B strings: "ok" or "diverged at t = ... s (step ...): why"

def simulate_theta(
    model: WhipModel,
    theta: _F64,  # (B, m, S) [rad]
    dt: float,
    duration: float,
    record_every: int,
    threads: int | None = None,
    ropes: _F64 | None = None,  # (B, 4) in ROPE_PARAMS order [m, kg/m³, Pa, Pa·s]
    kernels: str = "auto",  # "auto", "generic" or "batch"
) -> _RolloutDict: ...
def simulate_joints(
    model: WhipModel,
    knot_times: _F64,  # (K,) [s]
    joint_knots: _F64,  # (B, K, m) [rad]
    dt: float,
    duration: float,
    record_every: int,
    rope_q0: _F64 | None = None,  # (B, r)
    rope_qd0: _F64 | None = None,  # (B, r)
    threads: int | None = None,
    ropes: _F64 | None = None,  # (B, 4)
    kernels: str = "auto",
) -> _RolloutDict: ...
def simulate_torques(
    model: WhipModel,
    knot_times: _F64,  # (K,) [s]
    torque_knots: _F64,  # (B, K, m) [N·m]
    dt: float,
    duration: float,
    record_every: int,
    q0: _F64 | None = None,  # (B, n)
    qd0: _F64 | None = None,  # (B, n)
    threads: int | None = None,
    ropes: _F64 | None = None,  # (B, 4)
    kernels: str = "auto",
) -> _RolloutDict: ...
def theta_joint_path(
    model: WhipModel,
    theta: _F64,  # (B, m, S)
    duration: float,
    times: _F64,  # (F,)
) -> _F64:  # (B, F, m, 3): q, qd, qdd
    ...
def tip_pose(model: WhipModel, q: _F64, threads: int | None = None) -> _F64:  # (B, 4, 4)
    ...
def arm_points(model: WhipModel, q: _F64, threads: int | None = None) -> _F64:  # (B, n_joints + 1, 3)
    ...
def mass_matrix(model: WhipModel, q: _F64, threads: int | None = None) -> _F64:  # (B, n, n)
    ...
def energy(model: WhipModel, q: _F64, qd: _F64, threads: int | None = None) -> _F64:  # (B,) [J]
    ...
def inverse_dynamics(
    model: WhipModel, q: _F64, qd: _F64, qdd: _F64, threads: int | None = None
) -> _F64:  # (B, n)
    ...
def inverse_dynamics_jacobian(
    model: WhipModel, q: _F64, qd: _F64, qdd: _F64, threads: int | None = None
) -> tuple[_F64, _F64]:  # (B, n), (B, n, 3n)
    ...
def tip_jacobian(model: WhipModel, q: _F64, threads: int | None = None) -> _F64:  # (B, 6, n)
    ...
def tip_position_jacobian(model: WhipModel, q: _F64, threads: int | None = None) -> _F64:  # (B, 3, n)
    ...
def tip_log_error(
    model: WhipModel,
    q: _F64,  # (B, n)
    goal_pose: _F64,  # (B, 4, 4)
    threads: int | None = None,
) -> tuple[_F64, _F64]:  # δ (B, 6), dδ/dq (B, 6, n)
    ...
def rollout_jacobian_theta(
    model: WhipModel,
    theta: _F64,  # (B, m, S)
    dt: float,
    duration: float,
    threads: int | None = None,
    ropes: _F64 | None = None,  # (B, 4)
    kernels: str = "auto",  # "auto", "generic" or "batch"
) -> tuple[_F64, _F64, list[str]]:  # tip (B, 3), jac (B, 3, m, S), status
    ...
def rollout_jacobian_joints(
    model: WhipModel,
    knot_times: _F64,  # (K,)
    joint_knots: _F64,  # (B, K, m)
    dt: float,
    duration: float,
    threads: int | None = None,
    ropes: _F64 | None = None,  # (B, 4)
    kernels: str = "auto",  # "auto", "generic" or "batch"
) -> tuple[_F64, _F64, list[str]]:  # tip (B, 3), jac (B, 3, K, m), status
    ...

SIMD_ENV: str  # "GVS_SIMD": the environment variable that caps the instruction set
SIMD_SETTINGS: tuple[str, ...]  # its values, wide to narrow: ("avx512", "avx2", "baseline")

def lane_count() -> int:  # samples per instruction of the θ batch path: 8, 4 or 1 (generic path)
    ...
def simd_level() -> str:  # "avx512", "avx2" or "baseline": what the kernels dispatch to
    ...
def rope_jacobian_theta(
    model: WhipModel,
    theta: _F64,  # (B, m, S)
    dt: float,
    duration: float,
    record_every: int,
    ropes: _F64 | None = None,  # (B, 4)
    threads: int | None = None,
) -> tuple[_F64, _F64, list[str]]:  # tip (B, F, 3), d tip / d log ROPE_PARAMS (B, F, 3, 4), status
    ...
def rope_jacobian_joints(
    model: WhipModel,
    knot_times: _F64,  # (K,)
    joint_knots: _F64,  # (B, K, m)
    dt: float,
    duration: float,
    record_every: int,
    ropes: _F64 | None = None,  # (B, 4)
    threads: int | None = None,
) -> tuple[_F64, _F64, list[str]]:  # tip (B, F, 3), d tip / d log ROPE_PARAMS (B, F, 3, 4), status
    ...
