"""The first-order lookup: θ for a goal from the nearest training trajectories and their exact
Jacobians, without simulating (docs/benchmark.md, "First-order track").

A dataset with a Jacobian layer (``python -m didp.datagen … --jacobians``) stores, beside every
training θ_k and its goal g_k = tip(T; θ_k), the exact J_k = d tip(T)/dθ at θ_k (3 × 8, m/rad).
Around θ_k the goal map is g_k + J_k (θ − θ_k) to first order, so for a goal g each of its K
nearest training goals proposes the damped minimum-norm step onto it,

    δ_k = J_kᵀ (J_k J_kᵀ + λ I)⁻¹ (g − g_k),   θ̂_k = clip(θ_k + δ_k, bounds)   (λ in m²),

which its own linear model says lands on g. The models are only first-order: θ̂_k misses by about
½ δ_kᵀ H δ_k (H the goal map's curvature, not stored), so the question is which candidate to
trust. The rules (`FirstOrderConfig.rule`):

- ``"step"``: the smallest step ‖δ_k‖ [rad] (the second-order miss grows as its square);
- ``"consensus"``: each candidate is scored by what *all* K linear models predict at it,
  weighed by how near their θ_j are to θ̂_k — a candidate that several neighbours' models agree
  lands on the goal is more trustworthy than one only its own model vouches for (below).

docs/benchmark.md reports the rules and K measured on the benchmark's test goals; a tuning set
(test goals 2000 …) chose the defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from didp.refine import nearest_indices, theta_bounds

__all__ = ["FIRST_ORDER_RULES", "FirstOrderConfig", "FirstOrderResult", "first_order_candidates",
           "first_order_thetas"]

FIRST_ORDER_RULES = ("step", "consensus")


@dataclass(frozen=True)
class FirstOrderConfig:
    """Settings of the first-order lookup (defaults measured in docs/benchmark.md)."""

    neighbours: int = 8  # K nearest training goals, each proposing one step
    damping: float = 1e-4  # λ [m²] of the damped step
    rule: str = "consensus"  # how one of the K candidates is chosen (module docstring)
    curvature: float = 0.05  # "consensus": the second-order miss per rad² of step [m/rad²]
    floor: float = 1e-4  # "consensus": a model's uncertainty at its own θ [m]

    def __post_init__(self) -> None:
        if not isinstance(self.neighbours, int) or self.neighbours < 1:
            raise ValueError(f"neighbours: expected an integer >= 1, got {self.neighbours!r}")
        if not (math.isfinite(self.damping) and self.damping >= 0):
            raise ValueError(f"damping: expected a finite number >= 0 [m²], got {self.damping!r}")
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


def first_order_candidates(goals: np.ndarray, near_goals: np.ndarray, near_thetas: np.ndarray,
                           near_jacobians: np.ndarray, damping: float = 1e-4
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Each neighbour's damped step onto its goal (module docstring).

    Args:
        goals: (B, 3) [m].
        near_goals: (B, K, 3) the neighbours' goals [m].
        near_thetas: (B, K, 2, 4) their θ [rad].
        near_jacobians: (B, K, 3, 2, 4) their d goal/dθ [m/rad].
        damping: λ [m²].

    Returns:
        ``(candidates, steps)``: θ̂ (B, K, 2, 4) [rad], clipped to the sampling box, and the
        unclipped steps ‖δ_k‖ (B, K) [rad].
    """
    b, k = near_goals.shape[:2]
    jac = near_jacobians.reshape(b, k, 3, 8)
    r = goals[:, None, :] - near_goals
    jjt = jac @ jac.transpose(0, 1, 3, 2) + damping * np.eye(3)
    delta = (jac.transpose(0, 1, 3, 2) @ np.linalg.solve(jjt, r[..., None]))[..., 0]
    lo, hi = theta_bounds()
    cand = np.clip(near_thetas.reshape(b, k, 8) + delta, lo.ravel(), hi.ravel())
    return cand.reshape(b, k, 2, 4), np.linalg.norm(delta, axis=2)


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


def first_order_thetas(goals: np.ndarray, near_goals: np.ndarray, near_thetas: np.ndarray,
                       near_jacobians: np.ndarray, cfg: FirstOrderConfig | None = None
                       ) -> FirstOrderResult:
    """The first-order lookup's θ for each goal from its K nearest training trajectories.

    Args:
        goals: (B, 3) [m].
        near_goals, near_thetas, near_jacobians: the neighbours' goals (B, K, 3) [m], θ
            (B, K, 2, 4) [rad] and d goal/dθ (B, K, 3, 2, 4) [m/rad], nearest first
            (`didp.refine.nearest_indices` into a dataset with a Jacobian layer).
        cfg: the rule and its settings.
    """
    cfg = cfg or FirstOrderConfig()
    cand, steps = first_order_candidates(goals, near_goals, near_thetas, near_jacobians,
                                         cfg.damping)
    if cfg.rule == "step":
        scores = steps
    else:
        scores = consensus_scores(goals, near_goals, near_thetas, near_jacobians, cand,
                                  cfg.curvature, cfg.floor)
    scores = np.where(np.isfinite(scores), scores, np.inf)
    choice = np.argmin(scores, axis=1)
    theta = np.take_along_axis(cand, choice[:, None, None, None], axis=1)[:, 0]
    return FirstOrderResult(theta, choice, cand, steps, scores)
