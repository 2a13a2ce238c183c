"""Evaluate a policy on benchmark goals, executed in the simulator: ``python -m didp.eval``.

::

    python -m didp.eval --data data/whip-paper --run checkpoints/didp-cpu-full-il --out runs/eval/il
    python -m didp.eval --data data/whip-paper --run RUN --tta head --priors ddp,kbc --out runs/eval/il-tta
    python -m didp.eval --data data/whip-paper --policy nearest+refine --out runs/eval/nn-refine

Policies: ``didp`` (a trained run's samples, optionally adapted at test time), ``nearest`` (the θ
of the training trajectory whose goal is nearest), and either followed by ``+refine`` (the
proposal refined in the simulator with exact derivatives, :mod:`didp.refine`; a DIDP joint path
is projected onto θ first). A run of the θ learning space samples θ itself. ``first-order``
(a dataset with a Jacobian layer, ``python -m didp.datagen … --jacobians``) steps from the
nearest training θ with their stored Jacobians, without simulating (:mod:`didp.firstorder`).

The goals are the first ``--n-goals`` of the split, in index order, so every policy is judged on
the same goals. On a rope-family dataset (``python -m didp.datagen --preset ropes``) each goal
comes with its trajectory's rope, and the policies are **told the rope**: nearest looks up goal
and rope together (:func:`didp.refine.nearest_thetas`), the refinement and the execution use the
goal's rope, and a DIDP run trained with ``--rope-condition`` is conditioned on it.

Every headline number is *executed*: the joint path of the prediction (its two
joint rows at the frame times) is run through ``sim.simulate_joints``, or a θ through
``sim.simulate``, and the rope tip at T is compared with the goal. The *predicted* distance (the
tip of the prediction's own final configuration, through the FK) is reported beside it for
policies that predict the rope.

``--out`` receives ``metrics.json``, ``results.parquet`` (one row per goal), ``paths.safetensors``
(the exact joint paths that were executed, θ where a θ was executed, and the goals' ropes where
they were told: replaying them with ``sim.simulate_joints`` or ``sim.simulate`` (``ropes=``) gives
the same tips), ``report.md`` and figures.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from didp import sim
from didp.atomic import commit, tmp_name, write_json_atomic, write_text_atomic
from didp.data import DatasetError
from didp.execute import execute_joint_paths, execute_thetas
from didp.firstorder import (CHARTS, FIRST_ORDER_RULES, FirstOrderConfig, first_order_thetas,
                             local_hessians)
from didp.metrics import SUCCESS_THRESHOLDS_M, distance_summary
from didp.ropes import nominal_rope, rope_rows
from didp.throws import THROW_METHODS
from didp.throws import add_arguments as add_throw_arguments

__all__ = ["POLICY_DEFAULTS", "EvalResult", "cached_evaluation", "evaluate", "load_goals",
           "load_ropes", "main", "policy_settings", "sample_policy", "write_outputs"]

POLICIES = ("nearest", "nearest+refine", "first-order", "didp", "didp+refine")

#: Each policy's default proposals per goal (``samples``), how many of them are refined in turn
#: (``starts``; None: all) and sets of proposals (``rounds``): the settings behind the README's
#: rows (docs/refine.md measures the alternatives). Options change them for studies.
POLICY_DEFAULTS: dict[str, dict[str, int | None]] = {
    "nearest": {"samples": 1, "starts": None, "rounds": 1},
    "nearest+refine": {"samples": 4, "starts": None, "rounds": 1},
    "first-order": {"samples": 1, "starts": None, "rounds": 1},
    "didp": {"samples": 1, "starts": None, "rounds": 1},
    "didp+refine": {"samples": 8, "starts": 4, "rounds": 3},
}


def policy_settings(policy: str, samples: int | None = None, starts: int | None = None,
                    rounds: int | None = None) -> tuple[int, int | None, int]:
    """``(samples, starts, rounds)`` with each None replaced by ``policy``'s default
    (:data:`POLICY_DEFAULTS`); a default ``starts`` never exceeds ``samples``."""
    if policy not in POLICIES:
        raise ValueError(f"--policy: expected one of {list(POLICIES)}, got {policy!r}")
    d = POLICY_DEFAULTS[policy]
    samples = d["samples"] if samples is None else samples
    if starts is None and d["starts"] is not None and isinstance(samples, int):
        starts = min(d["starts"], samples)
    return samples, starts, d["rounds"] if rounds is None else rounds  # type: ignore[return-value]


class EvalResult(dict):
    """metrics.json's content plus the per-goal arrays (``arrays``)."""


