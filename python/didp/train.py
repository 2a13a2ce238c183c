"""Train the DIDP policy: ``python -m didp.train``.

::

    python -m didp.train --data data/whip-paper --out runs/full-il                  # cpu preset, full/IL
    python -m didp.train --data data/whip-paper --out runs/kin-il --space kinematic
    python -m didp.train --data data/whip-paper --out runs/theta-il --space theta
    python -m didp.train --data data/whip-paper --out runs/full-to --strategy to
    python -m didp.train --data data/whip-paper --out runs/full-ilto --strategy il+to --init runs/full-il
    python -m didp.train --out runs/full-il --resume                                # continue after a stop
    torchrun --nproc_per_node 2 -m didp.train --data … --out …                     # DistributedDataParallel

Objective (paper §3.2; units in ``docs/training.md``), per strategy:

- ``il``: L_diff = λ_Q ‖Q − Q̂0‖² + λ_Qd ‖Q̇ − dQ̂0/dt‖² (in the θ space, whose "frames" are the
  four set points of the two joints, only λ_Q ‖θ − θ̂0‖²: θ has no velocity);
- ``to``: λ_pos L_pos, with L_pos = ‖FK(Q̂0 at the last frame) − goal‖ [m] (from scratch);
- ``il+to``: L_diff + λ_pos L_pos, fine-tuning an ``il`` run (``--init RUN``).

The run directory holds ``config.json``, ``normalizer.safetensors``, ``model.safetensors`` (the
EMA weights: the deployed model), ``metrics.jsonl`` (one JSON object per line), ``loss.png``,
``status.json`` (running / finished / interrupted, and the step) and ``state.safetensors``
(weights, EMA, optimiser: what ``--resume`` continues from, exactly). Every file is written
atomically. The randomness of step s (batch, diffusion steps, noise, dropout) is drawn from
generators seeded by (seed, s), so a resumed run repeats the uninterrupted one bit for bit.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from didp import losses
from didp.atomic import commit, tmp_name, write_json_atomic
from didp.data import DatasetError, Normalizer, WhipDataset, load_meta, theta_frames
from didp.diffusion import DiffusionSchedule
from didp.model import Denoiser, ModelConfig
from didp.policy import (CONFIG_FILE, MODEL_FILE, NORMALIZER_FILE, RUN_FORMAT,
                         RUN_FORMAT_VERSION, Policy, PolicyError, load_weights, read_config,
                         save_weights, space_field)

__all__ = ["PRESETS", "TrainConfig", "TrainError", "main", "train"]

STATE_FILE = "state.safetensors"
METRICS_FILE = "metrics.jsonl"
STATUS_FILE = "status.json"
# Learning space → coordinates per frame. "full": [q1, q2, 18 rope modes] at 51 frames;
# "kinematic": the two joints at 51 frames; "theta": the set points θ (2, 4) as 4 frames of the two
# joints (didp.data.theta_frames), from which the simulator's actuation makes the joint path.
SPACES = {"full": 20, "kinematic": 2, "theta": 2}
THETA_HORIZON = 4  # set points per joint: the θ space's frames
STRATEGIES = ("il", "to", "il+to")


class TrainError(ValueError):
    """A training request that cannot be carried out (says what is wrong and what was expected)."""


# --------------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainConfig:
    """Everything that determines a training run (saved in ``config.json``)."""

    preset: str = "cpu"
    space: str = "full"  # "full" (20 coordinates), "kinematic" (the two joints) or "theta"
    strategy: str = "il"  # "il", "to" or "il+to"
    steps: int = 10_000  # optimiser steps
    batch_size: int = 128  # global batch (split over ranks under torchrun)
    lr: float = 1e-3  # peak learning rate (AdamW)
    warmup_steps: int = 500  # linear warm-up, then cosine decay to lr · min_lr_ratio
    min_lr_ratio: float = 0.05
    weight_decay: float = 1e-3  # on Linear / attention weights only
    beta1: float = 0.9
    beta2: float = 0.95
    grad_clip: float = 1.0  # max global gradient norm
    ema_power: float = 0.75  # EMA decay 1 − (1 + step)^−power, capped at ema_max
    ema_max: float = 0.9999
    lambda_q: float = 1.0  # weight of ‖Q − Q̂0‖² (normalised units)
    lambda_qd: float = 0.1  # weight of ‖Q̇ − dQ̂0/dt‖² (normalised by the spread of Q̇)
    lambda_pos: float = 1.0  # weight of L_pos [m] (to, il+to)
    joint_weight: float = 1.0  # relative weight of the joint rows in ‖Q − Q̂0‖² (1: all equal)
    n_train: int | None = None  # use only the first n training trajectories (None: all)
    val_size: int = 512  # held-out trajectories for the held-out loss (the last of the test split)
    val_goals: int = 128  # held-out goals sampled at each evaluation (predicted + executed distance)
    eval_every: int = 1000  # steps between held-out evaluations
    log_every: int = 50  # steps between lines of metrics.jsonl
    checkpoint_minutes: float = 5.0  # wall time between checkpoints
    seed: int = 0
    model: ModelConfig = field(default_factory=ModelConfig)

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> TrainError:
            return TrainError(f"--{name.replace('_', '-')}: expected {expected}, got "
                              f"{getattr(self, name)!r}")

        if self.preset not in PRESETS:
            raise bad("preset", f"one of {sorted(PRESETS)}")
        if self.space not in SPACES:
            raise bad("space", f"one of {sorted(SPACES)}")
        if self.strategy not in STRATEGIES:
            raise bad("strategy", f"one of {list(STRATEGIES)}")
        if self.strategy != "il" and self.space != "full":
            raise TrainError(f"--strategy {self.strategy}: expected --space full (L_pos needs the "
                             f"rope state, which the {self.space} space does not predict), got "
                             f"--space {self.space}")
        for name in ("steps", "batch_size", "val_size", "val_goals", "eval_every", "log_every"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise bad(name, "an integer >= 1")
        if not isinstance(self.warmup_steps, int) or self.warmup_steps < 0:
            raise bad("warmup_steps", "an integer >= 0")
        if self.n_train is not None and (not isinstance(self.n_train, int) or self.n_train < 1):
            raise bad("n_train", "None or an integer >= 1")
        for name in ("lr", "grad_clip", "checkpoint_minutes"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise bad(name, "a finite number > 0")
        for name in ("weight_decay", "lambda_q", "lambda_qd", "lambda_pos", "joint_weight",
                     "min_lr_ratio"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise bad(name, "a finite number >= 0")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise bad("seed", "an integer >= 0")
        if self.model.dim != SPACES[self.space]:
            raise TrainError(f"model.dim: expected {SPACES[self.space]} for --space {self.space}, "
                             f"got {self.model.dim}")
        if (self.space == "theta") != (self.model.horizon == THETA_HORIZON):
            want = f"{THETA_HORIZON}" if self.space == "theta" else "the frames of the data (51)"
            raise TrainError(f"model.horizon: expected {want} for --space {self.space}, got "
                             f"{self.model.horizon}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["model"] = self.model.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        d["model"] = ModelConfig.from_dict(d["model"])
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise TrainError(f"training config: unknown keys {unknown}")
        return cls(**d)


# Named sizes. Every value is a default that a flag overrides. `finetune` replaces the listed
# values for --strategy il+to, which starts from a trained run and needs far fewer steps; `theta`
# replaces them for --space theta, whose 4-frame samples cost a tenth of a trajectory's
# (docs/training.md measures both).
PRESETS: dict[str, dict[str, Any]] = {
    "tiny": {  # seconds: for tests
        "model": {"n_layer": 1, "n_head": 2, "n_emb": 32},
        "steps": 40, "batch_size": 16, "warmup_steps": 5, "lr": 2e-3, "val_size": 32,
        "val_goals": 8, "eval_every": 20, "log_every": 5, "checkpoint_minutes": 60.0,
        "finetune": {"steps": 20, "warmup_steps": 2, "lr": 5e-4},
    },
    "cpu": {  # the best model the 2-core machine trains in <= 60 min on the paper dataset
        "model": {"n_layer": 4, "n_head": 4, "n_emb": 128, "goal_fourier": 6},
        "steps": 8_000, "batch_size": 128, "warmup_steps": 500, "lr": 1e-3, "val_goals": 256,
        "finetune": {"steps": 1_500, "warmup_steps": 100, "lr": 1e-4},
        "theta": {"steps": 10_000, "batch_size": 512},
    },
    "paper": {  # the paper's size, for a GPU
        "model": {"n_layer": 8, "n_head": 4, "n_emb": 256, "goal_fourier": 6},
        "steps": 100_000, "batch_size": 256, "warmup_steps": 1_000, "lr": 3e-4,
        "finetune": {"steps": 5_000, "warmup_steps": 200, "lr": 5e-5},
    },
}


def config_from_preset(preset: str, space: str = "full", strategy: str = "il",
                       model_overrides: dict[str, Any] | None = None,
                       **overrides: Any) -> TrainConfig:
    """The preset's values, its fine-tuning values for il+to, then ``overrides`` (None ignored)."""
    if preset not in PRESETS:
        raise TrainError(f"--preset: expected one of {sorted(PRESETS)}, got {preset!r}")
    p = {k: v for k, v in PRESETS[preset].items() if k not in ("model", "finetune", "theta")}
    if strategy == "il+to":
        p.update(PRESETS[preset]["finetune"])
    theta = PRESETS[preset].get("theta", {}) if space == "theta" else {}
    p.update({k: v for k, v in theta.items() if k != "model"})
    model = {**PRESETS[preset]["model"], **theta.get("model", {}), "dim": SPACES.get(space, 20),
             **({"horizon": THETA_HORIZON} if space == "theta" else {}),
             **{k: v for k, v in (model_overrides or {}).items() if v is not None}}
    try:
        model_cfg = ModelConfig(**model)
    except (TypeError, ValueError) as e:
        raise TrainError(f"model: {e}") from e
    p.update({k: v for k, v in overrides.items() if v is not None})
    return TrainConfig(preset=preset, space=space, strategy=strategy, model=model_cfg, **p)


