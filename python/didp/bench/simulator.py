"""``python -m didp.bench sim``: rollouts and Jacobian evaluations per second, on 1 and 2 threads
and on the batch and the generic path (docs/performance.md)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from didp import sim
from didp.bench.machine import machine_description


def _rates(theta: np.ndarray, seconds: float, threads: int) -> dict[str, float]:
    """A batch's timing as rates."""
    return {"seconds_per_batch": seconds, "rollouts_per_second": len(theta) / seconds,
            "ms_per_rollout_per_thread": 1e3 * seconds * threads / len(theta)}


def bench_sim(batch: int, repeat: int, seed: int) -> dict[str, Any]:
    """Times `sim.simulate` on a batch of θ (0.5 s, dt 1 ms, 51 frames) on 1 and 2 threads, on
    the batch path and the generic path (only the generic one where the CPU has one lane), then
    on 1 thread rollouts with exact d tip(T)/dθ and torque-driven rollouts (`simulate_torques`)
    replaying the θ rollouts' joint torques.

    ``threads_1`` and ``threads_2`` are what ``simulate`` runs by default (the batch path where
    there is one); ``paths`` holds both paths' timings, the best of ``repeat`` rounds. Each round
    runs every path and thread count once, so that a shared machine's changing speed meets both
    paths; the batch path's speed-ups are the medians of the rounds' ratios.
    """
    theta = sim.sample_theta(batch, seed)
    sim.simulate(theta[:2], record_every=10)  # warm-up (page faults, thread pools)
    results: dict[str, Any] = {"batch": batch, "repeat": repeat, "machine": machine_description(),
                               "simd": sim.simd_level(), "lanes": sim.lane_count(), "paths": {}}
    paths = ("batch", "generic") if sim.lane_count() > 1 else ("generic",)
    runs: dict[tuple[str, int], list[float]] = {(k, t): [] for k in paths for t in (1, 2)}
    for _ in range(repeat):
        for (kernels, threads), times in runs.items():
            t0 = time.perf_counter()
            sim.simulate(theta, record_every=10, threads=threads, kernels=kernels)
            times.append(time.perf_counter() - t0)
    for kernels in paths:
        results["paths"][kernels] = {f"threads_{t}": _rates(theta, min(runs[kernels, t]), t) for t in (1, 2)}
    default = results["paths"][paths[0]]
    results |= default
    results["speedup_2_threads"] = default["threads_1"]["seconds_per_batch"] / default["threads_2"]["seconds_per_batch"]
    if "batch" in results["paths"]:
        results["batch_path_speedup"] = {
            f"threads_{t}": float(np.median([g / b for g, b in zip(runs["generic", t], runs["batch", t], strict=True)]))
            for t in (1, 2)}
    # Exact d tip(T)/dθ (8 forward-mode tangents) on one thread, on each path: a batch of 8 (two
    # groups of lanes on AVX2, one on AVX-512), the paths alternated in each of `repeat` rounds so
    # that a shared machine's changing speed meets both; the best time of each, and the median
    # of the rounds' ratios.
    jacobian_batch = theta[:8]
    results["jacobian_batch"] = len(jacobian_batch)
    seconds: dict[str, list[float]] = {kernels: [] for kernels in paths}
    for _ in range(repeat):
        for kernels in paths:
            t0 = time.perf_counter()
            sim.rollout_jacobian(jacobian_batch, threads=1, kernels=kernels)
            seconds[kernels].append(time.perf_counter() - t0)
    results["jacobian_paths"] = {k: {"ms_per_jacobian": 1e3 * min(t) / len(jacobian_batch),
                                     "jacobians_per_second": len(jacobian_batch) / min(t)} for k, t in seconds.items()}
    tj = results["jacobian_paths"][paths[0]]["ms_per_jacobian"] / 1e3
    results["rollout_jacobian_ms"] = 1e3 * tj
    results["tangent_cost_ratio"] = tj / (default["threads_1"]["seconds_per_batch"] / batch)
    if "batch" in seconds:
        ratios = [g / b for g, b in zip(seconds["generic"], seconds["batch"], strict=True)]
        results["jacobian_batch_path_speedup"] = float(np.median(ratios))
    # Torque-driven rollouts replaying the θ rollouts' joint torques (their 51 recorded frames
    # as knots) on one thread, the paths alternated in each round likewise.
    recorded = sim.simulate(theta, record_every=10)
    seconds = {kernels: [] for kernels in paths}
    for _ in range(repeat):
        for kernels in paths:
            t0 = time.perf_counter()
            replay = sim.simulate_torques(recorded.t, recorded.torque, record_every=10, threads=1, kernels=kernels)
            seconds[kernels].append(time.perf_counter() - t0)
    results["torque_paths"] = {k: _rates(theta, min(t), 1) for k, t in seconds.items()}
    results["torque_diverged"] = int(replay.diverged.sum())
    if "batch" in seconds:
        ratios = [g / b for g, b in zip(seconds["generic"], seconds["batch"], strict=True)]
        results["torque_batch_path_speedup"] = float(np.median(ratios))
    return results