def load_goals(data: str | os.PathLike[str], split: str, n_goals: int, offset: int = 0
               ) -> np.ndarray:
    """Goals (n, 3) [m] ``offset`` … ``offset + n_goals − 1`` of a split, in index order (the
    benchmark's goal set has offset 0; a tuning set should not)."""
    from didp.data import WhipDataset

    ds = WhipDataset(data, split=split)
    if not 0 <= offset < len(ds):
        raise ValueError(f"--goal-offset: expected an integer in [0, {len(ds)}), got {offset}")
    if not 1 <= n_goals <= len(ds) - offset:
        raise ValueError(f"--n-goals: expected an integer in [1, {len(ds) - offset}] (the {split} "
                         f"split's size less the offset), got {n_goals}")
    return ds.goals()[offset:offset + n_goals].astype(np.float64)


def load_ropes(data: str | os.PathLike[str], split: str, n_goals: int, offset: int = 0
               ) -> np.ndarray | None:
    """The ropes (n, 4) of the goals :func:`load_goals` returns, for a rope-family dataset; None
    for a dataset whose trajectories share the model's rope."""
    from didp.data import WhipDataset

    ds = WhipDataset(data, split=split)
    return ds.ropes()[offset:offset + n_goals] if ds.has_ropes else None


def sample_policy(goals: np.ndarray, policy: Any, tcfg: Any, ddim_steps: int, seed: int,
                  batch: int, ropes: np.ndarray | None = None) -> np.ndarray:
    """Trajectories (B, N, D) in physical units for goals (B, 3), sampled (and adapted, per the
    :class:`didp.tta.TTAConfig` ``tcfg``) in chunks of ``batch`` goals. Each chunk draws its
    initial noise from one generator seeded by ``seed`` plus the index of its first goal, so a
    result depends on ``batch`` as well as on the seed (the evaluation's default is 1,000)."""
    from didp.tta import adapt_sample

    parts = [adapt_sample(policy, goals[lo:lo + batch], tcfg, ddim_steps=ddim_steps,
                          seed=seed + lo, ropes=rope_rows(ropes, np.arange(lo, min(lo + batch,
                                                                                 len(goals)))))
             for lo in range(0, len(goals), batch)]
    return np.concatenate(parts)


def first_order_config(ropes: np.ndarray | None, **options: Any) -> FirstOrderConfig:
    """The first-order lookup's settings: ``options`` over the defaults, whose rule is
    "curvature", but "step" for goals with their own ``ropes`` (a rope family), where the
    curvature fit would mix the neighbours' ropes."""
    options.setdefault("rule", "step" if ropes is not None else "curvature")
    return FirstOrderConfig(**options)


