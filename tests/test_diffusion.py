"""The cosine schedule, forward noising and the DDIM sampler (`didp.diffusion`).

The sampler is checked with oracle denoisers (a fixed x0, or an ε consistent with x_t) for which
the DDIM update has a closed form, and with a tiny `Denoiser` for seeding, the hook, and the
gradient path that test-time adaptation relies on.
"""

from __future__ import annotations

import math
import os

import pytest

if os.environ.get("CI"):
    import torch  # CI installs torch (scripts/setup.sh): its absence is a failure, not a skip
else:
    torch = pytest.importorskip("torch")
from didp.diffusion import DiffusionSchedule, ddim_sample, ddim_step  # noqa: E402  (needs torch)
from didp.model import Denoiser, ModelConfig  # noqa: E402

T = 100
SHAPE = (3, 7, 2)
STEP_COUNTS = (1, 5, 10, 100)


@pytest.fixture(scope="module")
def schedule() -> DiffusionSchedule:
    return DiffusionSchedule(T)


def tiny_denoiser() -> Denoiser:
    torch.manual_seed(0)
    return Denoiser(ModelConfig(n_layer=1, n_head=2, n_emb=32, horizon=7, dim=2)).eval()


# ---------------------------------------------------------------------------------------------
# Schedule
# ---------------------------------------------------------------------------------------------


def test_alpha_bar_strictly_decreasing_in_unit_interval(schedule: DiffusionSchedule) -> None:
    """ᾱ decreases strictly inside (0, 1), from ≈ 1 at t = 0 to ≈ 0 at t = T − 1."""
    a = schedule.alphas_cumprod
    assert a.shape == (T,) and a.dtype == torch.float64
    assert bool((a[1:] < a[:-1]).all())
    assert bool((a > 0).all()) and bool((a < 1).all())
    assert a[0].item() > 0.99
    assert a[-1].item() < 1e-3


def test_betas_capped(schedule: DiffusionSchedule) -> None:
    """β_t ≤ 0.999 (the cap is what keeps ᾱ_{T−1} > 0), and every β_t > 0."""
    b = schedule.betas
    assert b.shape == (T,)
    assert bool((b <= 0.999).all()) and bool((b > 0).all())


