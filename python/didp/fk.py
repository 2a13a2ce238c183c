"""Differentiable kinematics and dynamics for torch, backed by the Rust core (the paper's L_pos,
and the dynamics prior of test-time adaptation).

``tip_position(q)``, ``tip_pose_log_error(q, goal_pose)`` and ``inverse_dynamics(q, qd, qdd)`` are
``torch.autograd.Function``\\ s whose forward calls the Rust core and whose backward multiplies by
the exact Rust Jacobian (forward-mode tangents, not finite differences). They take any floating
dtype (computed in float64 and cast back) and any device (CUDA tensors go to the CPU and back).
Leading batch dimensions are free: ``q`` is (..., n) with n = ``model.ndof`` (20).

Example::

    import torch
    from didp import fk

    q = torch.zeros(8, 20, requires_grad=True)
    loss = (fk.tip_position(q) - goal).square().sum()
    loss.backward()                              # q.grad from the Rust position Jacobian

This module imports torch; :mod:`didp` and :mod:`didp.sim` do not.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from didp import sim
from didp._gvs import ShapeError

__all__ = ["InverseDynamics", "TipLogError", "TipPosition", "inverse_dynamics", "tip_pose_log_error",
           "tip_position"]


def _shape_str(shape: torch.Size | tuple[int, ...]) -> str:
    shape = tuple(shape)
    return f"({shape[0]},)" if len(shape) == 1 else "(" + ", ".join(map(str, shape)) + ")"


def _check_tensor(x: Any, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"{name}: expected a floating-point tensor, got dtype {x.dtype}")
    return x


def _model(model: Any) -> sim.WhipModel:
    if model is None:
        return sim.default_model()
    if not isinstance(model, sim.WhipModel):
        raise TypeError(f"model: expected None or a didp.sim.WhipModel, got {type(model).__name__}")
    return model


def _to_numpy64(x: torch.Tensor, shape: tuple[int, ...]) -> np.ndarray:
    """A float64 CPU NumPy copy of ``x`` reshaped to ``shape`` (never aliases ``x``)."""
    return x.detach().to(device="cpu", dtype=torch.float64).reshape(shape).contiguous().numpy()


class TipPosition(torch.autograd.Function):
    """World tip position p(q) (…, n) → (…, 3); backward: gradᵀ · dp/dq from Rust."""

    @staticmethod
    def forward(ctx: Any, q: torch.Tensor, model: sim.WhipModel) -> torch.Tensor:
        n = model.ndof
        batch = tuple(q.shape[:-1])
        qn = _to_numpy64(q, (-1, n))
        pose = sim.tip_pose(qn, model)
        pos = torch.from_numpy(np.ascontiguousarray(pose[:, :3, 3])).reshape(*batch, 3)
        if ctx.needs_input_grad[0]:
            ctx.save_for_backward(torch.from_numpy(sim.tip_position_jacobian(qn, model)))
        ctx.q_meta = (q.dtype, q.device, q.shape)
        return pos.to(dtype=q.dtype, device=q.device)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, None]:
        (jac,) = ctx.saved_tensors  # (N, 3, n) float64 CPU
        dtype, device, shape = ctx.q_meta
        g = grad.to(device="cpu", dtype=torch.float64).reshape(-1, 3)
        gq = torch.einsum("ni,nij->nj", g, jac)
        return gq.reshape(shape).to(dtype=dtype, device=device), None


class TipLogError(torch.autograd.Function):
    """δ = log(goal⁻¹ · g_tip(q)) (…, 6) ``[ω; v]``; backward: gradᵀ · dδ/dq from Rust.

    ``q`` (…, n) and ``goal_pose`` (…, 4, 4) must have the same batch shape here (the public
    :func:`tip_pose_log_error` broadcasts them). The goal is a constant: no gradient flows to it.
    """

    @staticmethod
    def forward(ctx: Any, q: torch.Tensor, goal_pose: torch.Tensor, model: sim.WhipModel) -> torch.Tensor:
        n = model.ndof
        batch = tuple(q.shape[:-1])
        qn = _to_numpy64(q, (-1, n))
        gn = _to_numpy64(goal_pose, (-1, 4, 4))
        delta, jac = sim.tip_log_error(qn, gn, model)
        if ctx.needs_input_grad[0]:
            ctx.save_for_backward(torch.from_numpy(jac))
        ctx.q_meta = (q.dtype, q.device, q.shape)
        return torch.from_numpy(delta).reshape(*batch, 6).to(dtype=q.dtype, device=q.device)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, None, None]:
        (jac,) = ctx.saved_tensors  # (N, 6, n) float64 CPU
        dtype, device, shape = ctx.q_meta
        g = grad.to(device="cpu", dtype=torch.float64).reshape(-1, 6)
        gq = torch.einsum("ni,nij->nj", g, jac)
        return gq.reshape(shape).to(dtype=dtype, device=device), None, None


class InverseDynamics(torch.autograd.Function):
    """τ = ID(q, q̇, q̈) (…, n); backward: gradᵀ · [∂τ/∂q, ∂τ/∂q̇, ∂τ/∂q̈] from Rust (exact
    forward-mode tangents through the recursive Newton–Euler pass)."""

    @staticmethod
    def forward(ctx: Any, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor,
                model: sim.WhipModel) -> torch.Tensor:
        n = model.ndof
        batch = tuple(q.shape[:-1])
        args = [_to_numpy64(x, (-1, n)) for x in (q, qd, qdd)]
        if any(ctx.needs_input_grad[:3]):
            tau, jac = sim.inverse_dynamics_jacobian(*args, model)
            ctx.save_for_backward(torch.from_numpy(jac))
        else:
            tau = sim.inverse_dynamics(*args, model)
        ctx.q_meta = (q.dtype, q.device, q.shape)
        return torch.from_numpy(tau).reshape(*batch, n).to(dtype=q.dtype, device=q.device)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        (jac,) = ctx.saved_tensors  # (N, n, 3n) float64 CPU
        dtype, device, shape = ctx.q_meta
        n = shape[-1]
        g = grad.to(device="cpu", dtype=torch.float64).reshape(-1, n)
        gx = torch.einsum("ni,nij->nj", g, jac)
        out = [gx[:, k * n:(k + 1) * n].reshape(shape).to(dtype=dtype, device=device)
               for k in range(3)]
        return out[0], out[1], out[2], None


def inverse_dynamics(q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor,
                     model: sim.WhipModel | None = None) -> torch.Tensor:
    """Differentiable inverse dynamics τ = M(q) q̈ − F(q, q̇) + K q + D q̇.

    Args:
        q, qd, qdd: (..., n) coordinates, rates and accelerations of the same shape, any floating
            dtype and device.
        model: the model (default whip20).

    Returns:
        (..., n) generalised forces, same dtype and device as ``q``; the rope rows are the
        residual of the rope's equations of motion (zero along any simulated trajectory).
    """
    m = _model(model)
    q = _check_q(q, m)
    for name, x in (("qd", qd), ("qdd", qdd)):
        x = _check_tensor(x, name)
        if x.shape != q.shape:
            raise ShapeError(f"{name}: expected the shape of q, {_shape_str(q.shape)}, got "
                             f"{_shape_str(x.shape)}")
    return InverseDynamics.apply(q, qd, qdd, m)


def _check_q(q: Any, model: sim.WhipModel) -> torch.Tensor:
    q = _check_tensor(q, "q")
    if q.ndim < 1 or q.shape[-1] != model.ndof:
        raise ShapeError(f"q: expected shape (..., {model.ndof}), got {_shape_str(q.shape)}")
    return q


def tip_position(q: torch.Tensor, model: sim.WhipModel | None = None) -> torch.Tensor:
    """Differentiable world tip position.

    Args:
        q: (..., n) generalised coordinates, any floating dtype and device.
        model: the model (default whip20).

    Returns:
        (..., 3) tip positions [m], same dtype and device as ``q``.
    """
    m = _model(model)
    return TipPosition.apply(_check_q(q, m), m)


def tip_pose_log_error(
    q: torch.Tensor,
    goal_pose: torch.Tensor,
    model: sim.WhipModel | None = None,
) -> torch.Tensor:
    """Differentiable SE(3) log error ``δ = log(goal⁻¹ · g_tip(q))`` (the paper's L_pos form).

    ``δ = [ω; v]``: ω is the rotation vector [rad] and v the translational part [m] of the tip
    pose seen from the goal frame; ``δ = 0`` exactly when the tip is at the goal pose.

    Args:
        q: (..., n) generalised coordinates, any floating dtype and device.
        goal_pose: (..., 4, 4) goal poses in the world, broadcast against q's batch shape.
            A constant: gradients with respect to it are not provided.
        model: the model (default whip20).

    Returns:
        (..., 6) with the broadcast batch shape, the dtype and the device of ``q``.
    """
    m = _model(model)
    q = _check_q(q, m)
    goal_pose = _check_tensor(goal_pose, "goal_pose")
    if goal_pose.ndim < 2 or tuple(goal_pose.shape[-2:]) != (4, 4):
        raise ShapeError(f"goal_pose: expected shape (..., 4, 4), got {_shape_str(goal_pose.shape)}")
    if goal_pose.requires_grad:
        raise ValueError(
            "goal_pose: expected a constant goal (requires_grad=False); gradients with respect to the "
            "goal are not provided, pass goal_pose.detach()"
        )
    try:
        batch = torch.broadcast_shapes(q.shape[:-1], goal_pose.shape[:-2])
    except RuntimeError:
        raise ShapeError(
            f"goal_pose: expected a batch shape that broadcasts with q's {_shape_str(q.shape[:-1])}, "
            f"got {_shape_str(goal_pose.shape)}"
        ) from None
    qb = q.expand(*batch, q.shape[-1])  # differentiable: autograd sums over broadcast dims
    gb = goal_pose.expand(*batch, 4, 4)
    return TipLogError.apply(qb, gb, m)