def lr_at(cfg: TrainConfig, step: int) -> float:
    """Linear warm-up to ``lr``, then cosine decay to ``lr · min_lr_ratio`` at ``steps``."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    span = max(cfg.steps - cfg.warmup_steps, 1)
    progress = min((step - cfg.warmup_steps) / span, 1.0)
    floor = cfg.lr * cfg.min_lr_ratio
    return floor + (cfg.lr - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))


def ema_decay(cfg: TrainConfig, step: int) -> float:
    """EMA decay after optimiser step ``step`` (0-based): 1 − (1 + step)^−power, in [0, ema_max]."""
    if step <= 0:
        return 0.0
    return min(max(1.0 - (1.0 + step) ** -cfg.ema_power, 0.0), cfg.ema_max)


# --------------------------------------------------------------------------------------------------
# data
# --------------------------------------------------------------------------------------------------


@dataclass
class TrainingData:
    """The train split (and the held-out trajectories) as float32 tensors in memory."""

    q: torch.Tensor  # (n, N, D) normalised (the θ space: θ as frames (n, 4, 2))
    qd: torch.Tensor  # (n, N, D) physical ((n, 0) in the θ space, which has no velocity)
    goal: torch.Tensor  # (n, 3) physical [m]
    val_q: torch.Tensor
    val_qd: torch.Tensor
    val_goal: torch.Tensor
    normalizer: Normalizer
    frame_dt: float
    identity: dict[str, Any]


def dataset_identity(data: str | os.PathLike[str]) -> dict[str, Any]:
    """What a run records about its dataset, and what --init / --resume compare."""
    meta = load_meta(data)
    return {"path": str(data), "model_hash": meta.get("model_hash"),
            "simulator_fingerprint": meta.get("simulator_fingerprint"),
            "seed": meta["config"]["seed"], "n_train": meta["split"]["n_train"]}


def load_training_data(data: str | os.PathLike[str], cfg: TrainConfig,
                       normalizer: Normalizer | None = None) -> TrainingData:
    try:
        train = WhipDataset(data, split="train")
        test = WhipDataset(data, split="test")
    except (DatasetError, FileNotFoundError, OSError) as e:
        raise TrainError(f"--data: expected a dataset made by didp.datagen, got {str(data)!r} "
                         f"({e})") from e
    theta_space = cfg.space == "theta"
    if normalizer is None:
        normalizer = Normalizer.fit(train, fields=("q", "qd", "goal"))
        if theta_space:
            normalizer = normalizer.with_arrays({"theta_frames": theta_frames(train.thetas())})
    d = cfg.model.dim
    n = len(train) if cfg.n_train is None else min(cfg.n_train, len(train))
    if len(test) == 0:
        raise TrainError(f"--data: expected a test split for the held-out loss, {data} has none")
    q_shift, q_scale = normalizer.affine(space_field(cfg.space))

    def load(ds: WhipDataset, lo: int, hi: int) -> tuple[torch.Tensor, ...]:
        if theta_space:
            q = theta_frames(ds.thetas()[lo:hi])
            qd = np.zeros((q.shape[0], 0))
        else:
            q = ds.array("q")[lo:hi, :, :d]
            qd = ds.array("qd")[lo:hi, :, :d]
        g = ds.goals()[lo:hi]
        qn = (q - q_shift[:d]) / q_scale[:d]
        return tuple(torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))
                     for a in (qn, qd, g))

    q, qd, goal = load(train, 0, n)
    v = min(cfg.val_size, len(test))
    val_q, val_qd, val_goal = load(test, len(test) - v, len(test))
    frame_dt = float(train.t[1] - train.t[0])
    ident = dataset_identity(data)
    ident["n_train_used"] = n
    return TrainingData(q, qd, goal, val_q, val_qd, val_goal, normalizer, frame_dt, ident)


# --------------------------------------------------------------------------------------------------
# the objective
# --------------------------------------------------------------------------------------------------


class Objective:
    """The strategy's loss on a batch, every term reported (see the module docstring)."""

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
        g_shift, g_scale = normalizer.affine("goal")
        self.g_shift = torch.as_tensor(g_shift, dtype=torch.float32, device=device)
        self.g_scale = torch.as_tensor(g_scale, dtype=torch.float32, device=device)
        w = torch.ones(d, dtype=torch.float32, device=device)
        w[:2] = cfg.joint_weight
        self.row_weight = None if cfg.joint_weight == 1.0 else w
        self.schedule = DiffusionSchedule(100)

    def normalize_goal(self, goal: torch.Tensor) -> torch.Tensor:
        return (goal - self.g_shift) / self.g_scale

    def physical(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.q_scale + self.q_shift

    def __call__(self, model: torch.nn.Module, x0: torch.Tensor, qd: torch.Tensor,
                 goal: torch.Tensor, t: torch.Tensor, noise: torch.Tensor,
                 drop: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float]]:
        cfg = self.cfg
        x_t = self.schedule.add_noise(x0, noise, t)
        x0_hat = model(x_t, t, self.normalize_goal(goal), drop)
        terms: dict[str, torch.Tensor] = {}
        if cfg.strategy in ("il", "il+to"):
            terms["loss_q"] = losses.trajectory_loss(x0_hat, x0, self.row_weight)
            if self.has_velocity:
                terms["loss_qd"] = losses.velocity_loss(self.physical(x0_hat), qd, self.h,
                                                        self.qd_scale)
        if cfg.strategy in ("to", "il+to"):
            q_final = self.physical(x0_hat[:, -1, :])
            dist = losses.tip_distance(q_final, goal)
            # Predictions made without the goal (classifier-free guidance) have no goal to reach.
            keep = torch.ones_like(dist) if drop is None else (~drop).to(dist)
            terms["loss_pos"] = (dist * keep).sum() / keep.sum().clamp(min=1.0)
        total = (cfg.lambda_q * terms.get("loss_q", 0.0) + cfg.lambda_qd * terms.get("loss_qd", 0.0)
                 + cfg.lambda_pos * terms.get("loss_pos", 0.0))
        assert isinstance(total, torch.Tensor)
        return total, {k: float(v.detach()) for k, v in terms.items()}


