"""Executing a policy's output in the simulator (docs/benchmark.md, "Task and metrics").

A policy proposes a trajectory or set points θ; it is judged by what the simulator does with it.
**Executing** a joint path (B, N, 2) [rad], the two joint rows of a trajectory at its frame
times, means that the joints follow the C² cubic spline through those knots (zero velocity at
t = 0, the rope at rest; ``sim.simulate_joints``), the rope responds, and the rope tip at the last
frame is the outcome (`execute_joint_paths`; `simulate_joint_paths` keeps the whole rollout).
Executing θ (B, 2, 4) means that the simulator's actuation follows the set points
(``sim.simulate``, each on its own rope if ``ropes`` is given), and the outcome is the tip at T
(`execute_thetas`). A diverged execution has no tip (NaN) and ``ok`` False; `didp.metrics`
counts it as a failure at every threshold.
"""

from __future__ import annotations

import numpy as np

from didp import sim

__all__ = ["execute_joint_paths", "execute_thetas", "simulate_joint_paths"]


def simulate_joint_paths(joint_path: np.ndarray, frame_dt: float,
                         model: sim.WhipModel | None = None, *, dt: float = 1e-3,
                         record_every: int | None = None, threads: int | None = None,
                         ropes: np.ndarray | None = None) -> sim.Rollout:
    """The rollouts of joint paths (B, N, 2) [rad] sampled every ``frame_dt`` seconds from t = 0:
    the joints follow the spline through them, the rope (row b of ``ropes`` (B, 4) if given)
    responds. ``record_every`` simulator steps are recorded (None: only t = 0 and the last
    frame)."""
    joint_path = np.ascontiguousarray(joint_path, dtype=np.float64)
    if joint_path.ndim != 3 or joint_path.shape[2] != 2:
        raise ValueError(f"joint_path: expected shape (B, N, 2), got {joint_path.shape}")
    n = joint_path.shape[1]
    knot_times = np.arange(n) * float(frame_dt)
    steps = int(round(knot_times[-1] / dt))
    return sim.simulate_joints(knot_times, joint_path, model, dt=dt,
                               record_every=steps if record_every is None else record_every,
                               threads=threads, ropes=ropes)


def execute_joint_paths(joint_path: np.ndarray, frame_dt: float,
                        model: sim.WhipModel | None = None, *, dt: float = 1e-3,
                        threads: int | None = None, ropes: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Run joint paths (B, N, 2) [rad] sampled every ``frame_dt`` seconds from t = 0 through the
    simulator (each on its rope of ``ropes`` (B, 4) if given); returns the rope tips at the last
    frame (B, 3) [m] (NaN where diverged) and the per-sample success flags ``ok`` (B,)."""
    r = simulate_joint_paths(joint_path, frame_dt, model, dt=dt, threads=threads, ropes=ropes)
    tips = np.where(r.ok[:, None], r.tip[:, -1], np.nan)
    return tips, np.asarray(r.ok, dtype=bool)


def execute_thetas(theta: np.ndarray, model: sim.WhipModel | None = None, *,
                   threads: int | None = None, ropes: np.ndarray | None = None,
                   kernels: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """Run set points θ (B, 2, 4) [rad] through the simulator (``sim.simulate`` on ``kernels``,
    each on its rope of ``ropes`` (B, 4) if given); returns the rope tips at T (B, 3) [m] (NaN
    where diverged) and the success flags ``ok`` (B,)."""
    r = sim.simulate(np.ascontiguousarray(theta, dtype=np.float64), model, record_every=500,
                     threads=threads, ropes=ropes, kernels=kernels)
    ok = np.asarray(r.ok, dtype=bool)
    return np.where(ok[:, None], r.tip[:, -1], np.nan), ok
