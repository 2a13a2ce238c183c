"""Test-time adaptation (`didp.tta`) and classifier-free guidance on a tiny trained policy.

Properties: adaptation lowers the loss it adapts on, the boundary prior drives Q(0), Q̇(0), Q̈(0)
toward zero, head-only adaptation touches nothing but per-goal copies of the head, a batch adapts
as its goals would one by one, and guidance is the affine combination it claims to be.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from didp import losses
from didp.policy import Policy
from didp.tta import TTAConfig, adapt_sample

GOALS = np.array([[0.7, 0.2, -0.6], [0.4, -0.9, 0.1], [0.8, 0.0, -0.8], [0.2, 0.6, 0.3]])


@pytest.fixture(scope="module")
def policy(tiny_run: Path) -> Policy:
    torch.set_num_threads(1)
    return Policy.load(tiny_run)


def _pos(q: np.ndarray, goals: np.ndarray) -> np.ndarray:
    return losses.tip_distance(torch.from_numpy(q[:, -1]), torch.from_numpy(goals)).numpy()


def _kbc(q: np.ndarray, h: float) -> np.ndarray:
    return losses.boundary_loss(torch.from_numpy(q), h).numpy()


def test_tta_lowers_the_goal_distance(policy: Policy) -> None:
    plain = policy.sample(GOALS, ddim_steps=5, seed=1)
    adapted = adapt_sample(policy, GOALS, TTAConfig(priors=("ddp",), lr=1e-2, steps=5),
                           ddim_steps=5, seed=1)
    before, after = _pos(plain, GOALS), _pos(adapted, GOALS)
    assert np.all(after < before), (before, after)
    assert after.mean() < 0.7 * before.mean()


def test_kbc_drives_the_initial_state_to_rest(policy: Policy) -> None:
    plain = policy.sample(GOALS, ddim_steps=5, seed=2)
    adapted = adapt_sample(policy, GOALS, TTAConfig(priors=("kbc",), lr=1e-2, steps=5),
                           ddim_steps=5, seed=2)
    before, after = _kbc(plain, policy.frame_dt), _kbc(adapted, policy.frame_dt)
    assert np.all(after < 0.5 * before), (before, after)


def test_head_tta_changes_nothing_it_should_not(policy: Policy) -> None:
    before = {k: v.clone() for k, v in policy.model.state_dict().items()}
    adapt_sample(policy, GOALS, TTAConfig(lr=1e-2), ddim_steps=3)
    after = policy.model.state_dict()
    for k, v in before.items():
        assert torch.equal(v, after[k]), k
    assert all(p.grad is None for p in policy.model.parameters())


def test_every_call_starts_from_the_deployed_head(policy: Policy) -> None:
    cfg = TTAConfig(lr=1e-2)
    a = adapt_sample(policy, GOALS, cfg, ddim_steps=3, seed=0)
    b = adapt_sample(policy, GOALS, cfg, ddim_steps=3, seed=0)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("optimizer", ["sgd", "adam"])
def test_batched_adaptation_equals_single_goal_adaptations(tiny_run: Path, optimizer: str) -> None:
    # In float64: Adam's first steps are lr · sign(gradient), so in float32 the rounding
    # differences of batched and single matrix products flip the sign of near-zero gradient
    # entries and the two runs part; in float64 nothing is that close to zero.
    policy = Policy.load(tiny_run).to(torch.float64)
    cfg = TTAConfig(lr=1e-2 if optimizer == "adam" else 1e-4, steps=3, optimizer=optimizer)
    batch = adapt_sample(policy, GOALS, cfg, ddim_steps=4, seed=7)
    assert not np.allclose(batch, policy.sample(GOALS, ddim_steps=4, seed=7), atol=1e-3)
    # Goal i of a batch gets row i of the batch's noise: give each goal alone that row.
    gen = torch.Generator().manual_seed(7)
    x_T = torch.randn((len(GOALS), policy.horizon, policy.dim), generator=gen, dtype=torch.float64)
    for i in range(len(GOALS)):
        single = adapt_sample(policy, GOALS[i:i + 1], cfg, ddim_steps=4, seed=7, x_T=x_T[i:i + 1])
        np.testing.assert_allclose(single[0], batch[i], rtol=1e-9, atol=1e-9)


def test_full_adaptation_runs_and_lowers_the_distance(policy: Policy) -> None:
    plain = policy.sample(GOALS[:2], ddim_steps=3, seed=1)
    cfg = TTAConfig(mode="full", priors=("ddp",), lr=1e-3, steps=3, chunk=1)
    before = {k: v.clone() for k, v in policy.model.state_dict().items()}
    adapted = adapt_sample(policy, GOALS[:2], cfg, ddim_steps=3, seed=1)
    assert _pos(adapted, GOALS[:2]).mean() < _pos(plain, GOALS[:2]).mean()
    for k, v in policy.model.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_tta_none_is_plain_sampling(policy: Policy) -> None:
    np.testing.assert_array_equal(adapt_sample(policy, GOALS, TTAConfig(mode="none"), seed=3),
                                  policy.sample(GOALS, seed=3))


def test_bad_settings() -> None:
    with pytest.raises(ValueError, match="tta mode: expected one of"):
        TTAConfig(mode="all")
    with pytest.raises(ValueError, match="priors: expected a subset"):
        TTAConfig(priors=("ddp", "magic"))
    with pytest.raises(ValueError, match="lr: expected a finite number > 0"):
        TTAConfig(lr=0.0)


# --------------------------------------------------------------------------------------------------
# classifier-free guidance
# --------------------------------------------------------------------------------------------------


def test_guidance_is_the_affine_combination() -> None:
    from didp.model import Denoiser, ModelConfig

    torch.manual_seed(0)
    m = Denoiser(ModelConfig(n_layer=1, n_head=2, n_emb=32, p_uncond=0.1)).eval()
    torch.nn.init.normal_(m.null_goal)
    x, t, g = torch.randn(3, 51, 20), torch.tensor([5, 50, 90]), torch.randn(3, 3)
    cond = m(x, t, g)
    uncond = m(x, t, g, torch.ones(3, dtype=torch.bool))
    assert not torch.allclose(cond, uncond)
    for s in (1.0, 2.5):
        guided = m.head(m.guided_features(x, t, g, s))
        torch.testing.assert_close(guided, uncond + s * (cond - uncond), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(m.guided_features(x, t, g, 1.0), m.features(x, t, g), rtol=0, atol=0)


def test_guidance_needs_a_model_trained_for_it(policy: Policy) -> None:
    with pytest.raises(ValueError, match="guidance: expected 1 for a model trained without"):
        policy.sample(GOALS, guidance=2.0)