# --------------------------------------------------------------------------------------------------
# randomness: every step's draws come from generators seeded by (seed, step)
# --------------------------------------------------------------------------------------------------


def _generator(*key: int) -> torch.Generator:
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
        out = []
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


# --------------------------------------------------------------------------------------------------
# state: the run directory
# --------------------------------------------------------------------------------------------------


def _flatten_optimizer(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = opt.state_dict()
    tensors = {}
    for idx, st in sd["state"].items():
        for k, v in st.items():
            tensors[f"opt.{idx}.{k}"] = torch.as_tensor(v).detach().cpu().contiguous()
    return tensors, {"param_groups": sd["param_groups"]}


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], groups: dict[str, Any]) -> dict[str, Any]:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, v in tensors.items():
        _, idx, name = key.split(".", 2)
        state.setdefault(int(idx), {})[name] = v
    return {"state": state, "param_groups": groups["param_groups"]}


def save_state(path: Path, step: int, model: Denoiser, ema: Denoiser,
               opt: torch.optim.Optimizer, extra: dict[str, Any]) -> None:
    """One file with everything ``--resume`` needs (atomic: it is old or new, never half)."""
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    tensors.update({f"ema.{k}": v.detach().cpu().contiguous() for k, v in ema.state_dict().items()})
    opt_tensors, opt_meta = _flatten_optimizer(opt)
    tensors.update(opt_tensors)
    meta = {"didp.train_state": json.dumps({"step": step, "optimizer": opt_meta, **extra})}
    tmp = tmp_name(path)
    save_file(tensors, str(tmp), metadata=meta)
    commit(tmp, path)


