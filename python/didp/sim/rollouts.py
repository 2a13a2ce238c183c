"""Rollouts: θ set points (:func:`simulate`), joint splines (:func:`simulate_joints`) and joint
torques (:func:`simulate_torques`), each batch returned as a :class:`Rollout`; the benchmark's θ
box (:func:`sample_theta`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from didp import _gvs
from didp._gvs import InvalidValueError, ShapeError
from didp.sim._inputs import F64, _f64, _f64_opt, _int, _kernels, _real, _shape_str, _threads
from didp.sim.model import WhipModel, _native_model

#: Lower bounds of the θ sampling distribution (docs/benchmark.md), per joint row [rad].
THETA_LOW = np.array([-math.pi, -math.pi / 2])
#: Upper bounds of the θ sampling distribution (docs/benchmark.md), per joint row [rad].
THETA_HIGH = np.array([math.pi, math.pi / 4])


@dataclass(frozen=True, eq=False)
class Rollout:
    """Recorded rollouts of a batch. Frames of a diverged sample after the divergence are NaN.

    Attributes:
        t: (F,) frame times [s]: 0, dt·record_every, …, T.
        q: (B, F, n) generalised coordinates ([rad] for the joints, rope modes).
        qd: (B, F, n) their rates.
        torque: (B, F, m) joint torques [N·m] (realising the prescribed motion, or the input).
        points: (B, F, P, 3) world positions of the rope's material points [m] (last = tip).
        points_vel: (B, F, P, 3) their world velocities [m/s].
        ok: (B,) bool, False where the sample diverged.
        status: B strings, ``"ok"`` or ``"diverged at t = … s (step …): why"``.
    """

    t: F64
    q: F64
    qd: F64
    torque: F64
    points: F64
    points_vel: F64
    ok: npt.NDArray[np.bool_]
    status: list[str]

    @property
    def tip(self) -> F64:
        """(B, F, 3) rope-tip positions [m] (a view of ``points[:, :, -1]``)."""
        return self.points[:, :, -1]

    @property
    def tip_final(self) -> F64:
        """(B, 3) tip positions at the last frame (t = T) [m]."""
        return self.points[:, -1, -1]

    @property
    def diverged(self) -> npt.NDArray[np.bool_]:
        """(B,) bool, True where the sample diverged."""
        return ~self.ok

    @property
    def batch_size(self) -> int:
        return int(self.q.shape[0])

    @property
    def n_frames(self) -> int:
        return int(self.t.shape[0])

    def __len__(self) -> int:
        return self.batch_size

    def __repr__(self) -> str:
        return (
            f"Rollout(batch_size={self.batch_size}, n_frames={self.n_frames}, "
            f"T={float(self.t[-1]) if self.n_frames else 0.0:g} s, diverged={int((~self.ok).sum())})"
        )


def _rollout(d: Mapping[str, Any]) -> Rollout:
    return Rollout(
        t=d["t"],
        q=d["q"],
        qd=d["qd"],
        torque=d["torque"],
        points=d["points"],
        points_vel=d["points_vel"],
        ok=d["ok"],
        status=list(d["status"]),
    )


def sample_theta(
    n: int,
    rng: np.random.Generator | int | None = None,
    *,
    n_segments: int = 4,
) -> F64:
    """Draws θ from the benchmark distribution (docs/benchmark.md, Actions).

    Row 0 (joint 1) ~ U[−π, π], row 1 (joint 2) ~ U[−π/2, π/4], all independent.

    Args:
        n: batch size B.
        rng: a ``numpy.random.Generator`` or a seed.
        n_segments: S, set points per joint.

    Returns:
        (B, 2, S) float64 [rad].
    """
    n = _int(n, "n", 0)
    n_segments = _int(n_segments, "n_segments", 1)
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    u = gen.random((n, 2, n_segments))
    return THETA_LOW[None, :, None] + (THETA_HIGH - THETA_LOW)[None, :, None] * u


def simulate(
    theta: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    dt: float = 1e-3,
    duration: float = 0.5,
    record_every: int = 1,
    threads: int | None = None,
    ropes: npt.ArrayLike | None = None,
    kernels: str = "auto",
) -> Rollout:
    """Simulates θ-driven rollouts (the benchmark's actuation, docs/benchmark.md).

    Row j of θ holds joint j's set points for S equal segments of ``duration``; each joint
    follows a critically damped third-order filter (bandwidth ``actuation.filter_bandwidth``) of
    that piecewise-constant reference, from rest at 0. The rope starts hanging at rest.

    Args:
        theta: (B, m, S) set points [rad] (m = 2; S = 4 in the benchmark).
        model: the model (default whip20).
        dt: RK4 step [s], > 0.
        duration: horizon T [s], a whole number of steps.
        record_every: record every k-th step (k divides the steps) and t = 0.
        threads: None: all cores (``RAYON_NUM_THREADS`` if set; a forked child starts its own
            pool); k >= 1: k threads.
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order (length [m],
            density [kg/m³], Young's modulus [Pa], damping [Pa·s]): sample b runs on ``model``
            with its rope's parameters replaced by row b. None: ``model``'s rope for every
            sample. A row equal to the model's own parameters gives the same bits as None.
        kernels: one of :data:`KERNELS`. ``"auto"``: the batch path (several samples per
            instruction, :func:`lane_count`, each on its own rope) where the CPU has more than
            one lane and the batch more samples than ``threads`` (fewer run faster one per
            thread), else the generic path; ``"generic"`` or ``"batch"`` force one (the batch
            path takes models of at most 8 joints). Each sample's results are the same bits on
            both.

    Returns:
        A :class:`Rollout` with F = duration / dt / record_every + 1 frames.
    """
    native = _native_model(model)
    th = _f64(theta, "theta")
    d = _gvs.simulate_theta(
        native,
        th,
        _real(dt, "dt"),
        _real(duration, "duration"),
        _int(record_every, "record_every", 1),
        _threads(threads),
        _f64_opt(ropes, "ropes"),
        _kernels(kernels),
    )
    return _rollout(d)


def _knot_times(knot_times: Any) -> F64:
    kt = _f64(knot_times, "knot_times")
    if kt.ndim != 1 or kt.shape[0] < 1:
        raise ShapeError(f"knot_times: expected shape (K,) with K >= 1, got {_shape_str(kt.shape)}")
    return kt


def _duration_or_last_knot(duration: Any, kt: F64) -> float:
    if duration is not None:
        return _real(duration, "duration")
    last = float(kt[-1])
    if not (math.isfinite(last) and last > 0):
        raise InvalidValueError(
            f"duration: expected a finite number > 0, got None, which means the last knot time, {last}; "
            "pass duration explicitly"
        )
    return last


def simulate_joints(
    knot_times: npt.ArrayLike,
    joint_knots: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    dt: float = 1e-3,
    duration: float | None = None,
    record_every: int = 1,
    rope_q0: npt.ArrayLike | None = None,
    rope_qd0: npt.ArrayLike | None = None,
    threads: int | None = None,
    ropes: npt.ArrayLike | None = None,
    kernels: str = "auto",
) -> Rollout:
    """Simulates rollouts whose joints follow given paths (how a policy's trajectory is run).

    The joints follow the C² cubic spline through ``(knot_times, joint_knots)`` with zero
    velocity at t = 0, held at the last knot after it; the rope follows.

    Args:
        knot_times: (K,) [s], starting at 0 and strictly increasing.
        joint_knots: (B, K, m) joint angles [rad].
        model: the model (default whip20).
        dt: RK4 step [s].
        duration: horizon [s] (default: the last knot time), a whole number of steps.
        record_every: record every k-th step.
        rope_q0: (B, r) initial rope coordinates (default 0: hanging straight).
        rope_qd0: (B, r) initial rope rates (default 0).
        threads: thread count (None: all cores).
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order, as in
            :func:`simulate`.
        kernels: as in :func:`simulate`.

    Returns:
        A :class:`Rollout`.
    """
    native = _native_model(model)
    kt = _knot_times(knot_times)
    jk = _f64(joint_knots, "joint_knots")
    d = _gvs.simulate_joints(
        native,
        kt,
        jk,
        _real(dt, "dt"),
        _duration_or_last_knot(duration, kt),
        _int(record_every, "record_every", 1),
        _f64_opt(rope_q0, "rope_q0"),
        _f64_opt(rope_qd0, "rope_qd0"),
        _threads(threads),
        _f64_opt(ropes, "ropes"),
        _kernels(kernels),
    )
    return _rollout(d)


def simulate_torques(
    knot_times: npt.ArrayLike,
    torque_knots: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    dt: float = 1e-3,
    duration: float | None = None,
    record_every: int = 1,
    q0: npt.ArrayLike | None = None,
    qd0: npt.ArrayLike | None = None,
    threads: int | None = None,
    ropes: npt.ArrayLike | None = None,
    kernels: str = "auto",
) -> Rollout:
    """Simulates rollouts driven by joint torques (direct torque input; the joints are free).

    Args:
        knot_times: (K,) [s], starting at 0 and strictly increasing.
        torque_knots: (B, K, m) joint torques at the knots [N·m], interpolated like joint
            paths (the C² cubic spline through the knots with zero rate at t = 0), held after
            the last knot.
        model: the model (default whip20).
        dt: RK4 step [s].
        duration: horizon [s] (default: the last knot time).
        record_every: record every k-th step.
        q0: (B, n) initial coordinates (default 0).
        qd0: (B, n) initial rates (default 0).
        threads: thread count (None: all cores).
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order, as in
            :func:`simulate`.
        kernels: as in :func:`simulate`.

    Returns:
        A :class:`Rollout` (``torque`` holds the applied torques).
    """
    native = _native_model(model)
    kt = _knot_times(knot_times)
    tk = _f64(torque_knots, "torque_knots")
    d = _gvs.simulate_torques(
        native,
        kt,
        tk,
        _real(dt, "dt"),
        _duration_or_last_knot(duration, kt),
        _int(record_every, "record_every", 1),
        _f64_opt(q0, "q0"),
        _f64_opt(qd0, "qd0"),
        _threads(threads),
        _f64_opt(ropes, "ropes"),
        _kernels(kernels),
    )
    return _rollout(d)


def theta_joint_path(
    theta: npt.ArrayLike,
    times: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    duration: float = 0.5,
) -> F64:
    """The joint paths θ prescribes (closed form of the θ filter).

    Args:
        theta: (B, m, S) set points [rad].
        times: (F,) times [s].
        model: the model (its ``actuation.filter_bandwidth``).
        duration: horizon T [s]; segment s covers [s·T/S, (s+1)·T/S).

    Returns:
        (B, F, m, 3): q [rad], q̇ [rad/s], q̈ [rad/s²] of each joint at each time.
    """
    native = _native_model(model)
    return _gvs.theta_joint_path(native, _f64(theta, "theta"), _real(duration, "duration"), _f64(times, "times"))
