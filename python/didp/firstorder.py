"""The first-order lookup: θ for a goal from the nearest training trajectories and their exact
Jacobians, without simulating (docs/benchmark.md, "The first-order track").

A dataset with a Jacobian layer (``python -m didp.datagen … --jacobians``) stores, beside every
training θ_k and its goal g_k = tip(T; θ_k), the exact J_k = d tip(T)/dθ at θ_k (3 × 8, m/rad).
Around θ_k the goal map is g_k + J_k (θ − θ_k) to first order, so for a goal g each of its K
nearest training goals proposes the damped minimum-norm step onto it,

    δ_k = J_kᵀ (J_k J_kᵀ + λ I)⁻¹ (g − g_k)   (λ in m²),

kept inside the sampling box (`bounded_step`: an entry the step would push out is held at its
bound and the others solve again). "Minimum-norm" is in a metric on θ, ‖δ‖²_w = Σ_i w_i δ_i²
(`THETA_METRIC`, fitted to where the second-order misses come from: `fit_metric`), so a step
prefers the set points that bend the goal map least. The goal's coordinates matter at second order: by default the
map is linearised in cylindrical coordinates (ρ, ρ₀ φ, z) about joint 1's vertical axis
(`cylindrical`), in which the tip swinging around that axis, the largest motion of a whip, is a
straight line instead of a chord.

The models are only first-order: θ̂_k misses by about ½ δ_kᵀ H δ_k (H the goal map's curvature,
not stored), so the question is which candidate to trust. The rules (`FirstOrderConfig.rule`):

- ``"step"``: the smallest step ‖δ_k‖_w [rad] (the second-order miss grows as its square);
- ``"consensus"``: each candidate is scored by what *all* K linear models predict at it, each
  trusted less the farther its θ_j is from the candidate (`consensus_scores`);
- ``"curvature"``: the smallest miss ‖g_k + J_k δ_k + ½ H_k[δ_k, δ_k] − g‖ [m] that a
  second-order model predicts, with the goal map's curvature H_k at θ_k fitted from the
  Jacobians of the training trajectories nearest θ_k in θ (`local_hessians`: J_j − J_k =
  H_k (θ_j − θ_k) to first order in θ_j − θ_k). Still no rollout: the layer holds every J_j.

docs/benchmark.md defines the policy; the README reports it on the benchmark's test goals, and
docs/first-order.md what the alternatives measured (on tuning goals, test goals 2000 …).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from didp.refine import nearest_indices, nearest_rows, theta_bounds

__all__ = ["CHARTS", "FIRST_ORDER_RULES", "THETA_METRIC", "FirstOrderConfig", "FirstOrderResult",
           "bounded_step", "consensus_scores", "curvature_scores", "cylindrical",
           "first_order_candidates", "first_order_thetas", "fit_metric", "local_hessians"]

FIRST_ORDER_RULES = ("step", "consensus", "curvature")
# The step's metric on θ (θ[0, 0…3], θ[1, 0…3]): how much a radian of each entry bends the goal
# map, fitted to the executed misses of Euclidean steps (`fit_metric`) on tuning goals (test goals
# 2000 … 2299 of the benchmark) with the first 10,000 training trajectories as the library, and
# rounded; ``python -m didp.bench first-order --data data/whip-paper`` fits it again with all of
# them (2.63, 1.85, 1.66, 0.16, 0.44, 0.58, 0.54, 0.16: docs/first-order.md). The early set
# points of the first joint (θ[0, ·]), which swing the whole
# whip, bend it most; the last ones, which the filter has barely followed by T, hardly at all.
THETA_METRIC = (2.9, 2.0, 1.6, 0.16, 0.48, 0.64, 0.36, 0.16)
CHARTS = ("cartesian", "cylindrical")


@dataclass(frozen=True)
class FirstOrderConfig:
    """Settings of the first-order lookup (defaults measured in docs/benchmark.md)."""

    neighbours: int = 8  # K nearest training goals, each proposing one step
    damping: float = 1e-4  # λ [m²] of the damped step
    chart: str = "cylindrical"  # the goal's coordinates of the linear models (first_order_candidates)
    # weights of θ's entries (row by row) in the step's norm; None: all 1 (THETA_METRIC: below)
    metric: tuple[float, ...] | None = THETA_METRIC
    rule: str = "curvature"  # how one of the K candidates is chosen (module docstring)
    curvature: float = 0.05  # "consensus": the second-order miss per rad² of step [m/rad²]
    floor: float = 1e-4  # "consensus": a model's uncertainty at its own θ [m]
    # "curvature": the training trajectories nearest each θ_k (in the metric) whose Jacobians fit
    # its curvature H_k (36 unknowns per goal coordinate, 8 equations per neighbour)
    hessian_neighbours: int = 32

    def __post_init__(self) -> None:
        if not isinstance(self.neighbours, int) or self.neighbours < 1:
            raise ValueError(f"neighbours: expected an integer >= 1, got {self.neighbours!r}")
        if not (math.isfinite(self.damping) and self.damping >= 0):
            raise ValueError(f"damping: expected a finite number >= 0 [m²], got {self.damping!r}")
        if self.metric is not None and (len(self.metric) != 8 or not all(
                math.isfinite(w) and w > 0 for w in self.metric)):
            raise ValueError(f"metric: expected 8 finite weights > 0 (θ row by row), got "
                             f"{self.metric!r}")
        if self.chart not in CHARTS:
            raise ValueError(f"chart: expected one of {CHARTS}, got {self.chart!r}")
        if not isinstance(self.hessian_neighbours, int) or self.hessian_neighbours < 5:
            raise ValueError(f"hessian_neighbours: expected an integer >= 5 (36 unknowns, 8 "
                             f"equations each), got {self.hessian_neighbours!r}")
        if self.rule not in FIRST_ORDER_RULES:
            raise ValueError(f"rule: expected one of {FIRST_ORDER_RULES}, got {self.rule!r}")
        for name in ("curvature", "floor"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a finite number > 0, got {value!r}")


@dataclass
class FirstOrderResult:
    """The chosen θ (B, 2, 4), which neighbour it came from (B,: 0 is the nearest goal), every
    candidate θ̂ (B, K, 2, 4), their steps ‖δ‖ (B, K) [rad] and scores (B, K) (lower is
    better; the rule's)."""

    theta: np.ndarray
    choice: np.ndarray
    candidates: np.ndarray
    steps: np.ndarray
    scores: np.ndarray


def bounded_step(jac: np.ndarray, theta: np.ndarray, r: np.ndarray, damping: float,
                 lo: np.ndarray, hi: np.ndarray, max_passes: int = 8) -> np.ndarray:
    """The damped minimum-norm step δ with J δ ≈ r that keeps θ + δ inside [lo, hi]: an
    active-set loop that fixes every entry the free step would push out of the box at its
    bound, and solves again for the others on what is left of r.

    Args:
        jac: (n, 3, P); theta: (n, P); r: (n, 3); lo, hi: (P,).

    Returns:
        δ (n, P).
    """
    n, _, p = jac.shape
    fixed = np.zeros((n, p), dtype=bool)
    delta = np.zeros((n, p))
    for _ in range(max_passes):
        free_jac = np.where(fixed[:, None, :], 0.0, jac)
        rest = r - np.einsum("ncp,np->nc", jac, np.where(fixed, delta, 0.0))
        jjt = free_jac @ free_jac.transpose(0, 2, 1) + damping * np.eye(3)
        step = (free_jac.transpose(0, 2, 1) @ np.linalg.solve(jjt, rest[..., None]))[..., 0]
        step = np.where(fixed, delta, step)
        out = ((theta + step < lo) | (theta + step > hi)) & ~fixed
        delta = np.clip(theta + step, lo, hi) - theta
        if not out.any():
            break
        fixed |= out
    return delta


def cylindrical(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points p (..., 3) [m] in the chart (ρ, ρ₀ φ, z) about the vertical axis, ρ₀ = ρ(p), and the
    chart's derivative d(ρ, ρ₀ φ, z)/dp (..., 3, 3) at p (φ scaled by ρ₀ so every coordinate is
    a length; a residual's φ is wrapped by the caller)."""
    x, y = p[..., 0], p[..., 1]
    rho = np.hypot(x, y)
    chart = np.stack([rho, rho * np.arctan2(y, x), p[..., 2]], axis=-1)
    d = np.zeros(p.shape[:-1] + (3, 3))
    d[..., 0, 0], d[..., 0, 1] = x / rho, y / rho
    d[..., 1, 0], d[..., 1, 1] = -y / rho, x / rho
    d[..., 2, 2] = 1.0
    return chart, d


def first_order_candidates(goals: np.ndarray, near_goals: np.ndarray, near_thetas: np.ndarray,
                           near_jacobians: np.ndarray, damping: float = 1e-4,
                           chart: str = "cylindrical", metric: Sequence[float] | None = None
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Each neighbour's damped step onto its goal (module docstring), kept in the sampling box.

    Args:
        goals: (B, 3) [m].
        near_goals: (B, K, 3) the neighbours' goals [m].
        near_thetas: (B, K, 2, 4) their θ [rad].
        near_jacobians: (B, K, 3, 2, 4) their d goal/dθ [m/rad].
        damping: λ [m²].
        chart: the coordinates of the goal in which the map is linearised: "cartesian" (x, y,
            z) or "cylindrical" (ρ, ρ₀ φ, z) about the vertical axis of the first joint, in
            which a move of the tip around that axis is a straight line.
        metric: weights w (8,) of θ's entries, row by row (None: all 1): each step is the
            smallest in ‖δ‖²_w = Σ_i w_i δ_i², and ``steps`` are measured in it.

    Returns:
        ``(candidates, steps)``: θ̂ (B, K, 2, 4) [rad] and the steps ‖θ̂_k − θ_k‖_w (B, K) [rad].
    """
    b, k = near_goals.shape[:2]
    jac = near_jacobians.reshape(b, k, 3, 8)
    r = goals[:, None, :] - near_goals
    if chart == "cylindrical":
        there, d = cylindrical(near_goals)
        here = cylindrical(np.broadcast_to(goals[:, None, :], near_goals.shape))[0]
        rho = there[..., 0]
        r = here - there
        # the azimuth difference, wrapped into (−π, π], as an arc length at the neighbour's ρ
        dphi = here[..., 1] / np.maximum(here[..., 0], 1e-12) - there[..., 1] / rho
        r[..., 1] = rho * ((dphi + np.pi) % (2 * np.pi) - np.pi)
        jac = d @ jac
    elif chart != "cartesian":
        raise ValueError(f"chart: expected 'cartesian' or 'cylindrical', got {chart!r}")
    # In u = √w · θ the weighted step is the plain minimum-norm one.
    scale = np.sqrt(np.ones(8) if metric is None else np.asarray(metric, dtype=np.float64))
    lo, hi = theta_bounds()
    u = bounded_step((jac / scale).reshape(b * k, 3, 8), (near_thetas.reshape(b * k, 8) * scale),
                     r.reshape(b * k, 3), damping, lo.ravel() * scale, hi.ravel() * scale)
    delta = u.reshape(b, k, 8) / scale
    cand = near_thetas.reshape(b, k, 8) + delta
    return cand.reshape(b, k, 2, 4), np.linalg.norm(u.reshape(b, k, 8), axis=2)


def fit_metric(steps: np.ndarray, misses: np.ndarray, floor: float = 0.02,
               iterations: int = 50) -> np.ndarray:
    """Weights w (8,) of θ's entries, mean 1, such that the executed misses of steps δ follow
    c · Σ_i w_i δ_i² (the second-order remainder, with the curvature per entry): Gauss–Newton on
    the log misses. An entry whose weight the fit leaves below ``floor`` of the total gets that
    (the steps hold too little of it to tell).

    Args:
        steps: δ (n, 8) [rad], θ row by row.
        misses: ‖tip(θ + δ) − goal‖ (n,) [m] of the executed steps (non-finite ones are left out).
    """
    d2 = np.asarray(steps, dtype=np.float64).reshape(-1, 8) ** 2
    y = np.log(np.asarray(misses, dtype=np.float64).ravel())
    keep = np.isfinite(y)
    d2, y = d2[keep], y[keep]
    v = np.zeros(9)  # log w, log c
    for _ in range(iterations):
        w = np.exp(v[:8])
        model = d2 @ w + 1e-15
        jac = np.concatenate([d2 * w / model[:, None], np.ones((len(y), 1))], axis=1)
        res = np.log(model) + v[8] - y
        v -= np.linalg.solve(jac.T @ jac + 1e-9 * np.eye(9), jac.T @ res)
    w = np.exp(v[:8])
    w = np.maximum(w / w.sum(), floor)
    return 8.0 * w / w.sum()


def consensus_scores(goals: np.ndarray, near_goals: np.ndarray, near_thetas: np.ndarray,
                     near_jacobians: np.ndarray, candidates: np.ndarray, curvature: float,
                     floor: float) -> np.ndarray:
    """The expected miss [m] of every candidate, by all K linear models together (B, K).

    Model j predicts the tip at candidate θ̂_k as p_jk = g_j + J_j (θ̂_k − θ_j), uncertain by
    σ_jk = curvature · ‖θ̂_k − θ_j‖² + floor (its second-order remainder). The models are combined
    by their precisions 1/σ²: the tip m_k = Σ_j p_jk / σ_jk² / Σ_j 1/σ_jk² with the variance
    1 / Σ_j 1/σ_jk², and the score is √(‖m_k − g‖² + that variance). A candidate whose own model
    is the only near one scores about curvature · ‖δ_k‖²: the smallest-step rule, which the
    other models then confirm or contradict.
    """
    b, k = near_goals.shape[:2]
    jac = near_jacobians.reshape(b, k, 3, 8)
    th = near_thetas.reshape(b, k, 8)
    diff = candidates.reshape(b, k, 1, 8) - th[:, None, :, :]  # (B, cand, model, 8)
    pred = near_goals[:, None, :, :] + np.einsum("bjcp,bkjp->bkjc", jac, diff)
    sigma = curvature * (diff**2).sum(-1) + floor  # (B, cand, model)
    w = 1.0 / sigma**2
    tip = (w[..., None] * pred).sum(2) / w.sum(2)[..., None]
    return np.sqrt(((tip - goals[:, None, :])**2).sum(-1) + 1.0 / w.sum(2))


# The 36 symmetric 8 × 8 unit matrices: H = Σ_e h_e SYMMETRIC_BASIS[e] (upper triangle, row by row).
_UPPER = np.triu_indices(8)
SYMMETRIC_BASIS = np.zeros((36, 8, 8))
SYMMETRIC_BASIS[np.arange(36), _UPPER[0], _UPPER[1]] = 1.0
SYMMETRIC_BASIS[np.arange(36), _UPPER[1], _UPPER[0]] = 1.0


def local_hessians(thetas: np.ndarray, jacobians: np.ndarray, rows: np.ndarray,
                   neighbours: int = 32, metric: Sequence[float] | None = THETA_METRIC,
                   chunk: int = 256) -> np.ndarray:
    """The goal map's curvature at the library trajectories ``rows``, from the Jacobians of their
    neighbours: for each row k, the H_k (3, 8, 8), symmetric in its last two axes, that minimises

        Σ_j w_j ‖J_j − J_k − H_k[d_j]‖²_F,   d_j = θ_j − θ_k,   w_j = 1 / (10⁻³ + ‖d_j‖²_w),

    over the ``neighbours`` library θ_j nearest θ_k in the metric ‖·‖_w (H[d] is the 3 × 8
    matrix Σ_l H[:, :, l] d_l). J_j − J_k = H_k[d_j] + O(‖d_j‖²): the fit is exact for a
    quadratic goal map (but for a ridge of 10⁻⁹ that keeps a fit of few neighbours solvable), and
    the weights trust the near neighbours most.

    Args:
        thetas: the library's θ (N, 2, 4) [rad].
        jacobians: its d goal/dθ (N, 3, 2, 4) [m/rad].
        rows: indices into the library, any shape S.
        neighbours: how many nearest θ_j fit each H_k (≥ 5: 36 unknowns per goal coordinate,
            8 equations per neighbour).
        metric: weights w (8,) of θ's entries (None: all 1).
        chunk: rows fitted at once (their designs take chunk · neighbours · 2.3 kB).

    Returns:
        H (*S, 3, 8, 8) [m/rad²], θ row by row.
    """
    th = np.asarray(thetas, dtype=np.float64).reshape(-1, 8)
    jac = np.asarray(jacobians, dtype=np.float64).reshape(-1, 3, 8)
    rows = np.asarray(rows)
    if neighbours < 5 or neighbours >= len(th):
        raise ValueError(f"neighbours: expected 5 to {len(th) - 1} (the library's size − 1), "
                         f"got {neighbours}")
    scale = np.sqrt(np.ones(8) if metric is None else np.asarray(metric, dtype=np.float64))
    unique, inverse = np.unique(rows.ravel(), return_inverse=True)
    out = np.empty((len(unique), 3, 8, 8))
    for lo in range(0, len(unique), chunk):
        k = unique[lo:lo + chunk]
        near = nearest_rows(th[k] * scale, th * scale, neighbours + 1)
        # Drop each row itself (a duplicate θ elsewhere in the library has d = 0: harmless).
        near = np.where(near[:, :1] == k[:, None], near[:, 1:], near[:, :-1])
        d = th[near] - th[k, None]  # (n, M, 8)
        dj = jac[near] - jac[k, None]  # (n, M, 3, 8)
        w = 1.0 / (1e-3 + ((d * scale) ** 2).sum(-1))  # (n, M)
        # H[d] row i = Σ_e h_e (SYMMETRIC_BASIS[e] d)_i: the design (n, M, 8, 36).
        design = np.einsum("eil,nml->nmie", SYMMETRIC_BASIS, d)
        a = (design * np.sqrt(w)[..., None, None]).reshape(len(k), -1, 36)
        y = (dj.transpose(0, 1, 3, 2) * np.sqrt(w)[..., None, None]).reshape(len(k), -1, 3)
        normal = a.transpose(0, 2, 1) @ a + 1e-9 * np.eye(36)
        h = np.linalg.solve(normal, a.transpose(0, 2, 1) @ y)  # (n, 36, 3)
        out[lo:lo + chunk] = np.einsum("nec,eil->ncil", h, SYMMETRIC_BASIS)
    return out[inverse].reshape(*rows.shape, 3, 8, 8)


def curvature_scores(goals: np.ndarray, near_goals: np.ndarray, near_thetas: np.ndarray,
                     near_jacobians: np.ndarray, near_hessians: np.ndarray,
                     candidates: np.ndarray) -> np.ndarray:
    """The miss [m] of every candidate by its own neighbour's second-order model (B, K):
    ‖g_k + J_k δ_k + ½ H_k[δ_k, δ_k] − g‖ with δ_k = θ̂_k − θ_k (``near_hessians`` (B, K, 3, 8, 8)
    from `local_hessians`; the other arguments as in `first_order_thetas`)."""
    b, k = near_goals.shape[:2]
    delta = candidates.reshape(b, k, 8) - near_thetas.reshape(b, k, 8)
    tip = (near_goals + np.einsum("bkcp,bkp->bkc", near_jacobians.reshape(b, k, 3, 8), delta)
           + 0.5 * np.einsum("bkcpq,bkp,bkq->bkc", near_hessians, delta, delta))
    return np.linalg.norm(tip - goals[:, None, :], axis=-1)


def first_order_thetas(goals: np.ndarray, near_goals: np.ndarray, near_thetas: np.ndarray,
                       near_jacobians: np.ndarray, cfg: FirstOrderConfig | None = None,
                       near_hessians: np.ndarray | None = None) -> FirstOrderResult:
    """The first-order lookup's θ for each goal from its K nearest training trajectories.

    Args:
        goals: (B, 3) [m].
        near_goals, near_thetas, near_jacobians: the neighbours' goals (B, K, 3) [m], θ
            (B, K, 2, 4) [rad] and d goal/dθ (B, K, 3, 2, 4) [m/rad], nearest first
            (`didp.refine.nearest_indices` into a dataset with a Jacobian layer).
        cfg: the rule and its settings.
        near_hessians: the rule "curvature"'s fitted curvature at each neighbour
            (B, K, 3, 8, 8) [m/rad²] (`local_hessians` of the training set at the neighbours).
    """
    cfg = cfg or FirstOrderConfig()
    b, k = near_goals.shape[:2]
    if cfg.rule == "curvature" and (near_hessians is None
                                    or np.shape(near_hessians) != (b, k, 3, 8, 8)):
        raise ValueError(f"near_hessians: expected shape ({b}, {k}, 3, 8, 8) for the rule "
                         f"'curvature' (local_hessians), got "
                         f"{None if near_hessians is None else np.shape(near_hessians)}")
    cand, steps = first_order_candidates(goals, near_goals, near_thetas, near_jacobians,
                                         cfg.damping, cfg.chart, cfg.metric)
    if cfg.rule == "step":
        scores = steps
    elif cfg.rule == "curvature":
        assert near_hessians is not None
        scores = curvature_scores(goals, near_goals, near_thetas, near_jacobians,
                                  near_hessians, cand)
    else:
        scores = consensus_scores(goals, near_goals, near_thetas, near_jacobians, cand,
                                  cfg.curvature, cfg.floor)
    scores = np.where(np.isfinite(scores), scores, np.inf)
    choice = np.argmin(scores, axis=1)
    theta = np.take_along_axis(cand, choice[:, None, None, None], axis=1)[:, 0]
    return FirstOrderResult(theta, choice, cand, steps, scores)