def load_state(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    try:
        with safe_open(str(path), framework="pt") as f:
            tensors = {k: f.get_tensor(k) for k in f.keys()}
            meta = json.loads((f.metadata() or {})["didp.train_state"])
    except Exception as e:
        raise TrainError(f"{path}: expected a training state written by didp.train, got a "
                         f"damaged or foreign file ({e})") from e
    return tensors, meta


def write_status(run: Path, state: str, step: int, steps: int, **extra: Any) -> None:
    write_json_atomic(run / STATUS_FILE, {"state": state, "step": step, "steps": steps,
                                          "pid": os.getpid(), "updated": time.time(), **extra})


def read_metrics_lines(run: Path, up_to_step: int) -> list[str]:
    """The lines of metrics.jsonl with step <= up_to_step (a torn last line is dropped)."""
    p = run / METRICS_FILE
    if not p.exists():
        return []
    keep = []
    for line in p.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if rec.get("step", math.inf) <= up_to_step:
            keep.append(line)
    return keep


def plot_losses(run: Path) -> None:
    """loss.png from metrics.jsonl: train and held-out loss against step, and held-out distances."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = [json.loads(x) for x in read_metrics_lines(run, 1 << 62)]
    if not recs:
        return
    train = [r for r in recs if "loss" in r]
    val = [r for r in recs if "val_loss" in r]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    ax = axes[0]
    ax.semilogy([r["step"] for r in train], [r["loss"] for r in train], lw=0.8, label="train loss")
    if val:
        ax.semilogy([r["step"] for r in val], [r["val_loss"] for r in val], "o-", ms=3,
                    label="held-out loss (EMA)")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.legend()
    ax.grid(alpha=0.3)
    ax = axes[1]
    if val and "val_predicted_mean_m" in val[0]:
        steps = [r["step"] for r in val]
        ax.plot(steps, [1e3 * r["val_predicted_mean_m"] for r in val], "o-", ms=3,
                label="predicted ‖FK(Q̂) − goal‖")
        if "val_executed_mean_m" in val[0]:
            ax.plot(steps, [1e3 * r["val_executed_mean_m"] for r in val], "s-", ms=3,
                    label="executed ‖tip_sim − goal‖")
        ax.set_ylabel("mean distance on held-out goals [mm]")
        ax.legend()
    elif val and "val_executed_mean_m" in val[0]:
        ax.plot([r["step"] for r in val], [1e3 * r["val_executed_mean_m"] for r in val], "s-",
                ms=3, label="executed ‖tip_sim − goal‖")
        ax.set_ylabel("mean distance on held-out goals [mm]")
        ax.legend()
    ax.set_xlabel("step")
    ax.grid(alpha=0.3)
    fig.suptitle(run.name)
    fig.tight_layout()
    tmp = tmp_name(run / "loss.png")
    fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    commit(tmp, run / "loss.png")


# --------------------------------------------------------------------------------------------------
# held-out evaluation
# --------------------------------------------------------------------------------------------------


def _heldout(cfg: TrainConfig, ema: Denoiser, objective: Objective, data: TrainingData,
             device: torch.device, threads: int | None) -> dict[str, float]:
    """Held-out loss (fixed diffusion steps and noise) and the predicted / executed distances of
    10-step DDIM samples for the first ``val_goals`` held-out goals."""
    from didp.metrics import execute_joint_paths, execute_thetas

    ema.eval()
    out: dict[str, float] = {}
    with torch.no_grad():
        n = data.val_q.shape[0]
        g = _generator(cfg.seed, 3)
        t = torch.randint(0, 100, (n,), generator=g).to(device)
        noise = torch.randn(data.val_q.shape, generator=g).to(device)
        totals: dict[str, float] = {}
        loss_sum = 0.0
        for lo in range(0, n, 256):
            sl = slice(lo, min(lo + 256, n))
            loss, terms = objective(ema, data.val_q[sl].to(device), data.val_qd[sl].to(device),
                                    data.val_goal[sl].to(device), t[sl], noise[sl])
            w = (sl.stop - sl.start) / n
            loss_sum += float(loss) * w
            for k, v in terms.items():
                totals[k] = totals.get(k, 0.0) + v * w
        out["val_loss"] = loss_sum
        out.update({f"val_{k}": v for k, v in totals.items()})
        # Sampled trajectories: what the policy would output for these goals.
        m = min(cfg.val_goals, n)
        goals = data.val_goal[:m]
        policy = Policy(ema, data.normalizer, {"frame_dt": data.frame_dt, "n_train_steps": 100,
                                               "space": cfg.space}, device)
        scales = [1.0] + (list(GUIDANCE_PROBES) if cfg.model.p_uncond > 0 else [])
        for scale in scales:
            with warnings.catch_warnings():  # held-out goals may lie a little outside the
                # training goals' box: that is what a held-out set is for, not news
                warnings.filterwarnings("ignore", message=".*outside the goals this policy")
                q = policy.sample(goals.numpy().astype(np.float64), ddim_steps=10,
                                  seed=cfg.seed, guidance=scale)
            suffix = "" if scale == 1.0 else f"_g{scale:g}"
            if cfg.space == "full":
                tip = losses.tip_distance(torch.from_numpy(q[:, -1]), goals.double()).numpy()
                out[f"val_predicted_mean_m{suffix}"] = float(np.mean(tip))
            if cfg.space == "theta":  # the policy's output is θ (B, 2, 4)
                tips, ok = execute_thetas(q, threads=threads)
            else:
                tips, ok = execute_joint_paths(q[:, :, :2], data.frame_dt, threads=threads)
            dist = np.linalg.norm(tips - goals.numpy(), axis=1)
            out[f"val_executed_mean_m{suffix}"] = (float(np.nanmean(dist)) if ok.any()
                                                   else float("nan"))
            out[f"val_diverged{suffix}"] = int((~ok).sum())
    return out


# Classifier-free guidance scales also sampled at every held-out evaluation of a model trained
# with p_uncond > 0 (scale 1 is the plain conditional model).
GUIDANCE_PROBES = (2.0, 3.0)


# --------------------------------------------------------------------------------------------------
# the loop
# --------------------------------------------------------------------------------------------------


@dataclass
class Runtime:
    """How a run is executed; none of it changes the result (not compared on --resume)."""

    device: str = "auto"
    threads: int | None = None
    progress: bool = True
    stop_after: int | None = None  # stop (as if interrupted) after this many steps this session
    time_limit_minutes: float | None = None  # stop (resumably) after this much wall time


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise TrainError("--device: expected a machine with CUDA for 'cuda', got none "
                         "(use --device cpu or auto)")
    if name not in ("cpu", "cuda"):
        raise TrainError(f"--device: expected auto, cpu or cuda, got {name!r}")
    return torch.device(name)


def _dist_info() -> tuple[int, int, int]:
    """(rank, world size, local rank) from torchrun's environment (0, 1, 0 without it)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0"))


def _compare_configs(old: dict[str, Any], new: dict[str, Any], what: str) -> None:
    diffs = []
    for k in sorted(set(old) | set(new)):
        if old.get(k) != new.get(k):
            diffs.append(f"{k}: {old.get(k)!r} in the run, {new.get(k)!r} now")
    if diffs:
        raise TrainError(f"{what}: expected the same settings, but " + "; ".join(diffs))


def _check_init(init: Path, cfg: TrainConfig, identity: dict[str, Any]) -> dict[str, Any]:
    """The --init run's config, after checking that it can be fine-tuned into ``cfg``."""
    try:
        init_cfg = read_config(init)
    except PolicyError as e:
        raise TrainError(f"--init: {e}") from e
    problems = []
    if init_cfg.get("space") != cfg.space:
        problems.append(f"space {init_cfg.get('space')!r} there, {cfg.space!r} here")
    if init_cfg.get("model") != cfg.model.to_dict():
        problems.append(f"model {init_cfg.get('model')} there, {cfg.model.to_dict()} here")
    theirs = init_cfg.get("dataset", {})
    for k in ("model_hash", "simulator_fingerprint"):
        if theirs.get(k) != identity.get(k):
            problems.append(f"dataset {k} {theirs.get(k)!r} there, {identity.get(k)!r} here")
    for f in (MODEL_FILE, NORMALIZER_FILE):
        if not (init / f).is_file():
            problems.append(f"{f} missing")
    if problems:
        raise TrainError(f"--init {init}: expected a run of the same space, model and dataset "
                         "model, but " + "; ".join(problems))
    return init_cfg


def train_step(cfg: TrainConfig, step: int, model: Denoiser, ddp_model: torch.nn.Module,
               ema: Denoiser, opt: torch.optim.Optimizer, objective: Objective, x0: torch.Tensor,
               qd: torch.Tensor, goal: torch.Tensor, t: torch.Tensor, noise: torch.Tensor,
               drop: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float], float]:
    """One optimiser step (learning rate of ``step``, clipped gradients) and the EMA update;
    returns (loss, its terms, the gradient norm before clipping)."""
    for group in opt.param_groups:
        group["lr"] = lr_at(cfg, step)
    loss, terms = objective(ddp_model, x0, qd, goal, t, noise, drop)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip))
    opt.step()
    decay = ema_decay(cfg, step)
    with torch.no_grad():
        for pe, pm in zip(ema.parameters(), model.parameters()):
            pe.mul_(decay).add_(pm.detach(), alpha=1.0 - decay)
    return loss, terms, grad_norm


