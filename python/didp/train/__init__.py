"""Train the DIDP policy: ``python -m didp.train``.

::

    python -m didp.train --data data/whip-paper --out runs/full-il      # cpu preset, full/IL
    python -m didp.train --data data/whip-paper --out runs/kin-il --space kinematic
    python -m didp.train --data data/whip-paper --out runs/theta-il --space theta
    python -m didp.train --data data/whip-paper --out runs/full-to --strategy to
    python -m didp.train --data data/whip-paper --out runs/full-ilto --strategy il+to \\
        --init runs/full-il
    python -m didp.train --out runs/full-il --resume                    # continue after a stop
    torchrun --nproc_per_node 2 -m didp.train --data … --out …         # DistributedDataParallel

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

The modules (the names below are importable from `didp.train` itself, loaded when first used):

- `config`: `TrainConfig`, `PRESETS`, `config_from_preset`, the schedules, `TrainError`;
- `rundir`: the run directory's files, read and written (imports neither torch nor the loop);
- `data`: the training data in memory; `objective`: the loss, `train_step` and the per-step
  randomness; `heldout`: the held-out evaluation;
- `start`: the request checked, the model built or restored; `loop`: `train`, `Runtime`,
  `measure_throughput`; `cli`: `main`.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

# Public name → the module that defines it (imported on first use, PEP 562), so that importing
# `didp.train.rundir` or `didp.train.config` does not import the training loop.
_MODULES = {
    "config": ("PRESETS", "SPACES", "STRATEGIES", "THETA_HORIZON", "TrainConfig", "TrainError",
               "config_from_preset", "ema_decay", "lr_at"),
    "rundir": ("LOSS_PLOT_FILE", "METRICS_FILE", "STATE_FILE", "STATUS_FILE", "load_state",
               "plot_losses", "read_metrics_lines", "restore_state", "save_state",
               "truncate_metrics", "weight_hash", "write_status"),
    "data": ("TrainingData", "dataset_identity", "load_training_data"),
    "objective": ("BatchOrder", "Objective", "heldout_draws", "seed_dropout", "step_draws",
                  "train_step"),
    "heldout": ("GUIDANCE_PROBES", "evaluate_heldout"),
    "start": ("Request", "build_model", "load_request_data", "resolve_request"),
    "loop": ("Runtime", "measure_throughput", "train"),
    "cli": ("main",),
}
_WHERE = {name: module for module, names in _MODULES.items() for name in names}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'didp.train' has no attribute {name!r}")
    value = getattr(import_module(f"didp.train.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
