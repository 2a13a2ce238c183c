"""The benchmark's distance metrics (docs/benchmark.md): the executed distances of a goal set
(the tips of `didp.execute` against the goals) summarised as mean, median and success rates. A
diverged execution counts as a failure at every threshold.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["SUCCESS_THRESHOLDS_M", "distance_summary"]

# Success thresholds [m], keyed as in metrics.json.
SUCCESS_THRESHOLDS_M = {"10cm": 0.10, "5cm": 0.05, "2cm": 0.02, "1cm": 0.01}


def distance_summary(distances: np.ndarray, ok: np.ndarray | None = None) -> dict[str, Any]:
    """Mean and median distance [m] over the goals that did not diverge, and the success rates
    over all goals (a diverged one, or a NaN distance, fails every threshold)."""
    d = np.asarray(distances, dtype=np.float64)
    valid = np.isfinite(d) if ok is None else (np.asarray(ok, dtype=bool) & np.isfinite(d))
    n = d.shape[0]
    if n == 0:
        raise ValueError("distances: expected at least one goal, got none")
    good = d[valid]
    return {
        "mean_m": float(good.mean()) if good.size else float("nan"),
        "median_m": float(np.median(good)) if good.size else float("nan"),
        "success": {k: float(np.sum(good < thr) / n) for k, thr in SUCCESS_THRESHOLDS_M.items()},
        "diverged": int(n - int(valid.sum())),
    }
