"""Quantities at a configuration: the tip pose, the arm's points, the mass matrix and the energy
(batched over configurations ``q`` (B, n))."""

from __future__ import annotations

import numpy.typing as npt

from didp import _gvs
from didp.sim._inputs import F64, _f64, _threads
from didp.sim.model import WhipModel, _native_model


def tip_pose(q: npt.ArrayLike, model: WhipModel | None = None, *, threads: int | None = None) -> F64:
    """World pose of the rope tip.

    Args:
        q: (B, n) generalised coordinates.
        model: the model (default whip20).

    Returns:
        (B, 4, 4) homogeneous transforms ``g_world_from_tip`` (translation [m]).
    """
    return _gvs.tip_pose(_native_model(model), _f64(q, "q"), _threads(threads))


def arm_points(q: npt.ArrayLike, model: WhipModel | None = None, *, threads: int | None = None) -> F64:
    """World positions of the arm: its base and the tip of every link (for drawing it).

    Args:
        q: (B, n) generalised coordinates (only the joint entries matter).
        model: the model (default whip20).

    Returns:
        (B, n_joints + 1, 3) positions [m]; the last one carries the rope.
    """
    return _gvs.arm_points(_native_model(model), _f64(q, "q"), _threads(threads))


def mass_matrix(q: npt.ArrayLike, model: WhipModel | None = None, *, threads: int | None = None) -> F64:
    """Generalised mass matrix M(q): (B, n) → (B, n, n), symmetric positive definite."""
    return _gvs.mass_matrix(_native_model(model), _f64(q, "q"), _threads(threads))


def energy(
    q: npt.ArrayLike,
    qd: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    threads: int | None = None,
) -> F64:
    """Total energy, kinetic + gravitational + elastic [J]: (B, n), (B, n) → (B,)."""
    return _gvs.energy(_native_model(model), _f64(q, "q"), _f64(qd, "qd"), _threads(threads))
