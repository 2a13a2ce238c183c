"""The training data: a dataset's train split (or its first ``n_train`` trajectories) and the
held-out trajectories (the last ``val_size`` of the test split), normalised, as float32 tensors in
memory, and the dataset identity a run records and ``--init`` / ``--resume`` compare."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from didp.data import DatasetError, Normalizer, WhipDataset, load_meta, theta_frames
from didp.policy import space_field
from didp.ropes import rope_features
from didp.train.config import TrainConfig, TrainError


@dataclass
class TrainingData:
    """The train split (and the held-out trajectories) as float32 tensors in memory."""

    q: torch.Tensor  # (n, N, D) normalised (the θ space: θ as frames (n, 4, 2))
    qd: torch.Tensor  # (n, N, D) physical ((n, 0) in the θ space, which has no velocity)
    goal: torch.Tensor  # (n, 3) physical [m]; with rope_condition (n, 6): then the rope features
    val_q: torch.Tensor
    val_qd: torch.Tensor
    val_goal: torch.Tensor
    normalizer: Normalizer
    frame_dt: float
    identity: dict[str, Any]
    val_ropes: np.ndarray | None = None  # (n_val, 4) the held-out trajectories' ropes (rope_condition)
    jac: torch.Tensor | None = None  # (n, 3, 8) d goal/dθ [m/rad], for the tip metric (lambda_tip)
    val_jac: torch.Tensor | None = None


def dataset_identity(data: str | os.PathLike[str]) -> dict[str, Any]:
    """What a run records about its dataset, and what --init / --resume compare."""
    meta = load_meta(data)
    return {"path": str(data), "model_hash": meta.get("model_hash"),
            "simulator_fingerprint": meta.get("simulator_fingerprint"),
            "seed": meta["config"]["seed"], "n_train": meta["split"]["n_train"]}


def load_training_data(data: str | os.PathLike[str], cfg: TrainConfig,
                       normalizer: Normalizer | None = None) -> TrainingData:
    """The training data of dataset ``data`` for ``cfg``, normalised by ``normalizer`` (an
    ``--init`` or resumed run's) or, when None, by one fitted to the train split."""
    try:
        train = WhipDataset(data, split="train")
        test = WhipDataset(data, split="test")
    except (DatasetError, FileNotFoundError, OSError) as e:
        raise TrainError(f"--data: expected a dataset made by didp.datagen, got {str(data)!r} "
                         f"({e})") from e
    theta_space = cfg.space == "theta"
    if cfg.rope_condition and not train.has_ropes:
        raise TrainError(f"--rope-condition: expected a rope-family dataset (python -m "
                         f"didp.datagen --preset ropes), got {data}, whose trajectories share "
                         f"one rope")
    if cfg.lambda_tip and not train.has_jacobians:
        raise TrainError(f"--lambda-tip: expected a dataset with a Jacobian layer, got {data} "
                         f"without one (add it with `python -m didp.datagen --out {data} "
                         f"--jacobians`)")
    if normalizer is None:
        normalizer = Normalizer.fit(train, fields=("q", "qd", "goal"))
        if theta_space:
            normalizer = normalizer.with_arrays({"theta_frames": theta_frames(train.thetas())})
        if cfg.rope_condition:
            normalizer = normalizer.with_arrays({"rope_features": rope_features(train.ropes())})
    elif cfg.rope_condition and "rope_features" not in normalizer.stats:
        raise TrainError("--init: expected a rope-conditioned run (its normaliser has no rope "
                         "features)")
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
        if cfg.rope_condition:
            g = np.concatenate([g, rope_features(ds.ropes()[lo:hi])], axis=1)
        qn = (q - q_shift[:d]) / q_scale[:d]
        return tuple(torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))
                     for a in (qn, qd, g))

    q, qd, goal = load(train, 0, n)
    v = min(cfg.val_size, len(test))
    val_q, val_qd, val_goal = load(test, len(test) - v, len(test))
    frame_dt = float(train.t[1] - train.t[0])
    ident = dataset_identity(data)
    ident["n_train_used"] = n
    val_ropes = test.ropes()[len(test) - v:] if cfg.rope_condition else None
    jac = val_jac = None
    if cfg.lambda_tip:
        jac, val_jac = (torch.from_numpy(np.ascontiguousarray(
            j.reshape(-1, 3, 8), dtype=np.float32)) for j in
            (train.goal_jacobians()[:n], test.goal_jacobians()[len(test) - v:]))
    return TrainingData(q, qd, goal, val_q, val_qd, val_goal, normalizer, frame_dt, ident,
                        val_ropes, jac, val_jac)
