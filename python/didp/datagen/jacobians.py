"""The Jacobian layer: each trajectory's exact d goal / d θ, stored beside its shard.

``python -m didp.datagen --out DIR … --jacobians`` adds to a dataset, for every trajectory, the
derivative of its goal (the tip at t = T) with respect to its set points θ, computed by
forward-mode tangents through the very RK4 rollout that made the goal (`sim.rollout_jacobian`, on
the trajectory's own rope in a rope-family dataset): 3 × 8 float64 [m/rad] per trajectory. What it
is for: a first-order model of the goal map around every training θ, goal(θ + δ) ≈ goal + J δ,
that lookups, refinement and training use without simulating (docs/benchmark.md, "First-order
track").

Layout. One file per shard, ``jacobians/jac-KKKKK.safetensors``, holding ``id`` (rows,) and
``goal_jacobian`` (rows, 3, 2, 4); its header names the shard, its rows and the sha256 of the shard
file it was computed from. The shards, index.parquet and their checksums are untouched: a dataset
with the layer is the dataset without it plus ``jacobians/`` and a ``"jacobians"`` entry in
meta.json (files, sizes, sha256, the tangent fingerprint), written last, when every file is done.
Everything that reads a dataset works with or without the layer.

Adding it. The layer can be made with the dataset (``--preset paper --jacobians``) or added to a
finished one (``--out DIR --jacobians``), split across processes or machines with ``--shards
A:B --jacobians`` and finished by ``--finalize DIR --jacobians``. Every file is written atomically
once computed, so an interrupted run continues where it stopped when run again; a file whose header
or bytes do not check out is computed again. Like the shards, the files depend only on the data and
the simulator build: a run refuses a directory whose files were computed with another tangent
fingerprint (the bits of two fixed tangent rollouts), so one layer never mixes two builds.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from didp.atomic import sha256_file, write_json_atomic, write_text_atomic
from didp.config import DatagenConfig
from didp.datagen.layout import (CARD_FILE, META_FILE, PROGRESS_DIR, DatagenError, format_shards,
                                 shard_file, shard_path)
from didp.datagen.locks import directory_lock, shard_locks
from didp.datagen.meta import FINGERPRINT_THETA, read_meta
from didp.datagen.sessions import Session
from didp.datagen.shards import read_shard, read_shard_header, shard_rows, write_shard

JACOBIAN_DIR = "jacobians"
JACOBIAN_FORMAT = "didp-whip-jacobians"
JACOBIAN_FORMAT_VERSION = 1
# The layer's array: name, shape after the row axis, unit, description (meta.json and the card).
JACOBIAN_ARRAY = ("goal_jacobian", (3, 2, 4), "m/rad",
                  "d goal / d θ: jac[i, c, j, s] = ∂ goal_c / ∂ θ[j, s] of trajectory i, exact "
                  "forward-mode tangents through its RK4 rollout (sim.rollout_jacobian), on its "
                  "own rope")
# A stored trajectory never diverged, so its tangent rollout reproduces its goal; the tangent
# path's primal is the f64 kernels' arithmetic up to the order of a few sums (measured: 4e-16 m).
GOAL_TOLERANCE_M = 1e-9
# `--verify` recomputes a few stored Jacobians: on the machine that made them they agree to the bit,
# on a CPU that takes another SIMD path at rounding level; a damaged entry is off by far more.
SPOT_CHECK_RTOL = 1e-9
# Trajectories per `sim.rollout_jacobian` call (only sets how often the progress bar moves).
JACOBIAN_CHUNK = 50


def jacobian_file(k: int) -> str:
    """Path of shard `k`'s Jacobian file relative to the dataset directory."""
    return f"{JACOBIAN_DIR}/jac-{k:05d}.safetensors"


def jacobian_path(out: Path, k: int) -> Path:
    return Path(out) / jacobian_file(k)


def tangent_fingerprint(model: Any) -> str:
    """The first 16 hex digits of the sha256 of two fixed tangent rollouts' bits (tip, d tip/dθ):
    equal fingerprints mean this build, on this CPU, computes the layer's bits."""
    from didp import sim

    tip, jac = sim.rollout_jacobian(np.asarray(FINGERPRINT_THETA, dtype=float), model, threads=1)
    h = hashlib.sha256()
    for a in (tip, jac):
        h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return h.hexdigest()[:16]


def jacobian_header(cfg: DatagenConfig, k: int, shard_sha256: str, fingerprint: str) -> dict[str, Any]:
    """The header of shard `k`'s Jacobian file: what it was computed from."""
    return {"format": JACOBIAN_FORMAT, "format_version": JACOBIAN_FORMAT_VERSION, "shard": k,
            "first_id": k * cfg.shard_size, "rows": shard_rows(cfg, k),
            "shard_file": shard_file(k), "shard_sha256": shard_sha256,
            "tangent_fingerprint": fingerprint}