def measure_throughput(model_cfg: ModelConfig, batch_size: int, steps: int = 20,
                       warmup: int = 3) -> float:
    """Training samples per second of the il objective for a model size, on synthetic
    trajectories of the benchmark's shape (the cost does not depend on the values)."""
    d, n = model_cfg.dim, model_cfg.horizon
    stats = {f: {"mean": np.zeros(k), "std": np.ones(k), "min": -np.ones(k), "max": np.ones(k)}
             for f, k in (("q", 20), ("qd", 20), ("goal", 3), ("theta_frames", 2))}
    space = "theta" if n == THETA_HORIZON else ("full" if d == 20 else "kinematic")
    cfg = TrainConfig(preset="cpu", space=space, model=model_cfg, batch_size=batch_size)
    objective = Objective(cfg, Normalizer(stats), 0.01, torch.device("cpu"))
    torch.manual_seed(0)
    model, ema = Denoiser(model_cfg), Denoiser(model_cfg)
    ema.requires_grad_(False)
    opt = torch.optim.AdamW(model.optimizer_groups(cfg.weight_decay), lr=cfg.lr)
    x0 = torch.randn(batch_size, n, d)
    qd = torch.randn(batch_size, n, d) if space != "theta" else torch.zeros(batch_size, 0)
    goal = torch.randn(batch_size, 3)
    t0 = 0.0
    for k in range(warmup + steps):
        if k == warmup:
            t0 = time.perf_counter()
        t, noise, drop = step_draws(cfg, k, (batch_size, n, d))
        train_step(cfg, k, model, model, ema, opt, objective, x0, qd, goal, t, noise, drop)
    return steps * batch_size / (time.perf_counter() - t0)


