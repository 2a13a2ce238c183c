"""``python -m didp.bench evals`` and ``sampling``: a table of evaluations, and what test-time
sampling choices buy a trajectory policy."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from didp import sim


def print_evals(dirs: list[Path]) -> list[dict[str, Any]]:
    """One Markdown row per `didp.eval` output directory (its metrics.json; the share within
    2 mm from its results.parquet; Jacobian evaluations per goal for refined policies)."""
    import polars as pl

    rows = []
    print("| evaluation | goals | executed mean | median | < 10 / 5 / 2 / 1 cm | < 2 mm | "
          "predicted mean | < 10 / 5 / 2 / 1 cm | Jacobian evals / goal | trial rollouts / goal | "
          "s / goal |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for d in dirs:
        f = d / "metrics.json"
        if not f.is_file():
            continue
        m = json.loads(f.read_text())
        rows.append(m)
        ex, pr = m["executed"], m["predicted"]

        def succ(s: dict[str, Any]) -> str:
            return " / ".join(f"{s['success'][k]:.3f}" for k in ("10cm", "5cm", "2cm", "1cm"))

        pred = (f"{1e3 * pr['mean_m']:.1f} mm | {succ(pr)}" if pr else "– | –")
        table = d / "results.parquet"
        within_2mm = "–"
        if table.is_file():
            dist = pl.read_parquet(table)["distance"].to_numpy()
            within_2mm = f"{float((np.nan_to_num(dist, nan=np.inf) < 2e-3).mean()):.3f}"
        ref = m.get("settings", {}).get("refine")
        evals = f"{ref['iterations_mean']:.1f}" if ref else "–"
        trials = (f"{ref['trial_rollouts_mean']:.1f}" if ref and
                  ref.get("trial_rollouts_mean") is not None else "–")
        print(f"| {d.name} | {m['n_goals']} | {1e3 * ex['mean_m']:.1f} mm | "
              f"{1e3 * ex['median_m']:.1f} mm | {succ(ex)} | {within_2mm} | {pred} | {evals} | "
              f"{trials} | {m['seconds_per_goal']:.3f} |")
    return rows


def bench_sampling(run: Path, data: Path, n_goals: int, goal_offset: int,
                   ddim_steps: list[int], best_of: list[int], seed: int = 0,
                   threads: int | None = None, temperatures: list[float] | None = None
                   ) -> list[dict[str, Any]]:
    """What test-time sampling choices buy a trajectory policy, on held-out goals: the executed
    distance of its samples against the number of DDIM steps and the sampling temperature (the
    scale of the initial noise), and that of the best of K samples per goal (seeds
    seed + 1000 k, as ``didp.eval`` draws them), picked by their **predicted** tip (the FK of the
    sample's own final configuration: no simulator) or by their **executed** tip (one rollout
    each: the order in which refinement takes them). Prints a table; returns its rows (distances
    in metres)."""
    from didp.eval import load_goals
    from didp.execute import execute_joint_paths
    from didp.metrics import distance_summary
    from didp.policy import Policy

    pol = Policy.load(run)
    if pol.space != "full":
        raise ValueError(f"--run {run}: expected a full-space policy (its samples predict the "
                         f"rope, so they have a predicted tip), got space {pol.space!r}")
    if not best_of or min(best_of) < 1:
        raise ValueError(f"--best-of: expected integers >= 1, got {best_of}")
    goals = load_goals(data, "test", n_goals, goal_offset)

    def distances(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(predicted, executed) distances (B,) of trajectories q (B, N, 20); NaN: diverged."""
        predicted = np.linalg.norm(sim.tip_pose(q[:, -1], threads=threads)[:, :3, 3] - goals,
                                   axis=1)
        tips, _ = execute_joint_paths(np.ascontiguousarray(q[:, :, :2]), pol.frame_dt,
                                      threads=threads)
        return predicted, np.linalg.norm(tips - goals, axis=1)

    def summary(label: str, predicted: np.ndarray, executed: np.ndarray) -> dict[str, Any]:
        ex = distance_summary(executed)  # as didp.eval: the mean over what did not diverge
        return {"setting": label, "predicted_mean_m": float(np.nanmean(predicted)),
                "executed_mean_m": ex["mean_m"], "executed_median_m": ex["median_m"],
                "executed_within_10cm": ex["success"]["10cm"], "diverged": ex["diverged"]}

    rows = []
    for steps in ddim_steps:
        q = pol.sample(goals, ddim_steps=steps, seed=seed)
        rows.append(summary(f"1 sample, {steps} DDIM steps", *distances(q)))
    for tau in temperatures or []:
        q = pol.sample(goals, seed=seed, temperature=tau)
        rows.append(summary(f"1 sample, temperature {tau:g}", *distances(q)))
    k_max = max(best_of)
    pred, ex = map(np.array, zip(*(distances(pol.sample(goals, seed=seed + 1000 * k))
                                   for k in range(k_max))))  # (K, B) each
    ex_inf = np.nan_to_num(ex, nan=np.inf)
    cols = np.arange(len(goals))
    for k in sorted(set(best_of)):
        by_pred = np.argmin(np.nan_to_num(pred[:k], nan=np.inf), axis=0)
        rows.append(summary(f"best of {k} by predicted tip", pred[:k][by_pred, cols],
                            ex[:k][by_pred, cols]))
        by_exec = np.argmin(ex_inf[:k], axis=0)
        rows.append(summary(f"best of {k} by executed tip", pred[:k][by_exec, cols],
                            ex[:k][by_exec, cols]))
    finite = np.isfinite(ex)
    corr = float(np.corrcoef(pred[finite], ex[finite])[0, 1])
    print(f"{run}: {len(goals)} test goals from index {goal_offset}, seed {seed}")
    print("| setting | predicted mean | executed mean | median | < 10 cm |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['setting']} | {1e3 * r['predicted_mean_m']:.1f} mm | "
              f"{1e3 * r['executed_mean_m']:.1f} mm | {1e3 * r['executed_median_m']:.1f} mm | "
              f"{r['executed_within_10cm']:.3f} |")
    print(f"correlation of predicted and executed distance over the {k_max} × {len(goals)} "
          f"samples (10 DDIM steps): {corr:.2f}")
    return rows
