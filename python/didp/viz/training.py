"""Training curves of a run from its metrics.jsonl (keys written by didp.train).

    python -m didp.viz training --run runs/didp-cpu-full-il --out curves.png

Three panels against the step: the loss and its terms (train, and held-out with the EMA weights,
dashed), the held-out executed / predicted mean distance [mm] when recorded, and the learning rate.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from didp.viz.common import check_out, save_figure


def read_metrics(run: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The records of RUN/metrics.jsonl (a torn last line is dropped, as train does)."""
    from didp.train.rundir import METRICS_FILE, read_metrics_lines

    run = Path(run)
    if not (run / METRICS_FILE).is_file():
        raise ValueError(f"--run: expected a training run directory holding {METRICS_FILE}, "
                         f"got {str(run)!r} without one")
    recs = [json.loads(line) for line in read_metrics_lines(run, 1 << 62)]
    if not recs:
        raise ValueError(f"--run: expected at least one record in {run / METRICS_FILE}, got none")
    return recs


def _series(recs: list[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    rows = [(r["step"], r[key]) for r in recs if r.get(key) is not None and "step" in r]
    a = np.array(rows, dtype=np.float64).reshape(-1, 2)
    return a[:, 0], a[:, 1]


def _keys(recs: list[dict[str, Any]], prefix: str) -> list[str]:
    seen: dict[str, None] = {}
    for r in recs:
        for k in r:
            if k.startswith(prefix):
                seen[k] = None
    return list(seen)


def _log_if_positive(ax: Any) -> None:
    ys = [np.asarray(line.get_ydata(), dtype=np.float64) for line in ax.get_lines()]
    ys = [y[np.isfinite(y)] for y in ys]
    if ys and all(y.size and (y > 0).all() for y in ys):
        ax.set_yscale("log")


def training_figure(run: str | os.PathLike[str], out: str | os.PathLike[str], *,
                    size: tuple[float, float] = (15, 4.2), dpi: float = 110) -> Path:
    """Draw the run's training curves into a PNG."""
    out = check_out(out, (".png",))
    recs = read_metrics(run)
    fig = Figure(figsize=size)
    ax_loss, ax_dist, ax_lr = fig.subplots(1, 3)
    colors = iter(f"C{i}" for i in range(100))
    for key in _keys(recs, "loss"):
        color = next(colors)
        ax_loss.plot(*_series(recs, key), lw=0.9, color=color, label=key)
        if any(f"val_{key}" in r for r in recs):
            ax_loss.plot(*_series(recs, f"val_{key}"), "o--", ms=3, lw=0.9, color=color,
                         label=f"held-out {key} (EMA)")
    _log_if_positive(ax_loss)
    ax_loss.set_title("loss terms")
    ax_loss.set_ylabel("loss")

    dist = _keys(recs, "val_executed_mean_m") + _keys(recs, "val_predicted_mean_m")
    for key in dist:
        steps, v = _series(recs, key)
        kind = "executed ‖tip_sim − goal‖" if "executed" in key else "predicted ‖FK(Q̂) − goal‖"
        guidance = key.split("_mean_m")[1].lstrip("_")
        ax_dist.plot(steps, 1e3 * v, "s-" if "executed" in key else "o--", ms=3, lw=0.9,
                     label=kind + (f", guidance {guidance[1:]}" if guidance else ""))
    if dist:
        _log_if_positive(ax_dist)
    else:
        ax_dist.text(0.5, 0.5, "no held-out distances in metrics.jsonl", ha="center",
                     va="center", transform=ax_dist.transAxes)
    ax_dist.set_title("held-out goals: mean distance")
    ax_dist.set_ylabel("mean distance [mm]")

    ax_lr.plot(*_series(recs, "lr"), lw=1, color="k")
    ax_lr.set_title("learning rate")
    ax_lr.set_ylabel("lr")
    for ax in (ax_loss, ax_dist, ax_lr):
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
    fig.suptitle(f"training: {Path(run).name} ({len(recs)} records)")
    fig.tight_layout()
    return save_figure(fig, out, dpi=dpi)