def weight_hash(model: torch.nn.Module) -> str:
    """sha256 of a module's parameters' bytes (in state-dict order)."""
    import hashlib

    h = hashlib.sha256()
    for v in model.state_dict().values():
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def _gather_weight_hashes(model: torch.nn.Module, world: int) -> list[str]:
    """Every rank's weight hash (DDP keeps the ranks' weights identical; this checks it)."""
    import torch.distributed as dist

    hashes: list[Any] = [None] * world
    dist.all_gather_object(hashes, weight_hash(model))
    return [str(x) for x in hashes]


def train(data: str | os.PathLike[str] | None, out: str | os.PathLike[str], cfg: TrainConfig | None,
          *, init: str | os.PathLike[str] | None = None, resume: bool = False,
          runtime: Runtime | None = None) -> dict[str, Any]:
    """Train (or resume) a run in ``out``; returns the final status. See the module docstring."""
    rt = runtime or Runtime()
    run = Path(out)
    rank, world, local_rank = _dist_info()
    device = _device(rt.device)
    if device.type == "cuda":
        device = torch.device("cuda", local_rank)
        torch.cuda.set_device(device)
    if rt.threads is not None:
        torch.set_num_threads(rt.threads)

    if resume:
        try:
            recorded = read_config(run)
        except PolicyError as e:
            raise TrainError(f"--resume: {e}") from e
        if not (run / STATE_FILE).is_file():
            raise TrainError(f"--resume: expected {run / STATE_FILE} (written at every "
                             "checkpoint), got none; the run never reached its first checkpoint")
        rec_cfg = TrainConfig.from_dict(recorded["training"])
        if cfg is not None:
            _compare_configs(rec_cfg.to_dict(), cfg.to_dict(), f"--resume {run}")
        cfg = rec_cfg
        data = data or recorded["dataset"]["path"]
        init = recorded.get("init")
        normalizer = Normalizer.load(run / NORMALIZER_FILE)
    else:
        if cfg is None or data is None:
            raise TrainError("--data: expected a dataset directory for a new run, got none")
        if (run / CONFIG_FILE).exists() or (run / STATE_FILE).exists():
            raise TrainError(f"--out: expected a new run directory, got {run}, which holds a run "
                             "(continue it with --resume, or choose another --out)")
        if cfg.strategy == "il+to" and init is None:
            raise TrainError("--init: expected an il run to fine-tune for --strategy il+to, got none")
        if cfg.strategy != "il+to" and init is not None:
            raise TrainError(f"--init: expected none for --strategy {cfg.strategy} (only il+to "
                             f"fine-tunes a run), got {init}")
        normalizer = None
        if init is not None:
            _check_init(Path(init), cfg, dataset_identity(data))
            normalizer = Normalizer.load(Path(init) / NORMALIZER_FILE)
    assert cfg is not None and data is not None
    if cfg.batch_size % world:
        raise TrainError(f"--batch-size: expected a multiple of the {world} ranks, got "
                         f"{cfg.batch_size}")

    td = load_training_data(data, cfg, normalizer)
    if resume:
        _compare_configs({k: recorded["dataset"].get(k) for k in ("model_hash", "simulator_fingerprint")},
                         {k: td.identity.get(k) for k in ("model_hash", "simulator_fingerprint")},
                         f"--resume {run} (dataset)")
    objective = Objective(cfg, td.normalizer, td.frame_dt, device)

    torch.manual_seed(cfg.seed)
    model = Denoiser(cfg.model)
    if init is not None:
        load_weights(model, Path(init) / MODEL_FILE)
    model.to(device)
    ema = Denoiser(cfg.model).to(device)
    ema.load_state_dict(model.state_dict())
    ema.requires_grad_(False)
    opt = torch.optim.AdamW(model.optimizer_groups(cfg.weight_decay), lr=cfg.lr,
                            betas=(cfg.beta1, cfg.beta2))
    step = 0
    elapsed_before = 0.0
    if resume:
        tensors, meta = load_state(run / STATE_FILE)
        model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
        ema.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("ema.")})
        opt.load_state_dict(_unflatten_optimizer(
            {k: v for k, v in tensors.items() if k.startswith("opt.")}, meta["optimizer"]))
        step = int(meta["step"])
        elapsed_before = float(meta.get("elapsed_s", 0.0))

    ddp_model: torch.nn.Module = model
    if world > 1:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        ddp_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)

    is_main = rank == 0
    config_doc = {
        "format": RUN_FORMAT, "format_version": RUN_FORMAT_VERSION, "space": cfg.space,
        "strategy": cfg.strategy, "model": cfg.model.to_dict(), "training": cfg.to_dict(),
        "dataset": td.identity, "init": None if init is None else str(init),
        "frame_dt": td.frame_dt, "n_train_steps": 100, "horizon": cfg.model.horizon,
        "n_parameters": model.n_parameters(), "world_size": world,
        "velocity_floor": None,
    }
    if is_main:
        run.mkdir(parents=True, exist_ok=True)
        floor = None
        if objective.has_velocity:
            with torch.no_grad():
                phys = td.q[:2048].to(device) * objective.q_scale + objective.q_shift
                floor = losses.velocity_floor(phys, td.qd[:2048].to(device), td.frame_dt,
                                              objective.qd_scale)
        config_doc["velocity_floor"] = floor
        if not resume:
            td.normalizer.save(run / NORMALIZER_FILE)
            write_json_atomic(run / CONFIG_FILE, config_doc)
            if (run / METRICS_FILE).exists():
                (run / METRICS_FILE).unlink()
        else:
            kept = read_metrics_lines(run, step)
            tmp = tmp_name(run / METRICS_FILE)
            tmp.write_text("".join(x + "\n" for x in kept), encoding="utf-8")
            commit(tmp, run / METRICS_FILE)
        print(f"[train] {run}: {cfg.space}/{cfg.strategy}, preset {cfg.preset}, "
              f"{model.n_parameters():,} parameters, {td.q.shape[0]:,} trajectories, "
              f"batch {cfg.batch_size}, steps {step} → {cfg.steps}, device {device}, "
              f"{torch.get_num_threads()} threads, world {world}", flush=True)
        if floor is not None:
            print(f"[train] floor of the Q̇ term (true Q against its own Q̇, "
                  f"{min(2048, td.q.shape[0])} trajectories): {floor:.3e}", flush=True)

    order = BatchOrder(td.q.shape[0], cfg.batch_size, cfg.seed)
    shape = (cfg.batch_size, cfg.model.horizon, cfg.model.dim)
    stopped = {"signal": None}

    def on_signal(signum: int, _frame: Any) -> None:
        stopped["signal"] = signum

    old_handlers = {}
    for s in (signal.SIGINT, signal.SIGTERM):
        try:
            old_handlers[s] = signal.signal(s, on_signal)
        except ValueError:  # not the main thread
            pass

    def checkpoint(state: str, **extra: Any) -> None:
        if not is_main:
            return
        save_state(run / STATE_FILE, step, model, ema, opt,
                   {"elapsed_s": elapsed_before + time.time() - t_start})
        save_weights(ema, run / MODEL_FILE)
        write_status(run, state, step, cfg.steps,
                     elapsed_s=round(elapsed_before + time.time() - t_start, 1), **extra)
        plot_losses(run)

    t_start = time.time()
    last_ckpt = t_start
    session_steps = 0
    metrics_f = open(run / METRICS_FILE, "a", encoding="utf-8") if is_main else None
    if is_main:
        write_status(run, "running", step, cfg.steps)
    bar = None
    if is_main and rt.progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=step, desc="train", unit="step", dynamic_ncols=True,
                   mininterval=2.0)
    if is_main and step == 0:
        # The starting point of the learning curve: step 0's batch and the held-out set, untrained.
        with torch.no_grad():
            idx = order.indices(0)
            t0, noise0, drop0 = step_draws(cfg, 0, shape)
            loss0, terms0 = objective(model, td.q[idx].to(device), td.qd[idx].to(device),
                                      td.goal[idx].to(device), t0.to(device), noise0.to(device),
                                      None if drop0 is None else drop0.to(device))
        rec0 = {"step": 0, "loss": float(loss0), **terms0, "lr": 0.0, "elapsed_s": 0.0,
                **_heldout(cfg, ema, objective, td, device, rt.threads)}
        assert metrics_f is not None
        metrics_f.write(json.dumps(rec0) + "\n")
        metrics_f.flush()
    window_t, window_n, eval_time = time.time(), 0, 0.0
    final_state = "finished"
    try:
        while step < cfg.steps:
            want_stop = stopped["signal"] is not None or (rt.stop_after is not None
                                                          and session_steps >= rt.stop_after) or (
                rt.time_limit_minutes is not None
                and time.time() - t_start > 60 * rt.time_limit_minutes)
            if world > 1:  # a signal or the clock reaches one rank: all stop at the same step
                import torch.distributed as dist

                flag = torch.tensor([float(want_stop)], device=device)
                dist.all_reduce(flag, op=dist.ReduceOp.MAX)
                want_stop = bool(flag.item())
            if want_stop:
                final_state = "interrupted"
                break
            model.train()
            idx = order.indices(step)
            t_all, noise_all, drop_all = step_draws(cfg, step, shape)
            mine = slice(rank, None, world)
            idx, t, noise = idx[mine], t_all[mine].to(device), noise_all[mine].to(device)
            drop = None if drop_all is None else drop_all[mine].to(device)
            x0, qd, goal = (td.q[idx].to(device), td.qd[idx].to(device), td.goal[idx].to(device))
            torch.manual_seed(_generator(cfg.seed, 4, step).initial_seed())  # dropout
            loss, terms, grad_norm = train_step(cfg, step, model, ddp_model, ema, opt, objective,
                                                x0, qd, goal, t, noise, drop)
            step += 1
            session_steps += 1
            window_n += cfg.batch_size
            if is_main and (step % cfg.log_every == 0 or step == cfg.steps):
                now = time.time()
                rate = window_n / max(now - window_t - eval_time, 1e-9)
                rec = {"step": step, "loss": float(loss.detach()), **terms,
                       "lr": lr_at(cfg, step - 1), "grad_norm": grad_norm,
                       "samples_per_s": round(rate, 1),
                       "elapsed_s": round(elapsed_before + now - t_start, 2)}
                window_t, window_n, eval_time = now, 0, 0.0
                if step % cfg.eval_every == 0 or step == cfg.steps:
                    t0 = time.time()
                    rec.update(_heldout(cfg, ema, objective, td, device, rt.threads))
                    eval_time = time.time() - t0
                assert metrics_f is not None
                metrics_f.write(json.dumps(rec) + "\n")
                metrics_f.flush()
                if bar is not None:
                    post = {"loss": f"{rec['loss']:.4f}", "samples/s": f"{rate:.0f}"}
                    if "val_executed_mean_m" in rec:
                        post["exec_mm"] = f"{1e3 * rec['val_executed_mean_m']:.0f}"
                    bar.set_postfix(post, refresh=False)
            if bar is not None:
                bar.update(1)
            if time.time() - last_ckpt > 60 * cfg.checkpoint_minutes and step < cfg.steps:
                checkpoint("running")
                last_ckpt = time.time()
    except BaseException:
        final_state = "interrupted"
        if metrics_f is not None:
            metrics_f.close()
            metrics_f = None
        checkpoint("interrupted")
        raise
    finally:
        if bar is not None:
            bar.close()
        if metrics_f is not None:
            metrics_f.close()
        for s, h in old_handlers.items():
            signal.signal(s, h)
    status = {"state": final_state, "step": step, "steps": cfg.steps,
              "elapsed_s": elapsed_before + time.time() - t_start}
    if world > 1:
        status["rank_weight_hashes"] = _gather_weight_hashes(model, world)
    checkpoint(final_state, **{k: v for k, v in status.items() if k == "rank_weight_hashes"})
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
    if is_main:
        print(f"[train] {final_state} at step {step}/{cfg.steps} after "
              f"{status['elapsed_s'] / 60:.1f} min; deployed EMA weights in {run / MODEL_FILE}",
              flush=True)
    return status


