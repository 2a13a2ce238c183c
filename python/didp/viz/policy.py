"""A policy's trajectory for one goal: the rope it predicts beside the rope the simulator executes.

    python -m didp.viz policy --run checkpoints/didp-cpu-full-il --goal 0.8,0.3,0.4 --out p.png
    python -m didp.viz policy --run RUN --data data/whip-paper --index 7 --tta head --out p.gif

The trajectory is proposed as ``python -m didp.eval`` proposes it (its sampling and test-time
adaptation), and its joint path is executed as eval executes it
(:func:`didp.execute.simulate_joint_paths`: the joints follow the spline through the frames, the
rope starts from rest). The predicted rope of a full-space policy is its rope coordinates put
through the simulator's own forward kinematics (:func:`rope_points`); a kinematic-space policy
predicts no rope, and its predicted panels say so.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from didp import sim
from didp.viz.common import Scene, animation_frames, check_out, save_animation, save_figure

PREDICTED_COLOR = "#9467bd"
EXECUTED_COLOR = "#1f77b4"


def rope_points(q: np.ndarray, model: sim.WhipModel | None = None) -> np.ndarray:
    """World positions of the rope's material points (B, P, 3) [m] for configurations q (B, n).

    The simulator's own kinematics: the first recorded frame of a one-step rollout that starts at
    q (its tip is ``sim.tip_pose(q)``'s translation)."""
    model = model or sim.default_model()
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != model.ndof:
        raise ValueError(f"q: expected shape (B, {model.ndof}), got {q.shape}")
    m, dt = model.n_joints, 1e-3
    joints = np.repeat(q[:, None, :m], 2, axis=1)  # held still
    r = sim.simulate_joints([0.0, dt], joints, model, dt=dt, duration=dt, rope_q0=q[:, m:])
    return r.points[:, 0]


def goal_from_data(data: str | os.PathLike[str], index: int, split: str = "test") -> np.ndarray:
    """The goal (3,) [m] of trajectory `index` of a dataset split (eval's goal order)."""
    from didp.data import WhipDataset

    goals = WhipDataset(data, split=split, fields=()).goals()
    if not 0 <= index < len(goals):
        raise ValueError(f"--index: expected an integer in [0, {len(goals)}) (the {split} "
                         f"split's size), got {index}")
    return goals[index].astype(np.float64)


@dataclass(frozen=True)
class PolicyTrajectory:
    """One goal's predicted trajectory and its execution.

    Attributes:
        goal: (3,) [m].
        t: (N,) frame times [s].
        q: (N, dim) the prediction (dim = 20 full space, 2 kinematic space; for a θ-space policy
            the joint path its set points prescribe).
        predicted_arm: (N, m + 1, 3) the arm along the predicted joint path.
        predicted_points: (N, P, 3) the predicted rope, or None for a kinematic-space policy.
        executed: the executed rollout (one sample, every simulator step recorded).
        stride: simulator steps per frame.
        label: the policy's name.
    """

    goal: np.ndarray
    t: np.ndarray
    q: np.ndarray
    predicted_arm: np.ndarray
    predicted_points: np.ndarray | None
    executed: sim.Rollout
    stride: int
    label: str

    @property
    def executed_points(self) -> np.ndarray:
        """(N, P, 3) the executed rope at the frame times."""
        return self.executed.points[0, :: self.stride]

    @cached_property
    def executed_arm(self) -> np.ndarray:
        return sim.arm_points(self.executed.q[0, :: self.stride])

    @property
    def executed_distance(self) -> float:
        """‖tip_sim(T) − goal‖ [m] (NaN when the execution diverged)."""
        return float(np.linalg.norm(self.executed.points[0, -1, -1] - self.goal))

    @property
    def predicted_distance(self) -> float | None:
        """‖FK(Q̂_N) − goal‖ [m], None when the policy predicts no rope."""
        if self.predicted_points is None:
            return None
        return float(np.linalg.norm(self.predicted_points[-1, -1] - self.goal))

    def summary(self) -> str:
        g = ", ".join(f"{v:.2f}" for v in self.goal)
        s = f"{self.label}: goal ({g}) m, executed {1e3 * self.executed_distance:.1f} mm"
        if self.predicted_distance is not None:
            s += f", predicted {1e3 * self.predicted_distance:.1f} mm"
        if not self.executed.ok[0]:
            s += f"; {self.executed.status[0]}"
        return s

    def limits(self) -> np.ndarray:
        parts = [self.executed.points[0].reshape(-1, 3), self.predicted_arm.reshape(-1, 3),
                 self.goal[None]]
        if self.predicted_points is not None:
            parts.append(self.predicted_points.reshape(-1, 3))
        return np.concatenate(parts)

    @cached_property
    def rows(self) -> list[tuple[str, str, np.ndarray, np.ndarray | None, np.ndarray | None]]:
        """(name, colour, arm (N, m + 1, 3), rope (N, P, 3) or None, every recorded tip position
        or None) of the predicted and of the executed trajectory."""
        pred_tip = None if self.predicted_points is None else self.predicted_points[:, -1]
        return [("predicted", PREDICTED_COLOR, self.predicted_arm, self.predicted_points, pred_tip),
                ("executed", EXECUTED_COLOR, self.executed_arm, self.executed_points,
                 self.executed.points[0, :, -1])]

    def trail(self, row: int, frame: int) -> np.ndarray | None:
        """The tip's positions up to `frame` of the predicted (row 0) or executed (row 1) rope."""
        tip = self.rows[row][4]
        if tip is None:
            return None
        return tip[: frame + 1] if row == 0 else tip[: frame * self.stride + 1]


def policy_trajectory(run: str | os.PathLike[str], goal: np.ndarray, *, tta: str = "none",
                      priors: Sequence[str] = ("ddp", "kbc"), ddim_steps: int = 10,
                      seed: int = 0) -> PolicyTrajectory:
    """Propose a trajectory for `goal` as ``didp.eval`` does and execute its joint path."""
    from didp import eval as didp_eval
    from didp.execute import simulate_joint_paths
    from didp.policy import Policy
    from didp.tta import TTAConfig

    goal = np.asarray(goal, dtype=np.float64)
    if goal.shape != (3,):
        raise ValueError(f"--goal: expected 3 numbers, got shape {goal.shape}")
    pol = Policy.load(run)
    tcfg = TTAConfig(mode=tta, priors=tuple(priors))
    q = didp_eval.sample_policy(goal[None], pol, tcfg, ddim_steps, seed, batch=1)[0]
    model = sim.default_model()  # what eval executes with
    dt = 1e-3
    stride = int(round(pol.frame_dt / dt))
    if pol.space == "theta":  # set points θ (2, 4): executed by the simulator's own actuation
        executed = sim.simulate(q[None], model, dt=dt, record_every=1)
        frames = np.arange(0, executed.q.shape[1], stride) * dt
        q = sim.theta_joint_path(q[None], frames, model)[0, :, :, 0]
    else:
        executed = simulate_joint_paths(q[None, :, :2], pol.frame_dt, dt=dt, record_every=1)
    full = np.zeros((len(q), model.ndof))
    full[:, : q.shape[1]] = q
    label = f"{Path(run).name} ({pol.space} space" + (f", TTA {tta})" if tta != "none" else ")")
    return PolicyTrajectory(
        goal=goal, t=np.arange(len(q)) * pol.frame_dt, q=q,
        predicted_arm=sim.arm_points(full, model),
        predicted_points=rope_points(full, model) if pol.predicts_rope else None,
        executed=executed, stride=stride, label=label)


NO_ROPE = "this policy predicts\nno rope state"


def _panel(fig: Figure, traj: PolicyTrajectory, row: int, position: tuple[int, int, int],
           legend: bool) -> Scene:
    _, color, _, rope, _ = traj.rows[row]
    ax = fig.add_subplot(*position, projection="3d")
    scene = Scene(ax, traj.goal, traj.limits(), rope_color=color)
    ax.tick_params(labelsize=5)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.label.set_size(6)
    if rope is None:
        ax.text2D(0.5, 0.5, NO_ROPE, ha="center", va="center", fontsize=8, transform=ax.transAxes)
    if legend:
        ax.legend(loc="upper left", fontsize=5)
    return scene


def _show(scene: Scene, traj: PolicyTrajectory, row: int, frame: int, fontsize: float) -> None:
    name, _, arm, rope, _ = traj.rows[row]
    scene.update(arm[frame], None if rope is None else rope[frame], traj.trail(row, frame))
    scene.ax.set_title(f"{name}, t = {traj.t[frame]:.2f} s", fontsize=fontsize)


def policy_figure(traj: PolicyTrajectory, out: str | os.PathLike[str], *, instants: int = 5,
                  size: tuple[float, float] | None = None, dpi: float = 100) -> Path:
    """PNG: the predicted (top row) and executed (bottom row) arm and rope at `instants` evenly
    spaced frames."""
    if not 1 <= instants <= len(traj.t):
        raise ValueError(f"--instants: expected an integer in [1, {len(traj.t)}], got {instants}")
    frames = np.linspace(0, len(traj.t) - 1, instants).round().astype(int)
    fig = Figure(figsize=size or (2.6 * instants, 5.6))
    for row in range(2):
        for j, f in enumerate(frames):
            scene = _panel(fig, traj, row, (2, instants, row * instants + j + 1), legend=j == 0)
            _show(scene, traj, row, int(f), fontsize=8)
    fig.suptitle(traj.summary(), fontsize=9)
    return save_figure(fig, check_out(out, (".png",)), dpi=dpi)


def policy_animation(traj: PolicyTrajectory, out: str | os.PathLike[str], *, every: int = 1,
                     fps: int = 25, size: tuple[float, float] | None = None, dpi: float = 100
                     ) -> Path:
    """GIF / MP4: the predicted and executed arm and rope side by side, one frame per `every`
    frames of the trajectory."""
    frames = animation_frames(len(traj.t), every)
    fig = Figure(figsize=size or (10, 5))
    scenes = [_panel(fig, traj, row, (1, 2, row + 1), legend=True) for row in range(2)]
    fig.suptitle(traj.summary(), fontsize=9)

    def update(f: int) -> None:
        for row, scene in enumerate(scenes):
            _show(scene, traj, row, f, fontsize=9)

    return save_animation(fig, out, frames, update, fps=fps, dpi=dpi)
