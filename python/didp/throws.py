"""Hitting a goal on a rope the planner is not told: throws, corrections and identification.

The protocol (docs/ropes.md). The planner has the nominal model (the benchmark's whip20); each
goal has a **hidden rope** (:func:`didp.ropes.parse_rope_spec`). A **throw** executes θ on the
hidden rope and returns what a camera would see: the tip's path at the recorded frames
(every 10 ms, 51 frames), each coordinate with Gaussian noise of ``obs_noise`` metres. Throw 1
is the nominal plan: nearest θ + refine on the nominal model (``python -m didp.eval --policy
nearest+refine``'s setting). After each throw a method chooses the next θ from the throws so far:

- ``ilc`` (iterative learning control): a damped Gauss–Newton step from the best throw so far,
  ``δ = −Jᵀ (J Jᵀ + λ s I)⁻¹ r`` with ``r`` the observed tip(T) minus the goal and ``J`` the
  nominal simulator's exact d tip(T)/dθ at that θ;
- ``secant``: the same step with ``J`` carried by Broyden's update from throw to throw (the
  nominal exact J at the first throw);
- ``identify``: fit the rope to the observed paths of the latest throws, then plan on the
  fitted rope. With the joints prescribed the rope's equations scale with its density, so a tip
  path fixes only the length L, E/ρ and η/ρ: the fit is over ``z = log(L, E, η)`` of the
  nominal rope with ρ held (damped Gauss–Newton on the stacked paths, exact d path / d z from
  forward-mode tangents, ``sim.rope_jacobian``; :func:`identify_ropes`); the plan is
  ``didp.refine`` on the fitted rope from the best θ so far, then from the nearest training θ.
  On a rope-family dataset (``python -m didp.datagen --preset ropes``) those are looked up by
  goal *and* fitted rope, so the starts were thrown with a rope like the one in hand; on a
  one-rope dataset they are the nominal plan's own proposals.

The best throw (by its observed distance, what a robot can know) of the first k is the result
after k throws; the score is its true (noise-free) distance. Per goal, the step damping λ falls
after a throw that improved on the best and grows after one that did not.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from didp import sim
from didp.metrics import distance_summary
from didp.refine import (RefineConfig, broyden_update, damped_step, nearest_thetas, refine,
                         theta_bounds)
from didp.ropes import (FEATURE_NAMES, MAX_DAMPING_RATE, HiddenRopes, nominal_rope,
                        parse_rope_spec, rope_features, rope_rows)

__all__ = ["THROW_METHODS", "ThrowConfig", "ThrowResult", "evaluate_throws", "identify_ropes",
           "load_nominal_plan", "observe", "run_throws", "throw_metrics", "throws_figure",
           "throws_table", "write_throw_outputs"]

THROW_METHODS = ("ilc", "secant", "identify")

#: The recorded frames of a throw's observed tip path: every 10 RK4 steps (10 ms), as the dataset.
RECORD_EVERY = 10
#: The identified log-factors z = log(L, E, η) / nominal stay within ± this: the family's
#: E/ρ and η/ρ span ×0.25–4 of the nominal ratios (factors ×0.5–2 of each), with room beyond.
Z_BOUND = math.log(8.0)
#: The rope fit after a throw uses the latest this many throws (their paths determine the rope;
#: older ones only add cost). The first fit takes up to ``identify_iters`` Gauss–Newton
#: iterations, the later ones up to :data:`WARM_FIT_ITERS`, from the previous fit.
MAX_FIT_THROWS = 3
#: Iterations of the first fit over which its window widens from half the frames to all.
FIT_RAMP = 6
#: A goal's fit has converged once a step changes no log-factor by more than this.
FIT_STEP_TOL = 1e-6
#: The most Gauss–Newton iterations of a fit after the first (from the previous fit).
WARM_FIT_ITERS = 4
#: The first fit starts from the best-fitting of these ropes, z = log(L, E/ρ, η/ρ) relative to
#: the nominal rope (with ρ nominal): a 3 × 3 × 3 grid over the family's span (length ×0.85–1.15,
#: the ratios ×0.4–2.5) less the ropes beyond the damping bound. Their plain rollouts cost about
#: one Gauss–Newton iteration and keep the fit out of the wrong basin far from the nominal rope.
START_GRID = tuple((math.log(a), math.log(b), math.log(c)) for a in (0.85, 1.0, 1.15)
                   for b in (0.4, 1.0, 2.5) for c in (0.4, 1.0, 2.5)
                   if c / a**2 <= MAX_DAMPING_RATE)
#: The largest change of any log-factor in one Gauss–Newton iteration of the rope fit.
MAX_Z_STEP = 0.3


@dataclass(frozen=True)
class ThrowConfig:
    """Settings of the throw protocol (module docstring)."""

    method: str = "identify"  # one of THROW_METHODS
    throws: int = 5  # throws per goal, the nominal plan included
    obs_noise: float = 0.0  # standard deviation of the observed tip coordinates [m]
    lam0: float = 1e-3  # initial step damping (relative to trace(J Jᵀ)/3)
    identify_iters: int = 30  # most Gauss–Newton iterations of the first rope fit
    seed: int = 0  # the observation noise's stream
    threads: int | None = None

    def __post_init__(self) -> None:
        if self.method not in THROW_METHODS:
            raise ValueError(f"--policy: expected one of {list(THROW_METHODS)} for throws on a "
                             f"hidden rope, got {self.method!r}")
        if not isinstance(self.throws, int) or self.throws < 1:
            raise ValueError(f"--throws: expected an integer >= 1, got {self.throws!r}")
        if not (math.isfinite(self.obs_noise) and self.obs_noise >= 0):
            raise ValueError(f"--obs-noise: expected a finite number >= 0 [m], got "
                             f"{self.obs_noise!r}")
        if not isinstance(self.identify_iters, int) or self.identify_iters < 1:
            raise ValueError(f"identify_iters: expected an integer >= 1, got "
                             f"{self.identify_iters!r}")


@dataclass
class ThrowResult:
    """Per goal and throw: θ (B, N, 2, 4), the observed tip paths (B, N, F, 3) [m], the true
    tips at T (B, N, 3) [m], whether the throw stayed finite (B, N), the planning time of each
    throw [s] over the batch (N,: throw 1's is the nominal plan's), which throws were made
    (B, N), and for ``identify`` the fitted rope after each throw (B, N, 4) in
    ``sim.ROPE_PARAMS`` order (NaN where not fitted)."""

    theta: np.ndarray
    observed: np.ndarray
    true_tip: np.ndarray
    ok: np.ndarray
    planning_seconds: np.ndarray
    thrown: np.ndarray  # (B, N): False where a done goal repeats its best throw
    identified: np.ndarray | None = None

    def best_of_first(self, k: int, goals: np.ndarray) -> np.ndarray:
        """Per goal, the index of the throw among the first ``k`` whose observed tip(T) lands
        nearest the goal (a diverged throw never wins unless all did)."""
        seen = np.linalg.norm(self.observed[:, :k, -1] - goals[:, None], axis=2)
        return np.argmin(np.where(self.ok[:, :k] & np.isfinite(seen), seen, np.inf), axis=1)

    def true_distance(self, k: int, goals: np.ndarray) -> np.ndarray:
        """True distance (B,) [m] of the best of the first ``k`` throws (NaN if it diverged)."""
        best = self.best_of_first(k, goals)
        rows = np.arange(len(goals))
        d = np.linalg.norm(self.true_tip[rows, best] - goals, axis=1)
        return np.where(self.ok[rows, best], d, np.nan)


def observe(theta: np.ndarray, hidden: HiddenRopes, rows: np.ndarray, noise: float,
            rng: np.random.Generator, threads: int | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Throws θ (n, 2, 4) of the goals ``rows`` on their hidden ropes: the observed tip paths
    (n, F, 3) [m] (with noise), the true tips at T (n, 3) and the finite flags (n,)."""
    r = sim.simulate(np.ascontiguousarray(theta), hidden.model, record_every=RECORD_EVERY,
                     threads=threads, ropes=rope_rows(hidden.ropes, rows))
    ok = np.asarray(r.ok, dtype=bool) & np.isfinite(r.tip).all(axis=(1, 2))
    path = r.tip + (rng.normal(0.0, noise, size=r.tip.shape) if noise > 0 else 0.0)
    return path, np.where(ok[:, None], r.tip[:, -1], np.nan), ok


