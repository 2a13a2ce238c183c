"""One shard: its θ, its rollouts, its file, and its rows of index.parquet.

What a shard holds. θ ∈ R^{2×4} is drawn from the sampling box of docs/benchmark.md ("Actions":
θ[0, :] ~ U[−π, π], θ[1, :] ~ U[−π/2, π/4], independent), rolled out by `didp.sim.simulate` (RK4,
dt 1 ms, T 0.5 s, every 10th step recorded: 51 frames), and kept if the rollout did not diverge;
diverged candidates are dropped and counted. The goal of a trajectory is its rope-tip position at
t = T.

Determinism. Shard k (rows k·K … k·K + K − 1, K = shard size) draws its candidates from its own
generator ``numpy.random.default_rng(SeedSequence(seed, spawn_key=(k,)))`` (the k-th child of
``SeedSequence(seed).spawn``): a first batch of K candidates, then, while some diverged, a batch of
exactly as many as are still missing, until the shard holds K accepted trajectories in draw order.
So every candidate drawn is either kept or counted as rejected, each shard depends only on (seed, k,
K, model), a resumed run writes the very bytes an uninterrupted one does, shards made by different
processes or machines are the bytes one process makes, and the simulator's thread count changes
nothing (its results are bit-identical for any `threads`). The shard size does change the bytes; it
is recorded in meta.json and ``--resume`` reuses it.

Everything is float64, as computed: the data are the simulator's output bit for bit, a goal is
exactly the tip(T) that re-simulating its θ gives, and the whole benchmark (about 69 kB per
trajectory, 3.8 GB for 55,000) fits any disk this project targets.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from safetensors import safe_open
from safetensors.numpy import save_file

from didp.atomic import commit, sha256_file, tmp_name
from didp.data import ROPE_COLUMNS
from didp.config import DatagenConfig
from didp.datagen.layout import FORMAT, FORMAT_VERSION, DatagenError, shard_file

# Rollouts per `sim.simulate` call. Only sets how often the progress bar moves: every rollout is
# independent, so the bytes do not depend on it.
SIM_CHUNK = 100

# A run gives up when a shard has drawn this many more rejected candidates than its size: the model
# is then unusable (the benchmark's model diverges on at most 2 % of θ: README.md,
# "Well-posedness"), and looping on would never end.
MAX_REJECT_FACTOR = 10

# Arrays in a shard: name -> (shape after the row axis, unit, description). "F" is the number of
# frames, 51 for the benchmark. `t` is the one array without a row axis.
ARRAYS: dict[str, tuple[tuple[int | str, ...], str, str]] = {
    "id": ((), "-", "int64 trajectory id; row r of shard k has id k·shard_size + r"),
    "theta": ((2, 4), "rad", "joint set points θ: row j = joint j, column s = segment s of four "
                             "equal segments of [0, T]"),
    "q": (("F", 20), "rad, 1/m", "generalised coordinates Q: q1, q2 (joint angles, rad) then the 18 "
                                  "rope strain-basis coordinates (bending strains, Legendre degrees "
                                  "0..8, 1/m)"),
    "qd": (("F", 20), "rad/s, 1/(m s)", "their rates Q̇"),
    "torque": (("F", 2), "N m", "joint torques that realise the prescribed joint motion"),
    "points": (("F", 21, 3), "m", "world positions of 21 evenly spaced rope points, X = 0, 0.05 … 1 "
                                  "(index 20 is the tip)"),
    "points_vel": (("F", 21, 3), "m/s", "their world linear velocities"),
    "goal": ((3,), "m", "the goal: rope-tip position at t = T"),
}
T_ARRAY = ("t", "s", "frame times (F,), shared by every row: 0, stride·dt, …, T")

# index.parquet: one row per trajectory, in id order.
THETA_COLUMNS = [f"theta_{j}_{s}" for j in range(2) for s in range(4)]
INDEX_SCHEMA: dict[str, Any] = {
    "id": pl.Int64,
    "split": pl.String,
    "shard": pl.Int32,
    "row": pl.Int32,
    **{name: pl.Float64 for name in THETA_COLUMNS},
    "goal_x": pl.Float64,
    "goal_y": pl.Float64,
    "goal_z": pl.Float64,
    "peak_qd1": pl.Float64,
    "peak_qd2": pl.Float64,
    "peak_torque1": pl.Float64,
    "peak_torque2": pl.Float64,
    "peak_tip_speed": pl.Float64,
    "tip_speed_T": pl.Float64,
}
INDEX_COLUMNS_DOC = {
    "id": "trajectory id (0 … n − 1)",
    "split": "'train' (id < n_train) or 'test'",
    "shard": "shard file number k: shards/shard-{k:05d}.safetensors",
    "row": "row in that shard",
    "theta_j_s": "θ[j, s] [rad] (8 columns, j = joint 0..1, s = segment 0..3)",
    "goal_x, goal_y, goal_z": "goal = rope tip at t = T [m]",
    "peak_qd1, peak_qd2": "max over the recorded frames of |q̇1|, |q̇2| [rad/s]",
    "peak_torque1, peak_torque2": "max over the recorded frames of |joint torque| [N m]",
    "peak_tip_speed": "max over the recorded frames of the rope-tip speed [m/s]",
    "tip_speed_T": "rope-tip speed at t = T [m/s]",
}

# The arrays `shard_index` reads.
INDEX_SOURCE_ARRAYS = ("id", "theta", "goal", "qd", "torque", "points_vel")

# A dataset of the rope family (`DatagenConfig.ropes`, preset "ropes") holds one more array, each
# trajectory's rope, and four more index columns (`didp.data.ROPE_COLUMNS`).
ROPE_ARRAY: dict[str, tuple[tuple[int | str, ...], str, str]] = {
    "rope": ((4,), "m, kg/m³, Pa, Pa s",
             "the trajectory's rope: length, density, Young's modulus, damping (sim.ROPE_PARAMS "
             "order), drawn from the rope family (docs/ropes.md); its 21 points are evenly spaced "
             "over this length"),
}
ROPE_COLUMNS_DOC = {
    "rope_length, rope_density, rope_youngs_modulus, rope_damping":
        "the trajectory's rope [m, kg/m³, Pa, Pa s] (the `rope` array)",
}


def shard_arrays(ropes: bool) -> dict[str, tuple[tuple[int | str, ...], str, str]]:
    """The arrays of a shard (ARRAYS, and the rope of each trajectory for a rope-family dataset)."""
    return {**ARRAYS, **ROPE_ARRAY} if ropes else ARRAYS


def index_schema(ropes: bool) -> dict[str, Any]:
    """The columns of index.parquet (INDEX_SCHEMA, then the rope columns of a rope family)."""
    return {**INDEX_SCHEMA, **dict.fromkeys(ROPE_COLUMNS, pl.Float64)} if ropes else INDEX_SCHEMA


def index_columns_doc(ropes: bool) -> dict[str, str]:
    """What each column of index.parquet means (meta.json's "index_columns")."""
    return {**INDEX_COLUMNS_DOC, **ROPE_COLUMNS_DOC} if ropes else INDEX_COLUMNS_DOC


def index_source_arrays(ropes: bool) -> tuple[str, ...]:
    """The arrays `shard_index` reads."""
    return (*INDEX_SOURCE_ARRAYS, "rope") if ropes else INDEX_SOURCE_ARRAYS


# --------------------------------------------------------------------------------------------------
# sampling
# --------------------------------------------------------------------------------------------------


def shard_rng(seed: int, shard: int) -> np.random.Generator:
    """The generator of shard `shard`'s candidates: PCG64 seeded by SeedSequence(seed, (shard,))."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(shard,)))


def sample_theta(rng: np.random.Generator, m: int) -> np.ndarray:
    """`m` independent θ from the sampling box (docs/benchmark.md, "Actions"), shape (m, 2, 4)
    float64 [rad] (the simulator's own sampler, so the benchmark distribution is defined in one
    place)."""
    from didp import sim

    return sim.sample_theta(m, rng)


def shard_rows(cfg: DatagenConfig, k: int) -> int:
    """Rows of shard `k`: shard_size, or what is left of n for the last shard."""
    return min(cfg.shard_size, cfg.n - k * cfg.shard_size)


# --------------------------------------------------------------------------------------------------
# simulation
# --------------------------------------------------------------------------------------------------


def _is_finite_rows(*arrays: np.ndarray) -> np.ndarray:
    ok = np.ones(arrays[0].shape[0], dtype=bool)
    for a in arrays:
        ok &= np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1)
    return ok


def simulate_shard(cfg: DatagenConfig, model: Any, k: int,
                   on_chunk: Callable[[int, int], None] | None = None
                   ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Draw and simulate the candidates of shard `k` until it holds its rows (module docstring).

    A rope-family dataset (``cfg.ropes``) draws each candidate's rope right after the batch's θ,
    from the same generator (`didp.ropes.sample_ropes`): a rejected candidate takes its rope with
    it, and the bytes stay a function of (seed, k, K, model).

    Returns the shard's arrays (`shard_arrays` plus `t`) and its accounting: rows, candidates, rejected and
    the first few rejection messages. `on_chunk(accepted, rejected)` is called after every
    simulator call (for the progress bar).
    """
    from didp import sim
    from didp.ropes import sample_ropes

    first_id = k * cfg.shard_size
    rows = shard_rows(cfg, k)
    F = cfg.n_frames
    out = {
        "id": np.arange(first_id, first_id + rows, dtype=np.int64),
        "theta": np.empty((rows, 2, 4)),
        "q": np.empty((rows, F, 20)),
        "qd": np.empty((rows, F, 20)),
        "torque": np.empty((rows, F, 2)),
        "points": np.empty((rows, F, 21, 3)),
        "points_vel": np.empty((rows, F, 21, 3)),
        "goal": np.empty((rows, 3)),
    }
    if cfg.ropes:
        out["rope"] = np.empty((rows, 4))
    t_frames: np.ndarray | None = None
    rng = shard_rng(cfg.seed, k)
    filled = candidates = rejected = 0
    examples: list[str] = []
    while filled < rows:
        if rejected > MAX_REJECT_FACTOR * rows + 100:
            raise DatagenError(
                f"shard {k}: {rejected} of {candidates} candidates diverged (acceptance "
                f"{1 - rejected / candidates:.1%}); the model cannot produce this dataset")
        batch = sample_theta(rng, rows - filled)
        batch_ropes = sample_ropes(len(batch), rng, model) if cfg.ropes else None
        for start in range(0, len(batch), SIM_CHUNK):
            theta = batch[start:start + SIM_CHUNK]
            ropes = None if batch_ropes is None else batch_ropes[start:start + SIM_CHUNK]
            r = sim.simulate(theta, model, dt=cfg.dt, duration=cfg.duration,
                             record_every=cfg.stride, threads=cfg.threads, ropes=ropes)
            if r.q.shape[1] != F:
                raise DatagenError(f"simulator returned {r.q.shape[1]} frames, expected {F}")
            if t_frames is None:
                t_frames = np.ascontiguousarray(r.t, dtype=np.float64)
            ok = np.asarray(r.ok, dtype=bool)
            # A rollout reported ok must be finite; anything else is counted as a divergence.
            finite = _is_finite_rows(r.q, r.qd, r.torque, r.points, r.points_vel, r.tip)
            for i in np.flatnonzero(~(ok & finite)):
                if len(examples) < 5:
                    examples.append(r.status[i] if not ok[i] else
                                    "non-finite output although the simulator reported ok")
            keep = np.flatnonzero(ok & finite)
            candidates += len(theta)
            rejected += len(theta) - len(keep)
            # Every chunk is sized so that all its accepted rollouts fit: the batch asks for exactly
            # the number of rows still missing.
            sl = slice(filled, filled + len(keep))
            out["theta"][sl] = theta[keep]
            out["q"][sl] = r.q[keep]
            out["qd"][sl] = r.qd[keep]
            out["torque"][sl] = r.torque[keep]
            out["points"][sl] = r.points[keep]
            out["points_vel"][sl] = r.points_vel[keep]
            out["goal"][sl] = r.tip[keep, -1]
            if ropes is not None:
                out["rope"][sl] = ropes[keep]
            filled += len(keep)
            if on_chunk is not None:
                on_chunk(len(keep), len(theta) - len(keep))
    assert t_frames is not None
    out["t"] = t_frames
    record = {"shard": k, "file": shard_file(k), "rows": rows, "first_id": first_id,
              "candidates": candidates, "rejected": rejected, "rejected_examples": examples}
    return out, record


# --------------------------------------------------------------------------------------------------
# the file
# --------------------------------------------------------------------------------------------------


def shard_header(cfg: DatagenConfig, model_hash: str, k: int) -> dict[str, Any]:
    """The header shard `k` carries in its safetensors metadata (what it is part of)."""
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "shard": k,
            "first_id": k * cfg.shard_size, "rows": shard_rows(cfg, k), "seed": cfg.seed,
            "model_hash": str(model_hash)}