def evaluate(goals: np.ndarray, *, policy: str = "didp", run: str | os.PathLike[str] | None = None,
             data: str | os.PathLike[str] | None = None, tta: str = "none",
             priors: Sequence[str] = ("ddp", "kbc"), ddim_steps: int = 10, seed: int = 0,
             threads: int | None = None, tta_options: dict[str, Any] | None = None,
             refine_options: dict[str, Any] | None = None, samples: int | None = None,
             starts: int | None = None, rounds: int | None = None, refine_space: str = "theta",
             knot_every: int = 5, batch: int = 1000, ropes: np.ndarray | None = None,
             first_order: FirstOrderConfig | None = None, stored_jacobians: bool = True
             ) -> EvalResult:
    """Propose (sample, adapt, look up) and possibly refine trajectories for ``goals``, execute
    them in the simulator and summarise.

    ``policy``: ``didp`` (the run's samples; ``tta_options`` are extra
    :class:`didp.tta.TTAConfig` fields), ``nearest`` (the θ of the training trajectory with the
    nearest goal; needs ``data``), or either with ``+refine`` (:mod:`didp.refine`; the DIDP joint
    path is projected onto θ first; ``samples`` DIDP samples or nearest θ are the proposals,
    ordered by their executed error, and the best ``starts`` of them (default: all) are refined in
    turn until one converges; a goal still above the refinement's tolerance after that gets a
    fresh set of ``samples`` proposals, up to ``rounds`` sets in all: new DIDP samples, or the
    next nearest θ). ``refine_space="knots"`` (DIDP only) refines instead the joint path
    itself, as spline knots at every ``knot_every``-th frame, of the sample that lands nearest.
    ``samples``, ``starts`` and ``rounds`` left at None take the policy's documented setting
    (:data:`POLICY_DEFAULTS`).

    ``first-order`` (needs ``data`` with a Jacobian layer): one damped step from each of the
    nearest training θ with its stored Jacobian, one chosen without simulating
    (:mod:`didp.firstorder`; ``first_order`` is its :class:`~didp.firstorder.FirstOrderConfig`;
    None: the defaults, but the rule "step" with ``ropes``).
    With ``stored_jacobians`` (the default), ``nearest+refine`` uses what the dataset stores at
    its proposals instead of simulating it: their tips (the training goals) order the starts, and
    on a dataset with a Jacobian layer their stored Jacobians are each start's first (the same
    refinement, without those evaluations; one rope only, since a training trajectory's tip and
    Jacobian are on its own rope).

    ``ropes`` (B, 4): each goal's rope, which the policy is told (module docstring) and which
    executes its plan; None: the model's own rope for every goal.
    """
    from didp import refine as refine_mod
    from didp.tta import TTAConfig

    if refine_space == "knots" and rounds is None:
        rounds = 1  # the knot space refines one start per goal: no further rounds
    samples, starts, rounds = policy_settings(policy, samples, starts, rounds)
    if not isinstance(samples, int) or samples < 1:
        raise ValueError(f"--samples: expected an integer >= 1, got {samples!r}")
    if refine_space not in ("theta", "knots"):
        raise ValueError(f"--refine-space: expected theta or knots, got {refine_space!r}")
    if refine_space == "knots" and policy != "didp+refine":
        raise ValueError(f"--refine-space knots: expected --policy didp+refine (a joint path to "
                         f"refine), got {policy}")
    base, refined = policy.split("+")[0], policy.endswith("+refine")
    tcfg = TTAConfig(mode=tta, priors=tuple(priors), **(tta_options or {}))
    if starts is not None and not 1 <= starts <= samples:
        raise ValueError(f"--starts: expected an integer in [1, --samples = {samples}], got "
                         f"{starts}")
    if not isinstance(rounds, int) or rounds < 1 or (rounds > 1 and not refined):
        raise ValueError(f"--rounds: expected an integer >= 1, and 1 unless the policy refines, "
                         f"got {rounds} for --policy {policy}")
    if rounds > 1 and refine_space == "knots":
        raise ValueError(f"--rounds: expected 1 with --refine-space knots (one start), got {rounds}")
    if ropes is not None:
        ropes = np.ascontiguousarray(ropes, dtype=np.float64)
        if ropes.shape != (len(goals), len(sim.ROPE_PARAMS)):
            raise ValueError(f"ropes: expected shape ({len(goals)}, {len(sim.ROPE_PARAMS)}), got "
                             f"{ropes.shape}")
        if refine_space == "knots":
            raise ValueError("--refine-space knots: expected the goals on the model's own rope "
                             "(the knot refinement has no per-goal ropes), got a rope-family "
                             "dataset")
    rcfg = refine_mod.RefineConfig(threads=threads, **{"starts": starts or samples,
                                                       **(refine_options or {})})
    settings: dict[str, Any] = {"ddim_steps": ddim_steps, "seed": seed, "threads": threads,
                                "batch": batch}
    t0 = time.perf_counter()
    q = None
    theta = None
    # Tips and, if stored, Jacobians known at the proposals.
    known: tuple[np.ndarray, np.ndarray | None] | None = None
    # What is known at a later round's proposals (rows, round) -> (tips, Jacobians) or None.
    more_known: Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray | None] | None] = \
        lambda rows, r: None
    frame_dt = 0.01
    if base == "didp":  # a θ-space run proposes θ, the others trajectories
        if run is None:
            raise ValueError(f"--run: expected a run or checkpoint folder for --policy {policy}, "
                             "got none")
        from didp.policy import Policy

        pol = Policy.load(run)
        told = ropes if pol.rope_conditioned else None
        if pol.rope_conditioned and ropes is None:
            raise ValueError(f"--run {run}: a rope-conditioned policy needs each goal's rope, "
                             f"expected a rope-family --data (python -m didp.datagen --preset "
                             f"ropes), got goals on one rope")
        if pol.space == "theta" and (tcfg.active or refine_space == "knots"):
            raise ValueError(f"--run {run}: a θ-space policy proposes set points, expected --tta "
                             f"none and --refine-space theta, got --tta {tta}, --refine-space "
                             f"{refine_space}")
        frame_dt = pol.frame_dt

        def didp_draws(rows: np.ndarray, r: int) -> list[np.ndarray]:
            """Round r's samples for the goals ``rows`` (round 0: all goals)."""
            return [sample_policy(goals[rows], pol, tcfg, ddim_steps,
                                  seed + 1000 * (r * samples + k), batch, rope_rows(told, rows))
                    for k in range(samples if refined else 1)]

        def as_thetas(draws: list[np.ndarray]) -> np.ndarray:
            """(n, K, 2, 4): θ samples as they are, joint paths projected onto θ."""
            if pol.space == "theta":
                return np.stack(draws, axis=1)
            times = np.arange(draws[0].shape[1]) * frame_dt
            return np.stack([refine_mod.project_to_theta(d[:, :, :2], times) for d in draws],
                            axis=1)

        draws = didp_draws(np.arange(len(goals)), 0)
        q = draws[0]
        settings.update({"tta": asdict(tcfg) | {"priors": list(tcfg.priors)},
                         "space": pol.space, "samples": len(draws)})

        def more_proposals(rows: np.ndarray, r: int) -> np.ndarray:
            return as_thetas(didp_draws(rows, r))

        if pol.space == "theta":  # the samples are θ (B, 2, 4): executed with sim.simulate
            theta, q = as_thetas(draws), None
        elif refined and refine_space == "theta":
            theta = as_thetas(draws)
        elif refined:  # knots: the sample that lands nearest, its path at every knot_every-th frame
            landed = np.stack([np.linalg.norm(execute_joint_paths(
                np.ascontiguousarray(d[:, :, :2]), frame_dt, threads=threads)[0] - goals, axis=1)
                for d in draws], axis=1)
            best = np.argmin(np.where(np.isfinite(landed), landed, np.inf), axis=1)
            q = np.stack([draws[k][i] for i, k in enumerate(best)])
            knots = np.ascontiguousarray(q[:, ::knot_every, :2])
    else:
        from didp.data import WhipDataset

        if data is None:
            raise ValueError("--data: expected the dataset whose train split is looked up")
        train = WhipDataset(data, split="train")
        if base == "first-order" and not train.has_jacobians:
            raise ValueError(f"--policy first-order: expected a dataset with a Jacobian layer, got "
                             f"{data} without one (add it with `python -m didp.datagen --out "
                             f"{data} --jacobians`)")
        fo_cfg = first_order or first_order_config(ropes)
        k = samples if refined else fo_cfg.neighbours if base == "first-order" else 1
        train_goals, train_thetas = train.goals(), train.thetas()
        train_ropes = train.ropes() if ropes is not None else None
        # A training trajectory's stored tip and Jacobian hold on its own rope only.
        stored = refined and stored_jacobians and ropes is None
        seeded = stored and train.has_jacobians
        train_jac = train.goal_jacobians() if base == "first-order" or seeded else None

        def lookup(rows: np.ndarray, first: int, count: int, warn: bool) -> np.ndarray:
            """Rows into the training set: the ``first`` … ``first + count − 1``-th nearest."""
            return refine_mod.nearest_indices(goals[rows], train_goals, k=first + count,
                                              warn=warn, ropes=rope_rows(ropes, rows),
                                              train_ropes=train_ropes)[:, first:]

        near = lookup(np.arange(len(goals)), 0, k, True)
        theta = train_thetas[near]
        if stored:
            known = (train_goals[near], None if train_jac is None else train_jac[near])
        if base == "first-order":
            assert train_jac is not None
            hessians = None
            if fo_cfg.rule == "curvature":
                if ropes is not None:
                    raise ValueError("--first-order-rule curvature: expected a dataset of one "
                                     "rope (its curvature fit mixes the neighbours' ropes), got "
                                     "a rope family")
                hessians = local_hessians(train_thetas, train_jac, near,
                                          fo_cfg.hessian_neighbours, fo_cfg.metric)
            fo = first_order_thetas(goals, train_goals[near], theta, train_jac[near], fo_cfg,
                                    hessians)
            theta = fo.theta[:, None]
            settings["first_order"] = asdict(fo_cfg)
        frame_dt = float(train.t[1] - train.t[0])
        settings["starts"] = k
        settings["stored_jacobians"] = bool(seeded or base == "first-order")
        settings["stored_tips"] = bool(stored)

        def more_proposals(rows: np.ndarray, r: int) -> np.ndarray:
            """Round r's proposals: the r-th next ``samples`` nearest θ."""
            return train_thetas[lookup(rows, r * samples, samples, False)]  # warned once

        def stored_at(rows: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray | None] | None:
            """The stored goals (and Jacobians, with the layer) at round r's proposals."""
            idx = lookup(rows, r * samples, samples, False)
            return train_goals[idx], None if train_jac is None else train_jac[idx]

        if stored:
            more_known = stored_at
    seconds_proposal = time.perf_counter() - t0
    refine_info = None
    by_round: list[dict[str, Any]] | None = None  # θ refinement: the state after each round
    knot_times = np.arange(51 if q is None else q.shape[1]) * frame_dt
    if refined and refine_space == "knots":
        knot_times = knot_times[::knot_every]
        res_r = refine_mod.refine_joint_knots(knot_times, knots, goals, rcfg)
        joint_path = res_r.theta
        settings["refine_space"] = {"space": "knots", "knot_every": knot_every}
    elif refined:
        assert theta is not None
        res_r = refine_mod.refine(theta, goals, rcfg, ropes=ropes,
                                  **_known_kwargs(known))

        def unconverged() -> np.ndarray:  # goals above the tolerance (a NaN error counts)
            return np.flatnonzero(~(res_r.error <= rcfg.tol))

        def round_record() -> dict[str, Any]:  # where the goals stand after a round
            return {"seconds_per_goal": (time.perf_counter() - t0) / len(goals),
                    "above_tolerance": int(unconverged().size),
                    "within_1cm": float(np.mean(res_r.error < SUCCESS_THRESHOLDS_M["1cm"]))}

        by_round = [round_record()]
        for r in range(1, rounds):
            todo = unconverged()
            if todo.size == 0:
                break
            again = refine_mod.refine(more_proposals(todo, r), goals[todo], rcfg,
                                      ropes=rope_rows(ropes, todo),
                                      **_known_kwargs(more_known(todo, r)))
            res_r = res_r.merged(todo, again, start_offset=r * theta.shape[1])
            by_round.append(round_record())
        settings["rounds"] = rounds
        theta = res_r.theta
    if refined:
        assert res_r.trial_rollouts is not None  # RefineResult fills it in
        refine_info = {"iterations_mean": float(res_r.evaluations.mean()),
                       "iterations_max": int(res_r.evaluations.max()),
                       "seconds_per_goal": res_r.seconds_per_goal,
                       "screen_rollouts": res_r.screen_rollouts,
                       "trial_rollouts_mean": float(res_r.trial_rollouts.mean()),
                       "by_round": by_round,
                       "config": asdict(rcfg)}
    elif theta is not None:
        theta = theta[:, 0]
    seconds = time.perf_counter() - t0
    if refined and refine_space == "knots":
        rollout = sim.simulate_joints(knot_times, joint_path, record_every=500, threads=threads)
        ok = np.array(rollout.ok, dtype=np.bool_)
        tips = np.where(ok[:, None], rollout.tip[:, -1], np.nan)
    elif theta is not None:
        tips, ok = execute_thetas(theta, threads=threads, ropes=ropes)
        joint_path = sim.theta_joint_path(theta, knot_times)[..., 0]
    else:
        assert q is not None
        joint_path = np.ascontiguousarray(q[:, :, :2])
        tips, ok = execute_joint_paths(joint_path, frame_dt, threads=threads, ropes=ropes)
    predicted_tip = None
    if q is not None and q.shape[2] > 2 and ropes is None:  # the FK is the nominal rope's
        predicted_tip = sim.tip_pose(q[:, -1], threads=threads)[:, :3, 3]
    distance = np.linalg.norm(tips - goals, axis=1)
    predicted_distance = (np.linalg.norm(predicted_tip - goals, axis=1)
                          if predicted_tip is not None else np.full(len(goals), np.nan))
    executed = distance_summary(distance, ok)
    if refine_info is not None:
        settings["refine"] = refine_info
    if ropes is not None:
        settings["ropes"] = "nominal" if np.array_equal(
            ropes, np.broadcast_to(nominal_rope(), ropes.shape)) else "own"
    res = EvalResult({
        "policy": policy, "run": None if run is None else str(run), "n_goals": int(len(goals)),
        "executed": {k: v for k, v in executed.items() if k != "diverged"},
        "predicted": ({k: v for k, v in distance_summary(predicted_distance).items()
                       if k != "diverged"} if predicted_tip is not None else None),
        "diverged": executed["diverged"],
        "seconds_per_goal": seconds / len(goals),
        "seconds_per_goal_proposal": seconds_proposal / len(goals),
        "settings": settings,
    })
    res.arrays = {"goal": goals, "tip": tips, "distance": distance,  # type: ignore[attr-defined]
                  "predicted_distance": predicted_distance, "ok": ok,
                  "knot_times": knot_times, "joint_knots": np.ascontiguousarray(joint_path)}
    if ropes is not None:
        res.arrays["rope"] = ropes  # type: ignore[attr-defined]
    if theta is not None:
        res.arrays["theta"] = theta  # type: ignore[attr-defined]
    return res


