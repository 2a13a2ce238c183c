"""The training objective and the randomness of a step.

`Objective` is a strategy's loss on a batch (the objectives: `didp.train`) and `train_step` one
optimiser step with it and the EMA update. Every draw of step s (its batch, diffusion steps,
noise, dropped goals and dropout) comes from generators seeded by (seed, s), not from a stream,
so a resumed run draws what the uninterrupted one drew, bit for bit.
"""

from __future__ import annotations

import numpy as np
import torch

from didp import losses
from didp.data import Normalizer
from didp.diffusion import DiffusionSchedule
from didp.model import Denoiser
from didp.policy import condition_affine, space_field
from didp.refine import joint_path_basis
from didp.train.config import TrainConfig, ema_decay, lr_at


class Objective:
    """The strategy's loss on a batch, every term reported (the objectives: `didp.train`)."""

    def __init__(self, cfg: TrainConfig, normalizer: Normalizer, frame_dt: float,
                 device: torch.device) -> None:
        self.cfg = cfg
        d = cfg.model.dim
        self.h = frame_dt
        shift, scale = normalizer.affine(space_field(cfg.space))
        self.q_shift = torch.as_tensor(shift[:d], dtype=torch.float32, device=device)
        self.q_scale = torch.as_tensor(scale[:d], dtype=torch.float32, device=device)
        self.has_velocity = cfg.space != "theta"
        self.qd_scale = torch.as_tensor(normalizer.affine("qd")[1][:d], dtype=torch.float32,
                                        device=device)
        g_shift, g_scale = condition_affine(normalizer, cfg.model.goal_dim)
        self.g_shift = torch.as_tensor(g_shift, dtype=torch.float32, device=device)
        self.g_scale = torch.as_tensor(g_scale, dtype=torch.float32, device=device)
        # The tip metric (lambda_tip): θ errors in the goals' variance; a trajectory space's
        # joint-path error is first projected onto θ (least squares over the frames).
        self.goal_var = float(np.mean(np.asarray(g_scale[:3], dtype=np.float64)**2))
        self.path_to_theta: torch.Tensor | None = None
        if cfg.lambda_tip and cfg.space != "theta":
            times = np.arange(cfg.model.horizon) * frame_dt
            basis = joint_path_basis(times).reshape(8, -1).T  # (F·2, 8)
            self.path_to_theta = torch.as_tensor(np.linalg.pinv(basis), dtype=torch.float32,
                                                 device=device)
        w = torch.ones(d, dtype=torch.float32, device=device)
        w[:2] = cfg.joint_weight
        self.row_weight = None if cfg.joint_weight == 1.0 else w
        self.schedule = DiffusionSchedule(100)

    def normalize_goal(self, goal: torch.Tensor) -> torch.Tensor:
        """The normalised condition: the goal (and, rope-conditioned, the rope features)."""
        return (goal - self.g_shift) / self.g_scale

    def physical(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.q_scale + self.q_shift

    def theta_error(self, x0_hat: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
        """θ̂ − θ (B, 8) [rad] of a prediction in normalised units: the θ space's frames as θ
        (2, 4) row by row, a trajectory space's joint paths projected onto θ."""
        err = (x0_hat - x0) * self.q_scale
        if self.path_to_theta is None:
            return err.transpose(1, 2).reshape(err.shape[0], 8)
        return err[:, :, :2].reshape(err.shape[0], -1) @ self.path_to_theta.T

    def __call__(self, model: torch.nn.Module, x0: torch.Tensor, qd: torch.Tensor,
                 goal: torch.Tensor, t: torch.Tensor, noise: torch.Tensor,
                 drop: torch.Tensor | None = None, jac: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, dict[str, float]]:
        """The loss of predicting ``x0`` from its noised version at steps ``t``; ``jac``
        (B, 3, 8) [m/rad]: the trajectories' d goal/dθ, for the tip metric (lambda_tip)."""
        cfg = self.cfg
        x_t = self.schedule.add_noise(x0, noise, t)
        x0_hat = model(x_t, t, self.normalize_goal(goal), drop)
        terms: dict[str, torch.Tensor] = {}
        if cfg.strategy in ("il", "il+to"):
            terms["loss_q"] = losses.trajectory_loss(x0_hat, x0, self.row_weight)
            if self.has_velocity:
                terms["loss_qd"] = losses.velocity_loss(self.physical(x0_hat), qd, self.h,
                                                        self.qd_scale)
        if cfg.lambda_tip:
            if jac is None:
                raise ValueError("jac: expected the batch's d goal/dθ (B, 3, 8) for the tip "
                                 "metric (lambda_tip > 0), got None")
            weight = self.schedule.alpha_bar(t, x0_hat) if cfg.tip_signal_weighted else None
            terms["loss_tip"] = losses.tip_metric_loss(self.theta_error(x0_hat, x0), jac,
                                                       weight) / self.goal_var
        if cfg.strategy in ("to", "il+to"):
            q_final = self.physical(x0_hat[:, -1, :])
            dist = losses.tip_distance(q_final, goal)
            # Predictions made without the goal (classifier-free guidance) have no goal to reach.
            keep = torch.ones_like(dist) if drop is None else (~drop).to(dist)
            terms["loss_pos"] = (dist * keep).sum() / keep.sum().clamp(min=1.0)
        total = (cfg.lambda_q * terms.get("loss_q", 0.0) + cfg.lambda_qd * terms.get("loss_qd", 0.0)
                 + cfg.lambda_pos * terms.get("loss_pos", 0.0)
                 + cfg.lambda_tip * terms.get("loss_tip", 0.0))
        assert isinstance(total, torch.Tensor)
        return total, {k: float(v.detach()) for k, v in terms.items()}


def train_step(cfg: TrainConfig, step: int, model: Denoiser, ddp_model: torch.nn.Module,
               ema: Denoiser, opt: torch.optim.Optimizer, objective: Objective, x0: torch.Tensor,
               qd: torch.Tensor, goal: torch.Tensor, t: torch.Tensor, noise: torch.Tensor,
               drop: torch.Tensor | None = None, jac: torch.Tensor | None = None
               ) -> tuple[torch.Tensor, dict[str, float], float]:
    """One optimiser step (learning rate of ``step``, clipped gradients) and the EMA update;
    returns (loss, its terms, the gradient norm before clipping)."""
    for group in opt.param_groups:
        group["lr"] = lr_at(cfg, step)
    loss, terms = objective(ddp_model, x0, qd, goal, t, noise, drop, jac)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip))
    opt.step()
    decay = ema_decay(cfg, step)
    with torch.no_grad():
        for pe, pm in zip(ema.parameters(), model.parameters()):
            pe.mul_(decay).add_(pm.detach(), alpha=1.0 - decay)
    return loss, terms, grad_norm


