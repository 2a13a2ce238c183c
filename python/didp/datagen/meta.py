"""meta.json: what a dataset is (config, model, sampler, simulator fingerprint) and what it holds.

A run writes `base_meta` (``"status": "in_progress"``) before its first shard; every process that
joins the directory compares itself with it (`identity_diff`, the simulator fingerprint), and the
finishing step completes it with the counts, the index and the shard list (`complete_meta`).

The text values written here (descriptions, rules) are part of every dataset's bytes: keep them
byte for byte, or a regenerated dataset no longer equals the published one.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from didp.atomic import sha256_file
from didp.config import DatagenConfig
from didp.datagen.layout import FORMAT, FORMAT_VERSION, INDEX_FILE, META_FILE, DatagenError
from didp.datagen.shards import T_ARRAY, index_columns_doc, shard_arrays

# Keys of meta["config"] that a run and the directory it writes into must agree on.
IDENTITY_KEYS = ("preset", "n", "n_test", "seed", "shard_size", "stride", "dt", "duration",
                 "ropes")

# Top-level keys of meta.json that a run and the directory it writes into must agree on.
IDENTITY_META_KEYS = ("format", "format_version", "didp_version", "model_hash")

# Two fixed θ [rad] inside the sampling box (docs/benchmark.md, "Actions"), for
# `simulator_fingerprint`.
FINGERPRINT_THETA = ((((0.9, -2.1, 2.8, 0.3), (-1.2, 0.5, 0.7, -0.4))),
                     (((-2.5, 1.7, -0.6, 3.0), (0.6, -1.4, -0.2, 0.1))))


def didp_version() -> str:
    """The version of the installed didp package ("unknown" when it has none)."""
    import didp

    return str(getattr(didp, "__version__", "unknown"))


def _array_doc(cfg: DatagenConfig) -> dict[str, Any]:
    doc = {}
    for name, (tail, unit, text) in shard_arrays(cfg.ropes).items():
        shape = ["n"] + [cfg.n_frames if d == "F" else d for d in tail]
        doc[name] = {"shape": shape, "dtype": "int64" if name == "id" else "float64", "unit": unit,
                     "description": text}
    doc[T_ARRAY[0]] = {"shape": [cfg.n_frames], "dtype": "float64", "unit": T_ARRAY[1],
                       "description": T_ARRAY[2]}
    return doc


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

    meta: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "status": "in_progress",
        "didp_version": didp_version(),
        "simulator_fingerprint": simulator_fingerprint(model),
        "config": cfg.identity(),
        "model_hash": str(model.hash),
        "model": model.to_dict(),
        "sampler": {
            "theta_shape": [2, 4],
            # Written into every dataset as is (the published meta.json holds this very string).
            "distribution": "independent uniform per entry (docs/benchmark.md, Actions)",
            # per entry θ[j, s]: the bounds `sim.sample_theta` draws from (docs/benchmark.md)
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
        "index_columns": index_columns_doc(cfg.ropes),
    }
    if cfg.ropes:
        meta["rope_family"] = rope_family_doc(model)
    return meta


def rope_family_doc(model: Any) -> dict[str, Any]:
    """meta["rope_family"]: the ranges a rope-family dataset draws each trajectory's rope from."""
    from didp import ropes

    nominal = ropes.nominal_rope(model)
    return {
        "params": list(ropes.sim.ROPE_PARAMS),
        "nominal": nominal.tolist(),
        "length_m": list(ropes.LENGTH_RANGE_M),
        "factor_range": list(ropes.FACTOR_RANGE),
        "max_damping_rate": ropes.MAX_DAMPING_RATE,
        "distribution": "length uniform in length_m; density, Young's modulus and damping "
                        "log-uniform factors of the nominal values in factor_range; kept only if "
                        "the damping rate η / (ρ L²) is at most max_damping_rate × the nominal "
                        "rope's (docs/ropes.md)",
        "rng": "the shard's generator, right after each batch's θ (didp.ropes.sample_ropes)",
    }


def complete_meta(meta: dict[str, Any], cfg: DatagenConfig, records: list[dict[str, Any]],
                  index: dict[str, Any]) -> dict[str, Any]:
    """The final meta.json: `meta` (in progress) with the counts, the index and the shard list.

    `records` are the shards' completion records in shard order; `index` describes index.parquet
    (file, rows, sha256, bytes).
    """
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
    meta["index"] = index
    meta["shards"] = [{key: r[key] for key in ("shard", "file", "rows", "first_id", "candidates",
                                              "rejected", "bytes", "sha256")} for r in records]
    return meta


def identity_diff(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """How the dataset `old` (on disk) differs from `new` (requested): one line per key."""
    diffs = []
    for key in IDENTITY_META_KEYS:
        if old.get(key) != new.get(key):
            diffs.append(f"{key}: {old.get(key)!r} on disk, {new.get(key)!r} requested")
    old_cfg, new_cfg = old.get("config", {}), new["config"]
    for key in IDENTITY_KEYS:
        if old_cfg.get(key) != new_cfg.get(key):
            diffs.append(f"{key}: {old_cfg.get(key)!r} on disk, {new_cfg.get(key)!r} requested")
    return diffs


def read_meta(out: Path) -> dict[str, Any] | None:
    """meta.json of directory `out`, None if it has none (DatagenError if it is not ours)."""
    path = out / META_FILE
    if not path.exists():
        return None
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise DatagenError(f"{path}: cannot read it as JSON ({e}); not overwriting it") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        format_ = meta.get("format") if isinstance(meta, dict) else None
        raise DatagenError(f"{path}: not a {FORMAT} meta.json (format {format_!r}); "
                           "not overwriting this directory")
    return meta


def index_entry(path: Path, rows: int) -> dict[str, Any]:
    """meta["index"]: the index file's name, rows, sha256 and size."""
    return {"file": INDEX_FILE, "rows": rows, "sha256": sha256_file(path),
            "bytes": path.stat().st_size}
