"""The θ learning space: diffusion over the eight set points, executed exactly by `sim.simulate`.

Checked on a tiny run: the held-out loss falls; the policy returns θ (B, 2, 4) within the
benchmark's bounds; the executed distance the run logs is what its saved policy's θ do in the
simulator; evaluation executes, replays and refines θ proposals; requests that make no sense for
θ (trajectory-optimisation strategies, test-time adaptation of trajectory priors) are refused.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from didp import eval as didp_eval
from didp import sim
from didp.data import Normalizer, WhipDataset, theta_frames
from didp.model import ModelConfig
from didp.policy import Policy
from didp.train.config import TrainConfig, TrainError

from conftest import run_metrics, tiny_config, train_tiny

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


@pytest.fixture(scope="module")
def theta_run(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return train_tiny(dataset, tmp_path_factory, "theta", space="theta", steps=60, eval_every=20)


def test_theta_frames_is_its_own_inverse() -> None:
    import torch

    theta = np.arange(16.0).reshape(2, 2, 4)
    frames = theta_frames(theta)
    assert frames.shape == (2, 4, 2) and frames[1, 3, 0] == theta[1, 0, 3]
    np.testing.assert_array_equal(theta_frames(frames), theta)
    t = torch.as_tensor(theta)
    assert torch.equal(theta_frames(theta_frames(t)), t)


def test_theta_run_learns_and_logs_executed_distances(theta_run: Path) -> None:
    rec = run_metrics(theta_run)
    val = [r["val_loss"] for r in rec if "val_loss" in r]
    assert len(val) == 4 and val[-1] < 0.8 * val[0]
    assert "loss_qd" not in rec[1] and "loss_q" in rec[1]
    assert "val_executed_mean_m" in rec[-1] and "val_predicted_mean_m" not in rec[-1]
    cfg = json.loads((theta_run / "config.json").read_text())
    assert cfg["space"] == "theta" and cfg["model"]["horizon"] == 4 and cfg["model"]["dim"] == 2
    assert cfg["velocity_floor"] is None  # θ has no velocity term


def test_theta_policy_samples_bounded_set_points(theta_run: Path) -> None:
    p = Policy.load(theta_run)
    assert p.space == "theta" and not p.predicts_rope
    goals = np.array([[0.6, 0.1, -0.5], [0.3, -0.8, 0.2], [5.0, 5.0, 5.0]])  # the last: far away
    theta = p.sample(goals, seed=2)
    assert theta.shape == (3, 2, 4) and theta.dtype == np.float64
    assert np.all(theta >= sim.THETA_LOW[None, :, None])
    assert np.all(theta <= sim.THETA_HIGH[None, :, None])
    np.testing.assert_array_equal(theta, Policy.load(theta_run).sample(goals, seed=2))


def test_logged_executed_distance_is_the_policys(dataset: Path, theta_run: Path) -> None:
    cfg = TrainConfig.from_dict(json.loads((theta_run / "config.json").read_text())["training"])
    test = WhipDataset(dataset, split="test")
    # the run holds its held-out goals as float32
    held_out = test.goals()[len(test) - cfg.val_size:][:cfg.val_goals].astype(np.float32)
    held_out = held_out.astype(np.float64)
    theta = Policy.load(theta_run).sample(held_out, ddim_steps=10, seed=cfg.seed)
    tips = sim.simulate(theta, record_every=500).tip[:, -1]
    logged = run_metrics(theta_run)[-1]["val_executed_mean_m"]
    assert np.mean(np.linalg.norm(tips - held_out, axis=1)) == pytest.approx(logged, rel=1e-12)


def test_theta_normaliser_is_per_joint(dataset: Path, theta_run: Path) -> None:
    norm = Normalizer.load(theta_run / "normalizer.safetensors")
    shift, scale = norm.affine("theta_frames")
    theta = WhipDataset(dataset, split="train").thetas()
    np.testing.assert_allclose(shift, theta.mean(axis=(0, 2)), rtol=1e-12)
    np.testing.assert_allclose(scale, theta.std(axis=(0, 2)), rtol=1e-12)


def test_evaluation_executes_and_refines_theta(dataset: Path, theta_run: Path,
                                               tmp_path: Path) -> None:
    from safetensors.numpy import load_file

    goals = didp_eval.load_goals(dataset, "test", 3)
    plain = didp_eval.evaluate(goals, policy="didp", run=theta_run, threads=1)
    assert plain["predicted"] is None and plain.arrays["theta"].shape == (3, 2, 4)
    np.testing.assert_array_equal(plain.arrays["theta"], Policy.load(theta_run).sample(goals))
    didp_eval.write_outputs(tmp_path / "p", plain, "test", figures=False)
    paths = load_file(str(tmp_path / "p" / "paths.safetensors"))
    np.testing.assert_array_equal(sim.simulate(paths["theta"], record_every=500).tip[:, -1],
                                  plain.arrays["tip"])
    refined = didp_eval.evaluate(goals, policy="didp+refine", run=theta_run, threads=1,
                                 samples=2, rounds=1, refine_options={"max_iter": 3})
    assert np.mean(refined.arrays["distance"]) < np.mean(plain.arrays["distance"])


def test_theta_space_refusals(dataset: Path, theta_run: Path) -> None:
    with pytest.raises(TrainError, match="--strategy to: expected --space full"):
        tiny_config(space="theta", strategy="to")
    with pytest.raises(TrainError, match="model.horizon: expected 4 for --space theta"):
        TrainConfig(preset="tiny", space="theta", model=ModelConfig(dim=2, horizon=51))
    goals = didp_eval.load_goals(dataset, "test", 2)
    with pytest.raises(ValueError, match="θ-space policy proposes set points, expected --tta none"):
        didp_eval.evaluate(goals, policy="didp", run=theta_run, tta="head")
    from didp.tta import TTAConfig, adapt_sample

    with pytest.raises(ValueError, match="expected 'none' for a θ-space policy"):
        adapt_sample(Policy.load(theta_run), goals, TTAConfig(mode="head"))


def test_viz_policy_trajectory_of_a_theta_policy(theta_run: Path) -> None:
    from didp.viz.policy import policy_trajectory

    goal = np.array([0.6, 0.1, -0.5])
    traj = policy_trajectory(theta_run, goal)
    theta = Policy.load(theta_run).sample(goal[None])
    assert traj.q.shape == (51, 2) and traj.predicted_points is None
    tip = sim.simulate(theta, record_every=500).tip[0, -1]
    assert traj.executed_distance == pytest.approx(float(np.linalg.norm(tip - goal)), abs=1e-12)
    np.testing.assert_allclose(traj.q[-1], sim.theta_joint_path(theta, [0.5])[0, 0, :, 0])
