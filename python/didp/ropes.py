"""Rope families: ropes whose physical parameters differ from the nominal model's.

A rope is a row of :data:`didp.sim.ROPE_PARAMS` values, ``(length [m], density [kg/m³],
Young's modulus [Pa], damping [Pa·s])``, that replaces the model's rope for one sample
(``sim.simulate(theta, model, ropes=...)``). The **family** draws the length uniformly in
:data:`LENGTH_RANGE_M` and the other three log-uniformly as factors of the nominal model's values
in :data:`FACTOR_RANGE`, keeping only ropes that stay well posed at dt = 1 ms. Short, light,
heavily damped ropes are stiff: the Kelvin–Voigt damping rate of a bending mode scales as
η / (ρ L²), and RK4 at dt = 1 ms diverges once it is about 2.7 times the nominal rope's
(docs/ropes.md). The family (and any hidden rope) keeps that relative rate, :func:`damping_rate`,
at most :data:`MAX_DAMPING_RATE`.

A rope **spec** (``--true-rope`` of ``python -m didp.eval``) names hidden ropes:

- ``random``: one rope per goal, drawn from the family with the evaluation's seed;
- factors of the nominal parameters, e.g. ``density=1.2,youngs_modulus=0.7,damping=1.5``
  (``length=`` takes a factor too), the same rope for every goal;
- the path of a model JSON (``WhipModel.to_json()``): a rope that may differ in what the family
  does not sample (radius, integration points, the strain basis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from didp import sim

__all__ = ["FACTOR_RANGE", "FEATURE_NAMES", "FEATURE_SCALE_M", "LENGTH_RANGE_M",
           "MAX_DAMPING_RATE", "HiddenRopes", "check_well_posed", "damping_rate", "nominal_rope",
           "parse_rope_spec", "rope_features", "rope_key", "rope_rows", "sample_ropes",
           "tip_sensitivity", "wellposedness_study"]

#: The family's rope lengths [m] (uniform).
LENGTH_RANGE_M = (0.8, 1.2)
#: The family's factors on the nominal density, Young's modulus and damping (log-uniform).
FACTOR_RANGE = (0.5, 2.0)
#: The bound on :func:`damping_rate`: 2.0, a quarter below the 2.7 at which a rope of the
#: family's box first lost rollouts at dt = 1 ms (docs/ropes.md).
MAX_DAMPING_RATE = 2.0


#: What a tip path determines of a rope (with the joints prescribed the rope's equations scale
#: with its density): its length and the ratios E/ρ and η/ρ, as :func:`rope_features`.
FEATURE_NAMES = ("log_length", "log_E_over_rho", "log_eta_over_rho")
#: How far the tip at T moves [m] per unit of each feature, roughly: the median of
#: ‖d tip(T)/d feature‖ over 32 trajectories of a small rope-family dataset, rounded.
#: :func:`rope_key` weighs the features by it, so that a distance between keys is about the
#: tip's displacement in metres. ``python -m didp.bench ropes --sensitivity DATA`` measures the
#: medians on a dataset: 1.85, 0.077, 0.0155 over the first 256 training trajectories of
#: ``--preset ropes`` (docs/ropes.md), within 15 % of these.
FEATURE_SCALE_M = (2.1, 0.072, 0.014)


def rope_features(ropes: np.ndarray) -> np.ndarray:
    """``(log L, log E/ρ, log η/ρ)`` (B, 3) of ropes (B, 4): what a tip path determines
    (:data:`FEATURE_NAMES`)."""
    r = np.asarray(ropes, dtype=np.float64)
    return np.column_stack([np.log(r[:, 0]), np.log(r[:, 2] / r[:, 1]),
                            np.log(r[:, 3] / r[:, 1])])


def rope_key(ropes: np.ndarray) -> np.ndarray:
    """:func:`rope_features` times :data:`FEATURE_SCALE_M` (B, 3) [m]: appended to a goal, the
    key of a nearest-neighbour lookup over trajectories on many ropes."""
    return rope_features(ropes) * np.asarray(FEATURE_SCALE_M)


def tip_sensitivity(thetas: np.ndarray, ropes: np.ndarray, threads: int | None = None
                    ) -> np.ndarray:
    """‖d tip(T) / d feature‖ (B, 3) [m] of θ (B, 2, 4) on ropes (B, 4), from the exact rope
    tangents (``sim.rope_jacobian``): with ρ held, d/d log(E/ρ) = d/d log E and
    d/d log(η/ρ) = d/d log η."""
    _, jac = sim.rope_jacobian(np.ascontiguousarray(thetas), ropes=np.ascontiguousarray(ropes),
                               record_every=500, threads=threads)
    cols = [sim.ROPE_PARAMS.index(k) for k in ("length", "youngs_modulus", "damping")]
    return np.linalg.norm(jac[:, -1][:, :, cols], axis=1)


def nominal_rope(model: sim.WhipModel | None = None) -> np.ndarray:
    """The model's own rope parameters (4,) in :data:`didp.sim.ROPE_PARAMS` order."""
    rope = (model or sim.default_model()).to_dict()["rope"]
    return np.array([float(rope[k]) for k in sim.ROPE_PARAMS])


