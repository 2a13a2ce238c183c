"""Generating a dataset: all its shards and then the finishing step, or one range of its shards.

`generate(out, cfg)` fills directory `out` with the dataset `cfg` describes and finishes it
(`finalization.assemble`). `generate(out, cfg, shards=range(a, b))` writes only shards a … b − 1:
several such runs, in processes on one machine or on machines that share the directory, fill one
dataset together, and ``python -m didp.datagen --finalize DIR`` finishes it once they are all done
(docs/scaling.md). Shards are independent (`didp.datagen.shards`), so the result is the bytes of
one run over all shards.

Joining and resuming. The first process writes meta.json (``"status": "in_progress"``); every
other process, and every later run, compares its dataset and its simulator fingerprint with that
file before it writes anything, and refuses a directory that holds another dataset, unrelated
files, or shards computed by a simulator with other bits. A run over all shards continues an
interrupted run only with ``resume=True``; a run over a range always joins (the directory is
shared), reusing the done shards of its range. Either way a shard whose record or bytes do not
check out is generated again.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from didp.atomic import tmp_name, write_json_atomic
from didp.config import DatagenConfig
from didp.datagen.finalization import assemble, finished_shard, report_complete
from didp.datagen.layout import (META_FILE, PROGRESS_DIR, SHARD_DIR, DatagenError, record_path,
                                 remove_shared_tmp, shard_path)
from didp.datagen.locks import directory_lock, shard_locks
from didp.datagen.meta import base_meta, identity_diff, read_meta
from didp.datagen.sessions import Session
from didp.datagen.shards import shard_header, shard_rows, simulate_shard, write_shard

log = logging.getLogger("didp.datagen")

WRITE_PROBE_PREFIX = ".write-probe-"


def _foreign_entries(out: Path) -> list[str]:
    """Names in `out` that no datagen process made (a directory without meta.json may hold only
    the debris of a process that was starting in it)."""
    ours = {PROGRESS_DIR, tmp_name(out / META_FILE).name}
    return sorted(p.name for p in out.iterdir()
                  if p.name not in ours and not p.name.startswith(WRITE_PROBE_PREFIX))


def _check_target(out: Path, old: dict[str, Any] | None, new_meta: dict[str, Any], *,
                  resume: bool, joining: bool) -> None:
    """DatagenError, before any write, unless this run may write dataset `new_meta` into `out`,
    whose meta.json is `old` (None: it has none). A complete `old` of this dataset passes."""
    if old is None:
        entries = _foreign_entries(out) if out.is_dir() else []
        if META_FILE in entries:
            # Another process started this directory since `old` was read (meta.json is
            # written atomically, so it is whole): this run joins or refuses it as it would
            # have had it been there.
            _check_target(out, read_meta(out), new_meta, resume=resume, joining=joining)
            return
        if entries:
            raise DatagenError(f"--out {out}: directory is not empty and holds no {META_FILE} "
                               f"({', '.join(entries[:5])}{', …' if len(entries) > 5 else ''}); "
                               "refusing to write into it")
        return
    diffs = identity_diff(old, new_meta)
    if diffs:
        raise DatagenError(f"{out} already holds a different dataset; nothing was changed. "
                           "Differences: " + "; ".join(diffs) +
                           ". Choose another --out or remove that directory.")
    if old.get("status") == "complete":
        return
    if not (resume or joining):
        raise DatagenError(f"{out} holds an interrupted run of this dataset; pass --resume to "
                           "continue it (nothing was changed)")
    on_disk, here = old.get("simulator_fingerprint"), new_meta["simulator_fingerprint"]
    if on_disk is not None and on_disk != here:
        raise DatagenError(
            f"{out} was started by a simulator that computes different bits (fingerprint "
            f"{on_disk} on disk, {here} here: another didp build, or a CPU without the SIMD "
            "path it used); continuing would mix the two in one dataset. Finish the run where "
            "it started, or remove the directory and generate it again (nothing was changed)")


def _prepare_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise DatagenError(f"--out {out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DatagenError(f"--out {out}: cannot create the directory ({e.strerror or e})") from e
    try:
        fd, probe = tempfile.mkstemp(dir=out, prefix=WRITE_PROBE_PREFIX)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise DatagenError(f"--out {out}: directory is not writable ({e.strerror or e})") from e


def _join(out: Path, new_meta: dict[str, Any], *, resume: bool, joining: bool) -> dict[str, Any]:
    """The meta.json of `out` this run works on: `out`'s own, checked against `new_meta`, or
    `new_meta`, written into a new (or empty) `out`. DatagenError before any write if refused."""
    if out.exists() and not out.is_dir():
        raise DatagenError(f"--out {out}: exists and is not a directory")
    old = read_meta(out) if out.is_dir() else None
    _check_target(out, old, new_meta, resume=resume, joining=joining)
    if old is not None and old.get("status") == "complete":
        return old
    _prepare_dir(out)
    with directory_lock(out):
        # Again under the lock: another process may have started this directory meanwhile.
        remove_shared_tmp(out)
        meta = read_meta(out)
        _check_target(out, meta, new_meta, resume=resume, joining=joining)
        if meta is None:
            write_json_atomic(out / META_FILE, new_meta)
            meta = read_meta(out)
            assert meta is not None
        (out / SHARD_DIR).mkdir(exist_ok=True)
    return meta


def _clean_shard_tmp(out: Path, shards: range) -> None:
    """Delete what a crashed writer of these shards left (hold their locks)."""
    for k in shards:
        tmp_name(shard_path(out, k)).unlink(missing_ok=True)
        tmp_name(record_path(out, k)).unlink(missing_ok=True)


def generate(out: str | os.PathLike[str], cfg: DatagenConfig, *, resume: bool = False,
             model: Any = None, progress: bool = True, argv: Sequence[str] | None = None,
             shards: range | None = None) -> dict[str, Any]:
    """Generate (or finish) the dataset `cfg` describes in directory `out`; returns meta.json.

    A directory that already holds the same complete dataset is left alone (its meta is returned);
    one that holds a different dataset, or unrelated files, raises DatagenError before any write.
    An interrupted run of the same dataset is continued only with `resume=True`. `model` defaults
    to `sim.WhipModel()`; `argv` is only recorded in generation.json.

    With `shards` (a range of shard numbers, within 0 … cfg.n_shards), only those shards are
    generated, joining whatever other processes write into `out` (module docstring), and the
    dataset is not finished: the returned meta.json is the one in progress; finish it with
    `finalization.finalize` once all shards are done.
    """
    from tqdm import tqdm

    from didp import sim

    out = Path(out)
    if model is None:
        model = sim.WhipModel()
    todo = range(cfg.n_shards) if shards is None else shards
    if todo.step != 1 or not 0 <= todo.start < todo.stop <= cfg.n_shards:
        raise DatagenError(f"shards: expected a range within 0 … {cfg.n_shards} (the dataset's "
                           f"shards), got {shards!r}")
    joining = shards is not None
    new_meta = base_meta(cfg, model)

    meta = _join(out, new_meta, resume=resume, joining=joining)
    if meta.get("status") == "complete":
        return report_complete(out, meta)

    session = Session(argv, shards=f"{todo.start}:{todo.stop}" if joining else None,
                      threads=cfg.threads, shards_reused=0, shards_written=0,
                      candidates_simulated=0)
    with shard_locks(out, todo):
        _clean_shard_tmp(out, todo)
        records: dict[int, dict[str, Any]] = {}
        for k in todo:
            rec, problem = finished_shard(out, k, cfg, meta)
            if problem is not None:
                log.warning("shard %d: %s; generating it again", k, problem)
            if rec is not None:
                records[k] = rec
        session.entry["shards_reused"] = len(records)
        if records:
            log.info("resuming: %d of %d shards already done", len(records), len(todo))

        counts = {"accepted": sum(r["rows"] for r in records.values()),
                  "rejected": sum(r["rejected"] for r in records.values())}
        desc = f"datagen {todo.start}:{todo.stop}" if joining else "datagen"
        bar = tqdm(total=sum(shard_rows(cfg, k) for k in todo), initial=counts["accepted"],
                   unit="traj", desc=desc, disable=not progress, dynamic_ncols=True, smoothing=0.05)

        def on_chunk(accepted: int, rejected: int) -> None:
            counts["accepted"] += accepted
            counts["rejected"] += rejected
            session.entry["candidates_simulated"] += accepted + rejected
            bar.set_postfix(accepted=counts["accepted"], rejected=counts["rejected"], refresh=False)
            bar.update(accepted)

        bar.set_postfix(accepted=counts["accepted"], rejected=counts["rejected"], refresh=False)
        try:
            for k in todo:
                if k in records:
                    continue
                arrays, rec = simulate_shard(cfg, model, k, on_chunk)
                header = shard_header(cfg, str(model.hash), k)
                rec["sha256"], rec["bytes"] = write_shard(shard_path(out, k), arrays, header)
                del arrays
                rec["simulator_fingerprint"] = new_meta["simulator_fingerprint"]
                write_json_atomic(record_path(out, k), rec)  # after the shard: it is now done
                records[k] = rec
                session.entry["shards_written"] += 1
                session.record(out)
        finally:
            bar.close()

        if not joining:
            meta = assemble(out, cfg, meta, [records[k] for k in todo])
        session.record(out, finished=True)
    if not joining:
        shutil.rmtree(out / PROGRESS_DIR, ignore_errors=True)
    return meta

