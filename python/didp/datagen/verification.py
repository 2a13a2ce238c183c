"""`verify`: check a finished dataset directory against its meta.json (``--verify DIR``)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from safetensors import safe_open

from didp.atomic import sha256_file
from didp.config import DatagenConfig
from didp.datagen.jacobians import check_jacobian_file, spot_check
from didp.datagen.layout import FORMAT, FORMAT_VERSION, INDEX_FILE, META_FILE, SHARD_DIR
from didp.datagen.shards import (index_schema, index_source_arrays, shard_arrays, shard_index,
                                 shard_rows)


def _expected_shape(name: str, rows: int, n_frames: int) -> tuple[int, ...]:
    tail = shard_arrays(True)[name][0]
    return (rows, *(n_frames if d == "F" else int(d) for d in tail))


def verify(path: str | os.PathLike[str]) -> list[str]:
    """Check a dataset directory; returns the problems found (empty: the dataset is intact).

    Checks meta.json (present, complete, counts add up), every shard (present, size, sha256,
    arrays with the right names, shapes and dtypes, ids), index.parquet (present, checksum, schema,
    ids, splits) and that the index rows equal those recomputed from the shards; a dataset with a
    Jacobian layer, its files too (`verify_jacobians`).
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
                "with `python -m didp.datagen --out DIR --resume` (a run split with --shards: "
                "finish its ranges, then `python -m didp.datagen --finalize DIR`)"]
    for key in ("config", "counts", "shards", "index", "split", "model_hash", "model"):
        if key not in meta:
            problems.append(f"{META_FILE}: missing key {key!r}")
    if problems:
        return problems
    try:
        cfg = DatagenConfig(**meta["config"])
    except (TypeError, ValueError) as e:
        return [f"{META_FILE}: invalid config ({e})"]
    arrays_expected = shard_arrays(cfg.ropes)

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
                s["rows"] != shard_rows(cfg, i):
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
            expected = index_schema(cfg.ropes)
            if list(schema) != list(expected) or any(schema[k] != v for k, v in expected.items()):
                problems.append(f"{INDEX_FILE}: schema {schema}, expected {expected}")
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
                expected_names = set(arrays_expected) | {"t"}
                if names != expected_names:
                    problems.append(f"{rel}: arrays {sorted(names)}, expected {sorted(expected_names)}")
                    continue
                arrays = {name: f.get_tensor(name)
                          for name in (*index_source_arrays(cfg.ropes), "t")}
                shapes = {name: tuple(f.get_slice(name).get_shape()) for name in arrays_expected}
                dtypes = {name: f.get_slice(name).get_dtype() for name in (*arrays_expected, "t")}
        except Exception as e:  # safetensors raises its own error type for damaged headers
            problems.append(f"{rel}: unreadable safetensors file ({type(e).__name__}: {e})")
            continue
        bad = [f"{name} {shapes[name]} (expected {_expected_shape(name, s['rows'], cfg.n_frames)})"
               for name in arrays_expected if shapes[name] != _expected_shape(name, s["rows"], cfg.n_frames)]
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
                cols = [col for col in index_schema(cfg.ropes) if not mine[col].equals(theirs[col])]
                problems.append(f"{INDEX_FILE} disagrees with {rel} in columns {', '.join(cols)}")
    shard_dir = out / SHARD_DIR
    if shard_dir.is_dir():
        for p in sorted(shard_dir.iterdir()):
            if p.name not in expected_files:
                problems.append(f"unexpected file {SHARD_DIR}/{p.name} (not listed in {META_FILE})")
    if "jacobians" in meta and not problems:
        problems += verify_jacobians(out, meta, cfg)
    return problems


def verify_jacobians(out: Path, meta: dict[str, Any], cfg: DatagenConfig) -> list[str]:
    """The problems of a dataset's Jacobian layer: every listed file's checksum, header, shape and
    ids, then a fresh tangent rollout of one trajectory per file (`jacobians.spot_check`)."""
    layer = meta["jacobians"]
    files = layer.get("files", [])
    if [f.get("shard") for f in files] != list(range(cfg.n_shards)):
        return [f"{META_FILE}: the Jacobian layer lists shards "
                f"{[f.get('shard') for f in files]}, expected 0 … {cfg.n_shards - 1}"]
    problems = [p for f, s in zip(files, meta["shards"])
                if (p := check_jacobian_file(out, s["shard"], cfg, s["sha256"],
                                             layer.get("tangent_fingerprint"), f)) is not None]
    return problems or spot_check(out, meta)