def rope_rows(ropes: np.ndarray | None, rows: np.ndarray) -> np.ndarray | None:
    """The rows ``rows`` of per-sample ropes (B, 4) as a contiguous array, or None for None (every
    sample on the model's own rope): what a batched call on a subset of samples takes."""
    return None if ropes is None else np.ascontiguousarray(ropes[rows])


def damping_rate(ropes: np.ndarray, model: sim.WhipModel | None = None) -> np.ndarray:
    """The bending modes' damping rate η / (ρ L²) of ropes (B, 4) relative to ``model``'s rope
    (B,): what makes a rope stiff for the explicit integrator."""
    n = nominal_rope(model)
    r = np.asarray(ropes, dtype=np.float64)
    return (r[:, 3] / n[3]) / (r[:, 1] / n[1]) / (r[:, 0] / n[0]) ** 2


def sample_ropes(n: int, rng: Any = None, model: sim.WhipModel | None = None) -> np.ndarray:
    """``n`` ropes (n, 4) of the family around ``model``'s rope (module docstring), drawn by
    rejection from the box so that every one is well posed; ``rng`` a seed or a Generator."""
    if not isinstance(n, int) or n < 0:
        raise ValueError(f"n: expected an integer >= 0, got {n!r}")
    gen = np.random.default_rng(rng)
    nominal = nominal_rope(model)
    out = np.empty((0, 4))
    lo, hi = math.log(FACTOR_RANGE[0]), math.log(FACTOR_RANGE[1])
    while len(out) < n:
        m = 2 * (n - len(out)) + 8
        length = gen.uniform(*LENGTH_RANGE_M, size=m)
        factors = np.exp(gen.uniform(lo, hi, size=(m, 3)))
        rows = np.column_stack([length, factors * nominal[1:]])
        out = np.concatenate([out, rows[damping_rate(rows, model) <= MAX_DAMPING_RATE]])
    return np.ascontiguousarray(out[:n])


@dataclass(frozen=True)
class HiddenRopes:
    """The ropes that throws are executed on: ``model`` with, per goal, the rope row of
    ``ropes`` (B, 4), or ``model`` itself for every goal where ``ropes`` is None. ``spec`` is
    what it was parsed from."""

    model: sim.WhipModel
    ropes: np.ndarray | None
    spec: str

    def describe(self) -> dict[str, Any]:
        """A JSON-able description for metrics.json."""
        d: dict[str, Any] = {"spec": self.spec, "model_hash": self.model.hash}
        if self.ropes is not None:
            d["ropes"] = {k: [float(v) for v in self.ropes[:, j]]
                          for j, k in enumerate(sim.ROPE_PARAMS)}
        return d


