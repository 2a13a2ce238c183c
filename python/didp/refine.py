"""Shooting refinement with exact physics: θ improved in the simulator until the tip hits the goal.

A proposal θ (2, 4) — the set points of the nearest training goal, or a policy's joint path
projected onto θ — is refined by a damped Gauss–Newton (Levenberg–Marquardt) method on the
*executed* tip error r(θ) = tip(T; θ) − goal, with the exact Jacobian d tip(T)/dθ of forward-mode
tangents through the RK4 rollout (``sim.rollout_jacobian``; no finite differences):

    δ = −Jᵀ (J Jᵀ + λ s I)⁻¹ r,   s = trace(J Jᵀ) / 3,   θ' = clip(θ + δ, bounds)

(the minimum-norm damped step: J is 3 × 8, so J Jᵀ is the small system). A step is accepted when
it lowers ‖r‖, and then λ is divided by 3; a rejected step multiplies λ by 4.

A Jacobian evaluation (one rollout carrying 8 tangents) costs about 8 plain rollouts. So by
default (``jacobian="broyden"``) a trial point costs one plain rollout: the exact J is evaluated
at the start, carried along accepted steps by Broyden's rank-one secant update
J ← J + (Δtip − J δ) δᵀ / (δᵀ δ), and evaluated exactly again where a step on an updated J fails
(or, with ``refresh_above`` < 1, where an accepted one leaves more than that share of the error).
The residual is always the exact executed one, so the method stops at the same tolerance; only
the model of the map between exact Jacobians is a secant one. ``jacobian="exact"`` evaluates J at
every trial point. Each goal stops when ‖r‖ < ``tol``, or after ``max_iter`` Jacobian
evaluations or (secant updates) ``max_rollouts`` trial rollouts.

With several starts per goal (``starts``), a goal that has not converged from its first start is
refined again from the next one, and the best result is kept. With ``screen`` (the default), the
starts are first ordered by their own executed error, one plain rollout each, so the refinement
begins from the proposal that already lands nearest. The θ bounds are those of the benchmark's
sampling box (docs/benchmark.md): θ[0, :] ∈ [−π, π], θ[1, :] ∈ [−π/2, π/4].

Everything is batched over goals: per iteration, one batched simulator call of trial rollouts
for all the goals still active, and one of Jacobian evaluations for the goals that begin a start
or need their exact J again. A goal moves on to its next start as soon as its current one ends,
in the same calls as the goals still on their first. ``refine_joint_knots`` runs the same method
on a joint path's spline knots
instead of θ (d tip(T)/d knots from ``sim.rollout_jacobian_joints``); docs/refine.md compares the
two for DIDP proposals.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from collections.abc import Callable
from typing import Any

import numpy as np

from didp import sim
from didp.goals import check_goals, warn_beyond_reach, warn_outside_extent
from didp.ropes import rope_rows
from didp.execute import execute_thetas

__all__ = ["RefineConfig", "RefineResult", "broyden_update", "damped_step", "joint_path_basis",
           "nearest_indices", "nearest_rows", "nearest_thetas", "project_to_theta", "refine", "refine_joint_knots",
           "screen_order", "theta_bounds"]


def theta_bounds() -> tuple[np.ndarray, np.ndarray]:
    """The benchmark's θ box (docs/benchmark.md) as (low, high), each (2, 4) [rad]."""
    lo = np.repeat(np.asarray(sim.THETA_LOW, dtype=np.float64)[:, None], 4, axis=1)
    hi = np.repeat(np.asarray(sim.THETA_HIGH, dtype=np.float64)[:, None], 4, axis=1)
    return lo, hi


