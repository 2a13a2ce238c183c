"""Exact derivatives, forward-mode tangents in the core: inverse dynamics and its Jacobian, the
tip's Jacobians and log error, and whole-rollout Jacobians by θ, by spline knots and by the
rope's parameters."""

from __future__ import annotations

import numpy.typing as npt

from didp import _gvs
from didp.sim._inputs import F64, _f64, _f64_opt, _int, _kernels, _real, _threads
from didp.sim.model import WhipModel, _native_model
from didp.sim.rollouts import _duration_or_last_knot, _knot_times


def inverse_dynamics(
    q: npt.ArrayLike,
    qd: npt.ArrayLike,
    qdd: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    threads: int | None = None,
) -> F64:
    """Inverse dynamics τ = M(q) q̈ − F(q, q̇) + K q + D q̇: (B, n) × 3 → (B, n).

    The generalised force that realises q̈ (joint torques [N·m] in the joint rows). Its rope rows
    vanish along any trajectory the simulator produces with prescribed joints (nothing actuates
    the rope), to the accuracy with which q̈ is known."""
    return _gvs.inverse_dynamics(_native_model(model), _f64(q, "q"), _f64(qd, "qd"), _f64(qdd, "qdd"),
                                 _threads(threads))


def inverse_dynamics_jacobian(
    q: npt.ArrayLike,
    qd: npt.ArrayLike,
    qdd: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    threads: int | None = None,
) -> tuple[F64, F64]:
    """τ (B, n) and its exact derivatives [∂τ/∂q, ∂τ/∂q̇, ∂τ/∂q̈] (B, n, 3n), by forward-mode
    tangents through the same recursive Newton–Euler pass (∂τ/∂q̈ is the mass matrix)."""
    return _gvs.inverse_dynamics_jacobian(_native_model(model), _f64(q, "q"), _f64(qd, "qd"),
                                          _f64(qdd, "qdd"), _threads(threads))


def tip_jacobian(q: npt.ArrayLike, model: WhipModel | None = None, *, threads: int | None = None) -> F64:
    """Body-frame Jacobian of the tip pose: (B, n) → (B, 6, n), rows ``[ω; v]``.

    ``g_tip(q + δq) ≈ g_tip(q) · exp(J δq)`` (the twist is expressed in the tip frame).
    """
    return _gvs.tip_jacobian(_native_model(model), _f64(q, "q"), _threads(threads))


def tip_position_jacobian(
    q: npt.ArrayLike, model: WhipModel | None = None, *, threads: int | None = None
) -> F64:
    """d(world tip position)/dq: (B, n) → (B, 3, n) [m per unit coordinate]."""
    return _gvs.tip_position_jacobian(_native_model(model), _f64(q, "q"), _threads(threads))


def tip_log_error(
    q: npt.ArrayLike,
    goal_pose: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    threads: int | None = None,
) -> tuple[F64, F64]:
    """SE(3) log error of the tip with respect to a goal pose, and its derivative.

    Args:
        q: (B, n) generalised coordinates.
        goal_pose: (B, 4, 4) goal poses in the world.

    Returns:
        ``(delta, jac)``: δ = log(goal⁻¹ · g_tip(q)) (B, 6) ``[ω; v]``, and dδ/dq (B, 6, n).
    """
    return _gvs.tip_log_error(_native_model(model), _f64(q, "q"), _f64(goal_pose, "goal_pose"), _threads(threads))


def rollout_jacobian(
    theta: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    dt: float = 1e-3,
    duration: float = 0.5,
    threads: int | None = None,
    ropes: npt.ArrayLike | None = None,
    kernels: str = "auto",
) -> tuple[F64, F64]:
    """tip(T) of θ-driven rollouts and its exact derivative d tip(T)/dθ.

    Forward-mode tangents through the RK4 rollout (not finite differences). A diverged sample
    gets NaN.

    Args:
        theta: (B, m, S) set points [rad].
        model: the model (default whip20).
        dt: RK4 step [s].
        duration: horizon T [s].
        threads: thread count.
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order, as in
            :func:`simulate` (the derivative is taken on each sample's own rope).
        kernels: one of :data:`KERNELS`, as in :func:`simulate`: ``"auto"`` runs the tangents
            on the batch path (several samples per instruction) where it applies; a batch of
            fewer groups of samples than threads shares each group's tangents between two
            rollouts. Each sample's results are the same bits on either path and any thread
            count.

    Returns:
        ``(tip, jac)``: tip(T) (B, 3) [m] and d tip(T)/dθ (B, 3, m, S) [m/rad].
    """
    tip, jac, _status = _gvs.rollout_jacobian_theta(
        _native_model(model),
        _f64(theta, "theta"),
        _real(dt, "dt"),
        _real(duration, "duration"),
        _threads(threads),
        _f64_opt(ropes, "ropes"),
        _kernels(kernels),
    )
    return tip, jac


