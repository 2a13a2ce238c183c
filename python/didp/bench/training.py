"""``python -m didp.bench train-speed``, ``runs`` and ``noise-levels``: training throughput, a table
of training runs, and their held-out loss terms by noise level."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from didp.bench.machine import machine_description


def bench_train_speed(sizes: list[str], batches: list[int], steps: int,
                      threads: int | None) -> list[dict[str, Any]]:
    """Samples/s of one il training step (forward, backward, AdamW, EMA) per size and batch."""
    import torch

    from didp.model import Denoiser, ModelConfig
    from didp.train.loop import measure_throughput

    if threads is not None:
        torch.set_num_threads(threads)
    print(f"# training throughput, {torch.get_num_threads()} torch threads, {machine_description()}")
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
