"""Finishing a dataset: check that every shard is done and intact, write index, card, meta.json.

A run over all shards ends with this step by itself. Runs over ``--shards`` ranges (several
processes or machines sharing one directory, docs/scaling.md) leave it to one
``python -m didp.datagen --finalize DIR`` once they are all done; it writes exactly the files, and
the bytes, that a single run writes at its end.

A shard is done when its completion record (``.progress/shard-KKKKK.json``, written after the shard
file) exists; it is intact when the file has the recorded size and sha256, the record and the
file's header name this dataset (shard number, first id, rows, seed, model hash), and the record
was written by a simulator with the dataset's fingerprint.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import polars as pl

from didp.atomic import commit, sha256_file, tmp_name, write_json_atomic, write_text_atomic
from didp.config import DatagenConfig
from didp.datagen.card import dataset_card
from didp.datagen.layout import (CARD_FILE, INDEX_FILE, META_FILE, PROGRESS_DIR, DatagenError,
                                 format_shards, record_path, remove_shared_tmp, shard_file,
                                 shard_path)
from didp.datagen.locks import directory_lock, shard_locks
from didp.datagen.meta import complete_meta, didp_version, index_entry, read_meta
from didp.datagen.sessions import Session
from didp.datagen.shards import (index_source_arrays, read_shard, read_shard_header, shard_header,
                                 shard_index, shard_rows)


def finished_shard(out: Path, k: int, cfg: DatagenConfig, meta: dict[str, Any]
                   ) -> tuple[dict[str, Any] | None, str | None]:
    """(record, None) if shard `k` is done and intact, (None, None) if it is not done yet, and
    (None, what is wrong) if it is damaged or not this dataset's (then it has to be made again)."""
    rec_path, path = record_path(out, k), shard_path(out, k)
    if not rec_path.exists():
        return None, None
    try:
        rec = json.loads(rec_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        return None, f"its record {PROGRESS_DIR}/{rec_path.name} is unreadable ({e})"
    if not isinstance(rec, dict):
        return None, f"its record {PROGRESS_DIR}/{rec_path.name} is not a JSON object"
    expected = {"shard": k, "file": shard_file(k), "first_id": k * cfg.shard_size,
                "rows": shard_rows(cfg, k)}
    got = {key: rec.get(key) for key in expected}
    if got != expected:
        return None, f"its record says {got}, expected {expected}"
    lacking = [key for key in ("candidates", "rejected", "rejected_examples", "bytes", "sha256")
               if key not in rec]
    if lacking:
        return None, f"its record lacks {', '.join(lacking)}"
    # Either may be absent: records and meta.json of older didp versions carry no fingerprint.
    mine, theirs = rec.get("simulator_fingerprint"), meta.get("simulator_fingerprint")
    if None not in (mine, theirs) and mine != theirs:
        return None, f"written by a simulator with fingerprint {mine}, the dataset's is {theirs}"
    if not path.exists():
        return None, f"{shard_file(k)} is missing although its record says it was written"
    size = path.stat().st_size
    if size != rec.get("bytes"):
        return None, f"{shard_file(k)} has {size} bytes, its record says {rec.get('bytes')}"
    digest = sha256_file(path)
    if digest != rec.get("sha256"):
        return None, (f"checksum mismatch in {shard_file(k)}: sha256 {digest}, recorded "
                      f"{rec.get('sha256')}")
    try:
        header = read_shard_header(path)
    except Exception as e:  # safetensors raises its own error type for damaged headers
        return None, f"{shard_file(k)}: unreadable header ({type(e).__name__}: {e})"
    if header != shard_header(cfg, meta["model_hash"], k):
        return None, (f"{shard_file(k)} belongs to another dataset: header {header}, expected "
                      f"{shard_header(cfg, meta['model_hash'], k)}")
    return rec, None


def check_shards(out: Path, cfg: DatagenConfig, meta: dict[str, Any]) -> list[dict[str, Any]]:
    """The records of all shards, in order; DatagenError naming every missing or bad one."""
    records, missing, bad = [], [], []
    for k in range(cfg.n_shards):
        rec, problem = finished_shard(out, k, cfg, meta)
        if rec is not None:
            records.append(rec)
        elif problem is None:
            missing.append(k)
        else:
            bad.append((k, problem))
    if not missing and not bad:
        return records
    lines = [f"{out}: cannot finalize: {len(missing) + len(bad)} of {cfg.n_shards} shards are not "
             "done (nothing was written)"]
    if missing:
        lines.append(f"  missing (not finished): shards {format_shards(missing)}")
    for k, problem in bad:
        lines.append(f"  bad: shard {k}: {problem}")
    lines.append("Make them (again) with the commands below, which keep the done shards and use "
                 "the recorded settings, then run --finalize again:")
    ranges = format_shards(missing + [k for k, _ in bad]).split(", ")
    lines += [f"  python -m didp.datagen --out {out} --resume --shards {r}" for r in ranges[:10]]
    if len(ranges) > 10:
        lines.append(f"  … and {len(ranges) - 10} more ranges")
    raise DatagenError("\n".join(lines))


def assemble(out: Path, cfg: DatagenConfig, meta: dict[str, Any], records: list[dict[str, Any]]
             ) -> dict[str, Any]:
    """Write index.parquet, README.md and finally the complete meta.json; returns that meta.

    `meta` is the dataset's meta.json in progress, `records` all its shards' completion records in
    order. The caller holds all shard locks. The shards are read one at a time.
    """
    assert [r["shard"] for r in records] == list(range(cfg.n_shards))
    frames = []
    for rec in records:
        arrays = read_shard(shard_path(out, rec["shard"]), index_source_arrays(cfg.ropes))
        frames.append(shard_index(arrays, rec["shard"], cfg.n_train))
    index = pl.concat(frames, how="vertical")
    with directory_lock(out):
        remove_shared_tmp(out)
        index_path = out / INDEX_FILE
        tmp = tmp_name(index_path)
        index.write_parquet(tmp)
        commit(tmp, index_path)
        meta = complete_meta(meta, cfg, records, index_entry(index_path, index.height))
        write_text_atomic(out / CARD_FILE, dataset_card(meta))
        write_json_atomic(out / META_FILE, meta)  # last: the commit point of the whole dataset
    return meta


def report_complete(out: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """Say that `out` already holds the complete dataset, clear debris, and return its meta."""
    # a run killed while removing its .progress/ leaves that behind: it is only debris
    shutil.rmtree(out / PROGRESS_DIR, ignore_errors=True)
    print(f"{out} already holds this complete dataset ({meta['counts']['accepted']:,} "
          "trajectories); nothing to do. Check it with --verify.")
    return meta


def finalize(path: str | os.PathLike[str], *, argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Finish the dataset whose shards runs over ``--shards`` ranges wrote into `path`.

    Checks every shard (module docstring), then writes index.parquet, README.md and the complete
    meta.json, and removes ``.progress/``; returns meta.json. DatagenError, before any write, if a
    shard is missing, damaged or still being written, or if this didp is not the one that started
    the dataset. A complete dataset is left alone.
    """
    out = Path(path)
    if not out.is_dir():
        raise DatagenError(f"--finalize {out}: expected a dataset directory, got no directory")
    meta = read_meta(out)
    if meta is None:
        raise DatagenError(f"--finalize {out}: expected a dataset directory being generated, got "
                           f"no {META_FILE} (start it with `--out {out} --shards A:B`)")
    if meta.get("status") == "complete":
        return report_complete(out, meta)
    if meta.get("didp_version") != didp_version():
        raise DatagenError(f"--finalize {out}: the dataset was started by didp "
                           f"{meta.get('didp_version')}, this is didp {didp_version()}; finalize "
                           "it with the didp that generated its shards (nothing was changed)")
    try:
        cfg = DatagenConfig(**meta["config"])
    except (KeyError, TypeError, ValueError) as e:
        raise DatagenError(f"--finalize {out}: {META_FILE} holds no valid config ({e})") from e
    session = Session(argv, shards=None, threads=None, finalize=True)
    with shard_locks(out, range(cfg.n_shards)):
        records = check_shards(out, cfg, meta)
        meta = assemble(out, cfg, meta, records)
        session.record(out, finished=True)
    shutil.rmtree(out / PROGRESS_DIR, ignore_errors=True)
    return meta