def print_sim(r: dict[str, Any]) -> None:
    print(f"machine: {r['machine']}")
    print(f"simulator kernels: {r['simd']} (the widest instruction set of this CPU unless "
          f"GVS_SIMD caps it; figures vary by CPU); rollouts with prescribed joints on the "
          + (f"batch path, {r['lanes']} samples per instruction" if r.get("lanes", 1) > 1
             else "generic path, one sample at a time"))
    print(f"batch {r['batch']} θ-rollouts (T = 0.5 s, dt = 1 ms, 51 frames), best of {r['repeat']}:")
    for kernels, timings in r["paths"].items():
        for threads in (1, 2):
            x = timings[f"threads_{threads}"]
            print(
                f"  {kernels + ' path,':14s} {threads} thread{'s' if threads > 1 else ' '}: "
                f"{x['rollouts_per_second']:8.1f} rollouts/s  ({x['ms_per_rollout_per_thread']:.2f} ms per rollout per thread)"
            )
    print(f"  speed-up on 2 threads: {r['speedup_2_threads']:.2f}x")
    if "batch_path_speedup" in r:
        s = r["batch_path_speedup"]
        print(f"  batch path against the generic path: {s['threads_1']:.2f}x on 1 thread, {s['threads_2']:.2f}x on 2 "
              "(medians of the alternated rounds)")
    print(f"rollout + exact d tip(T)/dθ (8 tangents), 1 thread, batch of {r['jacobian_batch']}:")
    for kernels, x in r["jacobian_paths"].items():
        print(f"  {kernels + ' path,':14s} {x['jacobians_per_second']:8.2f} Jacobians/s  ({x['ms_per_jacobian']:.1f} ms each)")
    if "jacobian_batch_path_speedup" in r:
        print(f"  batch path against the generic path: {r['jacobian_batch_path_speedup']:.2f}x (median of the alternated rounds)")
    print(f"  a Jacobian costs {r['tangent_cost_ratio']:.1f}x a plain rollout ({r['rollout_jacobian_ms']:.1f} ms)")
    print(f"torque-driven rollouts replaying those θ rollouts' joint torques, 1 thread, best of {r['repeat']} "
          f"({r['torque_diverged']} of {r['batch']} diverged):")
    for kernels, x in r["torque_paths"].items():
        print(f"  {kernels + ' path,':14s} {x['rollouts_per_second']:8.1f} rollouts/s  ({x['ms_per_rollout_per_thread']:.2f} ms per rollout)")
    if "torque_batch_path_speedup" in r:
        print(f"  batch path against the generic path: {r['torque_batch_path_speedup']:.2f}x (median of the alternated rounds)")
