"""Loss terms of DIDP training and test-time adaptation (paper §3.2–3.4), in torch.

Trajectories Q are (B, N, D) on the uniform frame grid t_k = k h (h = 10 ms on the benchmark).
Which units each term is computed in is part of its definition (``docs/training.md``):

- ``trajectory_loss``: mean squared error of Q̂0 against Q in *normalised* units (each coordinate
  divided by its spread over the train split), so a rope mode and a joint angle weigh the same.
- ``velocity_loss``: mean squared error of the finite-difference rate dQ̂0/dt (physical units,
  rad/s for the joints and 1/s for the rope modes) against the dataset's Q̇, each coordinate
  divided by the spread of Q̇ over the train split: dimensionless again. Its floor (the true Q
  against its own Q̇) is not zero, because a finite difference is not a derivative;
  ``velocity_floor`` measures it.
- ``tip_distance``: ‖FK(Q̂_{N−1}) − goal‖ in metres, through the Rust FK (:mod:`didp.fk`).
- ``tip_metric_loss``: ‖J (θ̂ − θ)‖² in m², J = d goal/dθ the trajectory's exact Jacobian (a
  dataset's Jacobian layer): the executed tip error of θ̂ to first order. It weighs the three
  directions of θ that move the tip by how far they move it and is blind to the other five (the
  goal → θ map's fibre, docs/training.md).
- ``dynamics_residual``: the rope rows of the inverse dynamics M(q)q̈ − F(q, q̇) + Kq + Dq̇ at
  interior frames, with q̇ and q̈ by central differences: zero (up to the differences' error) for
  any trajectory the simulator can produce, since nothing actuates the rope.
- ``boundary_loss``: ‖Q(0)‖² + τ²‖Q̇(0)‖² + τ⁴‖Q̈(0)‖² in physical units, τ = one frame (the
  kinematic boundary condition of the paper).
"""

from __future__ import annotations

import torch

__all__ = ["boundary_loss", "dynamics_residual", "frame_rate", "tip_distance", "tip_metric_loss",
           "trajectory_loss", "velocity_floor", "velocity_loss"]


def frame_rate(q: torch.Tensor, h: float) -> torch.Tensor:
    """dQ/dt (B, N, D) by second-order finite differences on a uniform grid of step ``h``:
    central in the interior, one-sided (−3, 4, −1)/(2h) at the two ends. Needs N ≥ 3."""
    if q.shape[-2] < 3:
        raise ValueError(f"q: expected at least 3 frames, got shape {tuple(q.shape)}")
    first = (-3.0 * q[..., 0:1, :] + 4.0 * q[..., 1:2, :] - q[..., 2:3, :]) / (2.0 * h)
    inner = (q[..., 2:, :] - q[..., :-2, :]) / (2.0 * h)
    last = (3.0 * q[..., -1:, :] - 4.0 * q[..., -2:-1, :] + q[..., -3:-2, :]) / (2.0 * h)
    return torch.cat([first, inner, last], dim=-2)


def trajectory_loss(x0_hat: torch.Tensor, x0: torch.Tensor,
                    row_weight: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of (x̂0 − x0)² over everything (normalised units); ``row_weight`` (D,) weighs the
    coordinates (its mean is divided out, so the scale of the loss does not depend on it)."""
    err = (x0_hat - x0).square()
    if row_weight is not None:
        err = err * (row_weight / row_weight.mean())
    return err.mean()


def tip_metric_loss(theta_error: torch.Tensor, jac: torch.Tensor,
                    weight: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over the batch of ‖J_b e_b‖² [m²]: the first-order executed tip error of set points
    off by ``theta_error`` e (B, 8) [rad] (θ (2, 4) flattened row by row) at trajectories whose
    exact d goal/dθ are ``jac`` (B, 3, 8) [m/rad], each times ``weight`` (B,) if given. Exact
    for a linear goal map; zero for errors in J's null space."""
    per_sample = torch.einsum("bcp,bp->bc", jac, theta_error).square().sum(-1)
    return (per_sample if weight is None else per_sample * weight).mean()


def velocity_loss(q_hat: torch.Tensor, qd: torch.Tensor, h: float,
                  qd_scale: torch.Tensor) -> torch.Tensor:
    """Mean of ((dQ̂/dt − Q̇) / σ_Q̇)²; ``q_hat`` and ``qd`` in physical units, ``qd_scale`` (D,)."""
    return ((frame_rate(q_hat, h) - qd) / qd_scale).square().mean()


def velocity_floor(q: torch.Tensor, qd: torch.Tensor, h: float, qd_scale: torch.Tensor) -> float:
    """The value of ``velocity_loss`` for the true trajectories: what a perfect model still pays."""
    return float(velocity_loss(q, qd, h, qd_scale))


def tip_distance(q_final: torch.Tensor, goal: torch.Tensor, model: object = None) -> torch.Tensor:
    """‖FK(q) − goal‖ (B,) [m] for final configurations q (B, 20) [physical], differentiable."""
    from didp import fk

    return (fk.tip_position(q_final, model) - goal).norm(dim=-1)


def boundary_loss(q: torch.Tensor, h: float, time_scale: float | None = None) -> torch.Tensor:
    """‖Q(0)‖² + τ²‖Q̇(0)‖² + τ⁴‖Q̈(0)‖² (B,), every term in physical units (rad, rad/s, rad/s²
    for the joints), with Q̇(0) = (−3Q₀ + 4Q₁ − Q₂)/(2h) and Q̈(0) = (2Q₀ − 5Q₁ + 4Q₂ − Q₃)/h²
    (both second order). τ = ``time_scale`` (default: the frame step h) makes the three terms
    comparable: a rate of 1 rad per frame costs as much as an offset of 1 rad. Needs N ≥ 4."""
    if q.shape[-2] < 4:
        raise ValueError(f"q: expected at least 4 frames, got shape {tuple(q.shape)}")
    tau = h if time_scale is None else time_scale
    q0, q1, q2, q3 = (q[..., k, :] for k in range(4))
    rate = (-3.0 * q0 + 4.0 * q1 - q2) / (2.0 * h)
    accel = (2.0 * q0 - 5.0 * q1 + 4.0 * q2 - q3) / (h * h)
    return (q0.square().sum(-1) + tau**2 * rate.square().sum(-1)
            + tau**4 * accel.square().sum(-1))


def dynamics_residual(q: torch.Tensor, h: float, stride: int = 1, n_joints: int = 2,
                      model: object = None) -> torch.Tensor:
    """Mean square of the rope rows of ID(q, q̇, q̈) (B,) over the interior frames 1, 1 + stride,
    … of q (B, N, n) [physical], with q̇ = (q_{k+1} − q_{k−1})/(2h) and
    q̈ = (q_{k+1} − 2q_k + q_{k−1})/h². Units: the rope's generalised forces, squared.
    Differentiable through the Rust inverse dynamics and its exact tangents (:mod:`didp.fk`)."""
    from didp import fk

    if q.shape[-2] < 3:
        raise ValueError(f"q: expected at least 3 frames, got shape {tuple(q.shape)}")
    mid = q[:, 1:-1:stride]
    rate = (q[:, 2::stride] - q[:, :-2:stride]) / (2.0 * h)
    accel = (q[:, 2::stride] - 2.0 * mid + q[:, :-2:stride]) / (h * h)
    tau = fk.inverse_dynamics(mid, rate, accel, model)
    return tau[..., n_joints:].square().mean(dim=(-1, -2))
