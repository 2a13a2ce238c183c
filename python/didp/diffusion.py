"""Diffusion schedule, forward noising and a hand-written DDIM sampler for x0-prediction.

Conventions (Song et al. 2021, "Denoising Diffusion Implicit Models", arXiv 2010.02502):

- ``T`` = 100 training steps t = 0 … T−1 and the ``squaredcos_cap_v2`` (cosine) schedule of
  Nichol & Dhariwal: f(s) = cos²(((s/T) + 0.008)/1.008 · π/2), β_t = min(1 − f(t+1)/f(t), 0.999),
  ᾱ_t = Π_{i ≤ t} (1 − β_i). ᾱ decreases strictly from ≈ 1 to ≈ 0.
- Forward noising: x_t = √ᾱ_t x0 + √(1 − ᾱ_t) ε, ε ~ N(0, I).
- DDIM with x0-prediction and η = 0 (deterministic): given x̂0 = f(x_t, t),
  ε̂ = (x_t − √ᾱ_t x̂0) / √(1 − ᾱ_t) and x_prev = √ᾱ_prev x̂0 + √(1 − ᾱ_prev) ε̂,
  with ᾱ_prev = 1 after the last step, so the sample *is* the last x̂0.
- Inference steps use "trailing" spacing by default: S steps t_k = round(T − k T/S) − 1, so the
  first step is t = T − 1, where x_T ~ N(0, I) is what the model saw in training (the "leading"
  spacing of diffusers starts at T − T/S, whose ᾱ is not ≈ 0). Both agree for S = T.

Everything here is a pure function of its inputs: no in-place operation on a tensor that may need
gradients, so test-time adaptation can differentiate through the sampler.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

__all__ = ["DiffusionSchedule", "Hook", "ddim_sample", "ddim_step"]

# hook(step, x_t, x0_hat) -> a replacement for x0_hat, or None to keep it. `step` counts the
# denoising steps from 0 (the noisiest) to S − 1 (the last).
Hook = Callable[[int, torch.Tensor, torch.Tensor], "torch.Tensor | None"]


class DiffusionSchedule:
    """The cosine ᾱ schedule over ``n_train_steps`` steps (float64 on the CPU; cast on use)."""

    def __init__(self, n_train_steps: int = 100) -> None:
        if not isinstance(n_train_steps, int) or isinstance(n_train_steps, bool) or n_train_steps < 1:
            raise ValueError(f"n_train_steps: expected an integer >= 1, got {n_train_steps!r}")
        self.n_train_steps = T = n_train_steps

        def f(s: float) -> float:
            return math.cos((s / T + 0.008) / 1.008 * math.pi / 2) ** 2

        betas = torch.tensor([min(1.0 - f(i + 1) / f(i), 0.999) for i in range(T)],
                             dtype=torch.float64)
        self.betas = betas
        self.alphas_cumprod = torch.cumprod(1.0 - betas, dim=0)

    def alpha_bar(self, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """ᾱ_t for integer steps ``t`` (any shape), as ``like``'s dtype and device."""
        return self.alphas_cumprod.to(like.device)[t.to(like.device)].to(like.dtype)

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """x_t = √ᾱ_t x0 + √(1 − ᾱ_t) ε for per-sample steps ``t`` (B,) and x0, ε (B, …)."""
        a = self.alpha_bar(t, x0).reshape(-1, *([1] * (x0.ndim - 1)))
        return a.sqrt() * x0 + (1.0 - a).sqrt() * noise

    def sample_steps(self, n: int, generator: torch.Generator | None = None,
                     device: torch.device | str = "cpu") -> torch.Tensor:
        """``n`` training steps drawn uniformly from 0 … T−1 (int64)."""
        return torch.randint(0, self.n_train_steps, (n,), generator=generator).to(device)

    def timesteps(self, n_steps: int, spacing: str = "trailing") -> list[int]:
        """The S = ``n_steps`` inference steps, noisiest first."""
        T = self.n_train_steps
        if not isinstance(n_steps, int) or isinstance(n_steps, bool) or not 1 <= n_steps <= T:
            raise ValueError(f"ddim_steps: expected an integer in [1, {T}], got {n_steps!r}")
        if spacing == "trailing":
            steps = [round(T - k * T / n_steps) - 1 for k in range(n_steps)]
        elif spacing == "leading":
            r = T // n_steps
            steps = [k * r for k in reversed(range(n_steps))]
        else:
            raise ValueError(f"spacing: expected 'trailing' or 'leading', got {spacing!r}")
        return steps


def ddim_step(x_t: torch.Tensor, x0_hat: torch.Tensor, alpha_bar_t: torch.Tensor | float,
              alpha_bar_prev: torch.Tensor | float) -> torch.Tensor:
    """One deterministic (η = 0) DDIM step from step t to the previous one, given x̂0."""
    a_t = torch.as_tensor(alpha_bar_t, dtype=x_t.dtype, device=x_t.device)
    a_prev = torch.as_tensor(alpha_bar_prev, dtype=x_t.dtype, device=x_t.device)
    eps_hat = (x_t - a_t.sqrt() * x0_hat) / (1.0 - a_t).sqrt()
    return a_prev.sqrt() * x0_hat + (1.0 - a_prev).sqrt() * eps_hat


def ddim_sample(denoise: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
                schedule: DiffusionSchedule, shape: tuple[int, ...], *, n_steps: int = 10,
                generator: torch.Generator | None = None, x_T: torch.Tensor | None = None,
                hook: Hook | None = None, spacing: str = "trailing",
                temperature: float = 1.0, dtype: torch.dtype = torch.float32,
                device: torch.device | str = "cpu") -> torch.Tensor:
    """Sample x0 (``shape``) by S = ``n_steps`` deterministic DDIM steps.

    ``denoise(x_t, t)`` returns x̂0 for x_t (B, …) at the integer step tensor t (B,). The initial
    noise x_T is drawn from ``generator`` (on the CPU, so a seed gives the same noise on every
    device) and scaled by ``temperature`` (1: the distribution the model was trained to invert;
    below 1 trades diversity for the samples nearer the mode; 0: one deterministic path), unless
    given. ``hook(step, x_t, x̂0)`` is called after every prediction and may
    return a replacement x̂0 (test-time adaptation plugs in there); the returned sample is the
    x̂0 of the last step, after its hook.
    """
    if not (math.isfinite(temperature) and temperature >= 0):
        raise ValueError(f"temperature: expected a finite number >= 0, got {temperature!r}")
    if x_T is None:
        x_T = torch.randn(shape, generator=generator, dtype=torch.float64)
        if temperature != 1.0:
            x_T = temperature * x_T
        x_T = x_T.to(device=device, dtype=dtype)
    elif tuple(x_T.shape) != tuple(shape):
        raise ValueError(f"x_T: expected shape {tuple(shape)}, got {tuple(x_T.shape)}")
    else:
        x_T = x_T.to(device=device, dtype=dtype)
    steps = schedule.timesteps(n_steps, spacing)
    acp = schedule.alphas_cumprod
    x = x_T
    x0_hat = x_T
    for k, t in enumerate(steps):
        t_batch = torch.full((shape[0],), t, dtype=torch.long, device=x.device)
        x0_hat = denoise(x, t_batch)
        if hook is not None:
            replaced = hook(k, x, x0_hat)
            if replaced is not None:
                x0_hat = replaced
        a_prev = float(acp[steps[k + 1]]) if k + 1 < len(steps) else 1.0
        x = ddim_step(x, x0_hat, float(acp[t]), a_prev)
    return x0_hat
