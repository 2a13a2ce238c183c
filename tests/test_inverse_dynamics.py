"""Inverse dynamics from Python (`sim.inverse_dynamics`, its exact Jacobian, `fk.inverse_dynamics`)
and the dynamics prior of test-time adaptation built on it (`losses.dynamics_residual`).

Checked against physics, not against itself: along a simulated trajectory the rope rows vanish
(to the second-order error of the finite-difference accelerations, which shrinks 4× when the
step halves) and the joint rows are the torques the simulator reports; ∂τ/∂q̈ is the mass matrix;
the tangents match finite differences.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from didp import fk, losses, sim


def _state(rng: np.random.Generator, b: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (rng.normal(scale=0.3, size=(b, 20)), rng.normal(scale=2.0, size=(b, 20)),
            rng.normal(scale=20.0, size=(b, 20)))


def _residual_along_rollout(dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(rope rows of ID, their scale ‖M_rr q̈_r‖, joint rows of ID, the reported torques) at
    seven times, with q̈ by central differences of the recorded q̇ (step dt)."""
    theta = sim.sample_theta(2, rng=4)
    r = sim.simulate(theta, dt=dt, record_every=1)
    every = int(round(0.05 / dt))
    # t = 0.11 ... 0.41 s, off the θ segment boundaries (0.125, 0.25, 0.375 s), where the third
    # derivative of the joint path jumps and a central difference of q̇ is only first order
    k = np.arange(2 * every, 8 * every + 1, every) + int(round(0.01 / dt))
    q, qd = r.q[:, k], r.qd[:, k]
    qdd = (r.qd[:, k + 1] - r.qd[:, k - 1]) / (2 * dt)
    flat = lambda x: x.reshape(-1, 20)  # noqa: E731
    tau = sim.inverse_dynamics(flat(q), flat(qd), flat(qdd)).reshape(2, len(k), 20)
    mass = sim.mass_matrix(flat(q))
    scale = np.linalg.norm(np.einsum("bij,bj->bi", mass[:, 2:, 2:], flat(qdd)[:, 2:]), axis=1)
    return tau[..., 2:], scale.reshape(2, len(k)), tau[..., :2], r.torque[:, k]


def test_rope_rows_vanish_along_simulated_trajectories() -> None:
    coarse, scale, joint_tau, torque = _residual_along_rollout(1e-3)
    fine, _, fine_joint_tau, fine_torque = _residual_along_rollout(5e-4)
    rel = np.linalg.norm(coarse, axis=-1) / scale
    assert rel.max() < 1e-2, rel
    # the residual is the O(dt²) error of the differenced accelerations: halving dt cuts it ~4×
    ratio = np.linalg.norm(coarse) / np.linalg.norm(fine)
    assert 3.0 < ratio < 5.0, ratio
    # the joint rows are the torques the simulator reports, to the same second-order error
    gap, fine_gap = np.abs(joint_tau - torque).max(), np.abs(fine_joint_tau - fine_torque).max()
    assert gap < 1e-3 * np.abs(torque).max() and 3.0 < gap / fine_gap < 5.0, (gap, fine_gap)


def test_acceleration_derivative_is_the_mass_matrix() -> None:
    q, qd, qdd = _state(np.random.default_rng(0))
    tau, jac = sim.inverse_dynamics_jacobian(q, qd, qdd)
    np.testing.assert_allclose(tau, sim.inverse_dynamics(q, qd, qdd), rtol=1e-12, atol=1e-9)
    m = sim.mass_matrix(q)
    np.testing.assert_allclose(jac[:, :, 40:], m, rtol=1e-10, atol=1e-10 * np.abs(m).max())


def test_jacobian_matches_finite_differences() -> None:
    q, qd, qdd = _state(np.random.default_rng(1), b=1)
    _, jac = sim.inverse_dynamics_jacobian(q, qd, qdd)
    x = np.concatenate([q, qd, qdd], axis=1)[0]
    h = 1e-6
    fd = np.empty((20, 60))
    for k in range(60):
        xp, xm = x.copy(), x.copy()
        xp[k] += h
        xm[k] -= h
        split = lambda v: (v[None, :20], v[None, 20:40], v[None, 40:])  # noqa: E731
        fd[:, k] = (sim.inverse_dynamics(*split(xp)) - sim.inverse_dynamics(*split(xm)))[0] / (2 * h)
    np.testing.assert_allclose(jac[0], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def test_torch_function_gradients() -> None:
    q, qd, qdd = (torch.tensor(a, dtype=torch.float64, requires_grad=True)
                  for a in _state(np.random.default_rng(2), b=2))
    assert torch.autograd.gradcheck(fk.inverse_dynamics, (q, qd, qdd), eps=1e-6, atol=1e-4,
                                    rtol=1e-5)
    with pytest.raises(ValueError, match="qd: expected the shape of q"):
        fk.inverse_dynamics(q, qd[:1], qdd)


def test_dynamics_prior_gradient_matches_finite_differences() -> None:
    rng = np.random.default_rng(3)
    q = torch.tensor(rng.normal(scale=0.2, size=(1, 6, 20)), dtype=torch.float64,
                     requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: losses.dynamics_residual(x, 0.01, stride=2), (q,),
                                    eps=1e-6, atol=1e-3, rtol=1e-5)


def test_dynamics_prior_is_small_on_a_simulated_trajectory() -> None:
    theta = sim.sample_theta(2, rng=8)
    r = sim.simulate(theta, record_every=10)
    q = torch.from_numpy(r.q)
    on = losses.dynamics_residual(q, 0.01)
    off = losses.dynamics_residual(q + 0.05 * torch.randn(q.shape, generator=torch.Generator()
                                                              .manual_seed(0), dtype=q.dtype), 0.01)
    assert torch.all(on < 0.1 * off), (on, off)
