"""What determines a training run: `TrainConfig` (saved in config.json), the named sizes
`PRESETS`, the learning-rate schedule `lr_at` and the EMA decay `ema_decay`, the learning spaces
and strategies, and `TrainError`, the error of a request that cannot be carried out."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from didp.model import ModelConfig

# Learning space → coordinates per frame. "full": [q1, q2, 18 rope modes] at 51 frames;
# "kinematic": the two joints at 51 frames; "theta": the set points θ (2, 4) as 4 frames of the two
# joints (didp.data.theta_frames), from which the simulator's actuation makes the joint path.
SPACES = {"full": 20, "kinematic": 2, "theta": 2}
THETA_HORIZON = 4  # set points per joint: the θ space's frames
STRATEGIES = ("il", "to", "il+to")


class TrainError(ValueError):
    """A training request that cannot be carried out (says what is wrong and what was expected)."""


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
    # weight of the tip-metric loss ‖J (θ̂ − θ)‖² / σ_goal² (losses.tip_metric_loss, in units of
    # the goals' variance): the imitation error as the rope tip sees it, to first order. Needs a
    # dataset with a Jacobian layer (python -m didp.datagen … --jacobians) and --strategy il;
    # with it, lambda_q is the ridge that holds the directions the tip does not see.
    lambda_tip: float = 0.0
    # weigh each sample's tip-metric term by ᾱ_t, its noise level's signal fraction (1 at the
    # clean end, 0 at pure noise): the per-sample weights J of the tip metric move the optimal
    # x̂0 off the posterior mean E[x0 | x_t] that DDIM assumes, most where the noise is large
    tip_signal_weighted: bool = False
    joint_weight: float = 1.0  # relative weight of the joint rows in ‖Q − Q̂0‖² (1: all equal)
    n_train: int | None = None  # use only the first n training trajectories (None: all)
    val_size: int = 512  # held-out trajectories for the held-out loss (the last of the test split)
    val_goals: int = 128  # held-out goals sampled at each evaluation (predicted, executed distance)
    eval_every: int = 1000  # steps between held-out evaluations
    log_every: int = 50  # steps between lines of metrics.jsonl
    checkpoint_minutes: float = 5.0  # wall time between checkpoints
    seed: int = 0
    # condition on each trajectory's rope (didp.ropes.rope_features) besides its goal: needs a
    # rope-family dataset (python -m didp.datagen --preset ropes), --strategy il and a model
    # goal_dim of 6
    rope_condition: bool = False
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
        if not isinstance(self.rope_condition, bool):
            raise bad("rope_condition", "0 or 1")
        if self.rope_condition and self.strategy != "il":
            raise TrainError(f"--rope-condition: expected --strategy il (L_pos would need each "
                             f"sample's rope in the kinematics), got --strategy {self.strategy}")
        if self.model.goal_dim != 3 + 3 * self.rope_condition:
            raise TrainError(f"model.goal_dim: expected {3 + 3 * self.rope_condition} (the goal"
                             f"{' and the rope features' if self.rope_condition else ''}), got "
                             f"{self.model.goal_dim}")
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
        if not isinstance(self.tip_signal_weighted, bool):
            raise bad("tip_signal_weighted", "0 or 1")
        if self.tip_signal_weighted and not self.lambda_tip:
            raise TrainError("--tip-signal-weighted 1: expected --lambda-tip > 0 (it weighs the "
                             "tip-metric term), got --lambda-tip 0")
        if self.lambda_tip and self.strategy != "il":
            raise TrainError(f"--lambda-tip: expected --strategy il (an imitation loss), got "
                             f"--strategy {self.strategy}")
        for name in ("weight_decay", "lambda_q", "lambda_qd", "lambda_pos", "lambda_tip",
                     "joint_weight", "min_lr_ratio"):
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
    goal_dim = 6 if overrides.get("rope_condition") else 3  # the goal, then the rope's features
    model = {**PRESETS[preset]["model"], **theta.get("model", {}), "dim": SPACES.get(space, 20),
             "goal_dim": goal_dim,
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
