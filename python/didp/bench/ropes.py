"""``python -m didp.bench ropes`` and ``throws``: the rope family's well-posedness, the tip's
sensitivity to the rope, and evaluations on hidden ropes against the throws (docs/ropes.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from didp.bench.machine import machine_description


def print_ropes(n_ropes: int, n_theta: int, seed: int, threads: int | None) -> list[dict[str, float]]:
    """The divergence of ropes drawn from the family's box without its damping bound, by their
    damping rate η / (ρ L²) relative to the nominal rope (``didp.ropes.wellposedness_study``)."""
    from didp.ropes import MAX_DAMPING_RATE, wellposedness_study

    rows = sorted(wellposedness_study(n_ropes, n_theta, seed, threads),
                  key=lambda r: r["damping_rate"])
    print(f"# {n_ropes} ropes of the family's box, {n_theta} benchmark θ each, dt = 1 ms, "
          f"{machine_description()}")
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
          f"{machine_description()}")
    print("| feature | measured | FEATURE_SCALE_M |")
    print("|---|---|---|")
    for name, value, used in zip(FEATURE_NAMES, median, FEATURE_SCALE_M):
        print(f"| {name} | {value:.3g} | {used:g} |")
    return median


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