def parse_rope_spec(spec: str, n_goals: int, seed: int = 0,
                    nominal: sim.WhipModel | None = None) -> HiddenRopes:
    """The hidden ropes a spec names (module docstring) for ``n_goals`` goals; ``ValueError``
    naming ``--true-rope`` for a spec that does not parse or a rope outside the model's domain."""
    nominal = nominal or sim.default_model()
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"--true-rope: expected 'random', factors such as 'density=1.2' or a "
                         f"model JSON file, got {spec!r}")
    spec = spec.strip()
    if spec == "random":
        # The hidden ropes come from their own stream: changing the seed of the evaluation's
        # proposals does not change which ropes are drawn for the same --seed.
        ropes = sample_ropes(n_goals, np.random.default_rng([seed, 0x20BE]), nominal)
        return HiddenRopes(nominal, ropes, spec)
    path = Path(spec)
    if spec.endswith(".json") or path.is_file():
        try:
            model = sim.WhipModel.from_json(path.read_text())
        except OSError as e:
            raise ValueError(f"--true-rope: expected a readable model JSON file, got {spec} "
                             f"({e.strerror})") from None
        except ValueError as e:
            raise ValueError(f"--true-rope {spec}: {e}") from None
        return HiddenRopes(model, None, spec)
    factors = dict.fromkeys(sim.ROPE_PARAMS, 1.0)
    for item in spec.split(","):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in factors:
            raise ValueError(f"--true-rope: expected comma-separated NAME=FACTOR with NAME one of "
                             f"{list(sim.ROPE_PARAMS)}, got {item.strip()!r} in {spec!r}")
        try:
            f = float(value)
        except ValueError:
            f = float("nan")
        if not (math.isfinite(f) and f > 0):
            raise ValueError(f"--true-rope: expected a finite factor > 0 for {key}, got "
                             f"{value.strip()!r}")
        factors[key] = f
    rope = nominal_rope(nominal) * np.array([factors[k] for k in sim.ROPE_PARAMS])
    check_well_posed(rope[None], nominal, "--true-rope")
    return HiddenRopes(nominal, np.ascontiguousarray(np.tile(rope, (n_goals, 1))), spec)


def check_well_posed(ropes: np.ndarray, model: sim.WhipModel | None = None,
                     name: str = "ropes") -> None:
    """``ValueError`` naming ``name`` for ropes (B, 4) beyond the well-posed range: a damping
    rate η / (ρ L²) more than :data:`MAX_DAMPING_RATE` times the nominal rope's."""
    rate = damping_rate(ropes, model)
    bad = np.flatnonzero(~(rate <= MAX_DAMPING_RATE))
    if bad.size:
        raise ValueError(f"{name}: expected a rope whose damping rate η / (ρ L²) is at most "
                         f"{MAX_DAMPING_RATE:g} × the nominal rope's (beyond it rollouts at "
                         f"dt = 1 ms diverge), got {rate[bad[0]]:.3g} ×")


def wellposedness_study(n_ropes: int = 40, n_theta: int = 25, seed: int = 0,
                        threads: int | None = None) -> list[dict[str, float]]:
    """Divergence of ropes drawn from the family's box *without* its damping bound: per rope,
    its parameters as factors of the nominal ones and the share of ``n_theta`` benchmark θ whose
    rollout (dt = 1 ms, T = 0.5 s) diverges. What :data:`MAX_DAMPING_RATE` rests on
    (docs/ropes.md)."""
    gen = np.random.default_rng([seed, 0x5707])
    nominal = nominal_rope()
    lo, hi = math.log(FACTOR_RANGE[0]), math.log(FACTOR_RANGE[1])
    length = gen.uniform(*LENGTH_RANGE_M, size=n_ropes)
    factors = np.exp(gen.uniform(lo, hi, size=(n_ropes, 3)))
    ropes = np.column_stack([length, factors * nominal[1:]])
    theta = sim.sample_theta(n_theta, rng=seed)
    r = sim.simulate(np.tile(theta, (n_ropes, 1, 1)), record_every=500, threads=threads,
                     ropes=np.repeat(ropes, n_theta, axis=0))
    diverged = (~np.asarray(r.ok, dtype=bool)).reshape(n_ropes, n_theta).mean(axis=1)
    return [{"length_m": float(ropes[i, 0]), "density": float(factors[i, 0]),
             "youngs_modulus": float(factors[i, 1]), "damping": float(factors[i, 2]),
             "damping_rate": float(damping_rate(ropes[i:i + 1])[0]),
             "diverged": float(diverged[i])} for i in range(n_ropes)]