def rope_jacobian(
    theta: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    ropes: npt.ArrayLike | None = None,
    dt: float = 1e-3,
    duration: float = 0.5,
    record_every: int = 10,
    threads: int | None = None,
) -> tuple[F64, F64]:
    """The tip path of θ-driven rollouts and its exact derivatives by the log rope parameters.

    ``jac[b, k, :, j] = ∂ tip(t_k) / ∂ log p_j`` for ``p = ROPE_PARAMS`` (length, density,
    Young's modulus, damping) of sample b's rope: the tip's displacement [m] per relative change
    of the parameter (multiply by ``δp / p`` for a small change δp). Forward-mode tangents
    through the same RK4 rollout as :func:`simulate` (exact for the discretised model, not finite
    differences); ``tip`` equals ``simulate(...).tip`` bit for bit.

    With the joints prescribed only E/ρ, η/ρ and L matter: the density, modulus and damping
    columns sum to zero (to rounding, about 1e-14 of a column).

    Args:
        theta: (B, m, S) set points [rad].
        model: the model (default whip20); its rope for every sample unless ``ropes`` is given.
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order, as in
            :func:`simulate`.
        dt: RK4 step [s].
        duration: horizon T [s], a whole number of steps.
        record_every: record every k-th step (and t = 0).
        threads: thread count.

    Returns:
        ``(tip, jac)``: the tip path (B, F, 3) [m] at t = 0, dt·record_every, …, T and
        d tip / d log ROPE_PARAMS (B, F, 3, 4) [m]. A diverged sample gets NaN from the
        divergence on.
    """
    tip, jac, _status = _gvs.rope_jacobian_theta(
        _native_model(model),
        _f64(theta, "theta"),
        _real(dt, "dt"),
        _real(duration, "duration"),
        _int(record_every, "record_every", 1),
        _f64_opt(ropes, "ropes"),
        _threads(threads),
    )
    return tip, jac


def rollout_jacobian_joints(
    knot_times: npt.ArrayLike,
    joint_knots: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    dt: float = 1e-3,
    duration: float | None = None,
    threads: int | None = None,
    ropes: npt.ArrayLike | None = None,
    kernels: str = "auto",
) -> tuple[F64, F64]:
    """tip(T) of knot-driven rollouts and its exact derivative with respect to the joint knots.

    Args:
        knot_times: (K,) [s], starting at 0 and strictly increasing.
        joint_knots: (B, K, m) joint angles [rad].
        model: the model (default whip20).
        dt: RK4 step [s].
        duration: horizon [s] (default: the last knot time).
        threads: thread count.
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order, as in
            :func:`simulate`.
        kernels: one of :data:`KERNELS`, as in :func:`rollout_jacobian`.

    Returns:
        ``(tip, jac)``: tip(T) (B, 3) [m] and d tip(T)/d joint_knots (B, 3, K, m) [m/rad].
    """
    kt = _knot_times(knot_times)
    tip, jac, _status = _gvs.rollout_jacobian_joints(
        _native_model(model),
        kt,
        _f64(joint_knots, "joint_knots"),
        _real(dt, "dt"),
        _duration_or_last_knot(duration, kt),
        _threads(threads),
        _f64_opt(ropes, "ropes"),
        _kernels(kernels),
    )
    return tip, jac


def rope_jacobian_joints(
    knot_times: npt.ArrayLike,
    joint_knots: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    ropes: npt.ArrayLike | None = None,
    dt: float = 1e-3,
    duration: float | None = None,
    record_every: int = 10,
    threads: int | None = None,
) -> tuple[F64, F64]:
    """:func:`rope_jacobian` for rollouts whose joints follow given paths (as
    :func:`simulate_joints`, the rope starting at rest): the tip path and its exact derivatives
    by the log rope parameters, e.g. of an executed trajectory whose tip was observed.

    Args:
        knot_times: (K,) [s], starting at 0 and strictly increasing.
        joint_knots: (B, K, m) joint angles [rad].
        model: the model (default whip20).
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order.
        dt: RK4 step [s].
        duration: horizon [s] (default: the last knot time).
        record_every: record every k-th step (and t = 0).
        threads: thread count.

    Returns:
        ``(tip, jac)``: the tip path (B, F, 3) [m] and d tip / d log ROPE_PARAMS (B, F, 3, 4) [m].
    """
    kt = _knot_times(knot_times)
    tip, jac, _status = _gvs.rope_jacobian_joints(
        _native_model(model),
        kt,
        _f64(joint_knots, "joint_knots"),
        _real(dt, "dt"),
        _duration_or_last_knot(duration, kt),
        _int(record_every, "record_every", 1),
        _f64_opt(ropes, "ropes"),
        _threads(threads),
    )
    return tip, jac