# --------------------------------------------------------------------------------------------------
# randomness: every step's draws come from generators seeded by (seed, step)
# --------------------------------------------------------------------------------------------------


def _generator(*key: int) -> torch.Generator:
    """A generator seeded by a hash of ``key``; the keys in use are (seed, 1, epoch): the batch
    order, (seed, 2, step): the step's draws, (seed, 3): the held-out draws, (seed, 4, step): the
    step's dropout."""
    h = 0
    for k in key:
        h = (h * 1_000_003 + int(k) + 1) % (1 << 62)
    return torch.Generator().manual_seed(h)


class BatchOrder:
    """Global batch indices of step s: consecutive slices of per-epoch permutations."""

    def __init__(self, n: int, batch_size: int, seed: int) -> None:
        self.n, self.b, self.seed = n, batch_size, seed
        self._cache: dict[int, torch.Tensor] = {}

    def _perm(self, epoch: int) -> torch.Tensor:
        if epoch not in self._cache:
            self._cache = {epoch: torch.randperm(self.n, generator=_generator(self.seed, 1, epoch))}
        return self._cache[epoch]

    def indices(self, step: int) -> torch.Tensor:
        start = step * self.b
        out: list[int] = []
        while len(out) < self.b:
            epoch, pos = divmod(start + len(out), self.n)
            take = min(self.b - len(out), self.n - pos)
            out.extend(self._perm(epoch)[pos:pos + take].tolist())
        return torch.tensor(out, dtype=torch.long)


def step_draws(cfg: TrainConfig, step: int, shape: tuple[int, ...]
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Diffusion steps (B,), noise (B, N, D) and the goals to drop (B,) bool, or None when
    ``p_uncond`` is 0, of optimiser step ``step`` (global batch)."""
    g = _generator(cfg.seed, 2, step)
    t = torch.randint(0, 100, (shape[0],), generator=g)
    noise = torch.randn(shape, generator=g)
    drop = torch.rand(shape[0], generator=g) < cfg.model.p_uncond if cfg.model.p_uncond else None
    return t, noise, drop


def seed_dropout(cfg: TrainConfig, step: int) -> None:
    """Seeds torch's global generator, which dropout draws from, for optimiser step ``step``."""
    torch.manual_seed(_generator(cfg.seed, 4, step).initial_seed())


def heldout_draws(cfg: TrainConfig, shape: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """Diffusion steps (B,) and noise (B, N, D) of the held-out loss: the same at every
    evaluation, so that its changes are the model's."""
    g = _generator(cfg.seed, 3)
    t = torch.randint(0, 100, (shape[0],), generator=g)
    return t, torch.randn(shape, generator=g)