def _known_kwargs(known: tuple[np.ndarray, np.ndarray | None] | None) -> dict[str, Any]:
    """`refine`'s keyword arguments for tips and Jacobians known at the proposals."""
    return {} if known is None else {"known_tips": known[0], "known_jacobians": known[1]}


def _table(m: dict[str, Any]) -> str:
    rows = ["| | mean | median | " + " | ".join(f"< {k}" for k in SUCCESS_THRESHOLDS_M) + " |",
            "|---|---|---|" + "---|" * len(SUCCESS_THRESHOLDS_M)]
    for name in ("executed", "predicted"):
        s = m.get(name)
        if s is None:
            rows.append(f"| {name} | – | – | " + " | ".join("–" for _ in SUCCESS_THRESHOLDS_M) + " |")
            continue
        rows.append(f"| {name} | {1e3 * s['mean_m']:.1f} mm | {1e3 * s['median_m']:.1f} mm | "
                    + " | ".join(f"{s['success'][k]:.3f}" for k in SUCCESS_THRESHOLDS_M) + " |")
    return "\n".join(rows)


def report_markdown(m: dict[str, Any], command: str) -> str:
    return "\n".join([
        f"# Evaluation: {m['policy']}" + (f" ({m['run']})" if m.get("run") else ""), "",
        f"{m['n_goals']} goals, executed in the simulator; {m['diverged']} diverged executions "
        f"(failures at every threshold); {m['seconds_per_goal'] * 1e3:.1f} ms per goal to propose "
        "(sample, adapt, look up, refine).", "",
        _table(m), "",
        "```", command, "```", "",
        "![executed distances](distance_hist.png)", "",
        "![executed vs predicted](executed_vs_predicted.png)", "",
        "![rope at T](rope_at_T.png)", ""])


