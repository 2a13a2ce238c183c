"""Checks of goal positions shared by every planner (lookup, policy sampling, refinement).

A goal is a rope-tip position (3,) [m] in the world frame. A bad goal array (wrong shape, NaN or
inf) raises ``ValueError`` naming the argument; a goal that a planner can only extrapolate to
(outside the goals it has seen, or beyond the arm's reach) is planned anyway, with a
``UserWarning`` that says where the known goals lie.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

__all__ = ["EXTENT_MARGIN_M", "check_goals", "warn_beyond_reach", "warn_outside_extent"]

#: How far [m] a goal may lie outside a box of known goals before it is warned about.
EXTENT_MARGIN_M = 0.1


def check_goals(goals: Any, name: str = "goals") -> np.ndarray:
    """``goals`` as a C-contiguous float64 array (B, 3), or ``ValueError`` naming ``name``."""
    g = np.ascontiguousarray(goals, dtype=np.float64)
    if g.ndim != 2 or g.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (B, 3) [m], got {g.shape}")
    bad = np.flatnonzero(~np.isfinite(g).all(axis=1))
    if bad.size:
        raise ValueError(f"{name}: expected finite values, got NaN or inf in {bad.size} goal(s), "
                         f"the first {name}[{bad[0]}] = {g[bad[0]].tolist()}")
    return g


def _first(goals: np.ndarray, rows: np.ndarray) -> str:
    i = int(rows[0])
    where = ", ".join(f"{v:.2f}" for v in goals[i])
    return f"{rows.size} of {len(goals)} goals, the first goals[{i}] = ({where}) m,"


def warn_outside_extent(goals: np.ndarray, low: Any, high: Any, what: str,
                        stacklevel: int = 3) -> None:
    """Warns when goals lie more than :data:`EXTENT_MARGIN_M` outside the box ``low`` … ``high``
    (3,) [m] of the goals ``what`` names (e.g. "the training goals of the dataset")."""
    lo, hi = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    out = np.flatnonzero(((goals < lo - EXTENT_MARGIN_M) | (goals > hi + EXTENT_MARGIN_M)).any(1))
    if out.size:
        box = " / ".join(f"{a:.2f}…{b:.2f}" for a, b in zip(lo, hi))
        warnings.warn(f"{_first(goals, out)} lie outside {what} (x / y / z {box} m): what is "
                      "planned for them is extrapolation", UserWarning, stacklevel=stacklevel)


def warn_beyond_reach(goals: np.ndarray, model: Any = None, stacklevel: int = 3,
                      ropes: np.ndarray | None = None) -> None:
    """Warns when goals are farther from the base joint than the arm and rope reach
    (:attr:`didp.sim.WhipModel.reach`, with goal b's rope length ``ropes[b, 0]`` where ``ropes``
    (B, 4) are given): no trajectory can bring the tip there."""
    from didp import sim

    m = model or sim.default_model()
    reach = np.full(len(goals), m.reach)
    if ropes is not None:
        reach += np.asarray(ropes, dtype=np.float64)[:, 0] - m.to_dict()["rope"]["length"]
    out = np.flatnonzero(np.linalg.norm(goals, axis=1) > reach)
    if out.size:
        warnings.warn(f"{_first(goals, out)} lie beyond the reach of the arm and rope "
                      f"({reach[out[0]]:.2f} m from the base joint): no trajectory gets the tip "
                      "there", UserWarning, stacklevel=stacklevel)
