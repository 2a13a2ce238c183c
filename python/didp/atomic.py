"""Atomic file writes: a file is either its old version or its new one, never half-written.

Every writer goes to ``NAME.tmp`` in the same directory, fsyncs it, renames it over ``NAME`` and
fsyncs the directory (POSIX rename is atomic within a file system).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

__all__ = ["commit", "sha256_file", "tmp_name", "write_json_atomic", "write_text_atomic"]


def _fsync(path: Path) -> None:
    """fsync a file, or a directory (so a rename in it is durable)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def commit(tmp: Path, final: Path) -> None:
    """fsync `tmp`, rename it over `final`, fsync the directory: `final` is old or new, never half.

    The file gets the usual permissions (0666 less the umask; some writers create 0600 files)."""
    os.chmod(tmp, 0o666 & ~_umask())
    _fsync(tmp)
    os.replace(tmp, final)
    _fsync(final.parent)


def tmp_name(final: Path) -> Path:
    """The temporary name a writer of `final` uses."""
    return final.with_name(final.name + ".tmp")


def write_text_atomic(path: Path, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    path = Path(path)
    tmp = tmp_name(path)
    tmp.write_text(text, encoding="utf-8")
    commit(tmp, path)


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write `obj` as indented JSON to `path` atomically (floats round-trip exactly)."""
    write_text_atomic(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def sha256_file(path: Path, chunk: int = 1 << 22) -> str:
    """Hex sha256 of a file, read in 4 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()
