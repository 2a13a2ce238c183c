"""What a run starts from: the request checked (a new run, a fine-tuning of an ``--init`` run, or
a ``--resume`` of the run's recorded config), its training data, and the model, its EMA and the
optimiser, built from the seed (and the ``--init`` weights) or restored from state.safetensors.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from didp.data import Normalizer
from didp.model import Denoiser
from didp.policy import (CONFIG_FILE, MODEL_FILE, NORMALIZER_FILE, PolicyError, load_weights,
                         read_config)
from didp.train.config import TrainConfig, TrainError
from didp.train.data import TrainingData, dataset_identity, load_training_data
from didp.train.rundir import STATE_FILE, restore_state

# What --init and --resume compare of the datasets: trained on another simulator or rope model,
# a run would continue on other data.
_DATASET_KEYS = ("model_hash", "simulator_fingerprint")


@dataclass(frozen=True)
class Request:
    """A checked request: what to train and on what."""

    cfg: TrainConfig
    data: str | os.PathLike[str]  # the dataset directory
    init: str | os.PathLike[str] | None  # the run fine-tuned (il+to), or None
    normalizer: Normalizer | None  # the --init or resumed run's; None: fit one to the data
    recorded: dict[str, Any] | None  # --resume: the run's config.json; None for a new run


def resolve_request(run: Path, data: str | os.PathLike[str] | None, cfg: TrainConfig | None,
                    init: str | os.PathLike[str] | None, resume: bool) -> Request:
    """A new run's request after its checks, or with ``resume`` the run's recorded one (``cfg``,
    if given, must be the same)."""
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
        return Request(rec_cfg, data or recorded["dataset"]["path"], recorded.get("init"),
                       Normalizer.load(run / NORMALIZER_FILE), recorded)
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
    return Request(cfg, data, init, normalizer, None)


def load_request_data(req: Request, run: Path, world: int) -> TrainingData:
    """The request's training data, once its batch is known to split over ``world`` ranks; a
    resumed run's dataset must come from the simulator and model its run was trained on."""
    if req.cfg.batch_size % world:
        raise TrainError(f"--batch-size: expected a multiple of the {world} ranks, got "
                         f"{req.cfg.batch_size}")
    td = load_training_data(req.data, req.cfg, req.normalizer)
    if req.recorded is not None:
        _compare_configs({k: req.recorded["dataset"].get(k) for k in _DATASET_KEYS},
                         {k: td.identity.get(k) for k in _DATASET_KEYS},
                         f"--resume {run} (dataset)")
    return td


def build_model(cfg: TrainConfig, init: str | os.PathLike[str] | None, device: torch.device,
                state: Path | None = None
                ) -> tuple[Denoiser, Denoiser, torch.optim.Optimizer, int, float]:
    """The model (initialised from ``cfg.seed``, then given the ``init`` run's weights), its EMA
    (a copy) and AdamW; with ``state`` (--resume) all three restored from that file. Returns them
    with the step reached and the wall time [s] already spent (0 and 0.0 for a new run)."""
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
    if state is None:
        return model, ema, opt, 0, 0.0
    meta = restore_state(state, model, ema, opt)
    return model, ema, opt, int(meta["step"]), float(meta.get("elapsed_s", 0.0))


def _compare_configs(old: dict[str, Any], new: dict[str, Any], what: str) -> None:
    """Refuses ``new`` if any key differs from ``old``, naming every difference."""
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
    for k in _DATASET_KEYS:
        if theirs.get(k) != identity.get(k):
            problems.append(f"dataset {k} {theirs.get(k)!r} there, {identity.get(k)!r} here")
    for f in (MODEL_FILE, NORMALIZER_FILE):
        if not (init / f).is_file():
            problems.append(f"{f} missing")
    if problems:
        raise TrainError(f"--init {init}: expected a run of the same space, model and dataset "
                         "model, but " + "; ".join(problems))
    return init_cfg