def test_alpha_bar_matches_cosine_formula(schedule: DiffusionSchedule) -> None:
    """Below the cap the product telescopes: ᾱ_t = f(t + 1) / f(0) for the cosine f."""

    def f(s: float) -> float:
        return math.cos((s / T + 0.008) / 1.008 * math.pi / 2) ** 2

    a = schedule.alphas_cumprod
    ref = torch.tensor([f(t + 1) / f(0) for t in range(T - 1)], dtype=torch.float64)
    torch.testing.assert_close(a[:-1], ref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("n", STEP_COUNTS)
def test_trailing_timesteps(schedule: DiffusionSchedule, n: int) -> None:
    """Trailing spacing: n steps, integers in [0, T), starting at T − 1, strictly decreasing."""
    steps = schedule.timesteps(n)
    assert len(steps) == n
    assert steps[0] == T - 1
    assert all(isinstance(s, int) and 0 <= s < T for s in steps)
    assert all(a > b for a, b in zip(steps, steps[1:]))


def test_trailing_and_leading_agree_for_all_steps(schedule: DiffusionSchedule) -> None:
    """With S = T both spacings visit every step T − 1 … 0 in order."""
    assert schedule.timesteps(T, "trailing") == schedule.timesteps(T, "leading") == list(
        range(T - 1, -1, -1))


@pytest.mark.parametrize("n", [0, T + 1, 2.5, -3, True])
def test_bad_step_count_rejected(schedule: DiffusionSchedule, n: object, raises_naming) -> None:
    """A step count outside [1, T], or not an integer, raises a ValueError naming ddim_steps."""
    with raises_naming(ValueError, "ddim_steps"):
        schedule.timesteps(n)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# Forward noising and one DDIM step
# ---------------------------------------------------------------------------------------------


def test_add_noise_per_sample(schedule: DiffusionSchedule) -> None:
    """add_noise is √ᾱ_t x0 + √(1 − ᾱ_t) ε with each sample's own t."""
    g = torch.Generator().manual_seed(1)
    x0 = torch.randn(SHAPE, generator=g, dtype=torch.float64)
    eps = torch.randn(SHAPE, generator=g, dtype=torch.float64)
    t = torch.tensor([0, 50, T - 1])
    out = schedule.add_noise(x0, eps, t)
    for i in range(SHAPE[0]):
        ab = schedule.alphas_cumprod[t[i]].item()
        ref = math.sqrt(ab) * x0[i] + math.sqrt(1.0 - ab) * eps[i]
        torch.testing.assert_close(out[i], ref, rtol=1e-12, atol=1e-12)
    # The steps differ, so the samples were not all noised alike.
    assert not torch.allclose(out[0], schedule.add_noise(x0, eps, torch.full((3,), T - 1))[0])


def test_ddim_step_to_clean_returns_x0_hat() -> None:
    """With ᾱ_prev = 1 the DDIM step returns x̂0 itself."""
    g = torch.Generator().manual_seed(2)
    x_t = torch.randn(SHAPE, generator=g, dtype=torch.float64)
    x0_hat = torch.randn(SHAPE, generator=g, dtype=torch.float64)
    for a_t in (0.3, 0.9):
        torch.testing.assert_close(ddim_step(x_t, x0_hat, a_t, 1.0), x0_hat, rtol=0, atol=0)


@pytest.mark.parametrize(("t", "t_prev"), [(99, 89), (50, 40), (10, 0)])
def test_ddim_step_reconstructs_eps(schedule: DiffusionSchedule, t: int, t_prev: int) -> None:
    """Given the true x0 of x_t = √ᾱ_t x0 + √(1 − ᾱ_t) ε, the step reconstructs ε and lands on
    √ᾱ_prev x0 + √(1 − ᾱ_prev) ε."""
    g = torch.Generator().manual_seed(t)
    x0 = torch.randn(SHAPE, generator=g, dtype=torch.float64)
    eps = torch.randn(SHAPE, generator=g, dtype=torch.float64)
    a_t = schedule.alphas_cumprod[t].item()
    a_prev = schedule.alphas_cumprod[t_prev].item()
    x_t = math.sqrt(a_t) * x0 + math.sqrt(1 - a_t) * eps
    ref = math.sqrt(a_prev) * x0 + math.sqrt(1 - a_prev) * eps
    torch.testing.assert_close(ddim_step(x_t, x0, a_t, a_prev), ref, rtol=1e-9, atol=1e-9)
    # Tensor ᾱ arguments give the same result as floats.
    torch.testing.assert_close(
        ddim_step(x_t, x0, schedule.alphas_cumprod[t], schedule.alphas_cumprod[t_prev]), ref,
        rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# The sampler
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_steps", STEP_COUNTS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_oracle_x0_is_returned(schedule: DiffusionSchedule, n_steps: int,
                               dtype: torch.dtype) -> None:
    """A denoiser that always predicts the true x0 makes the sampler return x0."""
    x0 = torch.randn(SHAPE, generator=torch.Generator().manual_seed(4), dtype=dtype)
    seen: list[torch.Tensor] = []

    def denoise(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        seen.append(t)
        assert x_t.dtype == dtype and x_t.shape == SHAPE
        return x0

    out = ddim_sample(denoise, schedule, SHAPE, n_steps=n_steps,
                      generator=torch.Generator().manual_seed(5), dtype=dtype)
    atol = 1e-6 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(out, x0, rtol=0, atol=atol)
    assert [int(t[0]) for t in seen] == schedule.timesteps(n_steps)
    assert all(t.shape == (SHAPE[0],) and t.dtype == torch.long for t in seen)


def test_oracle_intermediate_states_follow_forward_process(schedule: DiffusionSchedule) -> None:
    """With the true x0, each x_t the sampler visits is √ᾱ_t x0 + √(1 − ᾱ_t) ε, with the ε of x_T
    carried along."""
    x0 = torch.randn(SHAPE, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    x_T = torch.randn(SHAPE, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    a0 = schedule.alphas_cumprod[T - 1].item()
    eps = (x_T - math.sqrt(a0) * x0) / math.sqrt(1 - a0)
    visited: list[tuple[int, torch.Tensor]] = []

    def denoise(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        visited.append((int(t[0]), x_t))
        return x0

    ddim_sample(denoise, schedule, SHAPE, n_steps=10, x_T=x_T, dtype=torch.float64)
    assert len(visited) == 10
    for t, x_t in visited:
        ab = schedule.alphas_cumprod[t].item()
        torch.testing.assert_close(x_t, math.sqrt(ab) * x0 + math.sqrt(1 - ab) * eps,
                                   rtol=1e-9, atol=1e-9)


def test_hook_called_once_per_step(schedule: DiffusionSchedule) -> None:
    """The hook sees steps 0 … S − 1 in order, with the x_t and x̂0 of that step."""
    calls: list[int] = []

    def denoise(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return x_t * 0.5

    def hook(k: int, x_t: torch.Tensor, x0_hat: torch.Tensor) -> None:
        calls.append(k)
        torch.testing.assert_close(x0_hat, x_t * 0.5, rtol=0, atol=0)

    ddim_sample(denoise, schedule, SHAPE, n_steps=5, generator=torch.Generator().manual_seed(0),
                hook=hook)
    assert calls == [0, 1, 2, 3, 4]


def test_hook_zero_at_last_step_gives_zero(schedule: DiffusionSchedule) -> None:
    """A replacement at the last step is the returned sample."""

    def hook(k: int, x_t: torch.Tensor, x0_hat: torch.Tensor) -> torch.Tensor | None:
        return torch.zeros_like(x0_hat) if k == 4 else None

    out = ddim_sample(lambda x, t: x * 0.5, schedule, SHAPE, n_steps=5,
                      generator=torch.Generator().manual_seed(0), hook=hook)
    assert bool((out == 0).all())


def test_hook_replacement_is_used_by_next_step(schedule: DiffusionSchedule) -> None:
    """A hook that replaces x̂0 by a fixed tensor at every step acts as the oracle: the sample is
    that tensor, and the next x_t the denoiser sees is built from the replacement."""
    target = torch.randn(SHAPE, generator=torch.Generator().manual_seed(8), dtype=torch.float64)
    x_T = torch.randn(SHAPE, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    steps = schedule.timesteps(5)
    seen: list[torch.Tensor] = []

    def denoise(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        seen.append(x_t)
        return x_t * 0.5

    out = ddim_sample(denoise, schedule, SHAPE, n_steps=5, x_T=x_T, dtype=torch.float64,
                      hook=lambda k, x_t, x0_hat: target)
    torch.testing.assert_close(out, target, rtol=0, atol=1e-12)
    acp = schedule.alphas_cumprod
    expected = ddim_step(x_T, target, acp[steps[0]].item(), acp[steps[1]].item())
    torch.testing.assert_close(seen[1], expected, rtol=1e-12, atol=1e-12)


def test_seed_reproducible(schedule: DiffusionSchedule) -> None:
    """The same generator seed gives the same x_T and sample; another seed gives another."""
    firsts: list[torch.Tensor] = []

    def sample(seed: int) -> torch.Tensor:
        def hook(k: int, x_t: torch.Tensor, x0_hat: torch.Tensor) -> None:
            if k == 0:
                firsts.append(x_t.clone())

        return ddim_sample(lambda x, t: x * 0.5, schedule, SHAPE, n_steps=5,
                           generator=torch.Generator().manual_seed(seed), hook=hook)

    a, b, c = sample(3), sample(3), sample(4)
    assert torch.equal(a, b) and torch.equal(firsts[0], firsts[1])
    assert not torch.allclose(firsts[0], firsts[2])
    assert not torch.allclose(a, c)
    # x_T is drawn in float64 on the CPU from the generator, then cast.
    ref = torch.randn(SHAPE, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    torch.testing.assert_close(firsts[0], ref.float(), rtol=0, atol=0)


def test_temperature_scales_the_initial_noise(schedule: DiffusionSchedule, raises_naming) -> None:
    """x_T is the seeded noise times the temperature: 1 is the default bit for bit, 0 one
    deterministic path whatever the seed; a negative temperature is refused."""
    starts: list[torch.Tensor] = []

    def sample(seed: int, **kw: float) -> torch.Tensor:
        def hook(k: int, x_t: torch.Tensor, x0_hat: torch.Tensor) -> None:
            if k == 0:
                starts.append(x_t.clone())

        return ddim_sample(lambda x, t: x * 0.5, schedule, SHAPE, n_steps=5,
                           generator=torch.Generator().manual_seed(seed), hook=hook, **kw)

    assert torch.equal(sample(3, temperature=1.0), sample(3))
    sample(3, temperature=0.5)
    torch.testing.assert_close(starts[2], 0.5 * starts[0], rtol=0, atol=0)
    assert torch.equal(sample(3, temperature=0.0), sample(4, temperature=0.0))
    with raises_naming(ValueError, "temperature", "-0.5"):
        ddim_sample(lambda x, t: x, schedule, SHAPE, temperature=-0.5)


def test_given_x_T_shape_checked(schedule: DiffusionSchedule, raises_naming) -> None:
    """An x_T of the wrong shape is rejected with a ValueError naming x_T."""
    with raises_naming(ValueError, "x_T"):
        ddim_sample(lambda x, t: x, schedule, SHAPE, x_T=torch.zeros(3, 7, 3))


def _head_grad(model: Denoiser, schedule: DiffusionSchedule, detach_early: bool) -> torch.Tensor:
    goal = torch.randn(SHAPE[0], 3, generator=torch.Generator().manual_seed(10))
    model.zero_grad(set_to_none=True)

    def hook(k: int, x_t: torch.Tensor, x0_hat: torch.Tensor) -> torch.Tensor | None:
        return x0_hat.detach() if detach_early and k < 4 else None

    out = ddim_sample(lambda x, t: model(x, t, goal), schedule, SHAPE, n_steps=5,
                      generator=torch.Generator().manual_seed(11), hook=hook)
    out.square().sum().backward()
    grad = model.head.weight.grad
    assert grad is not None
    return grad.clone()


def test_gradient_reaches_head_through_all_steps(schedule: DiffusionSchedule) -> None:
    """A loss on the sample has a finite, non-zero head gradient, and part of it comes through the
    earlier steps: cutting the graph before the last step changes it."""
    model = tiny_denoiser()
    full = _head_grad(model, schedule, detach_early=False)
    last_only = _head_grad(model, schedule, detach_early=True)
    assert bool(torch.isfinite(full).all()) and full.abs().max().item() > 0
    assert bool(torch.isfinite(last_only).all()) and last_only.abs().max().item() > 0
    assert (full - last_only).norm().item() > 1e-4 * full.norm().item()


def test_sampler_backward_under_anomaly_detection(schedule: DiffusionSchedule) -> None:
    """No in-place modification of a saved tensor: backward through the sampler passes anomaly
    detection, and the trunk gets a gradient too."""
    model = tiny_denoiser()
    goal = torch.randn(SHAPE[0], 3, generator=torch.Generator().manual_seed(12))
    with torch.autograd.set_detect_anomaly(True):
        out = ddim_sample(lambda x, t: model(x, t, goal), schedule, SHAPE, n_steps=3,
                          generator=torch.Generator().manual_seed(13))
        out.square().sum().backward()
    g = model.input_emb.weight.grad
    assert g is not None and bool(torch.isfinite(g).all()) and g.abs().max().item() > 0