@dataclass(frozen=True)
class RefineConfig:
    """Settings of the refinement (defaults measured in docs/refine.md)."""

    max_iter: int = 4  # Jacobian evaluations per start
    jacobian: str = "broyden"  # secant updates between exact J; "exact": J at every trial point
    max_rollouts: int = 12  # trial rollouts per start ("broyden" only)
    refresh_above: float = 1.0  # "broyden": an accepted step that leaves more than this share
    #                             of the error gets the exact J at its new point (1: never)
    tol: float = 2e-4  # stop a goal when its executed error is below this [m]
    lam0: float = 1e-3  # initial damping (relative to trace(J Jᵀ)/3)
    starts: int = 1  # proposals tried per goal, in order, while the goal has not converged
    screen: bool = True  # order each goal's proposals by their executed error before refining
    threads: int | None = None
    kernels: str = "auto"  # the simulator's kernels (sim.KERNELS); every path gives the same bits
    progress: bool = True  # a progress bar over the goals (batches of more than one goal)

    def __post_init__(self) -> None:
        if not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ValueError(f"max_iter: expected an integer >= 1, got {self.max_iter!r}")
        if self.jacobian not in ("exact", "broyden"):
            raise ValueError(f"jacobian: expected 'exact' or 'broyden', got {self.jacobian!r}")
        if not isinstance(self.max_rollouts, int) or self.max_rollouts < 1:
            raise ValueError(f"max_rollouts: expected an integer >= 1, got {self.max_rollouts!r}")
        if not 0.0 < self.refresh_above <= 1.0:
            raise ValueError(f"refresh_above: expected a share in (0, 1], got "
                             f"{self.refresh_above!r}")
        if not isinstance(self.starts, int) or self.starts < 1:
            raise ValueError(f"starts: expected an integer >= 1, got {self.starts!r}")
        if not (math.isfinite(self.tol) and self.tol > 0):
            raise ValueError(f"tol: expected a finite number > 0, got {self.tol!r}")
        if not (math.isfinite(self.lam0) and self.lam0 > 0):
            raise ValueError(f"lam0: expected a finite number > 0, got {self.lam0!r}")
        if self.kernels not in sim.KERNELS:
            raise ValueError(f"kernels: expected one of {', '.join(map(repr, sim.KERNELS))}, "
                             f"got {self.kernels!r}")


@dataclass
class RefineResult:
    """Per goal: the refined θ (B, 2, 4), its tip (B, 3) [m], executed error (B,) [m], Jacobian
    evaluations (B,), the start it came from (B,: the index into the proposals as given), and the
    wall time of the whole call [s], screening rollouts included, and the plain rollouts at trial
    points per goal (B,: zero with ``jacobian="exact"``)."""

    theta: np.ndarray
    tip: np.ndarray
    error: np.ndarray
    evaluations: np.ndarray
    start: np.ndarray
    seconds: float
    screen_rollouts: int = 0  # plain rollouts spent ordering the proposals
    trial_rollouts: np.ndarray | None = None  # plain rollouts at trial points, per goal (None: 0)

    def __post_init__(self) -> None:
        if self.trial_rollouts is None:
            self.trial_rollouts = np.zeros(len(self.error), dtype=np.int64)

    @property
    def seconds_per_goal(self) -> float:
        return self.seconds / max(len(self.error), 1)

    def merged(self, rows: np.ndarray, other: RefineResult, start_offset: int = 0
               ) -> RefineResult:
        """This result with ``other`` (a refinement of the goals ``rows`` from further
        proposals, whose start indices count from ``start_offset``) folded in: per goal the
        lower error wins; evaluations, time and screening rollouts add up."""
        theta, tip, error = self.theta.copy(), self.tip.copy(), self.error.copy()
        evaluations, start = self.evaluations.copy(), self.start.copy()
        better = other.error < error[rows]
        won = rows[better]
        theta[won], tip[won], error[won] = other.theta[better], other.tip[better], other.error[better]
        start[won] = other.start[better] + start_offset
        evaluations[rows] += other.evaluations
        trials = np.array(self.trial_rollouts)
        trials[rows] += other.trial_rollouts
        return RefineResult(theta, tip, error, evaluations, start, self.seconds + other.seconds,
                            self.screen_rollouts + other.screen_rollouts, trials)


