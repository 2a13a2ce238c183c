"""``python -m didp.bench wellposed``: the well-posedness study of the benchmark system
(docs/wellposedness.md)."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from didp import sim
from didp.bench.machine import machine_description


def _tips(rollout: sim.Rollout) -> np.ndarray:
    return rollout.tip[:, -1, :]


def _pct(x: np.ndarray, q: float) -> float:
    """Percentile that is NaN (not an exception) when nothing survived to be measured."""
    return float(np.percentile(x, q)) if x.size else float("nan")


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
        f"Command: `python -m didp.bench wellposed --n {main.n}`; machine: {machine_description()}; {seconds:.0f} s.",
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
        "machine": machine_description(),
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