def _figures(out: Path, res: EvalResult) -> None:
    from matplotlib.figure import Figure

    a = res.arrays  # type: ignore[attr-defined]
    d = a["distance"]
    finite = d[np.isfinite(d)]

    def save(fig: Figure, name: str) -> None:
        tmp = tmp_name(out / name)
        fig.savefig(tmp, dpi=110, format="png")
        commit(tmp, out / name)

    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    if finite.size:
        lo = max(float(finite.min()), 1e-7)  # refined goals land at micrometres
        bins = np.logspace(np.log10(lo), np.log10(max(float(finite.max()), 1.01 * lo)), 40)
        ax.hist(np.clip(finite, bins[0], bins[-1]), bins=bins.tolist(), color="#1f77b4")
        ax.set_xscale("log")
    for thr in SUCCESS_THRESHOLDS_M.values():
        ax.axvline(thr, color="k", lw=0.6, ls="--")
    ax.set_xlabel("executed distance ‖tip_sim(T) − goal‖ [m]")
    ax.set_ylabel("goals")
    ax.set_title(f"{res['policy']}: executed distance, {res['n_goals']} goals")
    fig.tight_layout()
    save(fig, "distance_hist.png")

    fig = Figure(figsize=(5, 5))
    ax = fig.subplots()
    pd = a["predicted_distance"]
    if np.isfinite(pd).any():
        ax.loglog(pd, d, ".", ms=3, alpha=0.6)
        lo = max(min(np.nanmin(pd), np.nanmin(d)), 1e-4)
        hi = max(np.nanmax(pd), np.nanmax(d))
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.7)
        ax.set_xlabel("predicted distance ‖FK(Q̂_N) − goal‖ [m]")
    else:
        ax.text(0.5, 0.5, "this policy predicts no rope state", ha="center", transform=ax.transAxes)
    ax.set_ylabel("executed distance [m]")
    ax.set_title("executed vs predicted")
    fig.tight_layout()
    save(fig, "executed_vs_predicted.png")

    # The rope at T for the best, median and worst goals (diverged ones excluded).
    valid = np.flatnonzero(np.isfinite(d))
    fig = Figure(figsize=(12, 4))
    if valid.size:
        order = valid[np.argsort(d[valid])]
        picks = {"best": order[0], "median": order[len(order) // 2], "worst": order[-1]}
        idx = np.array(list(picks.values()))
        every = int(round(a["knot_times"][-1] / 1e-3))
        on = np.ascontiguousarray(a["rope"][idx]) if "rope" in a else None  # the goals' ropes
        r = (sim.simulate(a["theta"][idx], record_every=every, ropes=on) if "theta" in a else
             sim.simulate_joints(a["knot_times"], a["joint_knots"][idx], record_every=every,
                                 ropes=on))
        arm = sim.arm_points(r.q[:, -1])
        for k, (name, i) in enumerate(picks.items()):
            ax = fig.add_subplot(1, 3, k + 1, projection="3d")
            rope = r.points[k, -1]
            chain = np.concatenate([arm[k], rope])
            ax.plot(*chain.T, "-", color="#555555", lw=1.5)
            ax.plot(*rope.T, "-", color="#1f77b4", lw=2)
            ax.scatter(*a["goal"][i], color="#d62728", s=30, label="goal")
            ax.scatter(*rope[-1], color="#1f77b4", s=15, label="tip at T")
            ax.set_title(f"{name}: {1e3 * d[i]:.1f} mm")
            pts = np.concatenate([chain, a["goal"][i][None]])
            c, h = pts.mean(0), max(np.ptp(pts, 0).max() / 2, 0.3)
            ax.set_xlim(c[0] - h, c[0] + h)
            ax.set_ylim(c[1] - h, c[1] + h)
            ax.set_zlim(c[2] - h, c[2] + h)
            if k == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    save(fig, "rope_at_T.png")


def write_outputs(out: str | os.PathLike[str], res: EvalResult, command: str,
                  figures: bool = True) -> None:
    """metrics.json, results.parquet, paths.safetensors, report.md and the figures."""
    import polars as pl
    from safetensors.numpy import save_file

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    a = res.arrays  # type: ignore[attr-defined]
    table = pl.DataFrame({
        "goal_x": a["goal"][:, 0], "goal_y": a["goal"][:, 1], "goal_z": a["goal"][:, 2],
        "tip_x": a["tip"][:, 0], "tip_y": a["tip"][:, 1], "tip_z": a["tip"][:, 2],
        "distance": a["distance"], "predicted_distance": a["predicted_distance"], "ok": a["ok"],
        **({f"rope_{k}": a["rope"][:, j] for j, k in enumerate(sim.ROPE_PARAMS)}
           if "rope" in a else {})})
    tmp = tmp_name(out / "results.parquet")
    table.write_parquet(tmp)
    commit(tmp, out / "results.parquet")
    tensors = {"knot_times": np.ascontiguousarray(a["knot_times"], dtype=np.float64),
               "joint_knots": np.ascontiguousarray(a["joint_knots"], dtype=np.float64)}
    for name in ("theta", "rope"):
        if name in a:
            tensors[name] = np.ascontiguousarray(a[name], dtype=np.float64)
    tmp = tmp_name(out / "paths.safetensors")
    save_file(tensors, str(tmp))
    commit(tmp, out / "paths.safetensors")
    metrics = {k: v for k, v in res.items()}
    metrics["command"] = command
    write_json_atomic(out / "metrics.json", _jsonable(metrics))
    write_text_atomic(out / "report.md", report_markdown(metrics, command))
    if figures:
        _figures(out, res)


def cached_evaluation(out: str | os.PathLike[str], key: dict[str, Any], command: str,
                      goals: np.ndarray, figures: bool = True, **evaluate_kwargs: Any
                      ) -> dict[str, Any]:
    """``metrics.json`` of ``out`` if an earlier evaluation with the same ``key`` (any JSON-able
    description of its settings) finished there; otherwise :func:`evaluate` (``goals`` and
    ``evaluate_kwargs``), :func:`write_outputs` and the new metrics. Lets long jobs that run many
    evaluations (the paper's tables, the quickstart) be rerun without redoing finished ones.
    The refinement's default settings are part of the key, so a change of them is never served
    from an older cache."""
    import json

    from didp.refine import RefineConfig

    out = Path(out)
    defaults = {k: v for k, v in asdict(RefineConfig()).items() if k not in ("threads", "progress")}
    key = _jsonable({**key, "refine_defaults": defaults})
    cache = out / "metrics.json"
    if cache.is_file():
        m = json.loads(cache.read_text())
        if m.get("cache_key") == key:
            return m
    res = evaluate(goals, **evaluate_kwargs)
    res["cache_key"] = key
    write_outputs(out, res, command, figures=figures)
    return json.loads(cache.read_text())


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return None
    if isinstance(x, (np.floating, np.integer)):
        return _jsonable(x.item())
    return x


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m didp.eval", description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="dataset directory (its goals are evaluated)")
    p.add_argument("--run", help="a training run or checkpoint folder (policy didp)")
    p.add_argument("--policy", choices=POLICIES + THROW_METHODS, default="didp",
                   help="a policy, or with --true-rope a method of throws on a hidden rope "
                        "(ilc, secant, identify; docs/ropes.md)")
    p.add_argument("--n-goals", type=int, default=1000)
    p.add_argument("--split", choices=("test", "train"), default="test")
    p.add_argument("--goal-offset", type=int, default=0,
                   help="skip this many goals of the split (tune on goals outside the reported set)")
    p.add_argument("--rope", choices=("own", "nominal"), default="own",
                   help="on a rope-family dataset: tell each policy the goal's own rope (its "
                        "trajectory's; default) or the nominal rope (the nominal plan of "
                        "throws on hidden ropes)")
    p.add_argument("--tta", choices=("none", "head", "full"), default="none")
    p.add_argument("--priors", default="ddp,kbc", help="comma-separated: ddp, kbc, dyn")
    p.add_argument("--tta-lr", type=float, default=None)
    p.add_argument("--tta-steps", type=int, default=None, help="gradient steps per denoising step")
    p.add_argument("--tta-w-kbc", type=float, default=None)
    p.add_argument("--tta-w-dyn", type=float, default=None)
    p.add_argument("--tta-rows", choices=("all", "joints", "rope"), default=None,
                   help="which output rows of the head adapt (head mode)")
    p.add_argument("--samples", type=int, default=None,
                   help="proposals per goal for +refine: DIDP samples or nearest θ (default: "
                        "4 for nearest+refine, 8 for didp+refine, else 1)")
    p.add_argument("--starts", type=int, default=None,
                   help="how many of the proposals, best executed first, are refined in turn "
                        "(default: 4 for didp+refine, else all of them)")
    p.add_argument("--rounds", type=int, default=None,
                   help="sets of --samples proposals for a goal that the refinement has not "
                        "brought within its tolerance yet (default: 3 for didp+refine, else 1)")
    p.add_argument("--refine-iters", type=int, default=None,
                   help="Jacobian evaluations per start (default 4)")
    p.add_argument("--refine-jacobian", choices=("exact", "broyden"), default=None,
                   help="broyden (default): plain rollouts at the LM trial points and secant "
                        "updates of the Jacobian between exact ones; exact: a Jacobian at every "
                        "trial point")
    p.add_argument("--refine-rollouts", type=int, default=None,
                   help="trial rollouts per start with --refine-jacobian broyden (default 12)")
    p.add_argument("--refine-refresh-above", type=float, default=None,
                   help="with --refine-jacobian broyden, an accepted step that leaves more than "
                        "this share of the error gets the exact Jacobian (default 1: never)")
    p.add_argument("--refine-space", choices=("theta", "knots"), default="theta",
                   help="didp+refine: refine θ fitted to the joint path (default) or the path's "
                        "spline knots at every 5th frame")
    p.add_argument("--neighbours", type=int, default=None,
                   help="first-order: nearest training goals, each proposing one step with its "
                        "stored Jacobian (default 8)")
    p.add_argument("--first-order-rule", choices=FIRST_ORDER_RULES, default=None,
                   help="first-order: how one of the steps is chosen without simulating: "
                        "curvature (the smallest miss of a second-order model, its curvature "
                        "fitted from the Jacobians of the training θ nearest each neighbour; "
                        "default, but step on a rope family), step (the smallest) or consensus "
                        "(the one all the neighbours' linear models expect nearest the goal)")
    p.add_argument("--hessian-neighbours", type=int, default=None,
                   help="first-order, rule curvature: training θ whose Jacobians fit each "
                        "neighbour's curvature (default 32)")
    p.add_argument("--first-order-chart", choices=CHARTS, default=None,
                   help="first-order: the goal's coordinates in which each neighbour's map is "
                        "linear: cylindrical about joint 1's axis (default) or cartesian")
    p.add_argument("--stored-jacobians", choices=("on", "off"), default="on",
                   help="nearest+refine: order the proposals by their stored goals and, on a "
                        "dataset with a Jacobian layer, start from their stored Jacobians (on, "
                        "default), or simulate both (off)")
    p.add_argument("--ddim-steps", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", required=True)
    p.add_argument("--no-figures", action="store_true")
    add_throw_arguments(p)
    return p


def _main_throws(args: argparse.Namespace, command: str) -> int:
    """``--true-rope``: the throw protocol of :mod:`didp.throws`."""
    from didp.throws import (config_from_args, evaluate_throws, throws_table,
                             write_throw_outputs)

    try:
        if args.policy not in THROW_METHODS:
            raise ValueError(f"--true-rope: expected --policy ilc, secant or identify (a method "
                             f"of throws on the hidden rope), got --policy {args.policy}")
        cfg = config_from_args(args)
        goals = load_goals(args.data, args.split, args.n_goals, args.goal_offset)
        m = evaluate_throws(goals, args.data, args.true_rope, cfg, args.nominal_plan)
    except DatasetError as e:
        print(f"error: --data: {str(e).removeprefix('path: ')}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    write_throw_outputs(args.out, m, command)
    print(throws_table(m))
    print(f"wrote {args.out}/metrics.json, results.parquet, paths.safetensors, report.md")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    command = "python -m didp.eval " + " ".join(shlex.quote(a) for a in
                                                (argv if argv is not None else sys.argv[1:]))
    if args.true_rope is not None or args.policy in THROW_METHODS:
        return _main_throws(args, command)
    try:
        goals = load_goals(args.data, args.split, args.n_goals, args.goal_offset)
        ropes = load_ropes(args.data, args.split, args.n_goals, args.goal_offset)
        if ropes is not None and args.rope == "nominal":
            ropes = np.tile(nominal_rope(), (len(goals), 1))
        priors = [p for p in args.priors.split(",") if p] if args.tta != "none" else []
        opts = {k: v for k, v in (("lr", args.tta_lr), ("steps", args.tta_steps),
                                  ("w_kbc", args.tta_w_kbc), ("w_dyn", args.tta_w_dyn),
                                  ("rows", args.tta_rows)) if v is not None}
        ropts = {k: v for k, v in (("max_iter", args.refine_iters),
                                   ("jacobian", args.refine_jacobian),
                                   ("max_rollouts", args.refine_rollouts),
                                   ("refresh_above", args.refine_refresh_above)) if v is not None}
        fo_opts = {k: v for k, v in (("neighbours", args.neighbours),
                                     ("rule", args.first_order_rule),
                                     ("chart", args.first_order_chart),
                                     ("hessian_neighbours", args.hessian_neighbours))
                   if v is not None}
        res = evaluate(goals, policy=args.policy, run=args.run, data=args.data, tta=args.tta,
                       priors=priors or ("ddp", "kbc"), ddim_steps=args.ddim_steps,
                       seed=args.seed, threads=args.threads, tta_options=opts,
                       refine_options=ropts, samples=args.samples,
                       starts=args.starts, rounds=args.rounds, refine_space=args.refine_space,
                       ropes=ropes, first_order=first_order_config(ropes, **fo_opts),
                       stored_jacobians=args.stored_jacobians == "on")
    except DatasetError as e:  # names its argument "path"; here that is --data
        print(f"error: --data: {str(e).removeprefix('path: ')}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    write_outputs(args.out, res, command, figures=not args.no_figures)
    print(report_markdown({**res, "command": command}, command).split("```")[0])
    print(f"wrote {args.out}/metrics.json, results.parquet, paths.safetensors, report.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
