"""Shooting refinement (`didp.refine`): LM on the executed tip error with exact Jacobians.

Goals are made by simulating known θ, so each is reachable; the starts are those θ perturbed.
"""

from __future__ import annotations

import numpy as np
import pytest

from didp import sim
from didp.refine import (RefineConfig, broyden_update, joint_path_basis, nearest_thetas,
                         project_to_theta, refine, refine_joint_knots, screen_order)


@pytest.fixture(scope="module")
def reachable() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(true θ (3, 2, 4), their goals (3, 3), perturbed starts (3, 2, 4))."""
    theta = sim.sample_theta(3, rng=11)
    goals = sim.simulate(theta, record_every=500).tip[:, -1]
    rng = np.random.default_rng(3)
    start = theta + rng.normal(scale=0.03, size=theta.shape)
    lo, hi = np.array(sim.THETA_LOW)[:, None], np.array(sim.THETA_HIGH)[:, None]
    return theta, goals, np.clip(start, lo, hi)


@pytest.mark.parametrize("jacobian", ["broyden", "exact"])
def test_refinement_lowers_the_executed_error(reachable, jacobian: str) -> None:
    theta, goals, start = reachable
    before = np.linalg.norm(sim.simulate(start, record_every=500).tip[:, -1] - goals, axis=1)
    res = refine(start, goals, RefineConfig(max_iter=6, jacobian=jacobian, threads=1))
    after = np.linalg.norm(sim.simulate(res.theta, record_every=500).tip[:, -1] - goals, axis=1)
    np.testing.assert_allclose(after, res.error, rtol=0, atol=1e-12)  # reported = executed
    assert np.all(after < before) and np.all(after < 1e-3), (before, after)
    assert np.all(res.evaluations <= 6) and res.seconds > 0


def test_refinement_respects_the_bounds() -> None:
    # A goal reached by a θ on the upper edge of the box: the unconstrained step would leave it.
    theta = sim.sample_theta(2, rng=5)
    theta[:, 1, :] = sim.THETA_HIGH[1]
    goals = sim.simulate(theta, record_every=500).tip[:, -1] + np.array([0.0, 0.0, 0.05])
    res = refine(theta, goals, RefineConfig(max_iter=4, threads=1))
    lo, hi = np.array(sim.THETA_LOW)[:, None], np.array(sim.THETA_HIGH)[:, None]
    assert np.all(res.theta >= lo) and np.all(res.theta <= hi)


def test_batched_refinement_equals_per_goal(reachable) -> None:
    _, goals, start = reachable
    cfg = RefineConfig(max_iter=4, threads=1)
    batch = refine(start, goals, cfg)
    for i in range(len(goals)):
        one = refine(start[i:i + 1], goals[i:i + 1], cfg)
        np.testing.assert_array_equal(one.theta[0], batch.theta[i])
        assert one.evaluations[0] == batch.evaluations[i]


def test_goals_move_on_to_their_next_start_independently(reachable) -> None:
    """Goals share the simulator calls while each is on its own start: a goal's result, the
    start it came from and its counts are those it gets refined alone."""
    _, goals, start = reachable
    far = np.zeros_like(start)  # first for half the goals: they end above the tolerance there
    first = np.where(np.arange(len(goals))[:, None, None] % 2 == 0, far, start)
    proposals = np.stack([first, start], axis=1)
    cfg = RefineConfig(max_iter=2, max_rollouts=3, starts=2, screen=False, threads=1)
    batch = refine(proposals, goals, cfg)
    assert set(batch.start.tolist()) == {0, 1}
    for i in range(len(goals)):
        one = refine(proposals[i:i + 1], goals[i:i + 1], cfg)
        np.testing.assert_array_equal(one.theta[0], batch.theta[i])
        assert one.error[0] == batch.error[i] and one.start[0] == batch.start[i]
        assert one.evaluations[0] == batch.evaluations[i]
        assert one.trial_rollouts[0] == batch.trial_rollouts[i]


def test_several_starts_keep_the_best(reachable) -> None:
    theta, goals, start = reachable
    bad = np.zeros_like(start)  # a start far from every goal comes first
    res = refine(np.stack([bad, start], axis=1), goals, RefineConfig(max_iter=3, starts=2,
                                                                    threads=1))
    single = refine(bad, goals, RefineConfig(max_iter=3, threads=1))
    assert np.all(res.error <= single.error)
    assert np.any(res.start == 1)


def test_screening_refines_the_proposal_that_lands_nearest_first(reachable) -> None:
    theta, goals, start = reachable
    far = np.clip(start + 0.4, np.array(sim.THETA_LOW)[:, None], np.array(sim.THETA_HIGH)[:, None])
    props = np.stack([far, theta, start], axis=1)  # the exact θ is the second proposal
    order = screen_order(props, goals, threads=1)
    assert np.all(order[:, 0] == 1), order
    res = refine(props, goals, RefineConfig(max_iter=3, starts=1, threads=1))
    # the exact θ lands on its goal already: one evaluation, error at rounding, start index 1
    assert np.all(res.start == 1) and np.all(res.evaluations == 1) and np.all(res.error < 1e-9)
    assert res.screen_rollouts == props.shape[0] * props.shape[1]
    plain = refine(props, goals, RefineConfig(max_iter=3, starts=1, screen=False, threads=1))
    assert np.all(plain.start == 0) and plain.screen_rollouts == 0


def test_broyden_update_satisfies_the_secant_condition() -> None:
    rng = np.random.default_rng(7)
    jac, d, dtip = rng.normal(size=(4, 3, 8)), rng.normal(size=(4, 8)), rng.normal(size=(4, 3))
    new = broyden_update(jac, d, dtip)
    np.testing.assert_allclose(np.einsum("nkp,np->nk", new, d), dtip, rtol=0, atol=1e-12)
    other = rng.normal(size=(4, 8))
    other -= (np.einsum("np,np->n", other, d) / np.einsum("np,np->n", d, d))[:, None] * d
    np.testing.assert_allclose(np.einsum("nkp,np->nk", new, other),
                               np.einsum("nkp,np->nk", jac, other), rtol=0, atol=1e-12)
    # a zero step or a diverged trial leaves J as it was
    d[0], dtip[1] = 0.0, np.nan
    kept = broyden_update(jac, d, dtip)
    np.testing.assert_array_equal(kept[:2], jac[:2])


def test_broyden_refinement_converges_with_fewer_jacobian_evaluations(reachable) -> None:
    theta, goals, start = reachable
    cfg = RefineConfig(max_iter=6, jacobian="broyden", threads=1)
    res = refine(start, goals, cfg)
    assert np.all(res.error < cfg.tol), res.error
    exact = refine(start, goals, RefineConfig(max_iter=6, jacobian="exact", threads=1))
    assert res.evaluations.sum() < exact.evaluations.sum(), (res.evaluations, exact.evaluations)
    assert np.all(res.trial_rollouts >= 1) and np.all(res.trial_rollouts <= cfg.max_rollouts)
    assert np.all(exact.trial_rollouts == 0)
    for i in range(len(goals)):  # batched = per goal
        one = refine(start[i:i + 1], goals[i:i + 1], cfg)
        np.testing.assert_array_equal(one.theta[0], res.theta[i])
        assert one.trial_rollouts[0] == res.trial_rollouts[i]


def test_joint_knot_refinement_lowers_the_executed_error(reachable) -> None:
    theta, _, _ = reachable
    times = np.arange(11) * 0.05  # coarse knots every 50 ms
    true = sim.theta_joint_path(theta, times)[..., 0]
    goals = sim.simulate_joints(times, true, record_every=500).tip[:, -1]
    rng = np.random.default_rng(4)
    start = true + np.concatenate([np.zeros((3, 1, 2)), rng.normal(scale=0.03, size=(3, 10, 2))],
                                  axis=1)
    before = np.linalg.norm(sim.simulate_joints(times, start, record_every=500).tip[:, -1] - goals,
                            axis=1)
    res = refine_joint_knots(times, start, goals, RefineConfig(max_iter=6, threads=1))
    after = np.linalg.norm(sim.simulate_joints(times, res.theta, record_every=500).tip[:, -1]
                           - goals, axis=1)
    np.testing.assert_allclose(after, res.error, rtol=0, atol=1e-12)  # reported = executed
    assert np.all(after < before) and np.all(after < 1e-3), (before, after)
    np.testing.assert_array_equal(res.theta[:, 0], start[:, 0])  # the arm starts where it is
    one = refine_joint_knots(times, start[1:2], goals[1:2], RefineConfig(max_iter=6, threads=1))
    np.testing.assert_array_equal(one.theta[0], res.theta[1])  # batched = per goal


def test_projection_of_a_theta_path_returns_theta() -> None:
    theta = sim.sample_theta(4, rng=2)
    times = np.arange(51) * 0.01
    path = sim.theta_joint_path(theta, times)[..., 0]
    np.testing.assert_allclose(project_to_theta(path, times), theta, rtol=0, atol=1e-10)
    # the basis reproduces the filter: path(θ) = Σ_k θ_k basis_k
    basis = joint_path_basis(times)
    np.testing.assert_allclose(np.einsum("bk,kfj->bfj", theta.reshape(4, 8), basis), path,
                               rtol=0, atol=1e-12)


def test_nearest_thetas_orders_by_goal_distance() -> None:
    rng = np.random.default_rng(0)
    train_goals = rng.normal(size=(200, 3))
    train_thetas = rng.normal(size=(200, 2, 4))
    goals = rng.normal(size=(5, 3))
    got = nearest_thetas(goals, train_goals, train_thetas, k=3, warn=False)
    d = np.linalg.norm(goals[:, None] - train_goals[None], axis=2)
    np.testing.assert_array_equal(got, train_thetas[np.argsort(d, axis=1)[:, :3]])


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="proposals: expected shape"):
        refine(np.zeros((2, 8)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="at least starts = 2"):
        refine(np.zeros((2, 2, 4)), np.zeros((2, 3)), RefineConfig(starts=2))
    with pytest.raises(ValueError, match="max_iter: expected an integer >= 1"):
        RefineConfig(max_iter=0)
    with pytest.raises(ValueError, match="jacobian: expected 'exact' or 'broyden', got 'adjoint'"):
        RefineConfig(jacobian="adjoint")
    with pytest.raises(ValueError, match="max_rollouts: expected an integer >= 1"):
        RefineConfig(max_rollouts=0)
    with pytest.raises(ValueError, match="kernels: expected one of 'auto', 'generic', 'batch', "
                                         "got 'gpu'"):
        RefineConfig(kernels="gpu")


def test_bad_goals_are_refused_and_unreachable_ones_warned() -> None:
    theta = sim.sample_theta(2, rng=0)
    with pytest.raises(ValueError, match=r"goals: expected finite values, got NaN or inf in 1 "
                                         r"goal\(s\), the first goals\[1\] = \[nan, 0.0, 0.0\]"):
        refine(theta, [[0.5, 0.0, -0.5], [np.nan, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"goals: expected shape \(B, 3\) \[m\], got \(2, 2\)"):
        refine(theta, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="proposals: expected finite θ"):
        refine(np.full((2, 2, 4), np.nan), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"joint_knots|goals: expected finite"):
        refine_joint_knots(np.linspace(0, 0.5, 3), np.zeros((1, 3, 2)), [[np.inf, 0.0, 0.0]])
    far = np.array([[0.5, 0.0, -0.5], [5.0, 0.0, 0.0]])
    cfg = RefineConfig(max_iter=1, max_rollouts=1, progress=False)
    with pytest.warns(UserWarning, match=r"1 of 2 goals, the first goals\[1\] = \(5.00, 0.00, "
                                         r"0.00\) m, lie beyond the reach .* \(1.70 m"):
        res = refine(theta, far, cfg)
    assert np.isfinite(res.error).all()  # planned anyway


def test_lookup_warns_about_goals_outside_the_training_goals() -> None:
    rng = np.random.default_rng(1)
    train_goals = rng.uniform(-1.0, 1.0, size=(50, 3))
    train_thetas = rng.normal(size=(50, 2, 4))
    with pytest.warns(UserWarning, match=r"goals\[0\] = \(5.00, 0.00, 0.00\) m, lie outside the "
                                         r"training goals looked up \(x / y / z -"):
        nearest_thetas(np.array([[5.0, 0.0, 0.0]]), train_goals, train_thetas)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a goal inside the box is quiet
        nearest_thetas(np.zeros((1, 3)), train_goals, train_thetas)


def test_refinement_on_per_goal_ropes(reachable) -> None:
    _, goals, theta = reachable
    nominal = np.array([[1.0, 1100.0, 1e6, 1e3]] * 3)  # whip20's own rope: the same bits
    cfg = RefineConfig(max_iter=2, max_rollouts=4, threads=1, progress=False)
    np.testing.assert_array_equal(refine(theta, goals, cfg, ropes=nominal).theta,
                                  refine(theta, goals, cfg).theta)
    other = nominal * np.array([1.1, 1.3, 0.8, 1.2])  # the error is the one on these ropes
    res = refine(theta, goals, cfg, ropes=other)
    tips = sim.simulate(res.theta, record_every=500, ropes=other).tip[:, -1]
    np.testing.assert_array_equal(np.linalg.norm(tips - goals, axis=1), res.error)
    with pytest.raises(ValueError, match=r"ropes: expected shape \(3, 4\) \(one rope per goal\)"):
        refine(theta, goals, cfg, ropes=other[:2])