def _ropes_of(z: np.ndarray, nominal: np.ndarray) -> np.ndarray:
    """Rope rows (n, 4) of the log-factors z = log(L, E, η) (n, 3), ρ nominal."""
    f = np.exp(z)
    return np.column_stack([nominal[0] * f[:, 0], np.full(len(z), nominal[1]),
                            nominal[2] * f[:, 1], nominal[3] * f[:, 2]])


def identify_ropes(z0: np.ndarray, thetas: list[np.ndarray], paths: list[np.ndarray],
                   oks: list[np.ndarray], nominal_model: sim.WhipModel, iters: int,
                   threads: int | None = None, warm: bool = False) -> np.ndarray:
    """Fits z = log(L, E, η / nominal) (n, 3), from ``z0``, to observed tip paths: ``thetas[j]``
    (n, 2, 4) thrown with the observed ``paths[j]`` (n, F, 3) for each throw j (``oks[j]`` (n,)
    marks the finite ones). Damped Gauss–Newton (Levenberg–Marquardt) on the stacked path
    residuals with exact derivatives; a step that does not lower a goal's residual is undone and
    the damping raised, and no step changes a log-factor by more than :data:`MAX_Z_STEP`.

    The tip path is nearly linear in z early in a throw and far from it after the whip (a
    millimetre of length moves the tip at T by centimetres), so a fit from afar (``warm``
    False) first matches the paths' first half and takes in later frames over its first
    :data:`FIT_RAMP` iterations (a continuation); a ``warm`` fit, from a z that already matches,
    uses every frame. A goal stops once a step on every frame, taken or undone, would change no
    log-factor by more than :data:`FIT_STEP_TOL` (or its damping has grown past any use), at
    most after ``iters`` iterations. Returns the fitted z (n, 3)."""
    nominal = nominal_rope(nominal_model)
    n, n_frames = z0.shape[0], paths[0].shape[1]
    cols = [sim.ROPE_PARAMS.index(k) for k in ("length", "youngs_modulus", "damping")]
    max_rate = math.log(MAX_DAMPING_RATE)
    frame = np.arange(n_frames)

    def residual_and_jacobian(z: np.ndarray, rows: np.ndarray
                              ) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (m, J, F, 3) and their z-derivatives (m, J, F, 3, 3) of the goals ``rows``."""
        ropes = _ropes_of(z, nominal)
        res, jac = [], []
        for th, path, ok in zip(thetas, paths, oks):
            tip, d = sim.rope_jacobian(np.ascontiguousarray(th[rows]), nominal_model,
                                       ropes=ropes, record_every=RECORD_EVERY, threads=threads)
            res.append(np.where(ok[rows, None, None], tip - path[rows], 0.0))
            jac.append(np.where(ok[rows, None, None, None], d[..., cols], 0.0))
        r, j = np.stack(res, axis=1), np.stack(jac, axis=1)
        bad = ~(np.isfinite(r).all(axis=(1, 2, 3)) & np.isfinite(j).all(axis=(1, 2, 3, 4)))
        r[bad], j[bad] = np.inf, 0.0  # a rope on which a throw diverges fits worst
        return r, j

    def cost(r: np.ndarray, window: np.ndarray) -> np.ndarray:
        return np.einsum("njfc,njfc->n", np.where(np.isfinite(r), r * window, np.inf), r)

    ramp = 0 if warm else min(FIT_RAMP, iters)
    z = np.array(z0, dtype=np.float64) if warm else _best_start(
        z0, thetas, paths, oks, nominal_model, threads)
    r, j = residual_and_jacobian(z, np.arange(n))
    mu = np.full(n, 1e-3)
    active = np.arange(n)
    for it in range(iters):
        if active.size == 0:
            break
        w = 0.5 + 0.5 * it / (ramp - 1) if it < ramp - 1 else 1.0
        window = (frame <= w * (n_frames - 1)).astype(np.float64)[:, None]  # (F, 1)
        a = active
        rw = np.where(np.isfinite(r[a]), r[a], 0.0) * window
        jw = (j[a] * window[..., None]).reshape(len(a), -1, 3)
        jtj = np.einsum("nki,nkj->nij", jw, jw)
        g = np.einsum("nki,nk->ni", jw, rw.reshape(len(a), -1))
        damp = mu[a, None, None] * (np.einsum("nii->ni", jtj)[:, :, None] + 1e-12) * np.eye(3)
        step = -np.linalg.solve(jtj + damp, g[:, :, None])[:, :, 0]
        # a trust region: the path is far from linear in z beyond a few tens of per cent
        step *= np.minimum(1.0, MAX_Z_STEP / np.maximum(np.abs(step).max(axis=1), 1e-300))[:, None]
        trial = np.clip(z[a] + step, -Z_BOUND, Z_BOUND)
        # stay well posed: η / (ρ L²) at most MAX_DAMPING_RATE × the nominal rope's
        trial[:, 2] = np.minimum(trial[:, 2], max_rate + 2.0 * trial[:, 0])
        t_r, t_j = residual_and_jacobian(trial, a)
        better = cost(t_r, window) < cost(r[a], window)
        moved = np.abs(trial - z[a]).max(axis=1)
        z[a[better]], r[a[better]], j[a[better]] = trial[better], t_r[better], t_j[better]
        mu[a] = np.where(better, mu[a] / 3.0, mu[a] * 4.0)
        done = (w == 1.0) & ((moved < FIT_STEP_TOL) | (mu[a] > 1e8))
        active = a[~done]
    return z


def _best_start(z0: np.ndarray, thetas: list[np.ndarray], paths: list[np.ndarray],
                oks: list[np.ndarray], nominal_model: sim.WhipModel, threads: int | None
                ) -> np.ndarray:
    """Per goal, whichever of ``z0`` (n, 3) and the :data:`START_GRID` ropes reproduces its
    observed paths best (sum of squared residuals over every frame; plain rollouts)."""
    nominal = nominal_rope(nominal_model)
    n = z0.shape[0]
    cands = np.concatenate([z0[:, None], np.broadcast_to(np.asarray(START_GRID),
                                                         (n, len(START_GRID), 3))], axis=1)
    c = cands.shape[1]
    cost = np.zeros((n, c))
    for th, path, ok in zip(thetas, paths, oks):
        r = sim.simulate(np.repeat(np.ascontiguousarray(th), c, axis=0), nominal_model,
                         record_every=RECORD_EVERY, threads=threads,
                         ropes=_ropes_of(cands.reshape(-1, 3), nominal))
        sq = ((r.tip.reshape(n, c, -1, 3) - path[:, None]) ** 2).sum(axis=(2, 3))
        cost += np.where(ok[:, None], np.where(np.isfinite(sq), sq, np.inf), 0.0)
    return cands[np.arange(n), np.argmin(cost, axis=1)]


#: ``propose(rows, ropes)``: starts θ (n, K, 2, 4) for the goals ``rows`` on the fitted ropes
#: (n, 4), best first.
Proposer = Callable[[np.ndarray, np.ndarray], np.ndarray]


def run_throws(goals: np.ndarray, plan: np.ndarray, hidden: HiddenRopes, cfg: ThrowConfig,
               plan_seconds: float = 0.0, nominal_model: sim.WhipModel | None = None,
               propose: Proposer | None = None) -> ThrowResult:
    """The throw protocol for goals (B, 3) from the nominal plan θ (B, 2, 4) (its planning time
    ``plan_seconds`` over the batch), on the ``hidden`` ropes (module docstring). ``identify``
    plans on the fitted rope from the best θ so far and then, for goals it does not bring within
    the refinement's tolerance, from each of ``propose(rows, fitted ropes)`` in turn (the
    nearest training θ).

    A goal whose best observed tip is within the refinement's tolerance (0.2 mm) plus three
    noise deviations is not thrown again: its later entries repeat its best throw (``thrown``
    marks the real ones)."""
    nominal_model = nominal_model or sim.default_model()
    b, n_throws = goals.shape[0], cfg.throws
    rng = np.random.default_rng([cfg.seed, 0x7A7])
    lo, hi = (x.reshape(8) for x in theta_bounds())
    thetas = np.full((b, n_throws, 2, 4), np.nan)
    observed = np.full((b, n_throws, 51, 3), np.nan)
    true_tip = np.full((b, n_throws, 3), np.nan)
    ok = np.zeros((b, n_throws), dtype=bool)
    thrown = np.zeros((b, n_throws), dtype=bool)
    planning = np.zeros(n_throws)
    planning[0] = plan_seconds
    # NaN for a goal not (yet) fitted: one the nominal plan already brought within the stop
    identified = np.full((b, n_throws, 4), np.nan) if cfg.method == "identify" else None
    nominal = nominal_rope(nominal_model)
    z = np.zeros((b, 3))
    lam = np.full(b, cfg.lam0)
    rcfg = RefineConfig(threads=cfg.threads, progress=False)
    stop = rcfg.tol + 3.0 * cfg.obs_noise
    jac = None  # secant: the carried d tip(T)/dθ (B, 3, 8) at each goal's best throw
    best = np.zeros(b, dtype=np.int64)
    active = np.arange(b)  # the goals thrown next
    theta = np.array(plan, dtype=np.float64)  # their θ (len(active), 2, 4)
    for k in range(n_throws):
        path, tip, fin = observe(theta, hidden, active, cfg.obs_noise, rng, cfg.threads)
        thetas[active, k], observed[active, k], true_tip[active, k] = theta, path, tip
        ok[active, k], thrown[active, k] = fin, True
        rest = np.setdiff1d(np.arange(b), active)  # done: their best throw stands
        for arr in (thetas, observed, true_tip, ok):
            arr[rest, k] = arr[rest, best[rest]]
        seen = np.linalg.norm(observed[:, :k + 1, -1] - goals[:, None], axis=2)
        seen = np.where(ok[:, :k + 1] & np.isfinite(seen), seen, np.inf)
        previous = best.copy()
        best = np.where(thrown[:, k], np.argmin(seen, axis=1), best)
        if k > 0:
            lam[active] = np.where(best[active] == k, lam[active] / 3.0, lam[active] * 4.0)
        if identified is not None and k > 0:
            identified[:, k] = identified[:, k - 1]
        if k == n_throws - 1:
            break
        t0 = time.perf_counter()
        if cfg.method == "secant" and jac is not None:  # the secant of the throw just made
            a = active
            d = thetas[a, k].reshape(len(a), 8) - thetas[a, previous[a]].reshape(len(a), 8)
            dtip = observed[a, k, -1] - observed[a, previous[a], -1]
            jac[a] = broyden_update(jac[a], np.where(ok[a, k, None], d, 0.0),
                                    np.where(ok[a, k, None], dtip, np.nan))
        rows = np.arange(b)
        active = np.flatnonzero(seen[rows, best] > stop)
        if active.size == 0:
            for j in range(k + 1, n_throws):  # every goal is done: the rest repeat the best
                for arr in (thetas, observed, true_tip, ok):
                    arr[:, j] = arr[rows, best]
                if identified is not None:
                    identified[:, j] = identified[:, k]
            break
        th_best = thetas[active, best[active]].reshape(len(active), 8)
        r_best = observed[active, best[active], -1] - goals[active]
        if cfg.method in ("ilc", "secant"):
            if cfg.method == "ilc" or jac is None:
                _, exact = sim.rollout_jacobian(th_best.reshape(-1, 2, 4), nominal_model,
                                                threads=cfg.threads)
                step_jac = exact.reshape(-1, 3, 8)
                if cfg.method == "secant":  # the start of the carried Jacobian
                    jac = np.zeros((b, 3, 8))
                    jac[active] = step_jac
            else:
                step_jac = jac[active]
            step = damped_step(step_jac, r_best, lam[active])
            theta = np.clip(th_best + step, lo, hi).reshape(-1, 2, 4)
        else:
            fit = list(range(max(0, k + 1 - MAX_FIT_THROWS), k + 1))
            z[active] = identify_ropes(z[active], [thetas[active, j] for j in fit],
                                       [observed[active, j] for j in fit],
                                       [ok[active, j] for j in fit], nominal_model,
                                       cfg.identify_iters if k == 0 else WARM_FIT_ITERS,
                                       cfg.threads,
                                       warm=k > 0)
            ropes = _ropes_of(z[active], nominal)
            assert identified is not None
            identified[active, k] = ropes
            starts = th_best.reshape(-1, 1, 2, 4)
            if propose is not None:
                starts = np.concatenate([starts, propose(active, ropes)], axis=1)
            theta = refine(starts, goals[active], replace(rcfg, starts=starts.shape[1]),
                           nominal_model, ropes=ropes).theta
        planning[k + 1] = time.perf_counter() - t0
    return ThrowResult(thetas, observed, true_tip, ok, planning, thrown, identified)


def _within_2mm(distance: np.ndarray) -> float:
    """The share of goals within 2 mm (a diverged, NaN, distance fails)."""
    return float(np.mean(np.nan_to_num(distance, nan=np.inf) < 2e-3))


def throw_metrics(goals: np.ndarray, res: ThrowResult, nominal_tip: np.ndarray,
                  hidden: HiddenRopes, cfg: ThrowConfig) -> dict[str, Any]:
    """metrics.json's throw blocks: ``by_throw[k]`` (k = 0 … N) the executed summary of the best
    of the first k throws on the hidden ropes (k = 0: the nominal plan on the nominal model),
    with the planning time per goal of throw k and, for ``identify``, the identification error
    (median |log ratio| of L, E/ρ and η/ρ against the hidden rope, when it is a family rope,
    over the goals fitted so far: a goal the nominal plan already hit is never fitted)."""
    b = len(goals)
    d0 = np.linalg.norm(nominal_tip - goals, axis=1)
    by_throw = [{"throws": 0, "executed": distance_summary(d0), "on": "nominal model",
                 "within_2mm": _within_2mm(d0)}]
    true = None
    if hidden.ropes is not None:
        true = rope_features(hidden.ropes)
    for k in range(1, cfg.throws + 1):
        d = res.true_distance(k, goals)
        entry: dict[str, Any] = {"throws": k, "executed": distance_summary(d),
                                 "within_2mm": _within_2mm(d),
                                 "planning_seconds_per_goal":
                                     float(res.planning_seconds[k - 1] / b)}
        if res.identified is not None and true is not None and k >= 2:
            err = np.abs(rope_features(res.identified[:, k - 2]) - true)
            fitted = np.isfinite(err).all(axis=1)
            if fitted.any():
                entry["identification_error"] = {
                    name: float(np.median(err[fitted, i]))
                    for i, name in enumerate(FEATURE_NAMES)}
                entry["identified_goals"] = int(fitted.sum())
        by_throw.append(entry)
    made = res.thrown.sum(axis=1)
    return {"by_throw": by_throw, "throws": asdict(cfg), "hidden_rope": hidden.describe(),
            "throws_made_mean": float(made.mean())}


# --------------------------------------------------------------------------------------------------
# the evaluation: python -m didp.eval --policy ilc|secant|identify --true-rope ROPE --throws N
# --------------------------------------------------------------------------------------------------


def load_nominal_plan(folder: Any, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """θ (B, 2, 4), nominal tips (B, 3) and planning time [s] of an earlier ``python -m
    didp.eval --policy nearest+refine`` evaluation in ``folder`` whose first goals are ``goals``
    (its time per goal times B); ``ValueError`` naming ``--nominal-plan`` if it is not one."""
    import polars as pl
    from safetensors.numpy import load_file

    folder = Path(folder)
    try:
        m = json.loads((folder / "metrics.json").read_text())
        theta = load_file(str(folder / "paths.safetensors"))["theta"]
        table = pl.read_parquet(folder / "results.parquet")
    except (OSError, KeyError, ValueError) as e:
        raise ValueError(f"--nominal-plan: expected the folder of a nearest+refine evaluation "
                         f"(metrics.json, paths.safetensors with theta, results.parquet), got "
                         f"{folder} ({e})") from None
    planned = table.select("goal_x", "goal_y", "goal_z").to_numpy()
    n = len(goals)
    if m.get("policy") != "nearest+refine" or not np.array_equal(planned[:n], goals):
        raise ValueError(f"--nominal-plan: expected a nearest+refine evaluation of these "
                         f"{n} goals (or of more, these first), got --policy {m.get('policy')} "
                         f"on {len(planned)} goals in {folder}")
    told = m.get("settings", {}).get("ropes", "nominal")
    if told != "nominal":
        raise ValueError(f"--nominal-plan: expected a plan on the nominal rope (--rope nominal "
                         f"on a rope-family dataset), got one told each goal's {told} rope in "
                         f"{folder}")
    tips = table.select("tip_x", "tip_y", "tip_z").to_numpy()[:n]
    return theta[:n], tips, float(m["seconds_per_goal"]) * n


def evaluate_throws(goals: np.ndarray, data: Any, true_rope: str, cfg: ThrowConfig,
                    nominal_plan: Any = None) -> dict[str, Any]:
    """The throw protocol on ``goals`` (B, 3): the nominal plan (nearest θ + refine on the
    nominal model, from the train split of ``data``, or read from the folder ``nominal_plan``
    of an earlier evaluation of it), then ``cfg.throws`` throws on the hidden ropes
    ``true_rope`` names. On a rope-family ``data`` the lookups are by goal and rope: the nominal
    rope for the nominal plan, the fitted rope for ``identify``'s starts. Returns metrics.json's
    content with the per-goal ``arrays``."""
    from didp.data import WhipDataset
    from didp.eval import POLICY_DEFAULTS  # (didp.eval imports this module)

    hidden = parse_rope_spec(true_rope, len(goals), cfg.seed)
    train = WhipDataset(data, split="train")
    k = int(POLICY_DEFAULTS["nearest+refine"]["samples"] or 1)
    train_goals, train_thetas = train.goals(), train.thetas()
    library = train.ropes() if train.has_ropes else None
    nominal = np.tile(nominal_rope(), (len(goals), 1)) if library is not None else None
    t0 = time.perf_counter()
    proposals = nearest_thetas(goals, train_goals, train_thetas, k=k, ropes=nominal,
                               train_ropes=library)

    def propose(rows: np.ndarray, ropes: np.ndarray) -> np.ndarray:
        if library is None:  # one rope in the data: the nominal plan's proposals
            return proposals[rows]
        return nearest_thetas(goals[rows], train_goals, train_thetas, k=k, warn=False,
                              ropes=ropes, train_ropes=library)

    if nominal_plan is not None:
        plan_theta, plan_tip, plan_seconds = load_nominal_plan(nominal_plan, goals)
    else:
        plan = refine(proposals, goals, RefineConfig(starts=k, threads=cfg.threads),
                      ropes=nominal)
        plan_theta, plan_tip, plan_seconds = plan.theta, plan.tip, time.perf_counter() - t0
    res = run_throws(goals, plan_theta, hidden, cfg, plan_seconds, propose=propose)
    m = throw_metrics(goals, res, plan_tip, hidden, cfg)
    final = res.true_distance(cfg.throws, goals)
    best = res.best_of_first(cfg.throws, goals)
    rows = np.arange(len(goals))
    out = {"policy": cfg.method, "n_goals": int(len(goals)), "data": str(data),
           "executed": distance_summary(final),
           "seconds_per_goal": float(res.planning_seconds.sum() / len(goals)), **m,
           "nominal_plan": {"policy": "nearest+refine", "samples": k,
                            "from": None if nominal_plan is None else str(nominal_plan)},
           "starts": ("nearest by goal and fitted rope" if library is not None else
                      "the nominal plan's nearest θ")}
    out["arrays"] = {"goal": goals, "theta": res.theta, "observed": res.observed,
                     "true_tip": res.true_tip, "ok": res.ok, "thrown": res.thrown,
                     "final_theta": res.theta[rows, best]}
    if hidden.ropes is not None:
        out["arrays"]["hidden_ropes"] = hidden.ropes
    if res.identified is not None:
        out["arrays"]["identified_ropes"] = res.identified
    return out


def throws_table(m: dict[str, Any]) -> str:
    """The by-throw table of a throw evaluation (markdown)."""
    lines = ["| throws | mean | median | < 10 / 5 / 2 / 1 cm | < 2 mm | planning s / goal |",
             "|---|---|---|---|---|---|"]
    for e in m["by_throw"]:
        ex = e["executed"]
        succ = " / ".join(f"{ex['success'][k]:.3f}" for k in ("10cm", "5cm", "2cm", "1cm"))
        within_2mm = e.get("within_2mm", float("nan"))
        label = "0 (nominal plan, nominal model)" if e["throws"] == 0 else str(e["throws"])
        t = e.get("planning_seconds_per_goal")
        lines.append(f"| {label} | {1e3 * ex['mean_m']:.1f} mm | {1e3 * ex['median_m']:.1f} mm | "
                     f"{succ} | {within_2mm:.3f} | {'–' if t is None else f'{t:.3f}'} |")
    return "\n".join(lines)


def write_throw_outputs(out: Any, m: dict[str, Any], command: str) -> None:
    """metrics.json, results.parquet (one row per goal and throw), paths.safetensors (the
    final θ, every throw's θ and observed path) and report.md into ``out``, atomically."""
    import polars as pl
    from safetensors.numpy import save_file

    from didp.atomic import commit, tmp_name, write_json_atomic, write_text_atomic
    from didp.eval import _jsonable

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    a = m["arrays"]
    b, n = a["theta"].shape[:2]
    goal = np.repeat(a["goal"], n, axis=0)
    tip = a["true_tip"].reshape(-1, 3)
    seen = a["observed"][:, :, -1].reshape(-1, 3)
    table = pl.DataFrame({
        "goal": np.repeat(np.arange(b), n), "throw": np.tile(np.arange(1, n + 1), b),
        "goal_x": goal[:, 0], "goal_y": goal[:, 1], "goal_z": goal[:, 2],
        "tip_x": tip[:, 0], "tip_y": tip[:, 1], "tip_z": tip[:, 2],
        "observed_x": seen[:, 0], "observed_y": seen[:, 1], "observed_z": seen[:, 2],
        "distance": np.linalg.norm(tip - goal, axis=1),
        "observed_distance": np.linalg.norm(seen - goal, axis=1), "ok": a["ok"].reshape(-1),
        "thrown": a["thrown"].reshape(-1)})
    tmp = tmp_name(out / "results.parquet")
    table.write_parquet(tmp)
    commit(tmp, out / "results.parquet")
    tensors = {"theta": a["final_theta"], "throw_theta": a["theta"],
               "observed_tip_path": a["observed"]}
    for k in ("hidden_ropes", "identified_ropes"):
        if k in a:
            tensors[k] = a[k]
    tmp = tmp_name(out / "paths.safetensors")
    save_file({k: np.ascontiguousarray(v, dtype=np.float64) for k, v in tensors.items()}, str(tmp))
    commit(tmp, out / "paths.safetensors")
    metrics = {k: v for k, v in m.items() if k != "arrays"}
    metrics["command"] = command
    write_json_atomic(out / "metrics.json", _jsonable(metrics))
    throws_figure([(m["policy"], metrics)], out / "success_by_throw.png")
    write_text_atomic(out / "report.md", "\n".join([
        f"# Throws on a hidden rope: {m['policy']}", "",
        f"{m['n_goals']} goals; hidden rope `{m['hidden_rope']['spec']}`; observation noise "
        f"{m['throws']['obs_noise']} m. Row k: the best of the first k throws (by its observed "
        "tip), scored by its true tip.", "", throws_table(metrics), "", "```", command, "```", "",
        "![success against throws](success_by_throw.png)", ""]))


def add_arguments(p: Any) -> None:
    """The throw protocol's options of ``python -m didp.eval``."""
    p.add_argument("--true-rope", default=None, metavar="ROPE",
                   help="evaluate on hidden ropes: 'random' (one per goal from the rope family, "
                        "with --seed), factors such as 'density=1.2,youngs_modulus=0.7', or a "
                        "model JSON file; needs --policy ilc, secant or identify")
    p.add_argument("--throws", type=int, default=5,
                   help="throws per goal on the hidden rope, the nominal plan first (default 5)")
    p.add_argument("--obs-noise", type=float, default=0.0, metavar="SIGMA",
                   help="Gaussian noise [m] on every observed tip coordinate (default 0)")
    p.add_argument("--nominal-plan", default=None, metavar="DIR",
                   help="take the nominal plan from an earlier --policy nearest+refine "
                        "evaluation of the same goals instead of computing it")


def config_from_args(args: Any) -> ThrowConfig:
    """The :class:`ThrowConfig` of parsed ``python -m didp.eval`` arguments."""
    if args.true_rope is None:
        raise ValueError(f"--true-rope: expected a hidden-rope spec for --policy {args.policy} "
                         "(random, factors such as density=1.2, or a model JSON file), got none")
    return ThrowConfig(method=args.policy, throws=args.throws, obs_noise=args.obs_noise,
                       seed=args.seed, threads=args.threads)


def throws_figure(evaluations: list[tuple[str, dict[str, Any]]], path: Any) -> None:
    """Success within 1 cm and under 2 mm against the number of throws, one line per
    evaluation (label, metrics.json content), into the PNG ``path`` (atomically)."""
    from matplotlib.figure import Figure

    from didp.viz.common import save_figure

    fig = Figure(figsize=(9, 3.6))
    axes = fig.subplots(1, 2, sharey=True)
    for ax, (key, title) in zip(axes, (("1cm", "within 1 cm"), ("2mm", "under 2 mm"))):
        for label, m in evaluations:
            ks = [e["throws"] for e in m["by_throw"] if e["throws"] > 0]
            ys = [e["within_2mm"] if key == "2mm" else e["executed"]["success"][key]
                  for e in m["by_throw"] if e["throws"] > 0]
            ax.plot(ks, ys, marker="o", label=label)
            ax.set_xticks(ks)
        ax.set_xlabel("throws on the hidden rope")
        ax.set_title(f"success {title}")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("share of goals")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, Path(path), dpi=110)