# --------------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m didp.train", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", help="dataset directory (python -m didp.datagen); not needed with --resume")
    p.add_argument("--out", required=True, help="run directory (new, or the run to --resume)")
    p.add_argument("--preset", choices=sorted(PRESETS), default=None, help="sizes (default cpu)")
    p.add_argument("--space", choices=sorted(SPACES), default="full")
    p.add_argument("--strategy", choices=list(STRATEGIES), default="il")
    p.add_argument("--init", default=None, help="an il run to fine-tune (--strategy il+to)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    p.add_argument("--steps", type=int)
    p.add_argument("--batch-size", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--warmup-steps", type=int)
    p.add_argument("--min-lr-ratio", type=float)
    p.add_argument("--weight-decay", type=float)
    p.add_argument("--grad-clip", type=float)
    p.add_argument("--lambda-q", type=float, help="weight of ‖Q − Q̂0‖² (default 1)")
    p.add_argument("--lambda-qd", type=float, help="weight of ‖Q̇ − dQ̂0/dt‖² (default 0.1)")
    p.add_argument("--lambda-pos", type=float, help="weight of L_pos in metres (default 1)")
    p.add_argument("--joint-weight", type=float, help="relative weight of the joint rows (default 1)")
    p.add_argument("--n-train", type=int, help="use only the first N training trajectories")
    p.add_argument("--val-size", type=int)
    p.add_argument("--val-goals", type=int)
    p.add_argument("--eval-every", type=int)
    p.add_argument("--log-every", type=int)
    p.add_argument("--checkpoint-minutes", type=float)
    p.add_argument("--seed", type=int)
    m = p.add_argument_group("model (defaults from the preset)")
    m.add_argument("--n-layer", type=int)
    m.add_argument("--n-head", type=int)
    m.add_argument("--n-emb", type=int)
    m.add_argument("--p-drop-emb", type=float)
    m.add_argument("--p-drop-attn", type=float)
    m.add_argument("--goal-fourier", type=int)
    m.add_argument("--cond-in-frames", type=int, choices=(0, 1))
    m.add_argument("--film", type=int, choices=(0, 1),
                   help="FiLM the frame tokens by time + goal before every layer (default 0)")
    m.add_argument("--p-uncond", type=float, help="share of goals dropped in training "
                   "(classifier-free guidance; default 0)")
    r = p.add_argument_group("runtime (never changes the result)")
    r.add_argument("--device", default="auto", help="auto (default), cpu or cuda")
    r.add_argument("--threads", type=int, default=None, help="torch and simulator threads")
    r.add_argument("--stop-after", type=int, default=None,
                   help="stop resumably after this many steps of this session")
    r.add_argument("--time-limit", type=float, default=None,
                   help="stop resumably after this many minutes")
    r.add_argument("--no-progress", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.threads is not None and args.threads < 1:
        print(f"error: --threads: expected an integer >= 1, got {args.threads}", file=sys.stderr)
        return 2
    rt = Runtime(device=args.device, threads=args.threads, progress=not args.no_progress,
                 stop_after=args.stop_after, time_limit_minutes=args.time_limit)
    model_over = {"n_layer": args.n_layer, "n_head": args.n_head, "n_emb": args.n_emb,
                  "p_drop_emb": args.p_drop_emb, "p_drop_attn": args.p_drop_attn,
                  "goal_fourier": args.goal_fourier, "p_uncond": args.p_uncond,
                  "cond_in_frames": None if args.cond_in_frames is None else bool(args.cond_in_frames),
                  "film": None if args.film is None else bool(args.film)}
    over = {k: getattr(args, k) for k in (
        "steps", "batch_size", "lr", "warmup_steps", "min_lr_ratio", "weight_decay", "grad_clip",
        "lambda_q", "lambda_qd", "lambda_pos", "joint_weight", "n_train", "val_size", "val_goals",
        "eval_every", "log_every", "checkpoint_minutes", "seed")}
    try:
        if args.resume:
            given = [k for k, v in {**over, **model_over}.items() if v is not None]
            given += [k for k in ("preset", "init") if getattr(args, k) is not None]
            if given:
                raise TrainError(f"--resume: expected no settings (the run's own are used), got "
                                 f"{', '.join('--' + g.replace('_', '-') for g in given)}")
            train(args.data, args.out, None, resume=True, runtime=rt)
        else:
            cfg = config_from_preset(args.preset or "cpu", args.space, args.strategy,
                                     model_overrides=model_over, **over)
            train(args.data, args.out, cfg, init=args.init, runtime=rt)
    except (TrainError, PolicyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
