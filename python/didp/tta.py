"""Physics-informed test-time adaptation (TTA) inside DDIM sampling (paper §3.4).

At every denoising step the prediction Q̂0|t is improved by a few gradient steps on

    L = w_pos · L_pos + w_kbc · L_KBC

of the *physical* trajectory Q̂ = unnormalise(x̂0):

- L_pos = ‖FK(Q̂ at the last frame) − goal‖ [m], through the Rust FK (:mod:`didp.fk`): the paper's
  differentiable dynamics prior ("DDP");
- L_KBC = ‖Q(0)‖² + τ²‖Q̇(0)‖² + τ⁴‖Q̈(0)‖² (rad, rad/s, rad/s², τ = one frame = 10 ms;
  :func:`didp.losses.boundary_loss`): the kinematic boundary condition;
- L_dyn (``dyn``, beyond the paper): the residual of the rope's equations of motion along the
  predicted trajectory (:func:`didp.losses.dynamics_residual`), which is zero for any trajectory
  the simulator could produce: it ties the predicted rope to the predicted joint path.

What is adapted (``mode``):

- ``"head"`` (the default, the paper's "project finetune"): only the projection layer. Every goal
  gets its own copy of the head, stored as batched weights W (B, E, D), b (B, D), so all goals
  adapt at once and independently (Adam is elementwise and the loss is a sum over goals). Within
  one denoising step the trunk's features do not depend on the head, so they are computed once,
  without a graph, and each gradient step is only ``features @ W + b`` plus the FK.
- ``"full"``: every parameter, per goal (``torch.func`` over stacked copies of the weights, in
  chunks of goals); each gradient step backpropagates through the whole network.
- ``"none"``: plain sampling.

The head (or the network) starts from the deployed weights for every call, so every goal starts
from the deployed model; the deployed policy is never modified. The adaptation state (weights and
Adam moments) carries over from one denoising step to the next within a call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from didp import losses
from didp.diffusion import ddim_sample
from didp.policy import Policy, one_torch_thread

__all__ = ["PRIORS", "TTAConfig", "adapt_sample"]

PRIORS = ("ddp", "kbc", "dyn")
MODES = ("none", "head", "full")


@dataclass(frozen=True)
class TTAConfig:
    """Settings of test-time adaptation (defaults documented in docs/tta.md)."""

    mode: str = "head"  # "none", "head" or "full"
    priors: tuple[str, ...] = ("ddp", "kbc")  # the loss terms: ddp (L_pos), kbc (L_KBC)
    lr: float = 1e-3  # learning rate of the optimiser
    steps: int = 3  # gradient steps per denoising step
    optimizer: str = "adam"  # "adam" or "sgd"
    w_pos: float = 1.0  # weight of L_pos [1/m]
    w_kbc: float = 1.0  # weight of L_KBC [1/rad²] (its rate terms weighed by one frame, τ = h)
    w_dyn: float = 1e-4  # weight of L_dyn (squared rope generalised forces)
    dyn_stride: int = 5  # L_dyn at every dyn_stride-th interior frame (its tangents cost most)
    chunk: int = 64  # goals adapted together in "full" mode (memory: a model copy per goal)
    rows: str = "all"  # head mode: which output rows of the head adapt: all, joints or rope

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"tta mode: expected one of {list(MODES)}, got {self.mode!r}")
        unknown = [p for p in self.priors if p not in PRIORS]
        if unknown:
            raise ValueError(f"priors: expected a subset of {list(PRIORS)}, got {unknown}")
        if self.optimizer not in ("adam", "sgd"):
            raise ValueError(f"optimizer: expected 'adam' or 'sgd', got {self.optimizer!r}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr: expected a finite number > 0, got {self.lr!r}")
        if not isinstance(self.steps, int) or self.steps < 0:
            raise ValueError(f"steps: expected an integer >= 0, got {self.steps!r}")
        if not isinstance(self.dyn_stride, int) or self.dyn_stride < 1:
            raise ValueError(f"dyn_stride: expected an integer >= 1, got {self.dyn_stride!r}")
        if self.rows not in ("all", "joints", "rope"):
            raise ValueError(f"rows: expected 'all', 'joints' or 'rope', got {self.rows!r}")
        if not isinstance(self.chunk, int) or self.chunk < 1:
            raise ValueError(f"chunk: expected an integer >= 1, got {self.chunk!r}")

    @property
    def active(self) -> bool:
        return self.mode != "none" and self.steps > 0 and bool(self.priors)


def tta_loss(policy: Policy, x0_hat: torch.Tensor, goal: torch.Tensor, cfg: TTAConfig
             ) -> torch.Tensor:
    """Per-goal adaptation loss (B,) of normalised predictions x̂0 (B, N, D) for goals (B, 3) [m]."""
    q = policy.to_physical(x0_hat)
    total = torch.zeros(q.shape[0], dtype=q.dtype, device=q.device)
    if "ddp" in cfg.priors:
        total = total + cfg.w_pos * losses.tip_distance(q[:, -1, :], goal)
    if "kbc" in cfg.priors:
        total = total + cfg.w_kbc * losses.boundary_loss(q, policy.frame_dt)
    if "dyn" in cfg.priors:
        total = total + cfg.w_dyn * losses.dynamics_residual(q, policy.frame_dt, cfg.dyn_stride)
    return total


def _optimizer(params: list[torch.Tensor], cfg: TTAConfig) -> torch.optim.Optimizer:
    if cfg.optimizer == "adam":
        return torch.optim.Adam(params, lr=cfg.lr)
    return torch.optim.SGD(params, lr=cfg.lr)


class _HeadAdapter:
    """Per-goal copies of the head, adapted on features computed once per denoising step."""

    def __init__(self, policy: Policy, goal_m: torch.Tensor, goal_n: torch.Tensor,
                 cfg: TTAConfig) -> None:
        head = policy.model.head
        b = goal_m.shape[0]
        self.policy, self.goal_m, self.goal_n, self.cfg = policy, goal_m, goal_n, cfg
        self.weight = head.weight.detach().t().expand(b, -1, -1).clone().requires_grad_(True)
        self.bias = head.bias.detach().expand(b, -1).clone().requires_grad_(True)
        self.opt = _optimizer([self.weight, self.bias], cfg)
        self.features: torch.Tensor | None = None
        self.guidance = policy._guidance(None)
        d = self.bias.shape[-1]
        frozen = {"all": [], "joints": list(range(2, d)), "rope": [0, 1]}[cfg.rows]
        self.frozen = torch.tensor(frozen, dtype=torch.long) if frozen else None

    def apply(self, features: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias[:, None, :], features, self.weight)

    def denoise(self, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            self.features = self.policy.model.guided_features(x_t, t, self.goal_n, self.guidance)
            return self.apply(self.features)

    def __call__(self, step: int, x_t: torch.Tensor, x0_hat: torch.Tensor) -> torch.Tensor:
        assert self.features is not None
        for _ in range(self.cfg.steps):
            loss = tta_loss(self.policy, self.apply(self.features), self.goal_m, self.cfg)
            self.opt.zero_grad(set_to_none=True)
            loss.sum().backward()
            if self.frozen is not None:  # a zero gradient leaves Adam's and SGD's update at zero
                assert self.weight.grad is not None and self.bias.grad is not None
                self.weight.grad[..., self.frozen] = 0.0
                self.bias.grad[..., self.frozen] = 0.0
            self.opt.step()
        with torch.no_grad():
            return self.apply(self.features)


class _FullAdapter:
    """Per-goal copies of every parameter (torch.func), adapted through the whole network."""

    def __init__(self, policy: Policy, goal_m: torch.Tensor, goal_n: torch.Tensor,
                 cfg: TTAConfig) -> None:
        from torch.func import functional_call, vmap

        self.policy, self.goal_m, self.goal_n, self.cfg = policy, goal_m, goal_n, cfg
        b = goal_m.shape[0]
        model = policy.model
        self.names = [n for n, _ in model.named_parameters()]
        self.params = [p.detach().expand(b, *p.shape).clone().requires_grad_(True)
                       for p in model.parameters()]
        self.buffers = dict(model.named_buffers())
        self.opt = _optimizer(self.params, cfg)
        self.t = torch.zeros(b, dtype=torch.long)

        guidance = policy._guidance(None)

        def one(params: tuple[torch.Tensor, ...], x: torch.Tensor, t: torch.Tensor,
                g: torch.Tensor) -> torch.Tensor:
            state = {**dict(zip(self.names, params)), **self.buffers}
            cond = functional_call(model, state, (x[None], t[None], g[None]))[0]
            if guidance == 1.0:
                return cond
            drop = torch.ones(1, dtype=torch.bool, device=x.device)
            uncond = functional_call(model, state, (x[None], t[None], g[None], drop))[0]
            return uncond + guidance * (cond - uncond)

        self.forward = vmap(one, in_dims=(0, 0, 0, 0))

    def denoise(self, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        self.t = t
        with torch.no_grad():
            return self.forward(tuple(self.params), x_t, t, self.goal_n)

    def __call__(self, step: int, x_t: torch.Tensor, x0_hat: torch.Tensor) -> torch.Tensor:
        for _ in range(self.cfg.steps):
            pred = self.forward(tuple(self.params), x_t, self.t, self.goal_n)
            loss = tta_loss(self.policy, pred, self.goal_m, self.cfg)
            self.opt.zero_grad(set_to_none=True)
            loss.sum().backward()
            self.opt.step()
        return self.denoise(x_t, self.t)


def adapt_sample(policy: Policy, goals: Any, cfg: TTAConfig | None = None, *,
                 ddim_steps: int = 10, seed: int = 0, x_T: torch.Tensor | None = None,
                 ropes: Any = None) -> np.ndarray:
    """Trajectories (B, N, D) [physical, float64] for goals (B, 3) [m], adapted per goal.

    ``ropes`` (B, 4) are the goals' ropes for a rope-conditioned policy (:meth:`Policy.condition`);
    its samples are not adapted (the priors' kinematics are the nominal rope's).

    The initial noise is drawn from ``seed`` as :meth:`Policy.sample` draws it (so "none" and an
    adaptation start from the same noise), unless ``x_T`` (B, N, D) is given. Batched: all goals
    adapt at once, each with its own weights; the result for a goal does not depend on the other
    goals in the batch (up to the rounding of batched matrix products). On the CPU, torch runs
    on one thread (:func:`didp.policy.one_torch_thread`), so the thread count never changes it.
    """
    cfg = cfg or TTAConfig()
    if ropes is not None or policy.rope_conditioned:
        if cfg.active or x_T is not None:
            raise ValueError(f"tta mode: expected 'none' for a rope-conditioned policy (the "
                             f"priors' kinematics are the nominal rope's), got {cfg.mode!r}")
        return policy.sample(goals, ddim_steps=ddim_steps, seed=seed, ropes=ropes)
    with one_torch_thread(policy.device):
        return _adapt_sample(policy, goals, cfg, ddim_steps, seed, x_T)


def _adapt_sample(policy: Policy, goals: Any, cfg: TTAConfig, ddim_steps: int, seed: int,
                  x_T: torch.Tensor | None) -> np.ndarray:
    if not cfg.active and x_T is None:
        return policy.sample(goals, ddim_steps=ddim_steps, seed=seed)
    if policy.space == "theta":
        raise ValueError(f"tta mode: expected 'none' for a θ-space policy (its priors act on "
                         f"trajectory frames, and θ is executed exactly), got {cfg.mode!r}")
    needs_rope = [p for p in cfg.priors if p in ("ddp", "dyn")]
    if needs_rope and not policy.predicts_rope:
        raise ValueError(f"priors: {needs_rope} need a policy that predicts the rope state "
                         f"(the full learning space), got a {policy.space} policy")
    goal_m = policy._goals(goals)
    n = goal_m.shape[0]
    shape = (n, policy.horizon, policy.dim)
    if x_T is None:
        gen = torch.Generator().manual_seed(int(seed))
        x_T = torch.randn(shape, generator=gen, dtype=torch.float64)
    elif tuple(x_T.shape) != shape:
        raise ValueError(f"x_T: expected shape {shape}, got {tuple(x_T.shape)}")
    x_T = x_T.to(device=policy.device, dtype=policy.dtype)
    if not cfg.active:
        g = policy.normalize_goal(goal_m)
        with torch.no_grad():
            x = ddim_sample(policy.denoiser(g), policy.schedule, shape, n_steps=ddim_steps,
                            x_T=x_T, device=policy.device, dtype=policy.dtype)
        return policy.to_physical(x).cpu().to(torch.float64).numpy()
    chunk = n if cfg.mode == "head" else cfg.chunk
    out = []
    for lo in range(0, n, chunk):
        sl = slice(lo, min(lo + chunk, n))
        gm = goal_m[sl]
        gn = policy.normalize_goal(gm)
        adapter = (_HeadAdapter if cfg.mode == "head" else _FullAdapter)(policy, gm, gn, cfg)
        x = ddim_sample(adapter.denoise, policy.schedule, tuple(x_T[sl].shape), n_steps=ddim_steps,
                        x_T=x_T[sl], hook=adapter, device=policy.device, dtype=policy.dtype)
        out.append(policy.to_physical(x.detach()).cpu().to(torch.float64))
    return torch.cat(out).numpy()
