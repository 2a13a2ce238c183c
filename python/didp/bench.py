"""Benchmarks and the well-posedness study of the benchmark system (docs/wellposedness.md, docs/performance.md).

Commands::

    python -m didp.bench sim        [--batch 64] [--repeat 5]        # rollouts per second, 1 and 2 threads, both paths
    python -m didp.bench refine --data DIR [--n-goals 200]            # nearest + refine on both paths
    python -m didp.bench wellposed  [--out runs/wellposed] [--n 2000] # the well-posedness study + ω_f sweep
    python -m didp.bench train-speed [--sizes 4x128 ...] [--batch 128]  # training samples/s per size
    python -m didp.bench runs RUN [RUN ...]                              # a table of training runs
    python -m didp.bench noise-levels RUN [RUN ...] --data DIR           # their loss terms by noise level
    python -m didp.bench evals DIR [DIR ...]                             # a table of evaluations
    python -m didp.bench paper-tables --data DIR --runs DIR [--n-goals 1000]  # the paper's 4 tables
    python -m didp.bench sampling --run RUN --data DIR                   # DDIM steps, temperature, best of K
    python -m didp.bench ropes [--n-ropes 40] [--n-theta 25]            # divergence of the rope family's box
    python -m didp.bench ropes --sensitivity data/whip-ropes            # the tip's sensitivity to the rope
    python -m didp.bench throws DIR [DIR ...] [--figure PNG]           # throw evaluations against throws

``wellposed`` writes ``report.md``, ``report.json`` and PNG figures into ``--out`` and prints the
report. It measures, for θ drawn from the benchmark's box (fixed seeds):

1. divergence: the share of rollouts that diverge at dt = 1 ms;
2. time step: |tip(T) at dt = 1 ms − tip(T) at dt = 0.25 ms|;
3. space: tip(T) at the default number of integration points vs twice as many, plus the curve of
   error and cost against the number of points (reference: 48 points);
4. coverage: the extent of the goals tip(T);
5. a sweep of the filter bandwidth ω_f with the same measures on fewer samples.

Speed numbers are wall-clock on whatever machine runs this; the README says which one it was.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from didp import sim


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} logical CPUs, {platform.system()} {platform.release()}"


def _tips(rollout: sim.Rollout) -> np.ndarray:
    return rollout.tip[:, -1, :]


def _pct(x: np.ndarray, q: float) -> float:
    """Percentile that is NaN (not an exception) when nothing survived to be measured."""
    return float(np.percentile(x, q)) if x.size else float("nan")


# ----------------------------------------------------------------------------------------------
# sim: rollouts per second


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
    results: dict[str, Any] = {"batch": batch, "repeat": repeat, "machine": _machine(),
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


# ----------------------------------------------------------------------------------------------
# wellposed: the study of docs/wellposedness.md


@dataclass
class Measures:
    """The well-posedness figures for one model."""

    filter_bandwidth: float
    points: int
    n: int
    diverged_share: float
    dt_error_p50_mm: float
    dt_error_p99_mm: float
    dt_error_max_mm: float
    goal_min: list[float]
    goal_max: list[float]
    goal_std: list[float]
    joint1_final_std_rad: float


def _model(filter_bandwidth: float | None = None, points: int | None = None) -> sim.WhipModel:
    base = sim.WhipModel()
    rope: dict[str, Any] = {}
    actuation: dict[str, Any] = {}
    if points is not None:
        rope["points"] = points
    if filter_bandwidth is not None:
        actuation["filter_bandwidth"] = filter_bandwidth
    return sim.WhipModel(rope=rope, actuation=actuation) if rope or actuation else base


def measure(model: sim.WhipModel, n: int, n_dt: int, seed: int) -> tuple[Measures, np.ndarray, np.ndarray]:
    """Divergence share over `n` θ, dt error over the first `n_dt` accepted ones, goal extent."""
    theta = sim.sample_theta(n, seed)
    coarse = sim.simulate(theta, model, dt=1e-3, record_every=500)
    ok = coarse.ok
    goals = _tips(coarse)[ok]
    idx = np.flatnonzero(ok)[:n_dt]
    fine = sim.simulate(theta[idx], model, dt=2.5e-4, record_every=2000)
    both = fine.ok
    err = np.linalg.norm(_tips(fine)[both] - _tips(coarse)[idx][both], axis=1) * 1e3
    # A sample that only diverges at the finer step counts as an infinite error.
    err = np.concatenate([err, np.full(int((~both).sum()), np.inf)])
    q1_final = coarse.q[ok, -1, 0]
    m = Measures(
        filter_bandwidth=model.to_dict()["actuation"]["filter_bandwidth"],
        points=model.to_dict()["rope"]["points"],
        n=n,
        diverged_share=float(1.0 - ok.mean()),
        dt_error_p50_mm=_pct(err, 50),
        dt_error_p99_mm=_pct(err, 99),
        dt_error_max_mm=_pct(err, 100),
        goal_min=goals.min(axis=0).tolist(),
        goal_max=goals.max(axis=0).tolist(),
        goal_std=goals.std(axis=0).tolist(),
        joint1_final_std_rad=float(q1_final.std()),
    )
    return m, goals, err


def space_convergence(n: int, seed: int, points_list: list[int], reference: int, default: int) -> dict[str, Any]:
    """tip(T) error against a reference number of integration points, and the cost of each."""
    theta = sim.sample_theta(n, seed)
    ref = sim.simulate(theta, _model(points=reference), record_every=500)
    rows = []
    for p in sorted(set(points_list + [default, 2 * default])):
        model = _model(points=p)
        t0 = time.perf_counter()
        out = sim.simulate(theta, model, record_every=500, threads=1)
        cost_ms = 1e3 * (time.perf_counter() - t0) / n
        both = out.ok & ref.ok
        err = np.linalg.norm(_tips(out)[both] - _tips(ref)[both], axis=1) * 1e3
        rows.append(
            {
                "points": p,
                "ms_per_rollout": cost_ms,
                "diverged_share": float(1.0 - out.ok.mean()),
                "err_vs_ref_p50_mm": _pct(err, 50),
                "err_vs_ref_p95_mm": _pct(err, 95),
                "err_vs_ref_max_mm": _pct(err, 100),
            }
        )
    # The space criterion: default vs twice as many.
    a = sim.simulate(theta, _model(points=default), record_every=500)
    b = sim.simulate(theta, _model(points=2 * default), record_every=500)
    both = a.ok & b.ok
    d = np.linalg.norm(_tips(a)[both] - _tips(b)[both], axis=1) * 1e3
    return {
        "n": n,
        "reference_points": reference,
        "curve": rows,
        "default": default,
        "default_vs_double_p50_mm": _pct(d, 50),
        "default_vs_double_p95_mm": _pct(d, 95),
        "default_vs_double_max_mm": _pct(d, 100),
    }


def _figures(out: Path, goals: np.ndarray, err: np.ndarray, space: dict[str, Any], sweep: list[Measures]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    fig = plt.figure(figsize=(11, 3.6))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.scatter(goals[:, 0], goals[:, 1], goals[:, 2], s=2, alpha=0.4)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title("goals tip(T)")
    ax = fig.add_subplot(1, 3, 2)
    finite = err[np.isfinite(err)]
    ax.hist(np.log10(np.maximum(finite, 1e-6)), bins=40)
    ax.axvline(0.0, color="r", lw=1, label="1 mm")
    ax.set_xlabel("log10 |tip(T; 1 ms) − tip(T; 0.25 ms)| [mm]")
    ax.legend()
    ax = fig.add_subplot(1, 3, 3)
    # The reference itself has zero error by definition: leave it off the error curves.
    curve = [r for r in space["curve"] if r["points"] != space["reference_points"]]
    pts = [r["points"] for r in curve]
    ax.loglog(pts, [r["err_vs_ref_p50_mm"] for r in curve], "o-", label="median")
    ax.loglog(pts, [r["err_vs_ref_p95_mm"] for r in curve], "s-", label="95th pct")
    pts = [r["points"] for r in space["curve"]]
    ax.set_xlabel("integration points")
    ax.set_ylabel(f"tip(T) error vs {space['reference_points']} points [mm]")
    ax2 = ax.twinx()
    ax2.plot(pts, [r["ms_per_rollout"] for r in space["curve"]], "k--", label="cost")
    ax2.set_ylabel("ms per rollout (1 thread)")
    ax.legend(loc="lower left")
    fig.tight_layout()
    path = out / "wellposed.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(str(path))

    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2))
    w = [m.filter_bandwidth for m in sweep]
    axes[0].plot(w, [100 * m.diverged_share for m in sweep], "o-")
    axes[0].set_ylabel("diverged [%]")
    axes[1].semilogy(w, [m.dt_error_p99_mm for m in sweep], "o-")
    axes[1].axhline(1.0, color="r", lw=1)
    axes[1].set_ylabel("dt error, 99th pct [mm]")
    axes[2].plot(w, [float(np.prod(np.array(m.goal_max) - np.array(m.goal_min))) for m in sweep], "o-")
    axes[2].set_ylabel("goal bounding-box volume [m³]")
    for ax in axes:
        ax.set_xlabel("ω_f [rad/s]")
    fig.tight_layout()
    path = out / "bandwidth_sweep.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(str(path))
    return written


def _report_md(main: Measures, space: dict[str, Any], sweep: list[Measures], seconds: float) -> str:
    lines = [
        "# Well-posedness study",
        "",
        f"Command: `python -m didp.bench wellposed --n {main.n}`; machine: {_machine()}; {seconds:.0f} s.",
        f"Model: whip20 defaults (ω_f = {main.filter_bandwidth} rad/s, {main.points} integration points), θ from the benchmark's box.",
        "",
        "| measure | value | target |",
        "|---|---|---|",
        f"| diverged at dt = 1 ms | {100 * main.diverged_share:.2f} % of {main.n} | ≤ 2 % |",
        f"| dt error 1 ms vs 0.25 ms, median / 99th pct / max | {main.dt_error_p50_mm:.2e} / {main.dt_error_p99_mm:.3f} / {main.dt_error_max_mm:.3f} mm | p99 < 1 mm |",
        f"| {space['default']} vs {2 * space['default']} points, median / 95th pct / max | {space['default_vs_double_p50_mm']:.3f} / {space['default_vs_double_p95_mm']:.3f} / {space['default_vs_double_max_mm']:.3f} mm | < 1 mm / < 10 mm |",
        f"| goal extent x / y / z | {main.goal_min[0]:.2f}…{main.goal_max[0]:.2f} / {main.goal_min[1]:.2f}…{main.goal_max[1]:.2f} / {main.goal_min[2]:.2f}…{main.goal_max[2]:.2f} m | spread over the workspace |",
        f"| goal std x / y / z | {main.goal_std[0]:.2f} / {main.goal_std[1]:.2f} / {main.goal_std[2]:.2f} m | |",
        "",
        f"Integration points (tip(T) error against {space['reference_points']} points, {space['n']} θ; cost on 1 thread):",
        "",
        "| points | ms / rollout | median [mm] | 95th pct [mm] | max [mm] | diverged |",
        "|---|---|---|---|---|---|",
    ]
    for r in space["curve"]:
        label = f"{r['points']} (reference)" if r["points"] == space["reference_points"] else str(r["points"])
        lines.append(
            f"| {label} | {r['ms_per_rollout']:.1f} | {r['err_vs_ref_p50_mm']:.3f} | {r['err_vs_ref_p95_mm']:.3f} | {r['err_vs_ref_max_mm']:.2f} | {100 * r['diverged_share']:.1f} % |"
        )
    lines += [
        "",
        f"Filter bandwidth sweep ({sweep[0].n} θ each, dt error over the accepted ones):",
        "",
        "| ω_f [rad/s] | diverged | dt err p99 [mm] | dt err max [mm] | goal x range [m] | goal y range [m] | goal z range [m] | std q1(T) [rad] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in sweep:
        lines.append(
            f"| {m.filter_bandwidth:g} | {100 * m.diverged_share:.1f} % | {m.dt_error_p99_mm:.3f} | {m.dt_error_max_mm:.2f} | "
            f"{m.goal_min[0]:.2f}…{m.goal_max[0]:.2f} | {m.goal_min[1]:.2f}…{m.goal_max[1]:.2f} | {m.goal_min[2]:.2f}…{m.goal_max[2]:.2f} | {m.joint1_final_std_rad:.2f} |"
        )
    return "\n".join(lines) + "\n"


def wellposed(out: Path, n: int, n_dt: int, n_space: int, n_sweep: int, bandwidths: list[float], seed: int) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    default = sim.WhipModel()
    d = default.to_dict()
    print(f"[1/3] divergence and dt error at the defaults ({n} θ, dt error over {n_dt}) ...", flush=True)
    main, goals, err = measure(default, n, n_dt, seed)
    print(f"[2/3] integration-point convergence ({n_space} θ) ...", flush=True)
    default_points = d["rope"]["points"]
    space = space_convergence(n_space, seed + 1, [8, 12, 16, 20, 24, 32], 48, default_points)
    print(f"[3/3] filter-bandwidth sweep {bandwidths} ({n_sweep} θ each) ...", flush=True)
    sweep = [measure(_model(filter_bandwidth=w), n_sweep, n_sweep, seed + 2)[0] for w in bandwidths]
    seconds = time.perf_counter() - t0
    report = {
        "machine": _machine(),
        "seconds": seconds,
        "default_model": d,
        "main": asdict(main),
        "space": space,
        "sweep": [asdict(m) for m in sweep],
    }
    (out / "report.json").write_text(json.dumps(report, indent=2))
    md = _report_md(main, space, sweep, seconds)
    (out / "report.md").write_text(md)
    figures = _figures(out, goals, err, space, sweep)
    print(md)
    print("wrote", out / "report.md", out / "report.json", *figures)
    return report


# ----------------------------------------------------------------------------------------------
# train-speed: training throughput of the denoiser


def bench_train_speed(sizes: list[str], batches: list[int], steps: int,
                      threads: int | None) -> list[dict[str, Any]]:
    """Samples/s of one il training step (forward, backward, AdamW, EMA) per size and batch."""
    import torch

    from didp.model import Denoiser, ModelConfig
    from didp.train.loop import measure_throughput

    if threads is not None:
        torch.set_num_threads(threads)
    print(f"# training throughput, {torch.get_num_threads()} torch threads, {_machine()}")
    print("| layers × width | parameters | " + " | ".join(f"batch {b}" for b in batches) + " |")
    print("|---|---|" + "---|" * len(batches))
    rows = []
    for size in sizes:
        layers, width = (int(x) for x in size.lower().split("x"))
        mc = ModelConfig(n_layer=layers, n_head=4, n_emb=width)
        rates = [measure_throughput(mc, b, steps) for b in batches]
        n_par = Denoiser(mc).n_parameters()
        rows.append({"n_layer": layers, "n_emb": width, "parameters": n_par,
                     "samples_per_s": dict(zip(map(str, batches), rates))})
        print(f"| {layers} × {width} | {n_par:,} | " + " | ".join(f"{r:.0f}" for r in rates) + " |",
              flush=True)
    return rows


# ----------------------------------------------------------------------------------------------
# runs: a table of training runs


def summarize_run(run: Path) -> dict[str, Any]:
    """Size, wall time, throughput, final losses and held-out distances of a training run."""
    cfg = json.loads((run / "config.json").read_text())
    recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if x.strip()]
    train = [r for r in recs if "samples_per_s" in r]
    val = [r for r in recs if "val_loss" in r]
    last = val[-1] if val else {}
    tail = train[-5:]
    m = cfg["model"]
    return {
        "run": run.name, "space": cfg["space"], "strategy": cfg["strategy"],
        "size": f"{m['n_layer']}×{m['n_emb']}", "parameters": cfg["n_parameters"],
        "steps": recs[-1]["step"] if recs else 0,
        "minutes": (recs[-1].get("elapsed_s", 0.0) / 60) if recs else 0.0,
        "samples_per_s": float(np.median([r["samples_per_s"] for r in train])) if train else 0.0,
        "train_loss": float(np.mean([r["loss"] for r in tail])) if tail else float("nan"),
        "val_loss": last.get("val_loss", float("nan")),
        "predicted_mm": 1e3 * last["val_predicted_mean_m"] if "val_predicted_mean_m" in last
        else None,
        "executed_mm": 1e3 * last.get("val_executed_mean_m", float("nan")),
        "best_executed_mm": 1e3 * min((r["val_executed_mean_m"] for r in val), default=float("nan")),
        "val_goals": cfg["training"]["val_goals"],
    }


def print_runs(rows: list[dict[str, Any]]) -> None:
    print("| run | space/strategy | size | steps | minutes | samples/s | train loss | held-out loss "
          "| predicted mm | executed mm (best) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        pred = "–" if r["predicted_mm"] is None else f"{r['predicted_mm']:.0f}"
        print(f"| {r['run']} | {r['space']}/{r['strategy']} | {r['size']} | {r['steps']} "
              f"| {r['minutes']:.1f} | {r['samples_per_s']:.0f} | {r['train_loss']:.4f} "
              f"| {r['val_loss']:.4f} | {pred} | {r['executed_mm']:.0f} "
              f"({r['best_executed_mm']:.0f}) |")
    if rows:
        print(f"\ndistances: mean over the first {rows[0]['val_goals']} held-out goals (the last "
              "trajectories of the test split), 10 DDIM steps, no adaptation, EMA weights")


# Diffusion steps of `noise-levels` (of the 100 training steps; ᾱ_t from 1 to 0).
NOISE_LEVEL_STEPS = (0, 20, 50, 80, 99)


def print_noise_levels(runs: list[Path], data: Path, n_traj: int, seed: int = 0
                       ) -> dict[str, dict[int, dict[str, float]]]:
    """Each run's loss terms on the first ``n_traj`` held-out trajectories of ``data`` at each of
    `NOISE_LEVEL_STEPS` (the same noise for every run), with the EMA weights; the tip metric too
    (``loss_tip``, in σ²_goal, never signal-weighted) when ``data`` has a Jacobian layer and the
    run imitates. Returns {run: {step: terms}}."""
    import torch

    from didp.data import WhipDataset
    from didp.diffusion import DiffusionSchedule
    from didp.policy import Policy
    from didp.train.config import TrainConfig
    from didp.train.data import load_training_data
    from didp.train.objective import Objective

    has_jac = WhipDataset(data, split="test").has_jacobians
    loaded: dict[tuple[str, int, int | None], Any] = {}  # (space, val_size, n_train): data
    out: dict[str, dict[int, dict[str, float]]] = {}
    print(f"{data}: the first {n_traj} held-out trajectories, EMA weights, x̂0 from x_t at each "
          "diffusion step t (ᾱ_t); loss_tip in σ²_goal")
    for run in runs:
        cfg = TrainConfig.from_dict(json.loads((run / "config.json").read_text())["training"])
        imitates = cfg.strategy == "il"
        cfg = replace(cfg, val_size=max(n_traj, cfg.val_size),
                      lambda_tip=1.0 if has_jac and imitates else 0.0, tip_signal_weighted=False)
        key = (cfg.space, cfg.val_size, cfg.n_train)
        if key not in loaded:
            loaded[key] = load_training_data(data, cfg)
        td = loaded[key]
        policy = Policy.load(run)
        objective = Objective(cfg, td.normalizer, td.frame_dt, torch.device("cpu"))
        x0, qd, goal = td.val_q[:n_traj], td.val_qd[:n_traj], td.val_goal[:n_traj]
        jac = None if td.val_jac is None else td.val_jac[:n_traj]
        noise = torch.randn(x0.shape, generator=torch.Generator().manual_seed(seed))
        out[str(run)] = {}
        for step in NOISE_LEVEL_STEPS:
            t = torch.full((len(x0),), step, dtype=torch.int64)
            with torch.no_grad():
                _, terms = objective(policy.model, x0, qd, goal, t, noise,
                                     jac=jac if cfg.lambda_tip else None)
            out[str(run)][step] = terms
    names = sorted({k for r in out.values() for terms in r.values() for k in terms})
    bars = [float(DiffusionSchedule(100).alphas_cumprod[s]) for s in NOISE_LEVEL_STEPS]  # ᾱ_t
    print("| run | term | " + " | ".join(f"t = {s} (ᾱ {a:.2f})" for s, a in
                                           zip(NOISE_LEVEL_STEPS, bars)) + " |")
    print("|---|---|" + "---|" * len(NOISE_LEVEL_STEPS))
    for run, by_step in out.items():
        for name in names:
            if name in by_step[NOISE_LEVEL_STEPS[0]]:
                print(f"| {run} | {name} | "
                      + " | ".join(f"{by_step[s][name]:.3f}" for s in NOISE_LEVEL_STEPS) + " |")
    return out


# ----------------------------------------------------------------------------------------------
# evals: a table of evaluations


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


# ----------------------------------------------------------------------------------------------
# ropes, throws: the rope family's well-posedness and evaluations on hidden ropes (docs/ropes.md)


def print_ropes(n_ropes: int, n_theta: int, seed: int, threads: int | None) -> list[dict[str, float]]:
    """The divergence of ropes drawn from the family's box without its damping bound, by their
    damping rate η / (ρ L²) relative to the nominal rope (``didp.ropes.wellposedness_study``)."""
    from didp.ropes import MAX_DAMPING_RATE, wellposedness_study

    rows = sorted(wellposedness_study(n_ropes, n_theta, seed, threads),
                  key=lambda r: r["damping_rate"])
    print(f"# {n_ropes} ropes of the family's box, {n_theta} benchmark θ each, dt = 1 ms, "
          f"{_machine()}")
    print("| length | density | modulus | damping | damping rate η/(ρL²) | diverged |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['length_m']:.2f} m | ×{r['density']:.2f} | ×{r['youngs_modulus']:.2f} | "
              f"×{r['damping']:.2f} | {r['damping_rate']:.2f} | "
              f"{round(r['diverged'] * n_theta)} of {n_theta} |")
    inside = sum(r["damping_rate"] <= MAX_DAMPING_RATE for r in rows)
    lost = [r for r in rows if r["diverged"] > 0]
    print(f"{inside} of {n_ropes} within the family's bound (damping rate ≤ {MAX_DAMPING_RATE:g}); "
          f"lowest damping rate that lost a rollout: "
          f"{min((r['damping_rate'] for r in lost), default=float('nan')):.2f}")
    return rows


def print_sensitivity(data: Path, n: int, threads: int | None) -> np.ndarray:
    """The median ‖d tip(T) / d feature‖ of the rope's features over the first ``n`` training
    trajectories of a rope-family dataset: what ``didp.ropes.FEATURE_SCALE_M`` holds."""
    from didp.data import WhipDataset
    from didp.ropes import FEATURE_NAMES, FEATURE_SCALE_M, tip_sensitivity

    train = WhipDataset(data, split="train")
    n = min(n, len(train))
    median = np.median(tip_sensitivity(train.thetas()[:n], train.ropes()[:n], threads), axis=0)
    print(f"# median ‖d tip(T) / d feature‖ [m] over {n} training trajectories of {data}, "
          f"{_machine()}")
    print("| feature | measured | FEATURE_SCALE_M |")
    print("|---|---|---|")
    for name, value, used in zip(FEATURE_NAMES, median, FEATURE_SCALE_M):
        print(f"| {name} | {value:.3g} | {used:g} |")
    return median


def print_first_order(data: Path, n_goals: int, goal_offset: int, neighbours: int,
                      threads: int | None) -> dict[str, np.ndarray]:
    """The first-order lookup's candidates executed, all of them (K rollouts per goal): per chart,
    metric, rule (step, consensus, curvature) and K, the executed distance of the chosen candidate, and of the best of the K
    (what a perfect rule would reach); and the metric `fit_metric` fits to the Euclidean steps.
    Needs DATA's Jacobian layer; returns {"chart, metric": errors (B, K)}."""
    from didp.data import WhipDataset
    from didp.execute import execute_thetas
    from didp.firstorder import (CHARTS, THETA_METRIC, FirstOrderConfig, consensus_scores,
                                 curvature_scores, first_order_candidates, fit_metric,
                                 local_hessians)
    from didp.metrics import SUCCESS_THRESHOLDS_M
    from didp.refine import nearest_indices

    train = WhipDataset(data, split="train")
    goals = WhipDataset(data, split="test").goals()[goal_offset:goal_offset + n_goals]
    g, th, jac = train.goals(), train.thetas(), train.goal_jacobians()
    idx = nearest_indices(goals, g, k=neighbours)
    b = len(goals)
    print(f"{data}: test goals {goal_offset} … {goal_offset + b - 1}, {len(g):,} training "
          f"trajectories, every candidate of the {neighbours} nearest executed")
    print("| chart, metric | rule | K | executed mean | median | < 1 cm | < 2 mm |")
    print("|---|---|---|---|---|---|---|")

    def row(chart: str, rule: str, k: int, e: np.ndarray) -> None:
        e = np.nan_to_num(e, nan=np.inf)
        fin = e[np.isfinite(e)]
        print(f"| {chart} | {rule} | {k} | {1e3 * fin.mean():.2f} mm | {1e3 * np.median(fin):.2f} mm"
              f" | {np.mean(e < SUCCESS_THRESHOLDS_M['1cm']):.3f} | {np.mean(e < 2e-3):.3f} |")

    out = {}
    defaults = FirstOrderConfig()
    hessians = local_hessians(th, jac, idx, defaults.hessian_neighbours, defaults.metric)
    for chart, metric in [(c, None) for c in CHARTS] + [("cylindrical", THETA_METRIC)]:
        name = f"{chart}, {'Euclidean' if metric is None else 'THETA_METRIC'}"
        cand, steps = first_order_candidates(goals, g[idx], th[idx], jac[idx], chart=chart,
                                             metric=metric)
        tips, _ = execute_thetas(cand.reshape(-1, 2, 4), threads=threads)
        err = np.linalg.norm(tips.reshape(b, neighbours, 3) - goals[:, None], axis=2)
        out[name] = err
        rows = np.arange(b)
        k = 1
        while k <= neighbours:
            row(name, "step", k, err[rows, np.argmin(steps[:, :k], axis=1)])
            cons = consensus_scores(goals, g[idx[:, :k]], th[idx[:, :k]], jac[idx[:, :k]],
                                    cand[:, :k], defaults.curvature, defaults.floor)
            row(name, "consensus", k, err[rows, np.argmin(cons, axis=1)])
            curv = curvature_scores(goals, g[idx[:, :k]], th[idx[:, :k]], jac[idx[:, :k]],
                                    hessians[:, :k], cand[:, :k])
            row(name, "curvature", k, err[rows, np.argmin(curv, axis=1)])
            row(name, "best of K (executed)", k, np.nan_to_num(err[:, :k], nan=np.inf).min(1))
            k *= 2
        if chart == "cylindrical" and metric is None:
            delta = (cand - th[idx]).reshape(-1, 8)
            fitted = fit_metric(delta, err.ravel())
            print(f"fit_metric of these steps (θ row by row, mean 1): "
                  f"{', '.join(f'{w:.2f}' for w in fitted)}")
    return out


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
    return {"machine": _machine(), "simd": sim.simd_level(), "threads": threads,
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


def print_throws(dirs: list[Path], figure: Path | None) -> None:
    """Success against the number of throws for throw evaluations (their metrics.json)."""
    from didp.throws import throws_figure, throws_table

    runs = [(d.name, json.loads((d / "metrics.json").read_text())) for d in dirs]
    for name, m in runs:
        print(f"## {name}: --policy {m['policy']}, --true-rope {m['hidden_rope']['spec']}, "
              f"--obs-noise {m['throws']['obs_noise']}, {m['n_goals']} goals, "
              f"{m['throws_made_mean']:.2f} throws made per goal")
        print(throws_table(m))
        ident = [e.get("identification_error") for e in m["by_throw"]]
        if any(ident):
            print("identification error (median |log ratio| of L, E/ρ, η/ρ) after throws "
                  + ", ".join(f"{k - 1}: " + " / ".join("–" if v is None else f"{v:.1e}"
                                                      for v in e.values())
                              for k, e in enumerate(ident) if e))
        print()
    if figure is not None:
        throws_figure(runs, figure)
        print(f"wrote {figure}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m didp.bench", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("sim", help="rollouts per second on 1 and 2 threads, on the batch and the generic path")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    p = sub.add_parser("refine", help="nearest + refine on the batch and the generic path")
    p.add_argument("--data", type=Path, required=True, help="the dataset whose train split is "
                                                            "looked up")
    p.add_argument("--n-goals", type=int, default=200)
    p.add_argument("--goal-offset", type=int, default=0,
                   help="first test goal (default 0: the reported goals)")
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    p = sub.add_parser("wellposed", help="the well-posedness study of the benchmark system")
    p.add_argument("--out", type=Path, default=Path("runs/wellposed"))
    p.add_argument("--n", type=int, default=2000, help="θ for the divergence share")
    p.add_argument("--n-dt", type=int, default=500, help="θ for the dt study")
    p.add_argument("--n-space", type=int, default=300, help="θ for the integration-point study")
    p.add_argument("--n-sweep", type=int, default=400, help="θ per filter bandwidth")
    p.add_argument("--bandwidths", type=float, nargs="+", default=[7.0, 10.0, 12.5, 15.0])
    p.add_argument("--seed", type=int, default=2024)
    p = sub.add_parser("train-speed", help="training samples/s for a few model sizes and batches")
    p.add_argument("--sizes", nargs="+", default=["2x64", "4x128", "4x192", "6x128", "8x256"],
                   help="model sizes as LAYERSxWIDTH (4 heads)")
    p.add_argument("--batch", type=int, nargs="+", default=[64, 128, 256])
    p.add_argument("--steps", type=int, default=15)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    p = sub.add_parser("paper-tables", help="the paper's four tables, executed in the simulator")
    p.add_argument("--data", required=True)
    p.add_argument("--runs", required=True, help="folder with the four runs or checkpoints")
    p.add_argument("--n-goals", type=int, default=1000)
    p.add_argument("--n-goals-full", type=int, default=200,
                   help="goals for full adaptation (Table 4), which is much slower")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", type=Path, default=Path("runs/paper-tables"))
    p = sub.add_parser("sampling", help="a policy's executed distance against DDIM steps, "
                                        "temperature and best-of-K sample selection")
    p.add_argument("--run", type=Path, required=True, help="a full-space run or checkpoint")
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--n-goals", type=int, default=256)
    p.add_argument("--goal-offset", type=int, default=2000,
                   help="first test goal (default: outside the reported first 1,000)")
    p.add_argument("--ddim-steps", type=int, nargs="+", default=[10, 25, 100])
    p.add_argument("--temperatures", type=float, nargs="*", default=[0.6, 0.4, 0.0],
                   help="scales of the initial noise to try (10 DDIM steps; 1 is the default)")
    p.add_argument("--best-of", type=int, nargs="+", default=[2, 4, 8, 16])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--json", type=Path, default=None, help="also write the rows here")
    p = sub.add_parser("evals", help="a table of evaluations (their metrics.json)")
    p.add_argument("dirs", type=Path, nargs="+")
    p = sub.add_parser("runs", help="a table of training runs (their metrics.jsonl)")
    p.add_argument("runs", type=Path, nargs="+")
    p = sub.add_parser("noise-levels", help="training runs' held-out loss terms at a few "
                                            "diffusion steps (the tip metric too, with --data's "
                                            "Jacobian layer)")
    p.add_argument("runs", type=Path, nargs="+")
    p.add_argument("--data", type=Path, required=True, help="the dataset the runs trained on")
    p.add_argument("--n-traj", type=int, default=256, help="held-out trajectories (default 256)")
    p = sub.add_parser("ropes", help="divergence of the rope family's box at dt = 1 ms")
    p.add_argument("--n-ropes", type=int, default=40)
    p.add_argument("--n-theta", type=int, default=25)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--sensitivity", type=Path, default=None, metavar="DATA",
                   help="instead: the tip's sensitivity to the rope's features over the first "
                        "--n-theta training trajectories of the rope-family dataset DATA")
    p = sub.add_parser("first-order", help="the first-order lookup's candidates executed: "
                                           "each rule and K against the best of K")
    p.add_argument("--data", type=Path, required=True, help="a dataset with a Jacobian layer")
    p.add_argument("--n-goals", type=int, default=300)
    p.add_argument("--goal-offset", type=int, default=2000,
                   help="first test goal (default: outside the reported first 1,000)")
    p.add_argument("--neighbours", type=int, default=16)
    p.add_argument("--threads", type=int, default=None)
    p = sub.add_parser("throws", help="throw evaluations on hidden ropes against the throws")
    p.add_argument("dirs", type=Path, nargs="+")
    p.add_argument("--figure", type=Path, default=None, help="also draw success against throws")
    args = parser.parse_args(argv)
    if args.command == "ropes" and args.sensitivity is not None:
        print_sensitivity(args.sensitivity, args.n_theta, args.threads)
        return 0
    if args.command == "ropes":
        print_ropes(args.n_ropes, args.n_theta, args.seed, args.threads)
        return 0
    if args.command == "throws":
        print_throws(args.dirs, args.figure)
        return 0
    if args.command == "first-order":
        try:
            print_first_order(args.data, args.n_goals, args.goal_offset, args.neighbours,
                              args.threads)
        except (ValueError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        return 0
    if args.command == "refine":
        try:
            r = bench_refine(args.data, args.n_goals, args.goal_offset, args.repeat, args.threads)
        except (ValueError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print_refine(r)
        if args.json:
            args.json.write_text(json.dumps(r, indent=2))
        return 0
    if args.command == "paper-tables":
        from didp.paper_tables import paper_tables

        print(paper_tables(args.data, args.runs, args.out, args.n_goals, args.n_goals_full,
                           args.seed, args.threads))
        return 0
    if args.command == "evals":
        print_evals(args.dirs)
        return 0
    if args.command == "sampling":
        try:
            rows = bench_sampling(args.run, args.data, args.n_goals, args.goal_offset,
                                  args.ddim_steps, args.best_of, args.seed, args.threads,
                                  args.temperatures)
        except (ValueError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if args.json:
            args.json.write_text(json.dumps(rows, indent=2))
        return 0
    if args.command == "runs":
        rows = [summarize_run(r) for r in args.runs if (r / "metrics.jsonl").is_file()]
        print_runs(rows)
        return 0
    if args.command == "noise-levels":
        if args.n_traj < 1:
            parser.error(f"--n-traj: expected an integer >= 1, got {args.n_traj}")
        print_noise_levels(args.runs, args.data, args.n_traj)
        return 0
    if args.command == "train-speed":
        rows = bench_train_speed(args.sizes, args.batch, args.steps, args.threads)
        if args.json:
            args.json.write_text(json.dumps(rows, indent=2))
        return 0
    if args.command == "sim":
        r = bench_sim(args.batch, args.repeat, args.seed)
        print_sim(r)
        if args.json:
            args.json.write_text(json.dumps(r, indent=2))
    else:
        for name in ("n", "n_dt", "n_space", "n_sweep"):
            if getattr(args, name) < 1:
                parser.error(f"--{name.replace('_', '-')}: expected an integer >= 1, got {getattr(args, name)}")
        wellposed(args.out, args.n, args.n_dt, args.n_space, args.n_sweep, args.bandwidths, args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
