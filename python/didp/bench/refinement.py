"""``python -m didp.bench refine``: nearest + refine timed on the batch and the generic path, which
must agree to the bit (docs/performance.md)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from didp import sim
from didp.bench.machine import machine_description


def bench_refine(data: Path, n_goals: int, goal_offset: int, repeat: int,
                 threads: int | None) -> dict[str, Any]:
    """nearest + refine as ``python -m didp.eval --policy nearest+refine`` runs it on a dataset
    without a Jacobian layer (the policy's nearest training θ, ordered by their stored goals,
    every Jacobian simulated), timed on the batch path (``kernels="auto"``) and on the generic
    path, the two alternated in each of ``repeat`` rounds; raises if the two paths' refined θ,
    errors or counts differ in any bit."""
    from didp.data import WhipDataset
    from didp.eval import POLICY_DEFAULTS
    from didp.refine import RefineConfig, nearest_indices, refine

    if repeat < 1 or n_goals < 1:
        raise ValueError(f"--repeat, --n-goals: expected integers >= 1, got {repeat}, {n_goals}")
    train, test = WhipDataset(data, split="train"), WhipDataset(data, split="test")
    goals = test.goals()[goal_offset:goal_offset + n_goals].astype(np.float64)
    if len(goals) < n_goals:
        raise ValueError(f"--n-goals: expected at most {len(test) - goal_offset} (the test split "
                         f"after --goal-offset), got {n_goals}")
    k = POLICY_DEFAULTS["nearest+refine"]["samples"]
    near = nearest_indices(goals, train.goals(), k=k)
    proposals, tips = train.thetas()[near], train.goals()[near]
    seconds: dict[str, list[float]] = {"auto": [], "generic": []}
    results = {}
    for r in range(repeat):
        for kernels in ("auto", "generic") if r % 2 == 0 else ("generic", "auto"):
            cfg = RefineConfig(starts=k, threads=threads, kernels=kernels, progress=False)
            res = refine(proposals, goals, cfg, known_tips=tips)
            seconds[kernels].append(res.seconds)
            results[kernels] = res
            print(f"round {r + 1}, {kernels} kernels: {res.seconds_per_goal:.3f} s per goal",
                  file=sys.stderr)
    a, b = results["auto"], results["generic"]
    for name in ("theta", "tip", "error", "evaluations", "trial_rollouts", "start"):
        if not np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True):
            raise AssertionError(f"refinement: the batch and the generic path differ in {name}")
    ratios = [g / t for g, t in zip(seconds["generic"], seconds["auto"])]
    return {"machine": machine_description(), "simd": sim.simd_level(), "threads": threads,
            "n_goals": len(goals), "goal_offset": goal_offset, "starts": k,
            "seconds_per_goal": {kk: [t / len(goals) for t in v] for kk, v in seconds.items()},
            "batch_path_speedup": float(np.median(ratios)),
            "jacobian_evaluations_per_goal": float(a.evaluations.mean()),
            "trial_rollouts_per_goal": float(np.mean(a.trial_rollouts)),
            "within_2mm": float(np.mean(a.error < 2e-3)),
            "mean_error_mm": float(1e3 * a.error[np.isfinite(a.error)].mean())}


def print_refine(r: dict[str, Any]) -> None:
    print(f"machine: {r['machine']}, simulator kernels: {r['simd']}, threads: {r['threads']}")
    print(f"nearest + refine on test goals {r['goal_offset']} … {r['goal_offset'] + r['n_goals'] - 1}"
          f" ({r['starts']} nearest training θ each, ordered by their stored goals, every "
          f"Jacobian simulated), the two paths alternated in each round, the same bits on both:")
    for kernels, label in (("auto", "batch path (kernels='auto')"), ("generic", "generic path")):
        v = r["seconds_per_goal"][kernels]
        print(f"  {label + ':':30s} {min(v):.3f} s per goal at best, {np.median(v):.3f} median")
    print(f"  batch path against the generic path: {r['batch_path_speedup']:.2f}x (median of the "
          f"rounds' ratios)")
    print(f"  per goal: {r['jacobian_evaluations_per_goal']:.2f} Jacobian evaluations, "
          f"{r['trial_rollouts_per_goal']:.2f} trial rollouts; {r['within_2mm']:.3f} within 2 mm, "
          f"mean {r['mean_error_mm']:.2f} mm")
