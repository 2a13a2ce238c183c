"""``python -m didp.bench first-order``: the first-order lookup's candidates executed, each rule
and K against the best of K (docs/first_order.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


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