def compute_jacobians(out: Path, k: int, cfg: DatagenConfig, model: Any,
                      on_chunk: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """d goal / d θ of every trajectory of shard `k` (the arrays of its Jacobian file).

    DatagenError if a tangent rollout does not reproduce its stored goal: then the shard was not
    made by this model, or the simulator changed.
    """
    from didp import sim

    names = ("id", "theta", "goal", "rope") if cfg.ropes else ("id", "theta", "goal")
    arrays = read_shard(shard_path(out, k), names)
    rows = len(arrays["id"])
    jac = np.empty((rows, *JACOBIAN_ARRAY[1]))
    for start in range(0, rows, JACOBIAN_CHUNK):
        sl = slice(start, start + JACOBIAN_CHUNK)
        ropes = arrays["rope"][sl] if cfg.ropes else None
        tip, jac[sl] = sim.rollout_jacobian(arrays["theta"][sl], model, dt=cfg.dt,
                                            duration=cfg.duration, threads=cfg.threads, ropes=ropes)
        off = np.abs(tip - arrays["goal"][sl]).max(axis=1)
        bad = np.flatnonzero(~(off <= GOAL_TOLERANCE_M))
        if bad.size:
            i = start + int(bad[0])
            raise DatagenError(
                f"{shard_file(k)}: the tangent rollout of trajectory {int(arrays['id'][i])} ends "
                f"{off[bad[0]]:.3g} m from its stored goal (expected at most "
                f"{GOAL_TOLERANCE_M:g} m): the shard was not made by this model and simulator")
        if on_chunk is not None:
            on_chunk(len(tip))
    return {"id": arrays["id"], JACOBIAN_ARRAY[0]: jac}


def check_jacobian_file(out: Path, k: int, cfg: DatagenConfig, shard_sha256: str,
                        fingerprint: str | None, recorded: dict[str, Any] | None = None) -> str | None:
    """What is wrong with shard `k`'s Jacobian file (None: it is done and intact).

    `shard_sha256` is the shard file's checksum, `fingerprint` the tangent fingerprint the file
    must carry (None: any), `recorded` its meta.json entry (size and sha256), if listed there.
    """
    path = jacobian_path(out, k)
    name = jacobian_file(k)
    if not path.exists():
        return f"{name} is missing"
    if recorded is not None:
        size = path.stat().st_size
        if size != recorded.get("bytes") or sha256_file(path) != recorded.get("sha256"):
            return (f"checksum mismatch in {name}: {size} bytes, sha256 {sha256_file(path)}; "
                    f"meta.json says {recorded.get('bytes')} bytes, sha256 {recorded.get('sha256')}")
    try:
        header = read_shard_header(path)
    except Exception as e:  # safetensors raises its own error type for damaged files
        return f"{name}: unreadable ({type(e).__name__}: {e})"
    expected = jacobian_header(cfg, k, shard_sha256, header.get("tangent_fingerprint", "?")
                               if fingerprint is None else fingerprint)
    if header != expected:
        diff = {key: header.get(key) for key in expected if header.get(key) != expected[key]}
        return f"{name} does not belong to {shard_file(k)} as it is now: its header has {diff}"
    try:
        arrays = read_shard(path, ("id", JACOBIAN_ARRAY[0]))
    except Exception as e:
        return f"{name}: unreadable arrays ({type(e).__name__}: {e})"
    rows = shard_rows(cfg, k)
    jac = arrays[JACOBIAN_ARRAY[0]]
    if jac.shape != (rows, *JACOBIAN_ARRAY[1]) or jac.dtype != np.float64:
        return (f"{name}: {JACOBIAN_ARRAY[0]} has shape {jac.shape} {jac.dtype}, expected "
                f"{(rows, *JACOBIAN_ARRAY[1])} float64")
    if not np.array_equal(arrays["id"], np.arange(k * cfg.shard_size, k * cfg.shard_size + rows)):
        return f"{name}: its ids are not those of {shard_file(k)}"
    if not np.isfinite(jac).all():
        return f"{name}: {int((~np.isfinite(jac)).sum())} non-finite entries"
    return None


def _shard_checksums(out: Path, meta: dict[str, Any], shards: range) -> dict[int, str]:
    """sha256 of each shard file (from meta.json for a complete dataset, else from the file)."""
    listed = {s["shard"]: s["sha256"] for s in meta.get("shards", [])}
    return {k: listed[k] if k in listed else sha256_file(shard_path(out, k)) for k in shards}


def _recorded_fingerprint(out: Path, cfg: DatagenConfig) -> str | None:
    """The tangent fingerprint the layer's existing files carry (None if there are none)."""
    seen: set[str] = set()
    for k in range(cfg.n_shards):
        path = jacobian_path(out, k)
        if path.exists():
            try:
                fingerprint = read_shard_header(path).get("tangent_fingerprint")
            except Exception:
                continue  # damaged: it will be computed again
            if isinstance(fingerprint, str):
                seen.add(fingerprint)
    if len(seen) > 1:
        raise DatagenError(f"{out}/{JACOBIAN_DIR}: its files were computed by simulators with "
                           f"different tangent fingerprints ({', '.join(sorted(seen))}); remove "
                           f"{JACOBIAN_DIR}/ and compute the layer again")
    return next(iter(seen), None)


def fill_jacobians(out: str | os.PathLike[str], cfg: DatagenConfig, model: Any, *,
                   shards: range | None = None, progress: bool = True,
                   argv: Sequence[str] | None = None) -> int:
    """Compute the Jacobian files of `shards` (default all) that are missing or do not check out;
    returns how many were written. The shards themselves must be done (a finished dataset, or the
    shards of a ``--shards`` run). The run is recorded in generation.json (`argv` is only
    recorded there)."""
    from tqdm import tqdm

    out = Path(out)
    todo = range(cfg.n_shards) if shards is None else shards
    meta = read_meta(out)
    if meta is None:
        raise DatagenError(f"--jacobians: {out} holds no dataset ({META_FILE} is missing)")
    fingerprint = tangent_fingerprint(model)
    on_disk = _recorded_fingerprint(out, cfg)
    if on_disk is not None and on_disk != fingerprint:
        raise DatagenError(
            f"{out}/{JACOBIAN_DIR} was started by a simulator whose tangents have other bits "
            f"(fingerprint {on_disk} on disk, {fingerprint} here: another didp build, or a CPU "
            "without the SIMD path it used); finish it where it started, or remove "
            f"{JACOBIAN_DIR}/ and compute it again (nothing was changed)")
    (out / JACOBIAN_DIR).mkdir(exist_ok=True)
    with shard_locks(out, todo):
        checksums = _shard_checksums(out, meta, todo)
        missing = [k for k in todo
                   if check_jacobian_file(out, k, cfg, checksums[k], fingerprint) is not None]
        bar = tqdm(total=sum(shard_rows(cfg, k) for k in todo),
                   initial=sum(shard_rows(cfg, k) for k in todo if k not in missing),
                   unit="traj", desc="jacobians", disable=not progress, dynamic_ncols=True,
                   smoothing=0.05)
        session = Session(argv, shards=None if shards is None else f"{todo.start}:{todo.stop}",
                          threads=cfg.threads, jacobian_files_reused=len(todo) - len(missing),
                          jacobian_files_written=0, trajectories_differentiated=0)
        try:
            for k in missing:
                arrays = compute_jacobians(out, k, cfg, model, bar.update)
                write_shard(jacobian_path(out, k), arrays,
                            jacobian_header(cfg, k, checksums[k], fingerprint))
                session.entry["jacobian_files_written"] += 1
                session.entry["trajectories_differentiated"] += len(arrays["id"])
                session.record(out)
        finally:
            bar.close()
        session.record(out, finished=True)
    return len(missing)


def layer_doc() -> dict[str, Any]:
    """What meta["jacobians"] says about the array (beside the file list)."""
    name, tail, unit, text = JACOBIAN_ARRAY
    return {"dir": JACOBIAN_DIR, "array": name, "shape": ["n", *tail], "dtype": "float64",
            "unit": unit, "description": text}


def finish_jacobians(out: str | os.PathLike[str]) -> dict[str, Any]:
    """Check every Jacobian file of the finished dataset in `out` and list them in its meta.json
    (and the card); returns meta.json. DatagenError naming the files that are missing or bad,
    with the commands that make them, before any write."""
    from didp.datagen.card import dataset_card

    out = Path(out)
    meta = read_meta(out)
    if meta is None or meta.get("status") != "complete":
        raise DatagenError(f"--jacobians: {out} holds no finished dataset; finish it first")
    cfg = DatagenConfig(**meta["config"])
    fingerprint = _recorded_fingerprint(out, cfg)
    bad = []
    for s in meta["shards"]:
        problem = check_jacobian_file(out, s["shard"], cfg, s["sha256"], fingerprint)
        if problem is not None:
            bad.append((s["shard"], problem))
    if bad:
        lines = [f"{out}: cannot list the Jacobian layer: {len(bad)} of {cfg.n_shards} files are "
                 "not done (nothing was written)"]
        lines += [f"  shard {k}: {problem}" for k, problem in bad[:10]]
        ranges = format_shards(k for k, _ in bad)
        lines.append(f"Make them with `python -m didp.datagen --out {out} --jacobians` (or "
                     f"`--shards R --jacobians` for the ranges {ranges}), then finish again.")
        raise DatagenError("\n".join(lines))
    files = []
    for k in range(cfg.n_shards):
        path = jacobian_path(out, k)
        files.append({"shard": k, "file": jacobian_file(k), "rows": shard_rows(cfg, k),
                      "bytes": path.stat().st_size, "sha256": sha256_file(path)})
    layer = {**layer_doc(), "tangent_fingerprint": fingerprint, "files": files}
    if meta.get("jacobians") == layer:
        shutil.rmtree(out / PROGRESS_DIR, ignore_errors=True)
        return meta
    meta = {**meta, "jacobians": layer}
    with directory_lock(out):
        write_text_atomic(out / CARD_FILE, dataset_card(meta))
        write_json_atomic(out / META_FILE, meta)  # last: the commit point of the layer
    shutil.rmtree(out / PROGRESS_DIR, ignore_errors=True)  # the dataset is done: only locks in it
    return meta


def add_jacobians(out: str | os.PathLike[str], *, threads: int | None = None,
                  shards: range | None = None, progress: bool = True,
                  argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Fill the layer of the dataset in `out` (its `shards`, default all) and, over all shards of a
    finished dataset, list it in meta.json; returns meta.json (`argv`: for generation.json)."""
    from didp import sim

    out = Path(out)
    meta = read_meta(out)
    if meta is None:
        raise DatagenError(f"--jacobians: {out} holds no dataset ({META_FILE} is missing)")
    cfg = DatagenConfig(**{**meta["config"], "threads": threads})
    model = sim.WhipModel.from_dict(meta["model"])
    fill_jacobians(out, cfg, model, shards=shards, progress=progress, argv=argv)
    if shards is None and meta.get("status") == "complete":
        return finish_jacobians(out)
    return read_meta(out) or meta


def spot_check(out: Path, meta: dict[str, Any], per_shard: int = 1) -> list[str]:
    """Recompute `per_shard` trajectories' Jacobians in every file of a listed layer and compare
    them with the stored ones; the problems found. The rows checked follow from each shard's
    checksum, so a given dataset is always checked at the same rows."""
    from didp import sim

    cfg = DatagenConfig(**meta["config"])
    model = sim.WhipModel.from_dict(meta["model"])
    problems = []
    for s in meta["shards"]:
        k, rows = s["shard"], s["rows"]
        rng = np.random.default_rng(int(s["sha256"][:16], 16))
        pick = np.sort(rng.choice(rows, size=min(per_shard, rows), replace=False))
        names = ("theta", "rope") if cfg.ropes else ("theta",)
        arrays = read_shard(shard_path(out, k), names)
        stored = read_shard(jacobian_path(out, k), (JACOBIAN_ARRAY[0],))[JACOBIAN_ARRAY[0]][pick]
        _, fresh = sim.rollout_jacobian(arrays["theta"][pick], model, dt=cfg.dt,
                                        duration=cfg.duration, threads=1,
                                        ropes=arrays["rope"][pick] if cfg.ropes else None)
        scale = np.abs(fresh).max(axis=(1, 2, 3), keepdims=True)
        err = (np.abs(stored - fresh) / scale).max(axis=(1, 2, 3))
        for row, e in zip(pick.tolist(), err.tolist()):
            if not e <= SPOT_CHECK_RTOL:
                problems.append(f"{jacobian_file(k)}: row {row}'s Jacobian differs from a fresh "
                                f"tangent rollout by {e:.3g} of its largest entry (expected at most "
                                f"{SPOT_CHECK_RTOL:g})")
    return problems


def layer_summary(meta: dict[str, Any]) -> str:
    """One line for the card and --verify: the layer's size."""
    layer = meta["jacobians"]
    total = sum(f["bytes"] for f in layer["files"])
    return (f"{len(layer['files'])} files, {total / 1e6:.1f} MB "
            f"({total / meta['counts']['accepted']:.0f} bytes per trajectory)")


__all__ = ["JACOBIAN_ARRAY", "JACOBIAN_DIR", "add_jacobians", "check_jacobian_file",
           "compute_jacobians", "fill_jacobians", "finish_jacobians", "jacobian_file",
           "spot_check", "tangent_fingerprint"]