def write_shard(path: Path, arrays: dict[str, np.ndarray], header: dict[str, Any]) -> tuple[str, int]:
    """Write a shard atomically; returns (sha256 of the bytes on disk, size in bytes).

    `header` goes into the safetensors metadata as one key, "didp" (sorted JSON): safetensors
    writes several metadata keys in hash-map order, which varies between processes and would
    make identical shards differ in their bytes.
    """
    tmp = tmp_name(path)
    metadata = {"didp": json.dumps(header, sort_keys=True)}
    save_file({k: np.ascontiguousarray(v) for k, v in arrays.items()}, str(tmp), metadata=metadata)
    commit(tmp, path)
    return sha256_file(path), path.stat().st_size


def read_shard(path: Path, names: Sequence[str]) -> dict[str, np.ndarray]:
    """The named arrays of a shard."""
    with safe_open(str(path), framework="np") as f:
        return {name: f.get_tensor(name) for name in names}


def read_shard_header(path: Path) -> dict[str, Any]:
    """The header `write_shard` stored in a shard (ValueError if it has none)."""
    with safe_open(str(path), framework="np") as f:
        metadata = f.metadata() or {}
    if "didp" not in metadata:
        raise ValueError("no didp header in its metadata")
    header = json.loads(metadata["didp"])
    if not isinstance(header, dict):
        raise ValueError(f"header {header!r} is not an object")
    return header


