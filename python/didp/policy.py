"""A trained DIDP policy: load a run (or a committed checkpoint) and sample trajectories for goals.

::

    from didp.policy import Policy

    policy = Policy.load("checkpoints/didp-cpu-full-il")      # or a training run directory
    Q = policy.sample(goals, ddim_steps=10, seed=0)          # (B, 51, dim) float64 [rad, modes]
    joint_path = Q[:, :, :2]                                  # what the simulator executes

    theta_policy = Policy.load("checkpoints/didp-cpu-theta-il") # the θ learning space
    theta = theta_policy.sample(goals)                       # (B, 2, 4) set points: sim.simulate(theta)

    rope_policy = Policy.load("runs/theta-ropes")            # trained with --rope-condition
    theta = rope_policy.sample(goals, ropes=ropes)           # ropes (B, 4): sim.ROPE_PARAMS order

A policy trained with ``--rope-condition`` on a rope-family dataset is conditioned on the rope
as well as the goal: its condition is [goal, rope features] (:func:`didp.ropes.rope_features`:
log L, log E/ρ, log η/ρ, what a tip path depends on), each part normalised by its training
statistics (the normaliser's ``goal`` and ``rope_features``).

A policy directory holds ``config.json`` (the model, training and dataset identity),
``normalizer.safetensors`` (a :class:`didp.data.Normalizer` of ``q``, ``qd`` and ``goal``) and
``model.safetensors`` (the EMA weights). Loading needs neither the dataset nor the training code,
and nothing is unpickled.

The sampler works in normalised units; a ``hook(step, x_t, x0_hat)`` passed to ``sample`` sees
normalised tensors (``to_physical`` / ``to_normalized`` convert) and may return a replacement
x̂0, which is how test-time adaptation plugs in.

Sampling on the CPU runs torch on one thread (:func:`one_torch_thread`): on some CPUs torch's
threaded matrix products split their sums by the thread count, and the rope amplifies those
last bits into millimetres at the tip, so a policy's samples would otherwise depend on
``--threads``. With one thread they are the same bits for any thread count on a given machine
(different CPUs, e.g. AVX2 and AVX-512 ones, may still differ in the last bits).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from didp.atomic import commit, tmp_name, write_json_atomic
from didp.data import Normalizer, theta_frames
from didp.diffusion import DiffusionSchedule, Hook, ddim_sample
from didp.goals import warn_outside_extent
from didp.model import Denoiser, ModelConfig

__all__ = ["CONFIG_FILE", "MODEL_FILE", "NORMALIZER_FILE", "Policy", "PolicyError",
           "one_torch_thread", "read_config", "save_weights", "space_field"]

CONFIG_FILE = "config.json"
MODEL_FILE = "model.safetensors"
NORMALIZER_FILE = "normalizer.safetensors"
RUN_FORMAT = "didp-run"
RUN_FORMAT_VERSION = 1


@contextmanager
def one_torch_thread(device: torch.device | str = "cpu") -> Iterator[None]:
    """Runs torch's CPU kernels on one thread inside the block (and restores the thread count
    after), so that what it computes does not depend on the thread count; a no-op for CUDA."""
    if torch.device(device).type != "cpu" or torch.get_num_threads() == 1:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def space_field(space: str) -> str:
    """The normaliser's field that holds a learning space's frames ("theta_frames" for the θ
    space, :func:`didp.data.theta_frames`; "q" for the others)."""
    return "theta_frames" if space == "theta" else "q"


class PolicyError(ValueError):
    """A run or checkpoint directory that cannot be loaded (says which file and why)."""


def read_config(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``config.json`` of a run directory, checked for format."""
    p = Path(path) / CONFIG_FILE
    if not p.is_file():
        raise PolicyError(f"run: expected a directory with {CONFIG_FILE} (made by didp.train), "
                          f"got {str(path)!r} without one")
    try:
        cfg = json.loads(p.read_text(encoding="utf-8"))
    except ValueError as e:
        raise PolicyError(f"{p}: expected JSON, got a damaged file ({e})") from e
    if cfg.get("format") != RUN_FORMAT:
        raise PolicyError(f"{p}: expected format {RUN_FORMAT!r}, got {cfg.get('format')!r}")
    for key in ("model", "space", "frame_dt", "n_train_steps"):
        if key not in cfg:
            raise PolicyError(f"{p}: expected a {key!r} entry, got keys {sorted(cfg)}")
    return cfg


