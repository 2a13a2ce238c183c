"""The first-order track: the lookup with stored Jacobians (`didp.firstorder`, ``--policy
first-order``), refinement seeded with them, and the tip-metric imitation loss.

The dataset fixture is conftest's 120-trajectory `dataset` with its Jacobian layer.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from didp import eval as didp_eval
from didp import losses, refine, sim
from didp.data import WhipDataset
from didp.firstorder import (THETA_METRIC, FirstOrderConfig, curvature_scores,
                             first_order_candidates, first_order_thetas, fit_metric,
                             local_hessians)

from conftest import run_metrics, train_tiny

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


# --------------------------------------------------------------------------------------------------
# the candidates and the rules
# --------------------------------------------------------------------------------------------------


def linear_library(rng: np.random.Generator, b: int, k: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Any]:
    """Goals (B, 3) and K neighbours (goals, θ, Jacobians) of a linear goal map g(θ) = c + A θ
    (θ well inside the box); returns the map too."""
    a = rng.normal(size=(3, 8))
    c = rng.normal(size=3)

    def g(theta: np.ndarray) -> np.ndarray:
        return c + theta.reshape(*theta.shape[:-2], 8) @ a.T

    thetas = rng.uniform(-0.5, 0.2, size=(b, k, 2, 4))
    jac = np.broadcast_to(a.reshape(3, 2, 4), (b, k, 3, 2, 4)).copy()
    target = rng.uniform(-0.5, 0.2, size=(b, 2, 4))
    return g(target), g(thetas), thetas, jac, g


@pytest.mark.parametrize("rule", ["step", "consensus"])
def test_every_candidate_of_a_linear_map_lands_on_the_goal(rule: str) -> None:
    rng = np.random.default_rng(0)
    goals, near_goals, thetas, jac, g = linear_library(rng, 5, 4)
    cand, steps = first_order_candidates(goals, near_goals, thetas, jac, damping=0.0,
                                         chart="cartesian")
    np.testing.assert_allclose(g(cand), np.repeat(goals[:, None], 4, axis=1), atol=1e-10)
    # The step is the minimum-norm one, of norm ‖J⁺ r‖.
    pinv = np.linalg.pinv(jac[0, 0].reshape(3, 8))
    expect = np.linalg.norm((goals[:, None] - near_goals) @ pinv.T, axis=2)
    np.testing.assert_allclose(steps, expect, rtol=1e-10)
    res = first_order_thetas(goals, near_goals, thetas, jac, FirstOrderConfig(
        rule=rule, damping=0.0, chart="cartesian"))
    np.testing.assert_allclose(g(res.theta), goals, atol=1e-10)


def test_cylindrical_chart_is_exact_for_a_turn_about_the_vertical_axis() -> None:
    """g(θ) = R_z(a·θ) p0: the tip moves on a circle, so the linear model in (ρ, ρ₀φ, z) is
    exact where the Cartesian one cuts the chord."""
    a = np.zeros(8)
    a[:4] = 0.1, 0.3, 0.4, 0.2
    p0 = np.array([1.2, 0.0, -0.4])

    def g(theta: np.ndarray) -> np.ndarray:
        phi = theta.reshape(*theta.shape[:-2], 8) @ a
        return np.stack([p0[0] * np.cos(phi), p0[0] * np.sin(phi),
                         np.full_like(phi, p0[2])], axis=-1)

    theta_k = np.zeros((1, 1, 2, 4))
    jac = np.zeros((1, 1, 3, 8))
    jac[0, 0, 1] = p0[0] * a  # at φ = 0 the tip moves along +y
    jac = jac.reshape(1, 1, 3, 2, 4)
    goal = g(np.full((1, 2, 4), 0.5))  # φ = 0.5 rad away
    for chart, tol in (("cylindrical", 1e-9), ("cartesian", None)):
        cand, _ = first_order_candidates(goal, g(theta_k), theta_k, jac, 1e-12, chart=chart)
        miss = np.linalg.norm(g(cand[:, 0]) - goal)
        assert (miss < tol) if tol else (miss > 1e-2), (chart, miss)


def test_weighted_step_is_the_smallest_in_its_metric() -> None:
    """With weights w the step is the minimum of Σ w_i δ_i² among the steps that land: any other
    landing step (the weighted one plus a null-space move) is longer in that metric."""
    rng = np.random.default_rng(4)
    goals, near_goals, thetas, jac, g = linear_library(rng, 3, 2)
    w = np.array([2.9, 2.0, 1.6, 0.16, 0.48, 0.64, 0.36, 0.16])
    cand, steps = first_order_candidates(goals, near_goals, thetas, jac, 0.0, "cartesian", w)
    np.testing.assert_allclose(g(cand), np.repeat(goals[:, None], 2, axis=1), atol=1e-10)
    delta = (cand - thetas).reshape(3, 2, 8)
    np.testing.assert_allclose(steps, np.sqrt((w * delta**2).sum(-1)), rtol=1e-12)
    a = jac[0, 0].reshape(3, 8)
    null = np.linalg.svd(a)[2][3:]  # a basis of J's null space
    for _ in range(5):
        other = delta + rng.normal(size=(3, 2, 5)) @ null * 0.1
        assert (np.sqrt((w * other**2).sum(-1)) > steps).all()


def test_fit_metric_recovers_the_weights_of_a_quadratic_miss() -> None:
    rng = np.random.default_rng(5)
    w = np.array([3.0, 2.0, 1.0, 0.5, 0.5, 0.5, 0.25, 0.25])
    w = 8 * w / w.sum()
    steps = rng.normal(scale=0.1, size=(4000, 8))
    misses = 0.07 * (steps**2 @ w) * np.exp(rng.normal(scale=0.05, size=4000))
    np.testing.assert_allclose(fit_metric(steps, misses, floor=0.0), w, rtol=0.05)


def test_bounded_step_lands_without_leaving_the_box() -> None:
    """A neighbour at θ[1, 0]'s upper bound whose free step would push that entry further out:
    the step keeps it at the bound and reaches the goal with the other entries."""
    rng = np.random.default_rng(3)
    jac = rng.normal(size=(1, 3, 8))
    lo, hi = refine.theta_bounds()
    theta = np.zeros((1, 8))
    theta[0, 4] = hi.ravel()[4]
    r = jac[:, :, 4] * 0.2  # most cheaply reached by moving entry 4 further up
    free = first_order_candidates(np.zeros((1, 3)) + r, np.zeros((1, 1, 3)),
                                  theta.reshape(1, 1, 2, 4), jac.reshape(1, 1, 3, 2, 4), 0.0,
                                  chart="cartesian")[0].reshape(1, 8)
    assert free[0, 4] == hi.ravel()[4]
    assert ((free >= lo.ravel()) & (free <= hi.ravel())).all()
    np.testing.assert_allclose(jac[0] @ (free[0] - theta[0]), r[0], atol=1e-10)


def test_step_rule_takes_the_smallest_step() -> None:
    rng = np.random.default_rng(1)
    goals, near_goals, thetas, jac, _ = linear_library(rng, 6, 5)
    res = first_order_thetas(goals, near_goals, thetas, jac, FirstOrderConfig(rule="step",
                                                                              chart="cartesian"))
    np.testing.assert_array_equal(res.choice, np.argmin(res.steps, axis=1))


def test_consensus_prefers_the_candidate_another_model_confirms() -> None:
    """Two candidates with equal steps on the fibre of a goal map that sees only θ's first three
    entries: the one near which a second model agrees wins over the one near which a second model
    says the tip is 5 cm off."""
    a = np.zeros((3, 8))
    a[0, 0] = a[1, 1] = a[2, 2] = 1.0
    goal = np.zeros((1, 3))
    thetas = np.zeros((1, 4, 8))
    thetas[0, :, 3] = 1.0, -1.0, 1.0, -1.0  # two places along the fibre
    thetas[0, :, 0] = 0.1, -0.1, 0.01, -0.01
    near_goals = thetas @ a.T
    near_goals[0, 3, 1] += 0.05  # the map is not linear near candidate 1
    jac = np.broadcast_to(a, (1, 4, 3, 8)).reshape(1, 4, 3, 2, 4).copy()
    res = first_order_thetas(goal, near_goals, thetas.reshape(1, 4, 2, 4), jac,
                             FirstOrderConfig(rule="consensus", damping=0.0, chart="cartesian",
                                              metric=None))
    np.testing.assert_allclose(res.steps[0, :2], [0.1, 0.1])
    assert res.scores[0, 1] > 10 * res.scores[0, 0]
    assert res.scores[0, 3] > 10 * res.scores[0, 2]
    assert res.choice[0] in (0, 2)
    assert first_order_thetas(goal, near_goals, thetas.reshape(1, 4, 2, 4), jac,
                              FirstOrderConfig(rule="step", damping=0.0, chart="cartesian",
                                               metric=None)).choice[0] == 2


def quadratic_map(rng: np.random.Generator) -> tuple[Any, Any, np.ndarray]:
    """A goal map g(θ) = c + A θ + ½ H[θ, θ] (θ row by row, H (3, 8, 8) symmetric), its Jacobian
    θ ↦ A + H[θ] and H."""
    a, c = rng.normal(size=(3, 8)), rng.normal(size=3)
    h = rng.normal(size=(3, 8, 8))
    h = 0.5 * (h + h.transpose(0, 2, 1))

    def g(theta: np.ndarray) -> np.ndarray:
        t = theta.reshape(*theta.shape[:-2], 8)
        return c + t @ a.T + 0.5 * np.einsum("cpq,...p,...q->...c", h, t, t)

    def jac(theta: np.ndarray) -> np.ndarray:
        t = theta.reshape(*theta.shape[:-2], 8)
        return (a + np.einsum("cpq,...q->...cp", h, t)).reshape(*theta.shape[:-2], 3, 2, 4)

    return g, jac, h


def test_local_hessians_are_exact_on_a_quadratic_map() -> None:
    rng = np.random.default_rng(4)
    g, jac, h = quadratic_map(rng)
    thetas = rng.uniform(-1.0, 1.0, size=(60, 2, 4))
    rows = np.array([[0, 7], [7, 59]])
    # 16 neighbours: 128 equations for 36 unknowns, well-conditioned enough that the fit's small
    # ridge (1e-9) leaves no visible bias
    fitted = local_hessians(thetas, jac(thetas), rows, neighbours=16)
    assert fitted.shape == (2, 2, 3, 8, 8)
    np.testing.assert_allclose(fitted, np.broadcast_to(h, fitted.shape), atol=1e-7)
    # ... but not from too few neighbours, nor from more than the library holds
    for bad in (4, 60):
        with pytest.raises(ValueError, match="neighbours"):
            local_hessians(thetas, jac(thetas), rows, neighbours=bad)


def test_curvature_rule_predicts_the_miss_of_a_quadratic_map() -> None:
    """On a quadratic map the second-order model is the map: its scores are the candidates'
    true misses, so the rule picks the best candidate, where the smallest step need not."""
    rng = np.random.default_rng(5)
    g, jac, h = quadratic_map(rng)
    b, k = 40, 6
    thetas = rng.uniform(-0.3, 0.3, size=(b, k, 2, 4))
    goals = g(rng.uniform(-0.3, 0.3, size=(b, 2, 4)))
    near_h = np.broadcast_to(h, (b, k, 3, 8, 8))
    cfg = FirstOrderConfig(rule="curvature", chart="cartesian", damping=0.0)
    res = first_order_thetas(goals, g(thetas), thetas, jac(thetas), cfg, near_h)
    miss = np.linalg.norm(g(res.candidates) - goals[:, None], axis=2)
    np.testing.assert_allclose(res.scores, miss, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(res.choice, np.argmin(miss, axis=1))
    steps = first_order_thetas(goals, g(thetas), thetas, jac(thetas),
                               FirstOrderConfig(rule="step", chart="cartesian", damping=0.0))
    assert (np.argmin(miss, axis=1) != steps.choice).any()  # the case the rule is for
    np.testing.assert_allclose(curvature_scores(goals, g(thetas), thetas, jac(thetas), near_h,
                                                res.candidates), res.scores)
    with pytest.raises(ValueError, match="near_hessians"):
        first_order_thetas(goals, g(thetas), thetas, jac(thetas), cfg)


def test_config_is_checked() -> None:
    for bad in ({"neighbours": 0}, {"damping": -1.0}, {"rule": "best"}, {"curvature": 0.0},
                {"chart": "polar"}, {"metric": (1.0,) * 7}, {"metric": (1.0,) * 7 + (0.0,)},
                {"hessian_neighbours": 4}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            FirstOrderConfig(**bad)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------------
# the policy and the seeded refinement on a dataset with the layer
# --------------------------------------------------------------------------------------------------


def test_first_order_policy_beats_the_nearest_theta(jacobian_dataset: Path, tmp_path: Path) -> None:
    args = ["--data", str(jacobian_dataset), "--n-goals", "20", "--no-figures"]
    assert didp_eval.main([*args, "--policy", "nearest", "--out", str(tmp_path / "nn")]) == 0
    assert didp_eval.main([*args, "--policy", "first-order", "--out", str(tmp_path / "fo")]) == 0
    nn = json.loads((tmp_path / "nn" / "metrics.json").read_text())
    fo = json.loads((tmp_path / "fo" / "metrics.json").read_text())
    assert fo["settings"]["first_order"]["neighbours"] == FirstOrderConfig().neighbours
    assert fo["settings"]["stored_jacobians"] is True
    assert fo["executed"]["median_m"] < 0.5 * nn["executed"]["median_m"]
    # executed means executed: replaying the recorded θ gives the recorded tips
    from safetensors.numpy import load_file

    paths = load_file(str(tmp_path / "fo" / "paths.safetensors"))
    tips, _ = sim.rollout_jacobian(paths["theta"], threads=1)
    import polars as pl

    res = pl.read_parquet(tmp_path / "fo" / "results.parquet")
    np.testing.assert_allclose(tips, res.select("tip_x", "tip_y", "tip_z").to_numpy(), atol=1e-9)


def test_curvature_rule_through_eval_is_the_library_fit(jacobian_dataset: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--data", str(jacobian_dataset), "--n-goals", "8", "--no-figures", "--policy",
            "first-order", "--first-order-rule", "curvature", "--hessian-neighbours", "12"]
    assert didp_eval.main([*args, "--out", str(tmp_path / "fo")]) == 0
    fo = json.loads((tmp_path / "fo" / "metrics.json").read_text())
    assert fo["settings"]["first_order"]["rule"] == "curvature"
    assert fo["settings"]["first_order"]["hessian_neighbours"] == 12
    from safetensors.numpy import load_file

    train = WhipDataset(jacobian_dataset, "train")
    goals = WhipDataset(jacobian_dataset, "test").goals()[:8]
    near = refine.nearest_indices(goals, train.goals(), k=FirstOrderConfig().neighbours)
    cfg = FirstOrderConfig(rule="curvature", hessian_neighbours=12)
    hess = local_hessians(train.thetas(), train.goal_jacobians(), near, 12)
    expect = first_order_thetas(goals, train.goals()[near], train.thetas()[near],
                                train.goal_jacobians()[near], cfg, hess)
    got = load_file(str(tmp_path / "fo" / "paths.safetensors"))["theta"]
    np.testing.assert_array_equal(got, expect.theta)
    assert didp_eval.main([*args[:-1], "4", "--out", str(tmp_path / "bad")]) == 2
    assert "hessian_neighbours: expected an integer >= 5" in capsys.readouterr().err


def test_paper_tables_gain_the_first_order_row(jacobian_dataset: Path, tmp_path: Path) -> None:
    from didp.paper_tables import paper_tables

    text = paper_tables(jacobian_dataset, tmp_path / "runs", tmp_path / "out", n_goals=3,
                        n_goals_full=2, threads=1)
    row = next(line for line in text.splitlines() if line.startswith("| first-order lookup"))
    assert "| 3 | executed |" in row
    nn = json.loads((tmp_path / "out" / "nn-refine" / "metrics.json").read_text())
    assert nn["settings"]["stored_jacobians"] is True


def test_first_order_policy_needs_the_layer(dataset: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert didp_eval.main(["--data", str(dataset), "--policy", "first-order", "--n-goals", "2",
                           "--out", str(tmp_path / "x")]) == 2
    assert "--policy first-order: expected a dataset with a Jacobian layer" in \
        capsys.readouterr().err


def _nearest_starts(data: Path, n_goals: int, k: int
                    ) -> tuple[WhipDataset, np.ndarray, np.ndarray, np.ndarray, refine.RefineConfig]:
    """The first test goals of DATA, the rows and θ of their k nearest training goals, and a
    refinement with k starts: (train split, goals, rows, proposals, config)."""
    train, test = WhipDataset(data, "train"), WhipDataset(data, "test")
    goals = test.goals()[:n_goals]
    idx = refine.nearest_indices(goals, train.goals(), k=k)
    return train, goals, idx, train.thetas()[idx], refine.RefineConfig(starts=k, threads=1,
                                                                         progress=False)


def test_refinement_seeded_with_stored_jacobians_saves_the_evaluations(
        jacobian_dataset: Path) -> None:
    train, goals, idx, proposals, cfg = _nearest_starts(jacobian_dataset, 12, 2)
    plain = refine.refine(proposals, goals, cfg)
    seeded = refine.refine(proposals, goals, cfg, known_tips=train.goals()[idx],
                           known_jacobians=train.goal_jacobians()[idx])
    assert seeded.screen_rollouts == 0 < plain.screen_rollouts
    # the same method: the same results, one Jacobian evaluation fewer per start refined
    np.testing.assert_allclose(seeded.theta, plain.theta, atol=1e-8)
    np.testing.assert_allclose(seeded.error, plain.error, atol=1e-9)
    assert (seeded.evaluations < plain.evaluations).all()
    with pytest.raises(ValueError, match=r"known_tips: expected shape \(12, 2, 3\)"):
        refine.refine(proposals, goals, cfg, known_tips=train.goals()[idx][:, :1],
                      known_jacobians=train.goal_jacobians()[idx])
    with pytest.raises(ValueError, match="known_tips: expected the tips beside known_jacobians"):
        refine.refine(proposals, goals, cfg, known_jacobians=train.goal_jacobians()[idx])


def test_known_tips_alone_order_the_starts_without_rollouts(dataset: Path) -> None:
    train, goals, idx, proposals, cfg = _nearest_starts(dataset, 8, 3)
    plain = refine.refine(proposals, goals, cfg)
    told = refine.refine(proposals, goals, cfg, known_tips=train.goals()[idx])
    # the stored goals are the simulator's tips, so the order and everything after it is the same
    assert told.screen_rollouts == 0 < plain.screen_rollouts
    np.testing.assert_array_equal(told.theta, plain.theta)
    np.testing.assert_array_equal(told.evaluations, plain.evaluations)
    np.testing.assert_array_equal(told.start, plain.start)


def _nearest_refine_on_and_off(data: Path, n_goals: int, out: Path
                               ) -> tuple[dict[str, Any], dict[str, Any]]:
    """metrics.json of `--policy nearest+refine` on DATA, with and without
    `--stored-jacobians off`."""
    args = ["--data", str(data), "--policy", "nearest+refine", "--n-goals", str(n_goals),
            "--no-figures"]
    assert didp_eval.main([*args, "--out", str(out / "on")]) == 0
    assert didp_eval.main([*args, "--stored-jacobians", "off", "--out", str(out / "off")]) == 0
    on, off = (json.loads((out / k / "metrics.json").read_text()) for k in ("on", "off"))
    return on, off


def test_nearest_refine_orders_by_the_stored_tips_without_the_layer(dataset: Path,
                                                                    tmp_path: Path) -> None:
    on, off = _nearest_refine_on_and_off(dataset, 4, tmp_path)
    assert on["settings"]["stored_tips"] and not off["settings"]["stored_tips"]
    assert not on["settings"]["stored_jacobians"]
    assert on["settings"]["refine"]["screen_rollouts"] == 0 < off["settings"]["refine"]["screen_rollouts"]
    assert on["executed"]["mean_m"] == off["executed"]["mean_m"]


def test_nearest_refine_uses_the_layer_unless_told_not_to(jacobian_dataset: Path,
                                                          tmp_path: Path) -> None:
    on, off = _nearest_refine_on_and_off(jacobian_dataset, 6, tmp_path)
    assert on["settings"]["stored_jacobians"] and not off["settings"]["stored_jacobians"]
    assert on["settings"]["refine"]["screen_rollouts"] == 0
    assert on["settings"]["refine"]["iterations_mean"] < off["settings"]["refine"]["iterations_mean"]
    assert abs(on["executed"]["mean_m"] - off["executed"]["mean_m"]) < 1e-6


# --------------------------------------------------------------------------------------------------
# the tip-metric loss
# --------------------------------------------------------------------------------------------------


def test_tip_metric_is_the_first_order_executed_error_of_a_linear_map() -> None:
    g = torch.Generator().manual_seed(0)
    a = torch.randn(4, 3, 8, generator=g, dtype=torch.float64)
    theta, theta_hat = (torch.randn(4, 8, generator=g, dtype=torch.float64) for _ in range(2))
    executed = torch.einsum("bcp,bp->bc", a, theta_hat) - torch.einsum("bcp,bp->bc", a, theta)
    loss = losses.tip_metric_loss(theta_hat - theta, a)
    torch.testing.assert_close(loss, executed.square().sum(-1).mean())


def test_tip_metric_is_blind_to_the_null_directions() -> None:
    g = torch.Generator().manual_seed(1)
    a = torch.randn(5, 3, 8, generator=g, dtype=torch.float64)
    err = torch.randn(5, 8, generator=g, dtype=torch.float64)
    # the error's component in each J's null space: (I − J⁺J) e
    null = err - torch.einsum("bpc,bc->bp", torch.linalg.pinv(a), torch.einsum("bcp,bp->bc", a, err))
    assert float(losses.tip_metric_loss(null, a)) < 1e-24
    assert float(losses.tip_metric_loss(err - null, a)) > 0.1


@pytest.mark.parametrize("space", ["theta", "full"])
def test_objective_measures_theta_errors_in_radians(jacobian_dataset: Path, space: str) -> None:
    """The objective's θ error of a prediction: the θ space's frames read back as θ, a joint path
    of the θ family projected back onto its θ."""
    from didp.train.config import config_from_preset
    from didp.train.data import load_training_data
    from didp.train.objective import Objective

    cfg = config_from_preset("tiny", space=space, lambda_tip=1.0)
    td = load_training_data(jacobian_dataset, cfg)
    obj = Objective(cfg, td.normalizer, td.frame_dt, torch.device("cpu"))
    train = WhipDataset(jacobian_dataset, "train")
    dtheta = np.random.default_rng(2).normal(scale=0.01, size=(4, 2, 4))
    theta = train.thetas()[:4]
    if space == "theta":
        x_hat = (torch.from_numpy(np.swapaxes(theta + dtheta, 1, 2)).float()
                 - obj.q_shift) / obj.q_scale
    else:  # the joint rows of the path of θ + δθ (the rope rows as they are)
        times = np.arange(cfg.model.horizon) * td.frame_dt
        path = sim.theta_joint_path(theta + dtheta, times)[..., 0]
        x_hat = td.q[:4].clone()
        x_hat[:, :, :2] = (torch.from_numpy(path).float() - obj.q_shift[:2]) / obj.q_scale[:2]
    err = obj.theta_error(x_hat, td.q[:4])
    np.testing.assert_allclose(err.numpy(), dtheta.reshape(4, 8), atol=2e-5)


def test_tip_metric_weights_each_sample() -> None:
    g = torch.Generator().manual_seed(3)
    a = torch.randn(6, 3, 8, generator=g, dtype=torch.float64)
    err = torch.randn(6, 8, generator=g, dtype=torch.float64)
    w = torch.rand(6, generator=g, dtype=torch.float64)
    per_sample = torch.einsum("bcp,bp->bc", a, err).square().sum(-1)
    torch.testing.assert_close(losses.tip_metric_loss(err, a, w), (w * per_sample).mean())
    torch.testing.assert_close(losses.tip_metric_loss(err, a, torch.ones(6, dtype=torch.float64)),
                               losses.tip_metric_loss(err, a))


def test_signal_weighted_tip_metric_fades_with_the_noise(jacobian_dataset: Path) -> None:
    """--tip-signal-weighted 1: at the clean end (ᾱ ≈ 1) the tip term is the plain one, at pure
    noise (ᾱ ≈ 0) it vanishes; the imitation terms do not change."""
    from didp.train.config import config_from_preset
    from didp.train.data import load_training_data
    from didp.train.objective import Objective

    plain_cfg = config_from_preset("tiny", space="full", lambda_tip=1.0)
    td = load_training_data(jacobian_dataset, plain_cfg)
    x0, qd, goal, jac = td.q[:4], td.qd[:4], td.goal[:4], td.jac[:4]
    x_hat = x0 + 0.1 * torch.randn(x0.shape, generator=torch.Generator().manual_seed(4))
    noise = torch.zeros_like(x0)

    def model(x_t: torch.Tensor, t: torch.Tensor, g: torch.Tensor, drop: object) -> torch.Tensor:
        return x_hat  # the same prediction at every noise level

    terms = {}
    for weighted in (False, True):
        cfg = config_from_preset("tiny", space="full", lambda_tip=1.0,
                                 tip_signal_weighted=weighted)
        obj = Objective(cfg, td.normalizer, td.frame_dt, torch.device("cpu"))
        for name, step in (("clean", 0), ("noise", obj.schedule.n_train_steps - 1)):
            t = torch.full((4,), step, dtype=torch.int64)
            terms[weighted, name] = obj(model, x0, qd, goal, t, noise, jac=jac)[1]
    clean_bar = float(obj.schedule.alphas_cumprod[0])
    assert terms[False, "clean"]["loss_tip"] > 1e-3
    assert terms[True, "clean"]["loss_tip"] == pytest.approx(
        clean_bar * terms[False, "clean"]["loss_tip"], rel=1e-5)
    assert terms[True, "noise"]["loss_tip"] < 1e-3 * terms[False, "noise"]["loss_tip"]
    assert terms[True, "noise"]["loss_q"] == terms[False, "noise"]["loss_q"]


def test_signal_weighting_needs_the_tip_metric() -> None:
    from didp.train.config import TrainError, config_from_preset

    with pytest.raises(TrainError, match="--tip-signal-weighted 1: expected --lambda-tip > 0"):
        config_from_preset("tiny", tip_signal_weighted=True)
    with pytest.raises(TrainError, match="--tip-signal-weighted: expected 0 or 1"):
        config_from_preset("tiny", lambda_tip=1.0, tip_signal_weighted=2)


def test_tip_metric_training_runs_and_lowers_its_loss(jacobian_dataset: Path,
                                                      tmp_path_factory: pytest.TempPathFactory
                                                      ) -> None:
    run = train_tiny(jacobian_dataset, tmp_path_factory, "tip", space="theta", lambda_tip=1.0,
                     lambda_q=0.01, steps=60, eval_every=30)
    recs = [r for r in run_metrics(run) if "loss_tip" in r]
    assert recs and recs[-1]["loss_tip"] < recs[0]["loss_tip"]
    assert "val_loss_tip" in run_metrics(run)[-1]


def test_tip_metric_needs_the_layer_and_imitation(dataset: Path) -> None:
    from didp.train.config import TrainError, config_from_preset
    from didp.train.data import load_training_data

    with pytest.raises(TrainError, match="--lambda-tip: expected a dataset with a Jacobian layer"):
        load_training_data(dataset, config_from_preset("tiny", lambda_tip=1.0))
    with pytest.raises(TrainError, match="--lambda-tip: expected --strategy il"):
        config_from_preset("tiny", strategy="to", lambda_tip=1.0)


def test_bench_executes_every_candidate(jacobian_dataset: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from didp.bench import main as bench_main, print_first_order

    errs = print_first_order(jacobian_dataset, 6, 0, 4, 1)
    text = capsys.readouterr().out
    assert text.count("| best of K (executed) |") == 3 * 3  # K = 1, 2, 4 per chart and metric
    assert text.count("| curvature |") == 3 * 3
    assert "fit_metric of these steps" in text
    for name, err in errs.items():
        assert err.shape == (6, 4)
        chart, metric = name.split(", ")
        # the best of K never loses to a rule among the same K
        res = first_order_thetas(WhipDataset(jacobian_dataset, "test").goals()[:6],
                                 *_neighbours(jacobian_dataset, 6, 4),
                                 FirstOrderConfig(neighbours=4, chart=chart, rule="step",
                                                  metric=None if metric == "Euclidean"
                                                  else THETA_METRIC))
        tips, _ = sim.rollout_jacobian(res.theta, threads=1)
        chosen = np.linalg.norm(tips - WhipDataset(jacobian_dataset, "test").goals()[:6], axis=1)
        np.testing.assert_allclose(chosen, err[np.arange(6), res.choice], atol=1e-9)
        assert (np.nanmin(err, axis=1) <= chosen + 1e-12).all()
    assert bench_main(["first-order", "--data", "/nonexistent"]) == 2


def _neighbours(data: Path, n: int, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    train = WhipDataset(data, "train")
    idx = refine.nearest_indices(WhipDataset(data, "test").goals()[:n], train.goals(), k=k)
    return train.goals()[idx], train.thetas()[idx], train.goal_jacobians()[idx]
