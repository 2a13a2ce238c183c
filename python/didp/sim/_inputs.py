"""Argument conversion of the simulator facade: every array argument becomes float64 (any real
dtype, any layout), every scalar is checked, and each error names its argument, what was
expected and what was given (the conventions of :mod:`didp.sim`)."""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
import numpy.typing as npt

from didp import _gvs
from didp._gvs import InvalidValueError

F64 = npt.NDArray[np.float64]

#: The values of ``kernels=`` (:func:`simulate`, :func:`simulate_joints`): ``"auto"`` (the batch
#: path where the CPU has more than one lane and the batch more samples than threads, else the
#: generic path), ``"generic"``, ``"batch"``.
KERNELS: tuple[str, ...] = _gvs.KERNELS


_REAL_KINDS = "fiub"  # float, signed, unsigned, bool


def _f64(x: Any, name: str) -> F64:
    """``x`` as a C-contiguous float64 array; TypeError naming ``name`` if it is not real numbers."""
    if isinstance(x, np.ndarray) and x.dtype == np.float64:
        return np.ascontiguousarray(x)
    if x is None:
        raise TypeError(f"{name}: expected an array of real numbers, got None")
    kind = getattr(getattr(x, "dtype", None), "kind", None)
    if kind is not None and kind not in _REAL_KINDS and kind != "O":
        raise TypeError(f"{name}: expected an array of real numbers, got an array of dtype {x.dtype}")
    try:
        arr = np.asarray(x)
        if arr.dtype.kind not in _REAL_KINDS:
            arr = arr.astype(np.float64)  # object arrays of numbers; strings etc. raise
            if arr.dtype.kind not in _REAL_KINDS:
                raise TypeError
        return np.ascontiguousarray(arr, dtype=np.float64)
    except (TypeError, ValueError, RuntimeError) as e:  # RuntimeError: e.g. a torch tensor that requires grad
        detail = f": {e}" if str(e) else ""
        raise TypeError(
            f"{name}: expected an array of real numbers convertible to float64, "
            f"got {type(x).__name__}{detail}"
        ) from None


def _f64_opt(x: Any, name: str) -> F64 | None:
    return None if x is None else _f64(x, name)


def _real(x: Any, name: str) -> float:
    """A real scalar (not bool); its domain is checked by the core."""
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        raise TypeError(f"{name}: expected a real number, got {type(x).__name__} {x!r}")
    return float(x)


def _int(x: Any, name: str, minimum: int) -> int:
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise TypeError(f"{name}: expected an integer, got {type(x).__name__} {x!r}")
    if int(x) < minimum:
        raise InvalidValueError(f"{name}: expected an integer >= {minimum}, got {int(x)}")
    return int(x)


def _threads(x: Any) -> int | None:
    if x is None:
        return None
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise TypeError(f"threads: expected None or an integer >= 1, got {type(x).__name__} {x!r}")
    if int(x) < 1:
        raise InvalidValueError(f"threads: expected None or an integer >= 1, got {int(x)}")
    return int(x)


def _kernels(x: Any) -> str:
    if not isinstance(x, str):
        raise TypeError(f"kernels: expected one of {', '.join(map(repr, KERNELS))}, got {type(x).__name__} {x!r}")
    return x  # the native layer checks the value


def _shape_str(shape: tuple[int, ...]) -> str:
    return f"({shape[0]},)" if len(shape) == 1 else "(" + ", ".join(map(str, shape)) + ")"