# --------------------------------------------------------------------------------------------------
# its rows of index.parquet
# --------------------------------------------------------------------------------------------------


def _speed(v: np.ndarray) -> np.ndarray:
    # Written out (not np.linalg.norm) so the summation order, hence the bits, are fixed.
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2])


def shard_index(arrays: dict[str, np.ndarray], shard: int, n_train: int) -> pl.DataFrame:
    """The index.parquet rows of one shard, computed from its arrays (`index_source_arrays`: with
    a "rope" array, the rope columns too)."""
    ids = arrays["id"]
    n = len(ids)
    theta = arrays["theta"].reshape(n, 8)
    tip_speed = _speed(arrays["points_vel"][:, :, -1, :])
    cols: dict[str, Any] = {
        "id": ids.astype(np.int64),
        "split": ["train" if i < n_train else "test" for i in ids.tolist()],
        "shard": np.full(n, shard, dtype=np.int32),
        "row": np.arange(n, dtype=np.int32),
        **{name: theta[:, c] for c, name in enumerate(THETA_COLUMNS)},
        "goal_x": arrays["goal"][:, 0],
        "goal_y": arrays["goal"][:, 1],
        "goal_z": arrays["goal"][:, 2],
        "peak_qd1": np.abs(arrays["qd"][:, :, 0]).max(axis=1),
        "peak_qd2": np.abs(arrays["qd"][:, :, 1]).max(axis=1),
        "peak_torque1": np.abs(arrays["torque"][:, :, 0]).max(axis=1),
        "peak_torque2": np.abs(arrays["torque"][:, :, 1]).max(axis=1),
        "peak_tip_speed": tip_speed.max(axis=1),
        "tip_speed_T": tip_speed[:, -1],
    }
    ropes = "rope" in arrays
    if ropes:
        cols.update({name: arrays["rope"][:, j] for j, name in enumerate(ROPE_COLUMNS)})
    return pl.DataFrame(cols, schema=index_schema(ropes))