# (x (n, P), the goals' rows (n,)) -> (tip(T) (n, 3) [m], d tip/dx (n, 3, P))
TipAndJacobian = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
# (x (n, P), the goals' rows (n,)) -> tip(T) (n, 3) [m], one plain rollout each
TipOnly = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _finite_error(tip: np.ndarray, goals: np.ndarray) -> np.ndarray:
    err = np.linalg.norm(tip - goals, axis=1)
    return np.where(np.isfinite(err), err, np.inf)


def damped_step(jac: np.ndarray, r: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """The minimum-norm LM step −Jᵀ (J Jᵀ + λ s I)⁻¹ r for J (n, 3, P), r (n, 3), λ (n,)."""
    jjt = jac @ jac.transpose(0, 2, 1)
    scale = np.trace(jjt, axis1=1, axis2=2)[:, None, None] / 3.0
    damped = jjt + (lam[:, None, None] * scale + 1e-12) * np.eye(3)
    return -(jac.transpose(0, 2, 1) @ np.linalg.solve(damped, r[:, :, None]))[:, :, 0]


def broyden_update(jac: np.ndarray, d: np.ndarray, dtip: np.ndarray) -> np.ndarray:
    """Broyden's rank-one secant update J + (Δtip − J d) dᵀ / (dᵀd) of J (n, 3, P) for steps
    d (n, P) that moved the tip by Δtip (n, 3): the updated J maps d onto Δtip exactly and agrees
    with J on every direction orthogonal to d. A zero step or a diverged rollout leaves J."""
    dd = np.einsum("np,np->n", d, d)
    ok = (dd > 0) & np.isfinite(dtip).all(axis=1)
    miss = dtip - np.einsum("nkp,np->nk", jac, d)
    upd = np.where(ok[:, None, None],
                   miss[:, :, None] * d[:, None, :] / np.where(ok, dd, 1.0)[:, None, None], 0.0)
    return jac + upd


def _lm(starts: np.ndarray, goals: np.ndarray, cfg: RefineConfig,
        tip_and_jacobian: TipAndJacobian, tip_only: TipOnly, lo: np.ndarray, hi: np.ndarray,
        known: tuple[np.ndarray, np.ndarray] | None = None
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """LM on the parameters x within [lo, hi] (P,) for goals (B, 3), from the starts (B, K, P)
    in order: a goal whose start ends above ``cfg.tol`` goes on from its next start, and the
    lowest error over its starts is kept. ``tip_and_jacobian(x, rows)`` gives tip(T) (n, 3) and
    d tip/dx (n, 3, P) for the parameters x (n, P) of the goals ``rows``, ``tip_only`` the tip
    alone. Returns per goal (x, tip, error, Jacobian evaluations, trial rollouts, the start it
    came from). ``known`` = (tips (B, K, 3), d tip/dx (B, K, 3, P)) at the starts, when they are
    already known (a dataset's Jacobian layer): then a start's first evaluation is not made, and
    not counted, but it uses the budget of ``max_iter`` as it would have.

    ``cfg.jacobian == "exact"``: every trial point is a Jacobian evaluation. ``"broyden"``: a
    trial is a plain rollout (about 1/8 of the cost), after which J is carried to the trial point
    by Broyden's secant update; the exact J is evaluated again where a step fails on an updated
    J, and where an accepted step leaves more than ``cfg.refresh_above`` of the error.

    Each goal's refinement depends on its own numbers only, so all goals share every simulator
    call: one call of trial rollouts per iteration, and one call of Jacobian evaluations for the
    goals that begin a start or need their exact J again. A goal begins its next start in the
    iteration after its last one ends, in the same calls as the goals still on an earlier one,
    rather than after every goal has ended that start."""
    exact_mode = cfg.jacobian == "exact"
    b, n_starts, n_par = starts.shape
    # The current start's state, per goal.
    k = np.zeros(b, dtype=np.int64)
    x = np.zeros((b, n_par))
    tip = np.full((b, 3), np.nan)
    err = np.full(b, np.inf)
    jac = np.zeros((b, 3, n_par))
    lam = np.full(b, cfg.lam0)
    exact = np.ones(b, dtype=bool)  # jac is the exact Jacobian at x
    evals = np.zeros(b, dtype=np.int64)  # this start's evaluations, its first one included
    rollouts = np.zeros(b, dtype=np.int64)  # this start's trial rollouts
    # Over the starts, per goal.
    total_evals = np.zeros(b, dtype=np.int64)
    total_rollouts = np.zeros(b, dtype=np.int64)
    best_x, best_tip = starts[:, 0].copy(), np.full((b, 3), np.nan)
    best_err, best_k = np.full(b, np.inf), np.zeros(b, dtype=np.int64)
    settled = np.zeros(b, dtype=bool)

    def is_live(rows: np.ndarray) -> np.ndarray:
        """Whether each goal of ``rows`` goes on with its current start."""
        live = (err[rows] > cfg.tol) & np.isfinite(err[rows])
        if exact_mode:
            return live & (evals[rows] < cfg.max_iter)
        return live & (rollouts[rows] < cfg.max_rollouts)

    def evaluate(begin: np.ndarray, stale: np.ndarray) -> None:
        """The goals ``begin`` begin their start k (its tip and J evaluated unless known); the
        goals ``stale`` get the exact J at their x. One simulator call for both."""
        given = starts[begin, k[begin]]
        x[begin] = np.clip(given, lo, hi)
        lam[begin], exact[begin], rollouts[begin] = cfg.lam0, True, 0
        evals[begin] = 1
        if known is None:
            new = begin
        else:  # what is known holds at the given x: a start the bounds moved is evaluated
            tip[begin], jac[begin] = known[0][begin, k[begin]], known[1][begin, k[begin]]
            seeded = (x[begin] == given).all(axis=1)
            new = begin[~seeded]
        rows = np.concatenate([new, stale])
        if rows.size:
            t_tip, t_jac = tip_and_jacobian(x[rows], rows)
            tip[new], jac[new] = t_tip[:new.size], t_jac[:new.size]
            jac[stale] = t_jac[new.size:]
        exact[stale] = True
        evals[stale] += 1
        total_evals[rows] += 1
        err[begin] = _finite_error(tip[begin], goals[begin])

    bar = None
    if cfg.progress and b > 1:
        from tqdm import tqdm

        bar = tqdm(total=b, desc="refine", unit="goal", leave=False)
    begin, stale = np.arange(b), np.zeros(0, dtype=np.int64)
    while not settled.all():
        evaluate(begin, stale)
        # Goals whose start has ended keep its result if it is their best, and begin the next
        # start unless they are within the tolerance or out of starts.
        open_ = np.flatnonzero(~settled)
        ended = open_[~is_live(open_)]
        better = ended[err[ended] < best_err[ended]]
        best_x[better], best_tip[better] = x[better], tip[better]
        best_err[better], best_k[better] = err[better], k[better]
        total_rollouts[ended] += rollouts[ended]
        rollouts[ended] = 0
        done = ended[(best_err[ended] <= cfg.tol) | (k[ended] + 1 >= n_starts)]
        settled[done] = True
        begin = np.setdiff1d(ended, done)
        k[begin] += 1
        if bar is not None and done.size:
            bar.update(done.size)
        active = open_[is_live(open_)]
        if bar is not None:
            bar.set_postfix(active=int(active.size), refresh=False)
        stale = np.zeros(0, dtype=np.int64)
        if active.size == 0:
            continue
        j = jac[active]
        trial = np.clip(x[active] + damped_step(j, (tip - goals)[active], lam[active]), lo, hi)
        if exact_mode:
            t_tip, t_jac = tip_and_jacobian(trial, active)
            evals[active] += 1
            total_evals[active] += 1
        else:
            t_tip = tip_only(trial, active)
            rollouts[active] += 1
            t_jac = broyden_update(j, trial - x[active], t_tip - tip[active])
        t_err = _finite_error(t_tip, goals[active])
        ok = t_err < err[active]
        poor = ok & (t_err > cfg.refresh_above * err[active])
        acc, rej = active[ok], active[~ok]
        x[acc], tip[acc], err[acc], jac[acc] = trial[ok], t_tip[ok], t_err[ok], t_jac[ok]
        lam[acc] /= 3.0
        if exact_mode:
            lam[rej] *= 4.0
            continue
        # A failed step on an updated J is retried on the exact J, while the budget of
        # Jacobian evaluations lasts; on the exact J (or with no budget left), with more damping.
        # The exact J is evaluated with the next iteration's new starts, and only where the
        # start goes on: a start that has just spent its last trial does not need it.
        exact[acc] = False
        can = evals < cfg.max_iter
        retry = rej[~exact[rej] & can[rej]]
        lam[np.setdiff1d(rej, retry)] *= 4.0
        stale = np.concatenate([retry, active[poor & can[active] & (t_err > cfg.tol)]])
        stale = stale[is_live(stale)]
    if bar is not None:
        bar.close()
    return best_x, best_tip, best_err, total_evals, total_rollouts, best_k


def _lm_theta(theta: np.ndarray, goals: np.ndarray, cfg: RefineConfig, model: Any,
              ropes: np.ndarray | None = None, known: tuple[np.ndarray, np.ndarray] | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """LM from the starts θ (B, K, 2, 4), each goal on its own rope of ``ropes`` (B, 4) if
    given, with the tips (B, K, 3) and d tip/dθ (B, K, 3, 2, 4) at the starts if ``known``: (θ,
    tip, error, Jacobian evaluations, trial rollouts, start), as :func:`_lm`."""
    def tip_and_jacobian(x: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tip, jac = sim.rollout_jacobian(x.reshape(-1, 2, 4), model, threads=cfg.threads,
                                        ropes=rope_rows(ropes, rows), kernels=cfg.kernels)
        return tip, jac.reshape(-1, 3, 8)

    def tip_only(x: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return execute_thetas(x.reshape(-1, 2, 4), model, threads=cfg.threads,
                              ropes=rope_rows(ropes, rows), kernels=cfg.kernels)[0]

    lo, hi = theta_bounds()
    b, k = theta.shape[:2]
    flat_known = None if known is None else (known[0], known[1].reshape(b, k, 3, 8))
    x, *rest = _lm(theta.reshape(b, k, 8), goals, cfg, tip_and_jacobian, tip_only, lo.ravel(),
                   hi.ravel(), flat_known)
    return (x.reshape(-1, 2, 4), *rest)


def refine(proposals: np.ndarray, goals: np.ndarray, cfg: RefineConfig | None = None,
           model: sim.WhipModel | None = None, *, ropes: np.ndarray | None = None,
           known_tips: np.ndarray | None = None, known_jacobians: np.ndarray | None = None
           ) -> RefineResult:
    """Refine proposals θ (B, 2, 4), or (B, K, 2, 4) with K ≥ ``cfg.starts`` starts per goal in
    order of preference, for goals (B, 3) [m], in ``model`` (default whip20) with, if given,
    goal b's rope replaced by row b of ``ropes`` (B, 4) (``sim.ROPE_PARAMS`` order).

    ``known_tips`` (B, K, 3) and ``known_jacobians`` (B, K, 3, 2, 4): tip(T) and d tip(T)/dθ at
    every proposal, when they are known already (proposals that are training θ of a dataset: their
    goals, and with a Jacobian layer their stored Jacobians, on the same rope). Known tips order
    the proposals without the screening rollouts; known Jacobians (which need the tips beside
    them) are each start's first Jacobian: the same method, without those rollouts."""
    cfg = cfg or RefineConfig()
    goals = check_goals(goals)
    p = np.asarray(proposals, dtype=np.float64)
    if p.ndim == 3:
        p = p[:, None]
    if p.ndim != 4 or p.shape[2:] != (2, 4) or p.shape[0] != goals.shape[0]:
        raise ValueError(f"proposals: expected shape ({goals.shape[0]}, 2, 4) or "
                         f"({goals.shape[0]}, K, 2, 4), got {np.shape(proposals)}")
    if not np.isfinite(p).all():
        raise ValueError("proposals: expected finite θ [rad], got NaN or inf")
    if ropes is not None:
        ropes = np.ascontiguousarray(ropes, dtype=np.float64)
        if ropes.shape != (goals.shape[0], len(sim.ROPE_PARAMS)):
            raise ValueError(f"ropes: expected shape ({goals.shape[0]}, {len(sim.ROPE_PARAMS)}) "
                             f"(one rope per goal), got {ropes.shape}")
    warn_beyond_reach(goals, model, ropes=ropes)
    if p.shape[1] < cfg.starts:
        raise ValueError(f"proposals: expected at least starts = {cfg.starts} per goal, got "
                         f"{p.shape[1]}")
    if known_jacobians is not None and known_tips is None:
        raise ValueError("known_tips: expected the tips beside known_jacobians, got None")
    b, n_prop = p.shape[:2]
    if known_tips is not None:
        known_tips = np.asarray(known_tips, dtype=np.float64)
        if known_tips.shape != (b, n_prop, 3):
            raise ValueError(f"known_tips: expected shape ({b}, {n_prop}, 3) (one per "
                             f"proposal), got {known_tips.shape}")
    if known_jacobians is not None:
        known_jacobians = np.asarray(known_jacobians, dtype=np.float64)
        if known_jacobians.shape != (b, n_prop, 3, 2, 4):
            raise ValueError(f"known_jacobians: expected shape ({b}, {n_prop}, 3, 2, 4) (one per "
                             f"proposal), got {known_jacobians.shape}")
    t0 = time.perf_counter()
    order = np.tile(np.arange(n_prop), (b, 1))
    screened = cfg.screen and n_prop > 1
    if screened and known_tips is not None:
        err0 = _finite_error(known_tips.reshape(-1, 3), np.repeat(goals, n_prop, axis=0))
        order = np.argsort(err0.reshape(b, n_prop), axis=1, kind="stable")
    elif screened:
        order = screen_order(p, goals, model, cfg.threads, ropes=ropes, kernels=cfg.kernels)
    if screened:
        p = np.take_along_axis(p, order[:, :, None, None], axis=1)
        if known_tips is not None:
            known_tips = np.take_along_axis(known_tips, order[:, :, None], axis=1)
        if known_jacobians is not None:
            known_jacobians = np.take_along_axis(known_jacobians,
                                                 order[:, :, None, None, None], axis=1)
    known = (None if known_tips is None or known_jacobians is None
             else (known_tips[:, :cfg.starts], known_jacobians[:, :cfg.starts]))
    theta, tip, err, evals, rollouts, k = _lm_theta(p[:, :cfg.starts], goals, cfg, model, ropes,
                                                    known)
    start = np.take_along_axis(order, k[:, None], axis=1)[:, 0]
    return RefineResult(theta, tip, err, evals, start, time.perf_counter() - t0,
                        screen_rollouts=b * n_prop if screened and known_tips is None else 0,
                        trial_rollouts=rollouts)


def refine_joint_knots(knot_times: np.ndarray, joint_knots: np.ndarray, goals: np.ndarray,
                       cfg: RefineConfig | None = None, model: sim.WhipModel | None = None
                       ) -> RefineResult:
    """Refine joint paths given as spline knots instead of θ: LM on the knots (B, K, 2) [rad]
    after the first (the arm starts where it is), with d tip(T)/d knots from
    ``sim.rollout_jacobian_joints``; each knot stays within the θ box's range of its joint.
    One start per goal (``cfg.starts`` is ignored). The result's ``theta`` holds the refined
    knots (B, K, 2)."""
    cfg = cfg or RefineConfig()
    kt = np.ascontiguousarray(knot_times, dtype=np.float64)
    knots = np.array(joint_knots, dtype=np.float64)
    goals = check_goals(goals)
    warn_beyond_reach(goals, model)
    if knots.ndim != 3 or knots.shape[1:] != (len(kt), 2) or knots.shape[0] != len(goals):
        raise ValueError(f"joint_knots: expected shape ({len(goals)}, {len(kt)}, 2), got "
                         f"{knots.shape}")
    t0 = time.perf_counter()
    first = knots[:, :1]

    def tip_and_jacobian(x: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        full = np.concatenate([first[rows], x.reshape(len(x), -1, 2)], axis=1)
        tip, jac = sim.rollout_jacobian_joints(kt, full, model, threads=cfg.threads,
                                               kernels=cfg.kernels)
        return tip, jac[:, :, 1:].reshape(len(x), 3, -1)

    def tip_only(x: np.ndarray, rows: np.ndarray) -> np.ndarray:
        full = np.concatenate([first[rows], x.reshape(len(x), -1, 2)], axis=1)
        return sim.simulate_joints(kt, full, model, record_every=500, threads=cfg.threads,
                                   kernels=cfg.kernels).tip[:, -1]

    lo_j, hi_j = np.asarray(sim.THETA_LOW, dtype=np.float64), np.asarray(sim.THETA_HIGH,
                                                                       dtype=np.float64)
    n_free = len(kt) - 1
    lo, hi = np.tile(lo_j, n_free), np.tile(hi_j, n_free)
    x, tip, err, evals, rollouts, _ = _lm(knots[:, 1:].reshape(len(goals), 1, -1), goals, cfg,
                                          tip_and_jacobian, tip_only, lo, hi)
    refined = np.concatenate([first, x.reshape(len(goals), n_free, 2)], axis=1)
    return RefineResult(refined, tip, err, evals, np.zeros(len(goals), dtype=np.int64),
                        time.perf_counter() - t0, trial_rollouts=rollouts)


def screen_order(proposals: np.ndarray, goals: np.ndarray, model: Any = None,
                 threads: int | None = None, *, ropes: np.ndarray | None = None,
                 kernels: str = "auto") -> np.ndarray:
    """For proposals θ (B, K, 2, 4) and goals (B, 3) [m] (on the ropes (B, 4) if given): the
    order (B, K) of each goal's proposals by executed tip error, nearest first (a diverged
    rollout goes last; ties keep the given order)."""
    b, k = proposals.shape[:2]
    lo, hi = theta_bounds()
    flat = np.clip(proposals.reshape(b * k, 2, 4), lo, hi)
    per_proposal = None if ropes is None else np.repeat(ropes, k, axis=0)
    tips = execute_thetas(flat, model, threads=threads, ropes=per_proposal,
                          kernels=kernels)[0]  # NaN: diverged
    err = _finite_error(tips, np.repeat(goals, k, axis=0)).reshape(b, k)
    return np.argsort(err, axis=1, kind="stable")


# --------------------------------------------------------------------------------------------------
# proposals
# --------------------------------------------------------------------------------------------------


def nearest_thetas(goals: np.ndarray, train_goals: np.ndarray, train_thetas: np.ndarray,
                   k: int = 1, chunk: int = 512, warn: bool = True, *,
                   ropes: np.ndarray | None = None, train_ropes: np.ndarray | None = None
                   ) -> np.ndarray:
    """θ of the k training trajectories whose goals are nearest to each goal, nearest first:
    (B, k, 2, 4). Warns (``warn``) about goals outside the box of ``train_goals``.

    With ``ropes`` (B, 4) and ``train_ropes`` (n, 4) (trajectories on many ropes), the distance
    is over the goal and the rope together: ‖Δgoal‖² + ‖Δ rope_key‖² (:func:`didp.ropes.rope_key`,
    the rope's features weighed by how far they move the tip, in metres)."""
    return train_thetas[nearest_indices(goals, train_goals, k, chunk, warn, ropes=ropes,
                                        train_ropes=train_ropes)]


def nearest_indices(goals: np.ndarray, train_goals: np.ndarray, k: int = 1, chunk: int = 512,
                    warn: bool = True, *, ropes: np.ndarray | None = None,
                    train_ropes: np.ndarray | None = None) -> np.ndarray:
    """The rows (B, k) of ``train_goals`` nearest to each goal, nearest first: the lookup of
    :func:`nearest_thetas`, as indices into the training set."""
    from didp.ropes import rope_key

    goals = check_goals(goals)
    if warn:
        warn_outside_extent(goals, train_goals.min(0), train_goals.max(0),
                            "the training goals looked up")
    keys, train_keys = goals, np.asarray(train_goals, dtype=np.float64)
    if (ropes is None) != (train_ropes is None):
        raise ValueError("ropes, train_ropes: expected both (a lookup over goal and rope) or "
                         f"neither, got {'ropes' if ropes is not None else 'train_ropes'} only")
    if ropes is not None and train_ropes is not None:
        for name, r, n in (("ropes", ropes, len(goals)), ("train_ropes", train_ropes,
                                                           len(train_keys))):
            if np.shape(r) != (n, 4):
                raise ValueError(f"{name}: expected shape ({n}, 4), got {np.shape(r)}")
        keys = np.concatenate([goals, rope_key(ropes)], axis=1)
        train_keys = np.concatenate([train_keys, rope_key(train_ropes)], axis=1)
    return nearest_rows(keys, train_keys, k, chunk)


def nearest_rows(keys: np.ndarray, library: np.ndarray, k: int, chunk: int = 512) -> np.ndarray:
    """The rows (n, k) of ``library`` (N, D) nearest to each of ``keys`` (n, D) in the Euclidean
    distance, nearest first (all N rows where k ≥ N): a brute-force search in chunks of
    ``chunk`` keys."""
    out = np.empty((keys.shape[0], min(k, library.shape[0])), dtype=np.int64)
    g2 = (library**2).sum(1)
    for lo in range(0, keys.shape[0], chunk):
        g = keys[lo:lo + chunk]
        d = g2[None, :] - 2.0 * g @ library.T  # + ‖g‖², which does not change the order
        part = np.argpartition(d, min(k, d.shape[1] - 1), axis=1)[:, :k] if k < d.shape[1] \
            else np.tile(np.arange(d.shape[1]), (len(g), 1))
        order = np.take_along_axis(d, part, 1).argsort(1)
        out[lo:lo + chunk] = np.take_along_axis(part, order, 1)
    return out


def joint_path_basis(times: np.ndarray, model: sim.WhipModel | None = None,
                     duration: float = 0.5) -> np.ndarray:
    """The joint paths of the eight unit θ at ``times`` (8, F, 2): the θ filter is linear and
    starts from rest at 0, so path(θ) = Σ_k θ_k basis[k] (evaluated by the simulator's closed
    form, ``sim.theta_joint_path``)."""
    unit = np.eye(8).reshape(8, 2, 4)
    return sim.theta_joint_path(unit, np.asarray(times, dtype=np.float64), model,
                                duration=duration)[..., 0]


def project_to_theta(joint_path: np.ndarray, times: np.ndarray,
                     model: sim.WhipModel | None = None, duration: float = 0.5,
                     clip: bool = True) -> np.ndarray:
    """The θ (B, 2, 4) whose joint path is nearest (least squares over the F frames and both
    joints) to ``joint_path`` (B, F, 2), clipped to the sampling box unless ``clip`` is False."""
    jp = np.asarray(joint_path, dtype=np.float64)
    basis = joint_path_basis(times, model, duration).reshape(8, -1).T  # (F·2, 8)
    if jp.ndim != 3 or jp.shape[1:] != (len(times), 2):
        raise ValueError(f"joint_path: expected shape (B, {len(times)}, 2), got {jp.shape}")
    theta, *_ = np.linalg.lstsq(basis, jp.reshape(jp.shape[0], -1).T, rcond=None)
    theta = theta.T.reshape(-1, 2, 4)
    if clip:
        lo, hi = theta_bounds()
        theta = np.clip(theta, lo, hi)
    return theta
