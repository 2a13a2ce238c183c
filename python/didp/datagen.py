"""Generate, verify and describe the whip benchmark dataset (SPEC §4, paper §4.1).

Commands::

    python -m didp.datagen --out data/whip-small                      # preset small: 2,000 trajectories
    python -m didp.datagen --out data/whip-paper --preset paper       # the benchmark: 55,000 (50k/5k)
    python -m didp.datagen --out data/whip-paper --resume             # continue an interrupted run
    python -m didp.datagen --verify data/whip-paper                   # schema, counts, checksums
    python -m didp.datagen --describe data/whip-paper [--out FIGDIR]  # Figure 3 (PNGs) + text summary

Options of a run: ``--n N`` (accepted trajectories), ``--n-test N``, ``--seed S``, ``--threads T``,
``--shard-size K``, ``--stride 10``, ``--model model.json`` (a `sim.WhipModel` description),
``--quiet`` (no progress bar).

What a run does. θ ∈ R^{2×4} is drawn from SPEC §3.1 (θ[0, :] ~ U[−π, π], θ[1, :] ~ U[−π/2, π/4],
independent), rolled out by `didp.sim.simulate` (RK4, dt 1 ms, T 0.5 s, every 10th step recorded: 51
frames), and kept if the rollout did not diverge; diverged candidates are dropped and counted. The
goal of a trajectory is its rope-tip position at t = T.

Determinism. Shard k (rows k·K … k·K + K − 1, K = shard size) draws its candidates from its own
generator ``numpy.random.default_rng(SeedSequence(seed, spawn_key=(k,)))`` (the k-th child of
``SeedSequence(seed).spawn``): a first batch of K candidates, then, while some diverged, a batch of
exactly as many as are still missing, until the shard holds K accepted trajectories in draw order.
So every candidate drawn is either kept or counted as rejected, each shard depends only on (seed, k,
K, model), a resumed run writes the very bytes an uninterrupted one does, and the simulator's
thread count changes nothing (its results are bit-identical for any `threads`). The shard size does
change the bytes; it is recorded in meta.json and ``--resume`` reuses it. ``--resume`` also refuses
to continue a run whose simulator fingerprint (the bits of two fixed rollouts) differs from this
build's on this CPU, so a dataset never mixes shards from two simulators.

Split. Ids 0 … n_train − 1 are the train split, the last n_test ids the test split. The θ are
i.i.d., so this is a uniformly random split, and it is a function of (seed, n, n_test, K) only.

Directory layout (format version 1)::

    DIR/meta.json                        model description + hash, sampler, dt, T, stride, seed,
                                         counts, acceptance rate, shard list with sha256, version,
                                         simulator fingerprint (see `simulator_fingerprint`)
    DIR/index.parquet                    one row per trajectory (columns: INDEX_SCHEMA below)
    DIR/shards/shard-00000.safetensors   float64 arrays of rows k·K …: see ARRAYS below
    DIR/README.md                        the dataset card
    DIR/generation.json                  how this copy was made: wall time, threads, peak memory
                                         (the only file that differs between identical datasets)

During a run, ``DIR/.progress/`` holds one small JSON record per finished shard (rows, candidates,
rejections, sha256) and a lock; meta.json says ``"status": "in_progress"``. Every file is written
to a temporary name, fsynced, then renamed, so a crash never leaves a half-written file that looks
complete. The run ends by writing index.parquet, README.md and finally the complete meta.json, then
removes ``.progress/``. Memory holds one shard at a time, whatever N is.

Everything is float64, as computed: the data are the simulator's output bit for bit, a goal is
exactly the tip(T) that re-simulating its θ gives, and the whole benchmark (about 69 kB per
trajectory, 3.8 GB for 55,000) fits any disk this project targets.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import hashlib
import json
import logging
import os
import resource
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from safetensors import safe_open
from safetensors.numpy import save_file

from didp.atomic import commit, sha256_file, tmp_name, write_json_atomic, write_text_atomic
from didp.config import DATAGEN_PRESETS, DatagenConfig
from didp.data import DatasetError

log = logging.getLogger("didp.datagen")

FORMAT = "didp-whip-dataset"
FORMAT_VERSION = 1
SHARD_DIR = "shards"
PROGRESS_DIR = ".progress"
META_FILE = "meta.json"
INDEX_FILE = "index.parquet"
CARD_FILE = "README.md"
RUN_FILE = "generation.json"

# Rollouts per `sim.simulate` call. Only sets how often the progress bar moves: every rollout is
# independent, so the bytes do not depend on it.
SIM_CHUNK = 100

# A run gives up when a shard has drawn this many more rejected candidates than its size: the model
# is then unusable (SPEC §3.2 wants at most 2 % divergence), and looping on would never end.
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

# Keys of meta["config"] that a run and the directory it writes into must agree on.
IDENTITY_KEYS = ("preset", "n", "n_test", "seed", "shard_size", "stride", "dt", "duration")


class DatagenError(Exception):
    """A user-facing problem with a datagen command (bad directory, mismatching dataset, …)."""


# --------------------------------------------------------------------------------------------------
# sampling
# --------------------------------------------------------------------------------------------------


def shard_rng(seed: int, shard: int) -> np.random.Generator:
    """The generator of shard `shard`'s candidates: PCG64 seeded by SeedSequence(seed, (shard,))."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(shard,)))