def save_weights(module: torch.nn.Module, path: Path) -> None:
    """A module's state dict as safetensors, atomically."""
    tensors = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    tmp = tmp_name(path)
    save_file(tensors, str(tmp))
    commit(tmp, path)


def load_weights(module: torch.nn.Module, path: Path) -> None:
    """Load a state dict written by ``save_weights``; every key must match."""
    if not path.is_file():
        raise PolicyError(f"{path}: expected a weights file, got none")
    try:
        state = load_file(str(path))
    except Exception as e:  # safetensors raises its own error types for damaged files
        raise PolicyError(f"{path}: expected a safetensors file, got a damaged one ({e})") from e
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise PolicyError(f"{path}: the weights do not fit the model in {CONFIG_FILE} ({e})") from e


#: The rope features a rope-conditioned denoiser takes after the goal (didp.ropes.rope_features).
ROPE_FEATURES = 3


def condition_affine(normalizer: Normalizer, goal_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """(shift, scale) (goal_dim,) of a denoiser's condition: the goal's statistics, then, for a
    rope-conditioned one (goal_dim 3 + ROPE_FEATURES), the rope features'."""
    shift, scale = normalizer.affine("goal")
    if goal_dim == 3:
        return shift, scale
    if goal_dim != 3 + ROPE_FEATURES or "rope_features" not in normalizer.stats:
        raise PolicyError(f"model.goal_dim: expected 3, or {3 + ROPE_FEATURES} with the rope "
                          f"features' statistics in the normaliser, got {goal_dim} with "
                          f"{list(normalizer.fields)}")
    r_shift, r_scale = normalizer.affine("rope_features")
    return np.concatenate([shift, r_shift]), np.concatenate([scale, r_scale])


class Policy:
    """A denoiser with its normaliser and diffusion schedule (see the module docstring)."""

    def __init__(self, model: Denoiser, normalizer: Normalizer, config: dict[str, Any],
                 device: torch.device | str = "cpu") -> None:
        self.model = model.eval()
        self.normalizer = normalizer
        self.config = config
        self.dim = model.config.dim
        self.horizon = model.config.horizon
        self.frame_dt = float(config["frame_dt"])
        self.schedule = DiffusionSchedule(int(config["n_train_steps"]))
        self.device = torch.device(device)
        self._q_shift, self._q_scale = (torch.as_tensor(a[: self.dim], dtype=torch.float64)
                                        for a in normalizer.affine(space_field(self.space)))
        self._g_shift, self._g_scale = (torch.as_tensor(a, dtype=torch.float64) for a in
                                        condition_affine(normalizer, model.config.goal_dim))
        self.model.to(self.device)

    @property
    def dtype(self) -> torch.dtype:
        """The floating type the network computes in (float32 unless ``to(torch.float64)``)."""
        return self.model.head.weight.dtype

    def to(self, dtype: torch.dtype) -> Policy:
        """Compute in ``dtype`` from now on (float64 makes sampling independent of batching up to
        float64 rounding); returns self."""
        self.model.to(dtype)
        return self

    @property
    def space(self) -> str:
        """"full" (the 20 coordinates at 51 frames), "kinematic" (the two joints at 51 frames) or
        "theta" (the set points θ: 4 frames of the two joints)."""
        return str(self.config["space"])

    @property
    def predicts_rope(self) -> bool:
        return self.dim > 2

    @property
    def rope_conditioned(self) -> bool:
        """Whether the policy takes the rope besides the goal (``sample(goals, ropes=...)``)."""
        return self.model.config.goal_dim > 3

    @classmethod
    def load(cls, path: str | os.PathLike[str], device: torch.device | str = "cpu") -> Policy:
        """Load a run directory or a checkpoint folder (config.json, normalizer.safetensors,
        model.safetensors)."""
        path = Path(path)
        cfg = read_config(path)
        try:
            model_cfg = ModelConfig.from_dict(cfg["model"])
        except (TypeError, ValueError) as e:
            raise PolicyError(f"{path / CONFIG_FILE}: bad model entry ({e})") from e
        norm_path = path / NORMALIZER_FILE
        if not norm_path.is_file():
            raise PolicyError(f"{norm_path}: expected the normaliser saved with the model, got none")
        try:
            normalizer = Normalizer.load(norm_path)
        except Exception as e:
            raise PolicyError(f"{norm_path}: expected a didp normaliser, got a damaged file ({e})"
                              ) from e
        model = Denoiser(model_cfg)
        load_weights(model, path / MODEL_FILE)
        return cls(model, normalizer, cfg, device)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the deployable part (config, normaliser, weights) into ``path``."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self.normalizer.save(path / NORMALIZER_FILE)
        save_weights(self.model, path / MODEL_FILE)
        write_json_atomic(path / CONFIG_FILE, self.config)

    # -- units -------------------------------------------------------------------------------

    def to_physical(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised (…, dim) → physical units (differentiable)."""
        return x * self._q_scale.to(x) + self._q_shift.to(x)

    def to_normalized(self, q: torch.Tensor) -> torch.Tensor:
        """Physical (…, dim) → normalised units (differentiable)."""
        return (q - self._q_shift.to(q)) / self._q_scale.to(q)

    def normalize_goal(self, goal: torch.Tensor) -> torch.Tensor:
        """The normalised condition of a physical one (B, goal_dim): the goal [m], then for a
        rope-conditioned policy the rope features."""
        return (goal - self._g_shift.to(goal)) / self._g_scale.to(goal)

    # -- sampling ----------------------------------------------------------------------------

    def condition(self, goals: Any, ropes: Any = None) -> torch.Tensor:
        """The physical condition (B, goal_dim) of goals (B, 3) [m] and, for a rope-conditioned
        policy, their ropes (B, 4) (``sim.ROPE_PARAMS`` order): ValueError for ropes missing,
        of the wrong shape, or given to a policy that does not take them."""
        g = self._goals(goals)
        if not self.rope_conditioned:
            if ropes is not None:
                raise ValueError("ropes: expected None for a policy trained without "
                                 "--rope-condition (it plans for the rope of its dataset), got "
                                 f"an array of shape {np.shape(ropes)}")
            return g
        from didp.ropes import rope_features

        if ropes is None:
            raise ValueError("ropes: expected the goals' ropes (B, 4) for a rope-conditioned "
                             "policy, got None")
        r = np.asarray(ropes.detach().cpu() if isinstance(ropes, torch.Tensor) else ropes,
                       dtype=np.float64)
        if r.shape != (g.shape[0], 4) or not (np.isfinite(r).all() and (r > 0).all()):
            raise ValueError(f"ropes: expected shape ({g.shape[0]}, 4) of positive finite "
                             f"values (one rope per goal), got shape {r.shape}")
        feats = torch.as_tensor(rope_features(r), device=self.device, dtype=self.dtype)
        return torch.cat([g, feats], dim=1)

    def _goals(self, goals: Any) -> torch.Tensor:
        g = torch.as_tensor(np.asarray(goals) if not isinstance(goals, torch.Tensor) else goals)
        if g.ndim != 2 or g.shape[1] != 3:
            raise ValueError(f"goals: expected shape (B, 3), got {tuple(g.shape)}")
        if not torch.isfinite(g).all():
            raise ValueError("goals: expected finite values, got NaN or inf")
        goal_stats = self.normalizer.stats.get("goal")
        if goal_stats is not None:
            warn_outside_extent(g.detach().cpu().double().numpy(), goal_stats["min"],
                                goal_stats["max"], "the goals this policy was trained on",
                                stacklevel=5)  # the caller of sample()
        return g.to(device=self.device, dtype=self.dtype)

    @property
    def default_guidance(self) -> float:
        """The classifier-free guidance scale the run recommends (1: none)."""
        return float(self.config.get("guidance", 1.0))

    def _guidance(self, guidance: float | None) -> float:
        s = self.default_guidance if guidance is None else float(guidance)
        if s != 1.0 and self.model.null_goal is None:
            raise ValueError(f"guidance: expected 1 for a model trained without goal dropout "
                             f"(p_uncond = 0), got {s}")
        return s

    def denoiser(self, goals_normalized: torch.Tensor, guidance: float | None = None
                 ) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """x̂0 = head(guided features) for fixed (normalised) goals: what the sampler calls."""
        s = self._guidance(guidance)
        return lambda x, t: self.model.head(self.model.guided_features(x, t, goals_normalized, s))

    def sample_normalized(self, goals: Any, *, ddim_steps: int = 10, seed: int = 0,
                          hook: Hook | None = None, grad: bool = False,
                          guidance: float | None = None, temperature: float = 1.0,
                          ropes: Any = None) -> torch.Tensor:
        """Q̂ in normalised units (B, N, dim), in the policy's dtype and on its device."""
        g = self.normalize_goal(self.condition(goals, ropes))
        gen = torch.Generator().manual_seed(int(seed))
        shape = (g.shape[0], self.horizon, self.dim)
        with torch.set_grad_enabled(grad or hook is not None), one_torch_thread(self.device):
            return ddim_sample(self.denoiser(g, guidance), self.schedule, shape,
                               n_steps=ddim_steps, generator=gen, hook=hook,
                               temperature=temperature, device=self.device, dtype=self.dtype)

    def sample(self, goals: Any, *, ddim_steps: int = 10, seed: int = 0,
               hook: Hook | None = None, guidance: float | None = None,
               temperature: float = 1.0, ropes: Any = None) -> Any:
        """Trajectories for ``goals`` (B, 3) [m] (on ``ropes`` (B, 4), for a rope-conditioned
        policy; :meth:`condition`): (B, N, dim) in physical units, float64 —
        a NumPy array for NumPy input, a torch tensor (CPU) for torch input. ``guidance`` is the
        classifier-free guidance scale (default: the run's recommendation, 1 when it has none);
        ``temperature`` scales the initial noise (default 1; ``didp.diffusion.ddim_sample``).

        A θ-space policy returns set points θ (B, 2, 4) [rad] in the simulator's layout
        (``sim.simulate(theta)`` executes them), clipped to the benchmark's θ bounds
        (``sim.THETA_LOW`` … ``sim.THETA_HIGH``, docs/benchmark.md)."""
        x = self.sample_normalized(goals, ddim_steps=ddim_steps, seed=seed, hook=hook,
                                   guidance=guidance, temperature=temperature, ropes=ropes)
        q = self.to_physical(x.detach()).cpu().to(torch.float64)
        if self.space == "theta":
            q = self.theta_from_frames(q)
        return q if isinstance(goals, torch.Tensor) else q.numpy()

    @staticmethod
    def theta_from_frames(q: torch.Tensor) -> torch.Tensor:
        """θ-space frames (B, 4, 2) [rad, physical] → θ (B, 2, 4), within the benchmark's bounds."""
        from didp.sim import THETA_HIGH, THETA_LOW

        theta = theta_frames(q)
        lo = torch.as_tensor(THETA_LOW, dtype=theta.dtype)[:, None]
        hi = torch.as_tensor(THETA_HIGH, dtype=theta.dtype)[:, None]
        return torch.minimum(torch.maximum(theta, lo), hi).contiguous()
