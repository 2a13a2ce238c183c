"""didp: a differentiable GVS simulator of a robot arm whipping a rope in 3D, its benchmark and the
DIDP policy.

Submodules:

- :mod:`didp.sim`: the simulator (NumPy in, NumPy out): models, rollouts, Jacobians.
- :mod:`didp.fk`: differentiable tip forward kinematics and inverse dynamics for torch (imports
  torch).
- :mod:`didp.datagen`, :mod:`didp.data`: the benchmark dataset.
- :mod:`didp.train`, :mod:`didp.policy`, :mod:`didp.tta`: the DIDP policy (``model``,
  ``diffusion``, ``losses``): training, sampling, test-time adaptation (import torch).
- :mod:`didp.eval`, :mod:`didp.execute`, :mod:`didp.refine`, :mod:`didp.metrics`: evaluation
  executed in the simulator, baselines and refinement with exact derivatives.
- :mod:`didp.quickstart`: ``python -m didp.quickstart``, a small demo.

Errors raised by the simulator derive from :class:`GvsError`; :class:`ShapeError` and
:class:`InvalidValueError` are also :class:`ValueError`.

Importing :mod:`didp` does not import torch.
"""

from __future__ import annotations

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

from didp._gvs import DivergenceError, GvsError, InvalidValueError, ShapeError

try:
    __version__: str = version("didp")
except PackageNotFoundError:  # running from a source tree without an install
    from didp._gvs import __version__

if TYPE_CHECKING:
    from didp import fk, quickstart, sim  # noqa: F401

# `fk` is deliberately not in __all__: `from didp import *` must not import torch.
__all__ = [
    "DivergenceError",
    "GvsError",
    "InvalidValueError",
    "ShapeError",
    "__version__",
    "sim",
]

_LAZY_SUBMODULES = {"sim", "fk", "quickstart"}


def __getattr__(name: str) -> Any:
    # Lazy submodules: `didp.sim` costs nothing until used, and `didp.fk` (torch) is only imported
    # when asked for, so data generation works without torch.
    if name in _LAZY_SUBMODULES:
        return import_module(f"didp.{name}")
    raise AttributeError(f"module 'didp' has no attribute {name!r}")