def sample_theta(rng: np.random.Generator, m: int) -> np.ndarray:
    """`m` independent θ from SPEC §3.1, shape (m, 2, 4) float64 (the simulator's own sampler, so
    the benchmark distribution is defined in one place)."""
    from didp import sim

    return sim.sample_theta(m, rng)


def shard_path(out: Path, k: int) -> Path:
    """Path of shard `k`."""
    return out / SHARD_DIR / f"shard-{k:05d}.safetensors"


# --------------------------------------------------------------------------------------------------
# one shard
# --------------------------------------------------------------------------------------------------


def _is_finite_rows(*arrays: np.ndarray) -> np.ndarray:
    ok = np.ones(arrays[0].shape[0], dtype=bool)
    for a in arrays:
        ok &= np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1)
    return ok


def simulate_shard(cfg: DatagenConfig, model: Any, k: int, on_chunk: Any = None
                   ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Draw and simulate the candidates of shard `k` until it holds its rows (module docstring).

    Returns the shard's arrays (ARRAYS plus `t`) and its accounting: rows, candidates, rejected and
    the first few rejection messages. `on_chunk(accepted, rejected)` is called after every
    simulator call (for the progress bar).
    """
    from didp import sim

    first_id = k * cfg.shard_size
    rows = min(cfg.shard_size, cfg.n - first_id)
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
        for start in range(0, len(batch), SIM_CHUNK):
            theta = batch[start:start + SIM_CHUNK]
            r = sim.simulate(theta, model, dt=cfg.dt, duration=cfg.duration,
                             record_every=cfg.stride, threads=cfg.threads)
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
            filled += len(keep)
            if on_chunk is not None:
                on_chunk(len(keep), len(theta) - len(keep))
    assert t_frames is not None
    out["t"] = t_frames
    record = {"shard": k, "file": f"{SHARD_DIR}/{shard_path(Path('.'), k).name}", "rows": rows,
              "first_id": first_id, "candidates": candidates, "rejected": rejected,
              "rejected_examples": examples}
    return out, record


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


def _speed(v: np.ndarray) -> np.ndarray:
    # Written out (not np.linalg.norm) so the summation order, hence the bits, are fixed.
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2])


INDEX_SOURCE_ARRAYS = ("id", "theta", "goal", "qd", "torque", "points_vel")


def shard_index(arrays: dict[str, np.ndarray], shard: int, n_train: int) -> pl.DataFrame:
    """The index.parquet rows of one shard, computed from its arrays (INDEX_SOURCE_ARRAYS)."""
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
    return pl.DataFrame(cols, schema=INDEX_SCHEMA)


# --------------------------------------------------------------------------------------------------
# meta.json and the dataset card
# --------------------------------------------------------------------------------------------------


def _version() -> str:
    import didp

    return str(getattr(didp, "__version__", "unknown"))


def _array_doc(cfg: DatagenConfig) -> dict[str, Any]:
    doc = {}
    for name, (tail, unit, text) in ARRAYS.items():
        shape = ["n"] + [cfg.n_frames if d == "F" else d for d in tail]
        doc[name] = {"shape": shape, "dtype": "int64" if name == "id" else "float64", "unit": unit,
                     "description": text}
    doc[T_ARRAY[0]] = {"shape": [cfg.n_frames], "dtype": "float64", "unit": T_ARRAY[1],
                       "description": T_ARRAY[2]}
    return doc


# Two fixed θ inside the SPEC §3.1 box, for `simulator_fingerprint`.
FINGERPRINT_THETA = ((((0.9, -2.1, 2.8, 0.3), (-1.2, 0.5, 0.7, -0.4))),
                     (((-2.5, 1.7, -0.6, 3.0), (0.6, -1.4, -0.2, 0.1))))


def simulator_fingerprint(model: Any) -> str:
    """The first 16 hex digits of the sha256 of two fixed rollouts' bits (Q, Q̇, torques, points).

    Equal fingerprints mean this build, on this CPU, computes the very bits of the simulator that
    wrote a dataset. A different didp build, or a CPU that takes another SIMD path in the mass
    matrix kernel, can differ at rounding level, and a resumed run must not mix the two.
    """
    from didp import sim

    r = sim.simulate(np.asarray(FINGERPRINT_THETA, dtype=float), model, record_every=10, threads=1)
    h = hashlib.sha256()
    for a in (r.q, r.qd, r.torque, r.points):
        h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return h.hexdigest()[:16]


def base_meta(cfg: DatagenConfig, model: Any) -> dict[str, Any]:
    """meta.json of a run before any shard exists (status "in_progress")."""
    from didp import sim

    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "status": "in_progress",
        "didp_version": _version(),
        "simulator_fingerprint": simulator_fingerprint(model),
        "config": cfg.identity(),
        "model_hash": str(model.hash),
        "model": model.to_dict(),
        "sampler": {
            "theta_shape": [2, 4],
            "distribution": "independent uniform per entry (SPEC §3.1)",
            # per entry θ[j, s]: the bounds `sim.sample_theta` draws from (SPEC §3.1)
            "low": np.repeat(np.asarray(sim.THETA_LOW, dtype=float)[:, None], 4, axis=1).tolist(),
            "high": np.repeat(np.asarray(sim.THETA_HIGH, dtype=float)[:, None], 4, axis=1).tolist(),
            "rng": "numpy PCG64; shard k: default_rng(SeedSequence(seed, spawn_key=(k,)))",
            "rule": "shard k draws shard_size candidates, then as many as are still missing, "
                    "until shard_size rollouts did not diverge; kept in draw order",
        },
        "simulation": {"integrator": "RK4", "dt": cfg.dt, "duration": cfg.duration,
                       "steps": cfg.steps, "stride": cfg.stride, "n_frames": cfg.n_frames,
                       "frame_dt": cfg.dt * cfg.stride},
        "split": {"rule": "ids 0 .. n_train-1 are train, the rest test (θ are i.i.d., so this is a "
                          "uniformly random split)",
                  "n_train": cfg.n_train, "n_test": cfg.n_test},
        "dtype": "float64 (as computed by the simulator)",
        "arrays": _array_doc(cfg),
        "index_columns": INDEX_COLUMNS_DOC,
    }


def _canonical_command(cfg: DatagenConfig, custom_model: bool) -> str:
    parts = ["python -m didp.datagen --out DIR", f"--preset {cfg.preset}"]
    preset = DatagenConfig.from_preset(cfg.preset)
    if cfg.n != preset.n or cfg.n_test != preset.n_test:
        parts += [f"--n {cfg.n}", f"--n-test {cfg.n_test}"]
    parts += [f"--seed {cfg.seed}"]
    if cfg.shard_size != preset.shard_size:
        parts.append(f"--shard-size {cfg.shard_size}")
    if cfg.stride != preset.stride:
        parts.append(f"--stride {cfg.stride}")
    if custom_model:
        parts.append("--model model.json  # model.json: the \"model\" object of meta.json")
    return " ".join(parts)


def dataset_card(meta: dict[str, Any]) -> str:
    """The README.md written into a finished dataset directory (a function of meta.json only)."""
    c = meta["config"]
    cfg = DatagenConfig(**c)
    counts = meta["counts"]
    default_hash = _default_model_hash()
    custom = default_hash is not None and meta["model_hash"] != default_hash
    size_mb = sum(s["bytes"] for s in meta["shards"]) / 1e6
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    lines = [
        f"# didp whip benchmark dataset ({c['preset']} preset, {c['n']:,} trajectories)",
        "",
        "Simulated trajectories of a two-joint robot arm whipping a 1 m rope in 3D, the benchmark of",
        "the DIDP paper (“Dynamic Manipulation of Deformable Objects in 3D: Simulation, Benchmark and",
        "Learning Strategy”, §4.1), produced by the `didp` package's Geometric Variable Strain (GVS)",
        "simulator. The task: given a goal p ∈ R³, find a joint trajectory whose rope tip passes",
        "through p at t = T. Each trajectory's goal is the rope-tip position at t = T.",
        "",
        "## How it was made",
        "",
        "```",
        _canonical_command(cfg, custom),
        "```",
        "",
        f"- didp {meta['didp_version']}, format `{meta['format']}` version {meta['format_version']}, "
        f"model hash `{meta['model_hash']}` (full description in meta.json).",
        "- θ ∈ R^{2×4}: θ[0, :] ~ U[−π, π], θ[1, :] ~ U[−π/2, π/4], independent; row j holds joint",
        "  j's set points for four equal segments of [0, T]; each joint follows a critically damped",
        "  third-order filter of that reference from rest (SPEC §3).",
        f"- RK4 with dt = {cfg.dt:g} s over T = {cfg.duration:g} s ({cfg.steps} steps), every "
        f"{cfg.stride}th step recorded: {cfg.n_frames} frames at {cfg.dt * cfg.stride * 1e3:g} ms.",
        f"- Seed {cfg.seed}; shard k (of {cfg.shard_size:,} rows) draws from "
        "`default_rng(SeedSequence(seed, spawn_key=(k,)))`; diverged rollouts are dropped and",
        "  counted. Regenerating with the command above gives the same bytes (sha256 in meta.json),",
        "  whatever the thread count; `--verify` checks a copy.",
        "",
        "## Counts",
        "",
        "| | |",
        "|---|---|",
        f"| accepted trajectories | {counts['accepted']:,} |",
        f"| train / test | {meta['split']['n_train']:,} / {meta['split']['n_test']:,} |",
        f"| candidates simulated | {counts['candidates']:,} |",
        f"| rejected (diverged) | {counts['rejected']:,} |",
        f"| acceptance rate | {counts['acceptance_rate']:.4f} |",
        f"| shards | {len(meta['shards'])} |",
        f"| size of the shards | {size_mb:,.1f} MB |",
        "",
        "Split: " + meta["split"]["rule"] + ".",
        "",
        "## Files",
        "",
        "- `meta.json`: everything above, the model description, the array schema, and each shard's",
        "  rows, candidate and rejection counts, size and sha256.",
        "- `index.parquet`: one row per trajectory (polars / pandas / pyarrow can read it).",
        "- `shards/shard-KKKKK.safetensors`: the arrays of rows K·shard_size … (numpy, torch, …).",
        "- `generation.json`: wall time, threads and peak memory of the run that made this copy.",
        "",
        "### Arrays in every shard (float64 unless stated; n = rows of the shard)",
        "",
        "| name | shape | unit | meaning |",
        "|---|---|---|---|",
    ]
    for name, spec in meta["arrays"].items():
        shape = "(" + ", ".join(str(d) for d in spec["shape"]) + ")"
        lines.append(f"| `{name}` | {shape} | {cell(spec['unit'])} | {cell(spec['description'])} |")
    lines += ["", "### Columns of index.parquet", "", "| column | meaning |", "|---|---|"]
    for name, text in meta["index_columns"].items():
        lines.append(f"| `{name}` | {cell(text)} |")
    lines += [
        "",
        "## Loading",
        "",
        "```python",
        "from didp.data import WhipDataset, Normalizer",
        "",
        "train = WhipDataset(\"DIR\", split=\"train\")     # lazy: reads one row or one shard at a time",
        "item = train[0]                                  # dict: id, theta, q, qd, torque, points, …",
        "q = train.array(\"q\")                            # (n_train, 51, 20) float64",
        "norm = Normalizer.fit(train, fields=(\"q\", \"qd\"))  # per-dimension mean / std",
        "torch_ds = train.as_torch()                      # a torch.utils.data.Dataset",
        "```",
        "",
        "Without didp: `polars.read_parquet(\"DIR/index.parquet\")` and",
        "`safetensors.numpy.load_file(\"DIR/shards/shard-00000.safetensors\")`.",
        "",
        "`python -m didp.datagen --describe DIR` draws the overview figure (goals, state statistics,",
        "the system at a few instants) and prints the goal extent.",
        "",
        "## License",
        "",
        "Generated data, released under the same MIT license as the didp package that produced it;",
        "cite the DIDP paper when you use the benchmark.",
        "",
    ]
    return "\n".join(lines)


def _default_model_hash() -> str | None:
    try:
        from didp import sim

        return str(sim.WhipModel().hash)
    except Exception:  # the card is still valid without this one comparison
        return None


# --------------------------------------------------------------------------------------------------
# generation
# --------------------------------------------------------------------------------------------------


def _identity_diff(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    diffs = []
    for key in ("format", "format_version", "didp_version", "model_hash"):
        if old.get(key) != new.get(key):
            diffs.append(f"{key}: {old.get(key)!r} on disk, {new.get(key)!r} requested")
    old_cfg, new_cfg = old.get("config", {}), new["config"]
    for key in IDENTITY_KEYS:
        if old_cfg.get(key) != new_cfg.get(key):
            diffs.append(f"{key}: {old_cfg.get(key)!r} on disk, {new_cfg.get(key)!r} requested")
    return diffs


def _read_meta(out: Path) -> dict[str, Any] | None:
    path = out / META_FILE
    if not path.exists():
        return None
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise DatagenError(f"{path}: cannot read it as JSON ({e}); not overwriting it") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise DatagenError(f"{path}: not a {FORMAT} meta.json (format {meta.get('format')!r}); "
                           "not overwriting this directory")
    return meta


def _prepare_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise DatagenError(f"--out {out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DatagenError(f"--out {out}: cannot create the directory ({e.strerror or e})") from e
    try:
        fd, probe = tempfile.mkstemp(dir=out, prefix=".write-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise DatagenError(f"--out {out}: directory is not writable ({e.strerror or e})") from e


@contextlib.contextmanager
def _lock(out: Path) -> Iterator[None]:
    progress = out / PROGRESS_DIR
    progress.mkdir(exist_ok=True)
    with open(progress / "lock", "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as e:
            raise DatagenError(f"{out}: another `didp.datagen` run is writing this directory") from e
        yield


def _clean_tmp(out: Path) -> None:
    for d in (out, out / SHARD_DIR, out / PROGRESS_DIR):
        if d.is_dir():
            for p in d.glob("*.tmp"):
                p.unlink()


def _shard_done(out: Path, k: int) -> dict[str, Any] | None:
    """The record of shard k if it is finished and intact on disk, else None (then it is redone)."""
    rec_path = out / PROGRESS_DIR / f"shard-{k:05d}.json"
    path = shard_path(out, k)
    if not (rec_path.exists() and path.exists()):
        return None
    try:
        rec = json.loads(rec_path.read_text(encoding="utf-8"))
    except ValueError:
        return None
    if path.stat().st_size != rec.get("bytes") or sha256_file(path) != rec.get("sha256"):
        log.warning("shard %d on disk does not match its record; generating it again", k)
        return None
    return rec


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def _record_session(out: Path, session: dict[str, Any]) -> None:
    path = out / RUN_FILE
    runs: dict[str, Any] = {"note": "how this copy was made; not part of the dataset's identity",
                            "sessions": []}
    if path.exists():
        with contextlib.suppress(ValueError, OSError):
            runs = json.loads(path.read_text(encoding="utf-8"))
    sessions = [s for s in runs.get("sessions", []) if s.get("started") != session["started"]]
    runs["sessions"] = sessions + [session]
    runs["total_wall_s"] = round(sum(s.get("wall_s", 0.0) for s in runs["sessions"]), 3)
    write_json_atomic(path, runs)


def _generate(out: Path, cfg: DatagenConfig, *, resume: bool, model: Any, progress: bool,
              argv: Sequence[str] | None) -> dict[str, Any]:
    from tqdm import tqdm

    from didp import sim

    if model is None:
        model = sim.WhipModel()
    started_wall = time.time()
    t0 = time.perf_counter()
    new_meta = base_meta(cfg, model)

    if out.exists() and not out.is_dir():
        raise DatagenError(f"--out {out}: exists and is not a directory")
    old = _read_meta(out) if out.is_dir() else None
    if old is not None:
        diffs = _identity_diff(old, new_meta)
        if diffs:
            raise DatagenError(f"{out} already holds a different dataset; nothing was changed. "
                               "Differences: " + "; ".join(diffs) +
                               ". Choose another --out or remove that directory.")
        if old.get("status") == "complete":
            # a run killed while removing its .progress/ leaves that behind: it is only debris
            shutil.rmtree(out / PROGRESS_DIR, ignore_errors=True)
            print(f"{out} already holds this complete dataset ({old['counts']['accepted']:,} "
                  "trajectories); nothing to do. Check it with --verify.")
            return old
        if not resume:
            raise DatagenError(f"{out} holds an interrupted run of this dataset; pass --resume to "
                               "continue it (nothing was changed)")
        on_disk, here = old.get("simulator_fingerprint"), new_meta["simulator_fingerprint"]
        if on_disk is not None and on_disk != here:
            raise DatagenError(
                f"{out} was started by a simulator that computes different bits (fingerprint "
                f"{on_disk} on disk, {here} here: another didp build, or a CPU without the SIMD "
                "path it used); continuing would mix the two in one dataset. Finish the run where "
                "it started, or remove the directory and generate it again (nothing was changed)")
    elif out.is_dir() and any(out.iterdir()):
        entries = sorted(p.name for p in out.iterdir())
        raise DatagenError(f"--out {out}: directory is not empty and holds no {META_FILE} "
                           f"({', '.join(entries[:5])}{', …' if len(entries) > 5 else ''}); "
                           "refusing to write into it")

    _prepare_dir(out)
    with _lock(out):
        _clean_tmp(out)
        if old is None:
            write_json_atomic(out / META_FILE, new_meta)
        (out / SHARD_DIR).mkdir(exist_ok=True)

        records: list[dict[str, Any] | None] = [None] * cfg.n_shards
        done_rows = rejected_before = 0
        for k in range(cfg.n_shards):
            records[k] = _shard_done(out, k)
            if records[k] is not None:
                done_rows += records[k]["rows"]
                rejected_before += records[k]["rejected"]
        resumed_shards = sum(r is not None for r in records)
        if resumed_shards:
            log.info("resuming: %d of %d shards already done", resumed_shards, cfg.n_shards)

        session = {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started_wall)),
                   "command": list(argv) if argv is not None else None,
                   "threads": cfg.threads, "cpu_count": os.cpu_count(),
                   "shards_reused": resumed_shards, "shards_written": 0, "candidates_simulated": 0,
                   "wall_s": 0.0, "peak_rss_mb": 0.0, "finished": False}
        counts = {"accepted": done_rows, "rejected": rejected_before}
        bar = tqdm(total=cfg.n, initial=done_rows, unit="traj", desc="datagen", disable=not progress,
                   dynamic_ncols=True, smoothing=0.05)

        def on_chunk(accepted: int, rejected: int) -> None:
            counts["accepted"] += accepted
            counts["rejected"] += rejected
            session["candidates_simulated"] += accepted + rejected
            bar.set_postfix(accepted=counts["accepted"], rejected=counts["rejected"], refresh=False)
            bar.update(accepted)

        bar.set_postfix(accepted=counts["accepted"], rejected=counts["rejected"], refresh=False)
        try:
            for k in range(cfg.n_shards):
                if records[k] is not None:
                    continue
                arrays, rec = simulate_shard(cfg, model, k, on_chunk)
                header = {"format": FORMAT, "format_version": FORMAT_VERSION, "shard": k,
                          "first_id": rec["first_id"], "rows": rec["rows"], "seed": cfg.seed,
                          "model_hash": str(model.hash)}
                rec["sha256"], rec["bytes"] = write_shard(shard_path(out, k), arrays, header)
                del arrays
                write_json_atomic(out / PROGRESS_DIR / f"shard-{k:05d}.json", rec)
                records[k] = rec
                session["shards_written"] += 1
                session["wall_s"] = round(time.perf_counter() - t0, 3)
                session["peak_rss_mb"] = round(_peak_rss_mb(), 1)
                _record_session(out, session)
        finally:
            bar.close()

        meta = _finalize(out, cfg, new_meta, [r for r in records if r is not None])
        session["wall_s"] = round(time.perf_counter() - t0, 3)
        session["peak_rss_mb"] = round(_peak_rss_mb(), 1)
        session["finished"] = True
        _record_session(out, session)
    shutil.rmtree(out / PROGRESS_DIR, ignore_errors=True)
    return meta


def _finalize(out: Path, cfg: DatagenConfig, meta: dict[str, Any], records: list[dict[str, Any]]
              ) -> dict[str, Any]:
    """Index, card and the complete meta.json from the finished shards (read one at a time)."""
    assert len(records) == cfg.n_shards
    frames = []
    for rec in records:
        arrays = read_shard(shard_path(out, rec["shard"]), INDEX_SOURCE_ARRAYS)
        frames.append(shard_index(arrays, rec["shard"], cfg.n_train))
    index = pl.concat(frames, how="vertical")
    index_path = out / INDEX_FILE
    tmp = tmp_name(index_path)
    index.write_parquet(tmp)
    commit(tmp, index_path)

    accepted = sum(r["rows"] for r in records)
    rejected = sum(r["rejected"] for r in records)
    candidates = sum(r["candidates"] for r in records)
    meta = dict(meta)
    meta["status"] = "complete"
    meta["counts"] = {"accepted": accepted, "rejected": rejected, "candidates": candidates,
                      "acceptance_rate": accepted / candidates,
                      "train": cfg.n_train, "test": cfg.n_test}
    examples = [e for r in records for e in r["rejected_examples"]]
    meta["rejected_examples"] = examples[:10]
    meta["index"] = {"file": INDEX_FILE, "rows": index.height, "sha256": sha256_file(index_path),
                     "bytes": index_path.stat().st_size}
    meta["shards"] = [{key: r[key] for key in ("shard", "file", "rows", "first_id", "candidates",
                                              "rejected", "bytes", "sha256")} for r in records]
    write_text_atomic(out / CARD_FILE, dataset_card(meta))
    write_json_atomic(out / META_FILE, meta)  # last: the commit point of the whole dataset
    return meta


def generate(out: str | os.PathLike[str], cfg: DatagenConfig, *, resume: bool = False,
             model: Any = None, progress: bool = True, argv: Sequence[str] | None = None
             ) -> dict[str, Any]:
    """Generate (or finish) the dataset `cfg` describes in directory `out`; returns meta.json.

    A directory that already holds the same complete dataset is left alone (its meta is returned);
    one that holds a different dataset, or unrelated files, raises DatagenError before any write.
    An interrupted run of the same dataset is continued only with `resume=True`. `model` defaults
    to `sim.WhipModel()`; `argv` is only recorded in generation.json.
    """
    return _generate(Path(out), cfg, resume=resume, model=model, progress=progress, argv=argv)


# --------------------------------------------------------------------------------------------------
# verification
# --------------------------------------------------------------------------------------------------


def _expected_shape(name: str, rows: int, n_frames: int) -> tuple[int, ...]:
    tail = ARRAYS[name][0]
    return (rows, *(n_frames if d == "F" else int(d) for d in tail))


def verify(path: str | os.PathLike[str]) -> list[str]:
    """Check a dataset directory; returns the problems found (empty: the dataset is intact).

    Checks meta.json (present, complete, counts add up), every shard (present, size, sha256,
    arrays with the right names, shapes and dtypes, ids), index.parquet (present, checksum, schema,
    ids, splits) and that the index rows equal those recomputed from the shards.
    """
    out = Path(path)
    problems: list[str] = []
    meta_path = out / META_FILE
    if not out.is_dir():
        return [f"{out}: not a directory"]
    if not meta_path.exists():
        return [f"missing file {META_FILE}"]
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except ValueError as e:
        return [f"{META_FILE}: not valid JSON ({e})"]
    if meta.get("format") != FORMAT:
        return [f"{META_FILE}: format {meta.get('format')!r}, expected {FORMAT!r}"]
    if meta.get("format_version") != FORMAT_VERSION:
        return [f"{META_FILE}: format_version {meta.get('format_version')!r}, expected "
                f"{FORMAT_VERSION} (this didp reads version {FORMAT_VERSION})"]
    if meta.get("status") != "complete":
        return [f"{META_FILE}: status {meta.get('status')!r}: the run did not finish; continue it "
                "with `python -m didp.datagen --out DIR --resume`"]
    for key in ("config", "counts", "shards", "index", "split", "model_hash", "model"):
        if key not in meta:
            problems.append(f"{META_FILE}: missing key {key!r}")
    if problems:
        return problems
    try:
        cfg = DatagenConfig(**meta["config"])
    except (TypeError, ValueError) as e:
        return [f"{META_FILE}: invalid config ({e})"]

    # counts
    shards = meta["shards"]
    c = meta["counts"]
    if len(shards) != cfg.n_shards:
        problems.append(f"{META_FILE}: lists {len(shards)} shards, expected {cfg.n_shards}")
    rows_total = sum(s["rows"] for s in shards)
    if rows_total != cfg.n or c["accepted"] != cfg.n:
        problems.append(f"{META_FILE}: {c['accepted']} accepted and {rows_total} shard rows, "
                        f"expected n = {cfg.n}")
    if c["candidates"] != c["accepted"] + c["rejected"]:
        problems.append(f"{META_FILE}: candidates {c['candidates']} != accepted {c['accepted']} + "
                        f"rejected {c['rejected']}")
    if (c["train"], c["test"]) != (cfg.n_train, cfg.n_test):
        problems.append(f"{META_FILE}: train/test {c['train']}/{c['test']}, expected "
                        f"{cfg.n_train}/{cfg.n_test}")
    for i, s in enumerate(shards):
        if s["shard"] != i or s["first_id"] != i * cfg.shard_size or \
                s["rows"] != min(cfg.shard_size, cfg.n - i * cfg.shard_size):
            problems.append(f"{META_FILE}: shard entry {i} has shard {s['shard']}, first_id "
                            f"{s['first_id']}, rows {s['rows']}: inconsistent with shard_size "
                            f"{cfg.shard_size} and n {cfg.n}")

    # index.parquet
    index: pl.DataFrame | None = None
    index_path = out / INDEX_FILE
    if not index_path.exists():
        problems.append(f"missing file {INDEX_FILE}")
    else:
        size = index_path.stat().st_size
        if size != meta["index"]["bytes"] or sha256_file(index_path) != meta["index"]["sha256"]:
            problems.append(f"checksum mismatch in {INDEX_FILE}: {size} bytes, sha256 "
                            f"{sha256_file(index_path)}; expected {meta['index']['bytes']} bytes, "
                            f"sha256 {meta['index']['sha256']}")
        try:
            index = pl.read_parquet(index_path)
        except Exception as e:  # polars raises several types for damaged files
            problems.append(f"{INDEX_FILE}: unreadable ({type(e).__name__}: {e})")
        if index is not None:
            schema = dict(index.schema)
            if list(schema) != list(INDEX_SCHEMA) or any(schema[k] != v for k, v in INDEX_SCHEMA.items()):
                problems.append(f"{INDEX_FILE}: schema {schema}, expected {INDEX_SCHEMA}")
                index = None
        if index is not None:
            if index.height != cfg.n:
                problems.append(f"{INDEX_FILE}: {index.height} rows, expected {cfg.n}")
            ids = index["id"].to_numpy()
            if not np.array_equal(ids, np.arange(index.height)):
                problems.append(f"{INDEX_FILE}: ids are not 0 … {index.height - 1} in order")
            n_tr = int((index["split"] == "train").sum())
            n_te = int((index["split"] == "test").sum())
            if (n_tr, n_te) != (cfg.n_train, cfg.n_test) or \
                    not (index["split"] == pl.Series(np.where(ids < cfg.n_train, "train", "test"))).all():
                problems.append(f"{INDEX_FILE}: split has {n_tr} train / {n_te} test, expected ids "
                                f"< {cfg.n_train} train and the {cfg.n_test} others test")

    # shards
    expected_files = set()
    t_ref: np.ndarray | None = None
    for s in shards:
        rel = s["file"]
        expected_files.add(Path(rel).name)
        p = out / rel
        if not p.exists():
            problems.append(f"missing file {rel}")
            continue
        size = p.stat().st_size
        if size < s["bytes"]:
            problems.append(f"truncated shard {rel}: {size} bytes, expected {s['bytes']}")
            continue
        if size > s["bytes"]:
            problems.append(f"shard {rel} has {size} bytes, expected {s['bytes']}")
            continue
        digest = sha256_file(p)
        if digest != s["sha256"]:
            problems.append(f"checksum mismatch in {rel}: sha256 {digest}, expected {s['sha256']}")
            continue
        try:
            with safe_open(str(p), framework="np") as f:
                names = set(f.keys())
                expected_names = set(ARRAYS) | {"t"}
                if names != expected_names:
                    problems.append(f"{rel}: arrays {sorted(names)}, expected {sorted(expected_names)}")
                    continue
                arrays = {name: f.get_tensor(name) for name in (*INDEX_SOURCE_ARRAYS, "t")}
                shapes = {name: tuple(f.get_slice(name).get_shape()) for name in ARRAYS}
                dtypes = {name: f.get_slice(name).get_dtype() for name in (*ARRAYS, "t")}
        except Exception as e:  # safetensors raises its own error type for damaged headers
            problems.append(f"{rel}: unreadable safetensors file ({type(e).__name__}: {e})")
            continue
        bad = [f"{name} {shapes[name]} (expected {_expected_shape(name, s['rows'], cfg.n_frames)})"
               for name in ARRAYS if shapes[name] != _expected_shape(name, s["rows"], cfg.n_frames)]
        bad += [f"{name} dtype {dt}" for name, dt in dtypes.items()
                if dt != ("I64" if name == "id" else "F64")]
        if arrays["t"].shape != (cfg.n_frames,):
            bad.append(f"t {arrays['t'].shape} (expected ({cfg.n_frames},))")
        if bad:
            problems.append(f"{rel}: wrong arrays: {', '.join(bad)}")
            continue
        if not np.array_equal(arrays["id"], np.arange(s["first_id"], s["first_id"] + s["rows"])):
            problems.append(f"{rel}: ids are not {s['first_id']} … {s['first_id'] + s['rows'] - 1}")
        if t_ref is None:
            t_ref = arrays["t"]
        elif not np.array_equal(arrays["t"], t_ref):
            problems.append(f"{rel}: frame times t differ from those of shard 0")
        if index is not None:
            mine = index.filter(pl.col("shard") == s["shard"])
            theirs = shard_index(arrays, s["shard"], cfg.n_train)
            if mine.height != theirs.height:
                problems.append(f"{INDEX_FILE} has {mine.height} rows of shard {s['shard']}, "
                                f"{rel} has {theirs.height}")
            elif not mine.equals(theirs):
                cols = [col for col in INDEX_SCHEMA if not mine[col].equals(theirs[col])]
                problems.append(f"{INDEX_FILE} disagrees with {rel} in columns {', '.join(cols)}")
    shard_dir = out / SHARD_DIR
    if shard_dir.is_dir():
        for p in sorted(shard_dir.iterdir()):
            if p.name not in expected_files:
                problems.append(f"unexpected file {SHARD_DIR}/{p.name} (not listed in {META_FILE})")
    return problems


# --------------------------------------------------------------------------------------------------
# description (Figure 3 and a text summary)
# --------------------------------------------------------------------------------------------------


def describe(path: str | os.PathLike[str], fig_dir: str | os.PathLike[str] | None = None) -> str:
    """Draw Figure 3 of the paper into `fig_dir` (default DIR/figures) and return a text summary."""
    from didp import viz
    from didp.data import load_meta

    out = Path(path)
    meta = load_meta(out)
    fig_dir = Path(fig_dir) if fig_dir is not None else out / "figures"
    index = pl.read_parquet(out / INDEX_FILE)
    c = meta["counts"]
    lines = [
        f"{out}: {c['accepted']:,} trajectories ({c['train']:,} train / {c['test']:,} test) in "
        f"{len(meta['shards'])} shards, {meta['simulation']['n_frames']} frames at "
        f"{meta['simulation']['frame_dt'] * 1e3:g} ms",
        f"candidates {c['candidates']:,}, rejected (diverged) {c['rejected']:,}, acceptance rate "
        f"{c['acceptance_rate']:.4f}",
        "goal extent [m]:        min       p1       p50      p99      max",
    ]
    for axis in "xyz":
        g = index[f"goal_{axis}"].to_numpy()
        q = np.quantile(g, [0.0, 0.01, 0.5, 0.99, 1.0])
        lines.append(f"  {axis}: " + " ".join(f"{v:8.3f}" for v in q))
    r = np.sqrt(sum(index[f"goal_{a}"].to_numpy() ** 2 for a in "xyz"))
    lines.append(f"  |goal| (distance from the base): {r.min():.3f} … {r.max():.3f} m, "
                 f"median {np.median(r):.3f}")
    tip = index["tip_speed_T"].to_numpy()
    lines.append(f"tip speed at T [m/s]: median {np.median(tip):.2f}, max {tip.max():.2f}; "
                 f"peak tip speed max {index['peak_tip_speed'].max():.2f}")
    paths = viz.figure3(out, fig_dir)
    lines.append("figures: " + ", ".join(str(p) for p in paths.values()))
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m didp.datagen",
        description="Generate (--out), check (--verify) or describe (--describe) the whip "
                    "benchmark dataset (SPEC §4).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--verify", metavar="DIR", help="check a dataset directory; exit 1 on damage")
    mode.add_argument("--describe", metavar="DIR", help="draw Figure 3 and print a summary")
    p.add_argument("--out", metavar="DIR",
                   help="dataset directory to write (with --describe: the figure directory, "
                        "default DIR/figures)")
    p.add_argument("--preset", choices=sorted(DATAGEN_PRESETS), default=None,
                   help="dataset size: small (2,000) or paper (55,000); default small, or the "
                        "recorded one with --resume")
    p.add_argument("--n", type=int, default=None, help="accepted trajectories (overrides the preset)")
    p.add_argument("--n-test", type=int, default=None,
                   help="test-split size (default: the preset's fraction of --n)")
    p.add_argument("--seed", type=int, default=None, help="master seed (default 0)")
    p.add_argument("--threads", type=int, default=None,
                   help="simulator threads (default: all cores); never changes the output")
    p.add_argument("--shard-size", type=int, default=None, help="trajectories per shard (default 1000)")
    p.add_argument("--stride", type=int, default=None, help="record every STRIDE-th 1 ms step (default 10)")
    p.add_argument("--model", metavar="JSON", default=None,
                   help="a sim.WhipModel description (JSON) instead of the default model")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _config_from_args(args: argparse.Namespace, out: Path) -> tuple[DatagenConfig, Any]:
    from didp import sim

    given = {"n": args.n, "n_test": args.n_test, "seed": args.seed, "shard_size": args.shard_size,
             "stride": args.stride, "threads": args.threads}
    preset = args.preset
    model = None
    if args.model is not None:
        try:
            model = sim.WhipModel.from_dict(json.loads(Path(args.model).read_text(encoding="utf-8")))
        except (OSError, ValueError) as e:
            raise DatagenError(f"--model {args.model}: cannot load a model description ({e})") from e
    old = _read_meta(out) if args.resume and out.is_dir() else None
    if old is not None:
        # --resume: whatever was not given on the command line is what the run started with.
        recorded = old["config"]
        preset = preset or recorded["preset"]
        for key in ("n", "n_test", "seed", "shard_size", "stride"):
            if given[key] is None:
                given[key] = recorded[key]
        if model is None:
            model = sim.WhipModel.from_dict(old["model"])
    cfg = DatagenConfig.from_preset(preset or "small", **given)
    return cfg, model


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status (0 ok, 1 damaged dataset, 2 error)."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    try:
        if args.verify is not None:
            problems = verify(args.verify)
            if problems:
                print(f"{args.verify}: {len(problems)} problem(s):", file=sys.stderr)
                for prob in problems:
                    print(f"  - {prob}", file=sys.stderr)
                return 1
            meta = json.loads((Path(args.verify) / META_FILE).read_text(encoding="utf-8"))
            print(f"{args.verify}: OK ({meta['counts']['accepted']:,} trajectories in "
                  f"{len(meta['shards'])} shards; checksums, schema and index match)")
            return 0
        if args.describe is not None:
            print(describe(args.describe, args.out))
            return 0
        if args.out is None:
            raise DatagenError("--out: expected the dataset directory to write, got nothing "
                               "(or use --verify DIR / --describe DIR)")
        out = Path(args.out)
        cfg, model = _config_from_args(args, out)
        meta = generate(out, cfg, resume=args.resume, model=model, progress=not args.quiet,
                        argv=["python", "-m", "didp.datagen", *(sys.argv[1:] if argv is None else argv)])
        c = meta["counts"]
        print(f"{out}: {c['accepted']:,} trajectories ({c['train']:,} train / {c['test']:,} test), "
              f"{c['rejected']:,} diverged candidate(s) dropped, acceptance rate "
              f"{c['acceptance_rate']:.4f}")
        return 0
    except (DatagenError, DatasetError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except ValueError as e:  # bad option values (DatagenConfig) and the like
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted; continue with the same command plus --resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
