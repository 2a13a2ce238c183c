"""Executing trajectories in the simulator and the benchmark's distance metrics (docs/benchmark.md).

A policy's trajectory is judged by what the simulator does with its joint path: the two joint
rows at the frame times are the knots of the C² spline that ``sim.simulate_joints`` follows, the
rope responds, and the rope tip at T is compared with the goal. A diverged execution counts as a
failure at every threshold.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from didp import sim

__all__ = ["SUCCESS_THRESHOLDS_M", "distance_summary", "execute_joint_paths", "execute_thetas",
           "simulate_joint_paths"]

# Success thresholds [m], keyed as in metrics.json.
SUCCESS_THRESHOLDS_M = {"10cm": 0.10, "5cm": 0.05, "2cm": 0.02, "1cm": 0.01}


def simulate_joint_paths(joint_path: np.ndarray, frame_dt: float,
                         model: sim.WhipModel | None = None, *, dt: float = 1e-3,
                         record_every: int | None = None, threads: int | None = None
                         ) -> sim.Rollout:
    """The rollouts of joint paths (B, N, 2) [rad] sampled every ``frame_dt`` seconds from t = 0:
    the joints follow the spline through them, the rope responds. ``record_every`` simulator
    steps are recorded (None: only t = 0 and the last frame)."""
    joint_path = np.ascontiguousarray(joint_path, dtype=np.float64)
    if joint_path.ndim != 3 or joint_path.shape[2] != 2:
        raise ValueError(f"joint_path: expected shape (B, N, 2), got {joint_path.shape}")
    n = joint_path.shape[1]
    knot_times = np.arange(n) * float(frame_dt)
    steps = int(round(knot_times[-1] / dt))
    return sim.simulate_joints(knot_times, joint_path, model, dt=dt,
                               record_every=steps if record_every is None else record_every,
                               threads=threads)


def execute_joint_paths(joint_path: np.ndarray, frame_dt: float,
                        model: sim.WhipModel | None = None, *, dt: float = 1e-3,
                        threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run joint paths (B, N, 2) [rad] sampled every ``frame_dt`` seconds from t = 0 through the
    simulator; returns the rope tips at the last frame (B, 3) [m] (NaN where diverged) and the
    per-sample success flags ``ok`` (B,)."""
    r = simulate_joint_paths(joint_path, frame_dt, model, dt=dt, threads=threads)
    tips = np.where(r.ok[:, None], r.tip[:, -1], np.nan)
    return tips, np.asarray(r.ok, dtype=bool)


def execute_thetas(theta: np.ndarray, model: sim.WhipModel | None = None, *,
                   threads: int | None = None, ropes: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Run set points θ (B, 2, 4) [rad] through the simulator (``sim.simulate``, each on its
    rope of ``ropes`` (B, 4) if given); returns the rope tips at T (B, 3) [m] (NaN where
    diverged) and the success flags ``ok`` (B,)."""
    r = sim.simulate(np.ascontiguousarray(theta, dtype=np.float64), model, record_every=500,
                     threads=threads, ropes=ropes)
    ok = np.asarray(r.ok, dtype=bool)
    return np.where(ok[:, None], r.tip[:, -1], np.nan), ok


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
