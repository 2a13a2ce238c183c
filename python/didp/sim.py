"""The simulator: a typed NumPy facade over the native GVS core (``didp._gvs``).

The system ("whip20", docs/benchmark.md): a two-joint arm (joint 1 about world z, joint 2 about the first
link's y) holding a 1 m rope modelled as a Kirchhoff rod with a Legendre bending-strain basis.
Generalised coordinates ``Q ∈ R^20 = [q1, q2, 18 rope modes]``. All units SI, world z up,
twists and Jacobian rows ``[ω; v]`` (angular first).

Shapes used below: ``B`` batch, ``n = model.ndof`` (20), ``m = model.n_joints`` (2),
``r = model.n_rope`` (18), ``P = model.n_points`` (21 material points, the last is the tip),
``S`` θ segments (4), ``K`` knots, ``F`` recorded frames (``steps // record_every + 1``).

Every array argument may be anything NumPy turns into float64 (lists, arrays of any dtype that
is real, any layout). Every output is a float64 array that owns the core's buffer (no copy).
Errors: :class:`didp.ShapeError` for wrong shapes, :class:`didp.InvalidValueError` for
non-finite or out-of-domain values and bad model descriptions, ``TypeError`` for arguments of the
wrong kind; each message names the argument, what was expected and what was given. The GIL is
released while the core computes, and results do not depend on ``threads``.

The kernels run the widest SIMD instruction set the CPU has (AVX-512, else AVX2 with FMA, else
the baseline); :func:`simd_level` says which. The environment variable ``GVS_SIMD`` (``avx512``,
``avx2`` or ``baseline``, read once per process) caps it, to run an AVX2-only CPU's path on a
wider one. The two FMA paths give the same bits; the baseline differs at rounding level.
Rollouts with prescribed joints (:func:`simulate`, :func:`simulate_joints`) run on the batch
path, :func:`lane_count` samples per instruction (each on its own rope), each sample's results
the generic path's bit for bit (``kernels=`` forces either path).

Example::

    import numpy as np
    from didp import sim

    theta = sim.sample_theta(8, rng=0)          # (8, 2, 4), the benchmark's θ box
    r = sim.simulate(theta)                     # 0.5 s at dt = 1 ms
    r.tip[:, -1]                                # (8, 3) tip positions at T
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from didp import _gvs
from didp._gvs import InvalidValueError, ShapeError

__all__ = [
    "KERNELS",
    "ROPE_PARAMS",
    "THETA_HIGH",
    "THETA_LOW",
    "Rollout",
    "WhipModel",
    "default_model",
    "energy",
    "inverse_dynamics",
    "inverse_dynamics_jacobian",
    "mass_matrix",
    "rollout_jacobian",
    "rollout_jacobian_joints",
    "rope_jacobian",
    "rope_jacobian_joints",
    "sample_theta",
    "simulate",
    "simulate_joints",
    "lane_count",
    "simd_level",
    "simulate_torques",
    "theta_joint_path",
    "tip_jacobian",
    "tip_log_error",
    "tip_pose",
    "tip_position_jacobian",
]

F64 = npt.NDArray[np.float64]

#: Lower bounds of the θ sampling distribution (docs/benchmark.md), per joint row [rad].
THETA_LOW = np.array([-math.pi, -math.pi / 2])
#: Upper bounds of the θ sampling distribution (docs/benchmark.md), per joint row [rad].
THETA_HIGH = np.array([math.pi, math.pi / 4])
#: The rope parameters that may differ per sample, in the column order of every ``ropes`` (B, 4)
#: argument and of :func:`rope_jacobian`'s derivatives: length [m], density [kg/m³],
#: Young's modulus [Pa], Kelvin–Voigt damping [Pa·s] (the keys of ``WhipModel(rope={...})``).
ROPE_PARAMS: tuple[str, ...] = _gvs.ROPE_PARAMS
#: The values of ``kernels=`` (:func:`simulate`, :func:`simulate_joints`): ``"auto"`` (the batch
#: path where the CPU has more than one lane, else the generic path), ``"generic"``, ``"batch"``.
KERNELS: tuple[str, ...] = _gvs.KERNELS


def _check_simd_setting() -> None:
    """Rejects a ``GVS_SIMD`` that names no instruction set, before any kernel runs (the core
    would ignore it silently)."""
    value = os.environ.get(_gvs.SIMD_ENV)
    if value is not None and value.strip().lower() not in _gvs.SIMD_SETTINGS:
        raise InvalidValueError(f"{_gvs.SIMD_ENV}: expected {', '.join(_gvs.SIMD_SETTINGS[:-1])} "
                                f"or {_gvs.SIMD_SETTINGS[-1]} (or unset), got {value!r}")


_check_simd_setting()


def simd_level() -> str:
    """The instruction set the simulator's kernels dispatch to in this process: ``"avx512"``,
    ``"avx2"`` or ``"baseline"`` (the widest the CPU has, unless ``GVS_SIMD`` caps it)."""
    return _gvs.simd_level()


def lane_count() -> int:
    """How many samples :func:`simulate` and :func:`simulate_joints` advance per instruction (the
    batch path, each lane on its sample's rope, bit for bit the generic results): 8 on AVX-512,
    4 on AVX2; 1 means the generic path (the baseline instruction set)."""
    return _gvs.lane_count()


# ---------------------------------------------------------------------------------------------
# Argument conversion
# ---------------------------------------------------------------------------------------------

_REAL_KINDS = "fiub"  # float, signed, unsigned, bool


def _f64(x: Any, name: str) -> F64:
    """``x`` as a C-contiguous float64 array; TypeError naming ``name`` if it is not real numbers."""
    if isinstance(x, np.ndarray) and x.dtype == np.float64:
        return np.ascontiguousarray(x)
    if x is None:
        raise TypeError(f"{name}: expected an array of real numbers, got None")
    kind = getattr(getattr(x, "dtype", None), "kind", None)
    if kind is not None and kind not in _REAL_KINDS and kind != "O":
        raise TypeError(f"{name}: expected an array of real numbers, got an array of dtype {x.dtype}")
    try:
        arr = np.asarray(x)
        if arr.dtype.kind not in _REAL_KINDS:
            arr = arr.astype(np.float64)  # object arrays of numbers; strings etc. raise
            if arr.dtype.kind not in _REAL_KINDS:
                raise TypeError
        return np.ascontiguousarray(arr, dtype=np.float64)
    except (TypeError, ValueError, RuntimeError) as e:  # RuntimeError: e.g. a torch tensor that requires grad
        detail = f": {e}" if str(e) else ""
        raise TypeError(
            f"{name}: expected an array of real numbers convertible to float64, "
            f"got {type(x).__name__}{detail}"
        ) from None


def _f64_opt(x: Any, name: str) -> F64 | None:
    return None if x is None else _f64(x, name)


def _real(x: Any, name: str) -> float:
    """A real scalar (not bool); its domain is checked by the core."""
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        raise TypeError(f"{name}: expected a real number, got {type(x).__name__} {x!r}")
    return float(x)


def _int(x: Any, name: str, minimum: int) -> int:
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise TypeError(f"{name}: expected an integer, got {type(x).__name__} {x!r}")
    if int(x) < minimum:
        raise InvalidValueError(f"{name}: expected an integer >= {minimum}, got {int(x)}")
    return int(x)


def _threads(x: Any) -> int | None:
    if x is None:
        return None
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise TypeError(f"threads: expected None or an integer >= 1, got {type(x).__name__} {x!r}")
    if int(x) < 1:
        raise InvalidValueError(f"threads: expected None or an integer >= 1, got {int(x)}")
    return int(x)


def _kernels(x: Any) -> str:
    if not isinstance(x, str):
        raise TypeError(f"kernels: expected one of {', '.join(map(repr, KERNELS))}, got {type(x).__name__} {x!r}")
    return x  # the native layer checks the value


def _shape_str(shape: tuple[int, ...]) -> str:
    return f"({shape[0]},)" if len(shape) == 1 else "(" + ", ".join(map(str, shape)) + ")"


# ---------------------------------------------------------------------------------------------
# Model
# ---------------------------------------------------------------------------------------------

_SECTIONS = ("rope", "actuation", "limits")


def _to_jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"model description: value {x!r} of type {type(x).__name__} is not JSON-serialisable")


def _check_finite_tree(x: Any, path: str) -> None:
    """Non-finite numbers cannot be written as JSON; name the key that holds one."""
    if isinstance(x, Mapping):
        for k, v in x.items():
            _check_finite_tree(v, f"{path}.{k}" if path else str(k))
    elif isinstance(x, (list, tuple, np.ndarray)):
        for i, v in enumerate(x):
            _check_finite_tree(v, f"{path}[{i}]")
    elif isinstance(x, (float, np.floating)) and not math.isfinite(float(x)):
        raise InvalidValueError(f"invalid model description: {path}: expected a finite number, got {x}")


def _merge_description(base: dict[str, Any], updates: Mapping[str, Any]) -> dict[str, Any]:
    """Merges a partial description into ``base`` (a full one).

    ``rope``, ``actuation`` and ``limits`` are merged key by key; ``joints`` element-wise when the
    list has as many joints as ``base`` (otherwise every joint must be given in full); ``gravity``
    and ``name`` are replaced. Unknown keys are kept so the core can reject them by name.
    """
    out = dict(base)
    for key, value in updates.items():
        if key in _SECTIONS:
            if not isinstance(value, Mapping):
                raise TypeError(f"{key}: expected a dict of {key} parameters, got {type(value).__name__}")
            out[key] = {**base[key], **value}
        elif key == "joints":
            if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
                raise TypeError(f"joints: expected a list of per-joint dicts, got {type(value).__name__}")
            for i, j in enumerate(value):
                if not isinstance(j, Mapping):
                    raise TypeError(f"joints[{i}]: expected a dict of joint parameters, got {type(j).__name__}")
            defaults = base["joints"]
            if len(value) == len(defaults):
                out["joints"] = [{**d, **j} for d, j in zip(defaults, value)]
            else:
                required = set(defaults[0])
                for i, j in enumerate(value):
                    missing = sorted(required - set(j))
                    if missing:
                        raise InvalidValueError(
                            f"invalid model description: joints[{i}]: expected every key of "
                            f"{sorted(required)} (a joints list whose length, {len(value)}, differs "
                            f"from the default's {len(defaults)} must give each joint in full), "
                            f"got {sorted(j)}; missing {missing}"
                        )
                out["joints"] = [dict(j) for j in value]
        else:
            out[key] = value
    return out


class WhipModel:
    """An immutable, validated model of the arm and rope (docs/benchmark.md).

    ``WhipModel()`` is the benchmark default (whip20). Keyword sections are merged into it::

        WhipModel(rope={"points": 24}, actuation={"filter_bandwidth": 8.0})
        WhipModel(rope={"strains": ["torsion", "bend_y", "bend_z"], "order": 4})

    Args:
        rope: rope parameters (``length`` [m], ``radius`` [m], ``density`` [kg/m³],
            ``youngs_modulus`` [Pa], ``poisson_ratio``, ``damping`` (Kelvin–Voigt η [Pa·s]),
            ``strains`` (e.g. ``["bend_y", "bend_z"]``), ``order`` (Legendre degree, one or one per
            strain), ``points`` (integration points), ``output_points``, ``output_substeps``).
        actuation: ``filter_bandwidth`` (ω_f [rad/s] of the θ filter).
        gravity: (3,) [m/s²], world frame.
        joints: per-joint dicts (``axis``, ``link_length`` [m], ``link_radius`` [m],
            ``link_density`` [kg/m³]), merged element-wise with the default joints.
        limits: divergence limits (``max_abs_q``, ``max_abs_qd``).
        name: a label.

    Raises:
        InvalidValueError: unknown keys (named) or invalid values.
        TypeError: a section that is not a dict.
    """

    __slots__ = ("_json", "_native")

    _native: _gvs.WhipModel
    _json: str

    def __init__(
        self,
        *,
        rope: Mapping[str, Any] | None = None,
        actuation: Mapping[str, Any] | None = None,
        gravity: Sequence[float] | None = None,
        joints: Sequence[Mapping[str, Any]] | None = None,
        limits: Mapping[str, Any] | None = None,
        name: str | None = None,
    ) -> None:
        given = {
            "rope": rope,
            "actuation": actuation,
            "gravity": gravity,
            "joints": joints,
            "limits": limits,
            "name": name,
        }
        updates = {k: v for k, v in given.items() if v is not None}
        if not updates:
            self._set(_gvs.WhipModel())
        else:
            self._set(_native_from_updates(updates))

    def _set(self, native: _gvs.WhipModel) -> None:
        object.__setattr__(self, "_native", native)
        object.__setattr__(self, "_json", native.to_json())

    def __setattr__(self, key: str, value: Any) -> None:
        raise AttributeError("WhipModel is immutable; build a new one (e.g. WhipModel(rope={...}))")

    # -- construction / serialisation --------------------------------------------------------

    @classmethod
    def from_dict(cls, description: Mapping[str, Any]) -> WhipModel:
        """A model from a (possibly partial) description dict, merged into the default."""
        if not isinstance(description, Mapping):
            raise TypeError(f"description: expected a dict, got {type(description).__name__}")
        model = cls.__new__(cls)
        model._set(_native_from_updates(description))
        return model

    @classmethod
    def from_json(cls, text: str) -> WhipModel:
        """A model from a (possibly partial) JSON description, merged into the default."""
        if not isinstance(text, (str, bytes)):
            raise TypeError(f"text: expected a JSON string, got {type(text).__name__}")
        try:
            description = json.loads(text)
        except json.JSONDecodeError as e:
            raise InvalidValueError(f"invalid model description: text: expected JSON, got a parse error: {e}") from None
        if not isinstance(description, dict):
            raise InvalidValueError(
                f"invalid model description: text: expected a JSON object, got {type(description).__name__}"
            )
        return cls.from_dict(description)

    @classmethod
    def _from_native(cls, native: _gvs.WhipModel) -> WhipModel:
        model = cls.__new__(cls)
        model._set(native)
        return model

    def to_dict(self) -> dict[str, Any]:
        """The full description (every key present); a fresh dict each call."""
        return json.loads(self._json)

    def to_json(self, indent: int | None = None) -> str:
        """The canonical JSON (``indent=None``: compact, the form :attr:`hash` is taken of)."""
        if indent is None:
            return self._json
        return json.dumps(json.loads(self._json), indent=indent)

    # -- properties -------------------------------------------------------------------------

    @property
    def hash(self) -> str:
        """SHA-256 (hex) of the canonical JSON: equal descriptions give equal hashes."""
        return hashlib.sha256(self._json.encode("utf-8")).hexdigest()

    @property
    def native(self) -> _gvs.WhipModel:
        """The native model handed to :mod:`didp._gvs`."""
        return self._native

    @property
    def name(self) -> str:
        return self._native.name

    @property
    def reach(self) -> float:
        """An upper bound [m] on the tip's distance from the base joint's origin: the links'
        lengths plus the rope's (1.7 m for whip20; the rope's length is its arc length, exact
        for an unstretchable rod and a bound for any rod that does not stretch beyond it)."""
        d = self.to_dict()
        return float(sum(j["link_length"] for j in d["joints"]) + d["rope"]["length"])

    @property
    def ndof(self) -> int:
        """Number of generalised coordinates (20 for whip20)."""
        return self._native.ndof

    @property
    def n_joints(self) -> int:
        """Number of arm joints (2)."""
        return self._native.n_joints

    @property
    def n_rope(self) -> int:
        """Number of rope coordinates (18)."""
        return self._native.n_rope

    @property
    def n_points(self) -> int:
        """Number of reported material points along the rope (21; the last is the tip)."""
        return self._native.n_points

    # -- protocol ---------------------------------------------------------------------------

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, WhipModel):
            return NotImplemented
        return self._json == other._json

    def __hash__(self) -> int:
        return hash(self._json)

    def __repr__(self) -> str:
        return f"WhipModel(name={self.name!r}, ndof={self.ndof}, hash={self.hash[:12]!r})"

    def __reduce__(self) -> tuple[Any, ...]:
        return (WhipModel.from_json, (self._json,))


def _native_from_updates(updates: Mapping[str, Any]) -> _gvs.WhipModel:
    base = json.loads(_gvs.WhipModel.default_json())
    description = _merge_description(base, updates)
    _check_finite_tree(description, "")
    text = json.dumps(description, default=_to_jsonable, allow_nan=False)
    return _gvs.WhipModel.from_json(text)


_DEFAULT: WhipModel | None = None


def default_model() -> WhipModel:
    """The shared benchmark default (whip20)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = WhipModel()
    return _DEFAULT


def _native_model(model: Any) -> _gvs.WhipModel:
    if model is None:
        return default_model().native
    if isinstance(model, WhipModel):
        return model.native
    if isinstance(model, _gvs.WhipModel):
        return model
    raise TypeError(f"model: expected None or a didp.sim.WhipModel, got {type(model).__name__}")


# ---------------------------------------------------------------------------------------------
# Rollouts
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Rollout:
    """Recorded rollouts of a batch. Frames of a diverged sample after the divergence are NaN.

    Attributes:
        t: (F,) frame times [s]: 0, dt·record_every, …, T.
        q: (B, F, n) generalised coordinates ([rad] for the joints, rope modes).
        qd: (B, F, n) their rates.
        torque: (B, F, m) joint torques [N·m] (realising the prescribed motion, or the input).
        points: (B, F, P, 3) world positions of the rope's material points [m] (last = tip).
        points_vel: (B, F, P, 3) their world velocities [m/s].
        ok: (B,) bool, False where the sample diverged.
        status: B strings, ``"ok"`` or ``"diverged at t = … s (step …): why"``.
    """

    t: F64
    q: F64
    qd: F64
    torque: F64
    points: F64
    points_vel: F64
    ok: npt.NDArray[np.bool_]
    status: list[str]

    @property
    def tip(self) -> F64:
        """(B, F, 3) rope-tip positions [m] (a view of ``points[:, :, -1]``)."""
        return self.points[:, :, -1]

    @property
    def tip_final(self) -> F64:
        """(B, 3) tip positions at the last frame (t = T) [m]."""
        return self.points[:, -1, -1]

    @property
    def diverged(self) -> npt.NDArray[np.bool_]:
        """(B,) bool, True where the sample diverged."""
        return ~self.ok

    @property
    def batch_size(self) -> int:
        return int(self.q.shape[0])

    @property
    def n_frames(self) -> int:
        return int(self.t.shape[0])

    def __len__(self) -> int:
        return self.batch_size

    def __repr__(self) -> str:
        return (
            f"Rollout(batch_size={self.batch_size}, n_frames={self.n_frames}, "
            f"T={float(self.t[-1]) if self.n_frames else 0.0:g} s, diverged={int((~self.ok).sum())})"
        )


def _rollout(d: Mapping[str, Any]) -> Rollout:
    return Rollout(
        t=d["t"],
        q=d["q"],
        qd=d["qd"],
        torque=d["torque"],
        points=d["points"],
        points_vel=d["points_vel"],
        ok=d["ok"],
        status=list(d["status"]),
    )


def sample_theta(
    n: int,
    rng: np.random.Generator | int | None = None,
    *,
    n_segments: int = 4,
) -> F64:
    """Draws θ from the benchmark distribution (docs/benchmark.md, Actions).

    Row 0 (joint 1) ~ U[−π, π], row 1 (joint 2) ~ U[−π/2, π/4], all independent.

    Args:
        n: batch size B.
        rng: a ``numpy.random.Generator`` or a seed.
        n_segments: S, set points per joint.

    Returns:
        (B, 2, S) float64 [rad].
    """
    n = _int(n, "n", 0)
    n_segments = _int(n_segments, "n_segments", 1)
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    u = gen.random((n, 2, n_segments))
    return THETA_LOW[None, :, None] + (THETA_HIGH - THETA_LOW)[None, :, None] * u


def simulate(
    theta: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    dt: float = 1e-3,
    duration: float = 0.5,
    record_every: int = 1,
    threads: int | None = None,
    ropes: npt.ArrayLike | None = None,
    kernels: str = "auto",
) -> Rollout:
    """Simulates θ-driven rollouts (the benchmark's actuation, docs/benchmark.md).

    Row j of θ holds joint j's set points for S equal segments of ``duration``; each joint
    follows a critically damped third-order filter (bandwidth ``actuation.filter_bandwidth``) of
    that piecewise-constant reference, from rest at 0. The rope starts hanging at rest.

    Args:
        theta: (B, m, S) set points [rad] (m = 2; S = 4 in the benchmark).
        model: the model (default whip20).
        dt: RK4 step [s], > 0.
        duration: horizon T [s], a whole number of steps.
        record_every: record every k-th step (k divides the steps) and t = 0.
        threads: None: all cores (``RAYON_NUM_THREADS`` if set; a forked child starts its own
            pool); k >= 1: k threads.
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order (length [m],
            density [kg/m³], Young's modulus [Pa], damping [Pa·s]): sample b runs on ``model``
            with its rope's parameters replaced by row b. None: ``model``'s rope for every
            sample. A row equal to the model's own parameters gives the same bits as None.
        kernels: one of :data:`KERNELS`. ``"auto"``: the batch path (several samples per
            instruction, :func:`lane_count`, each on its own rope) where the CPU has more than
            one lane, else the generic path; ``"generic"`` or ``"batch"`` force one (the batch
            path takes models of at most 8 joints). Each sample's results are the same bits on
            both.

    Returns:
        A :class:`Rollout` with F = duration / dt / record_every + 1 frames.
    """
    native = _native_model(model)
    th = _f64(theta, "theta")
    d = _gvs.simulate_theta(
        native,
        th,
        _real(dt, "dt"),
        _real(duration, "duration"),
        _int(record_every, "record_every", 1),
        _threads(threads),
        _f64_opt(ropes, "ropes"),
        _kernels(kernels),
    )
    return _rollout(d)


def _knot_times(knot_times: Any) -> F64:
    kt = _f64(knot_times, "knot_times")
    if kt.ndim != 1 or kt.shape[0] < 1:
        raise ShapeError(f"knot_times: expected shape (K,) with K >= 1, got {_shape_str(kt.shape)}")
    return kt


def _duration_or_last_knot(duration: Any, kt: F64) -> float:
    if duration is not None:
        return _real(duration, "duration")
    last = float(kt[-1])
    if not (math.isfinite(last) and last > 0):
        raise InvalidValueError(
            f"duration: expected a finite number > 0, got None, which means the last knot time, {last}; "
            "pass duration explicitly"
        )
    return last


def simulate_joints(
    knot_times: npt.ArrayLike,
    joint_knots: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    dt: float = 1e-3,
    duration: float | None = None,
    record_every: int = 1,
    rope_q0: npt.ArrayLike | None = None,
    rope_qd0: npt.ArrayLike | None = None,
    threads: int | None = None,
    ropes: npt.ArrayLike | None = None,
    kernels: str = "auto",
) -> Rollout:
    """Simulates rollouts whose joints follow given paths (how a policy's trajectory is run).

    The joints follow the C² cubic spline through ``(knot_times, joint_knots)`` with zero
    velocity at t = 0, held at the last knot after it; the rope follows.

    Args:
        knot_times: (K,) [s], starting at 0 and strictly increasing.
        joint_knots: (B, K, m) joint angles [rad].
        model: the model (default whip20).
        dt: RK4 step [s].
        duration: horizon [s] (default: the last knot time), a whole number of steps.
        record_every: record every k-th step.
        rope_q0: (B, r) initial rope coordinates (default 0: hanging straight).
        rope_qd0: (B, r) initial rope rates (default 0).
        threads: thread count (None: all cores).
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order, as in
            :func:`simulate`.
        kernels: as in :func:`simulate`.

    Returns:
        A :class:`Rollout`.
    """
    native = _native_model(model)
    kt = _knot_times(knot_times)
    jk = _f64(joint_knots, "joint_knots")
    d = _gvs.simulate_joints(
        native,
        kt,
        jk,
        _real(dt, "dt"),
        _duration_or_last_knot(duration, kt),
        _int(record_every, "record_every", 1),
        _f64_opt(rope_q0, "rope_q0"),
        _f64_opt(rope_qd0, "rope_qd0"),
        _threads(threads),
        _f64_opt(ropes, "ropes"),
        _kernels(kernels),
    )
    return _rollout(d)


def simulate_torques(
    knot_times: npt.ArrayLike,
    torque_knots: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    dt: float = 1e-3,
    duration: float | None = None,
    record_every: int = 1,
    q0: npt.ArrayLike | None = None,
    qd0: npt.ArrayLike | None = None,
    threads: int | None = None,
    ropes: npt.ArrayLike | None = None,
) -> Rollout:
    """Simulates rollouts driven by joint torques (direct torque input; the joints are free).

    Args:
        knot_times: (K,) [s], starting at 0 and strictly increasing.
        torque_knots: (B, K, m) joint torques at the knots [N·m], interpolated like joint
            paths (the C² cubic spline through the knots with zero rate at t = 0), held after
            the last knot.
        model: the model (default whip20).
        dt: RK4 step [s].
        duration: horizon [s] (default: the last knot time).
        record_every: record every k-th step.
        q0: (B, n) initial coordinates (default 0).
        qd0: (B, n) initial rates (default 0).
        threads: thread count (None: all cores).
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order, as in
            :func:`simulate`.

    Returns:
        A :class:`Rollout` (``torque`` holds the applied torques).
    """
    native = _native_model(model)
    kt = _knot_times(knot_times)
    tk = _f64(torque_knots, "torque_knots")
    d = _gvs.simulate_torques(
        native,
        kt,
        tk,
        _real(dt, "dt"),
        _duration_or_last_knot(duration, kt),
        _int(record_every, "record_every", 1),
        _f64_opt(q0, "q0"),
        _f64_opt(qd0, "qd0"),
        _threads(threads),
        _f64_opt(ropes, "ropes"),
    )
    return _rollout(d)


def theta_joint_path(
    theta: npt.ArrayLike,
    times: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    duration: float = 0.5,
) -> F64:
    """The joint paths θ prescribes (closed form of the θ filter).

    Args:
        theta: (B, m, S) set points [rad].
        times: (F,) times [s].
        model: the model (its ``actuation.filter_bandwidth``).
        duration: horizon T [s]; segment s covers [s·T/S, (s+1)·T/S).

    Returns:
        (B, F, m, 3): q [rad], q̇ [rad/s], q̈ [rad/s²] of each joint at each time.
    """
    native = _native_model(model)
    return _gvs.theta_joint_path(native, _f64(theta, "theta"), _real(duration, "duration"), _f64(times, "times"))


# ---------------------------------------------------------------------------------------------
# Configuration-level quantities
# ---------------------------------------------------------------------------------------------


def tip_pose(q: npt.ArrayLike, model: WhipModel | None = None, *, threads: int | None = None) -> F64:
    """World pose of the rope tip.

    Args:
        q: (B, n) generalised coordinates.
        model: the model (default whip20).

    Returns:
        (B, 4, 4) homogeneous transforms ``g_world_from_tip`` (translation [m]).
    """
    return _gvs.tip_pose(_native_model(model), _f64(q, "q"), _threads(threads))


def arm_points(q: npt.ArrayLike, model: WhipModel | None = None, *, threads: int | None = None) -> F64:
    """World positions of the arm: its base and the tip of every link (for drawing it).

    Args:
        q: (B, n) generalised coordinates (only the joint entries matter).
        model: the model (default whip20).

    Returns:
        (B, n_joints + 1, 3) positions [m]; the last one carries the rope.
    """
    return _gvs.arm_points(_native_model(model), _f64(q, "q"), _threads(threads))


def mass_matrix(q: npt.ArrayLike, model: WhipModel | None = None, *, threads: int | None = None) -> F64:
    """Generalised mass matrix M(q): (B, n) → (B, n, n), symmetric positive definite."""
    return _gvs.mass_matrix(_native_model(model), _f64(q, "q"), _threads(threads))


def energy(
    q: npt.ArrayLike,
    qd: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    threads: int | None = None,
) -> F64:
    """Total energy, kinetic + gravitational + elastic [J]: (B, n), (B, n) → (B,)."""
    return _gvs.energy(_native_model(model), _f64(q, "q"), _f64(qd, "qd"), _threads(threads))


# ---------------------------------------------------------------------------------------------
# Exact derivatives (forward-mode tangents in the core)
# ---------------------------------------------------------------------------------------------


def inverse_dynamics(
    q: npt.ArrayLike,
    qd: npt.ArrayLike,
    qdd: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    threads: int | None = None,
) -> F64:
    """Inverse dynamics τ = M(q) q̈ − F(q, q̇) + K q + D q̇: (B, n) × 3 → (B, n).

    The generalised force that realises q̈ (joint torques [N·m] in the joint rows). Its rope rows
    vanish along any trajectory the simulator produces with prescribed joints (nothing actuates
    the rope), to the accuracy with which q̈ is known."""
    return _gvs.inverse_dynamics(_native_model(model), _f64(q, "q"), _f64(qd, "qd"), _f64(qdd, "qdd"),
                                 _threads(threads))


def inverse_dynamics_jacobian(
    q: npt.ArrayLike,
    qd: npt.ArrayLike,
    qdd: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    threads: int | None = None,
) -> tuple[F64, F64]:
    """τ (B, n) and its exact derivatives [∂τ/∂q, ∂τ/∂q̇, ∂τ/∂q̈] (B, n, 3n), by forward-mode
    tangents through the same recursive Newton–Euler pass (∂τ/∂q̈ is the mass matrix)."""
    return _gvs.inverse_dynamics_jacobian(_native_model(model), _f64(q, "q"), _f64(qd, "qd"),
                                          _f64(qdd, "qdd"), _threads(threads))


def tip_jacobian(q: npt.ArrayLike, model: WhipModel | None = None, *, threads: int | None = None) -> F64:
    """Body-frame Jacobian of the tip pose: (B, n) → (B, 6, n), rows ``[ω; v]``.

    ``g_tip(q + δq) ≈ g_tip(q) · exp(J δq)`` (the twist is expressed in the tip frame).
    """
    return _gvs.tip_jacobian(_native_model(model), _f64(q, "q"), _threads(threads))


def tip_position_jacobian(
    q: npt.ArrayLike, model: WhipModel | None = None, *, threads: int | None = None
) -> F64:
    """d(world tip position)/dq: (B, n) → (B, 3, n) [m per unit coordinate]."""
    return _gvs.tip_position_jacobian(_native_model(model), _f64(q, "q"), _threads(threads))


def tip_log_error(
    q: npt.ArrayLike,
    goal_pose: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    threads: int | None = None,
) -> tuple[F64, F64]:
    """SE(3) log error of the tip with respect to a goal pose, and its derivative.

    Args:
        q: (B, n) generalised coordinates.
        goal_pose: (B, 4, 4) goal poses in the world.

    Returns:
        ``(delta, jac)``: δ = log(goal⁻¹ · g_tip(q)) (B, 6) ``[ω; v]``, and dδ/dq (B, 6, n).
    """
    return _gvs.tip_log_error(_native_model(model), _f64(q, "q"), _f64(goal_pose, "goal_pose"), _threads(threads))


def rollout_jacobian(
    theta: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    dt: float = 1e-3,
    duration: float = 0.5,
    threads: int | None = None,
    ropes: npt.ArrayLike | None = None,
) -> tuple[F64, F64]:
    """tip(T) of θ-driven rollouts and its exact derivative d tip(T)/dθ.

    Forward-mode tangents through the RK4 rollout (not finite differences). A diverged sample
    gets NaN.

    Args:
        theta: (B, m, S) set points [rad].
        model: the model (default whip20).
        dt: RK4 step [s].
        duration: horizon T [s].
        threads: thread count.
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order, as in
            :func:`simulate` (the derivative is taken on each sample's own rope).

    Returns:
        ``(tip, jac)``: tip(T) (B, 3) [m] and d tip(T)/dθ (B, 3, m, S) [m/rad].
    """
    tip, jac, _status = _gvs.rollout_jacobian_theta(
        _native_model(model),
        _f64(theta, "theta"),
        _real(dt, "dt"),
        _real(duration, "duration"),
        _threads(threads),
        _f64_opt(ropes, "ropes"),
    )
    return tip, jac


def rope_jacobian(
    theta: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    ropes: npt.ArrayLike | None = None,
    dt: float = 1e-3,
    duration: float = 0.5,
    record_every: int = 10,
    threads: int | None = None,
) -> tuple[F64, F64]:
    """The tip path of θ-driven rollouts and its exact derivatives by the log rope parameters.

    ``jac[b, k, :, j] = ∂ tip(t_k) / ∂ log p_j`` for ``p = ROPE_PARAMS`` (length, density,
    Young's modulus, damping) of sample b's rope: the tip's displacement [m] per relative change
    of the parameter (multiply by ``δp / p`` for a small change δp). Forward-mode tangents
    through the same RK4 rollout as :func:`simulate` (exact for the discretised model, not finite
    differences); ``tip`` equals ``simulate(...).tip`` bit for bit.

    With the joints prescribed only E/ρ, η/ρ and L matter: the density, modulus and damping
    columns sum to zero (to rounding, about 1e-14 of a column).

    Args:
        theta: (B, m, S) set points [rad].
        model: the model (default whip20); its rope for every sample unless ``ropes`` is given.
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order, as in
            :func:`simulate`.
        dt: RK4 step [s].
        duration: horizon T [s], a whole number of steps.
        record_every: record every k-th step (and t = 0).
        threads: thread count.

    Returns:
        ``(tip, jac)``: the tip path (B, F, 3) [m] at t = 0, dt·record_every, …, T and
        d tip / d log ROPE_PARAMS (B, F, 3, 4) [m]. A diverged sample gets NaN from the
        divergence on.
    """
    tip, jac, _status = _gvs.rope_jacobian_theta(
        _native_model(model),
        _f64(theta, "theta"),
        _real(dt, "dt"),
        _real(duration, "duration"),
        _int(record_every, "record_every", 1),
        _f64_opt(ropes, "ropes"),
        _threads(threads),
    )
    return tip, jac


def rollout_jacobian_joints(
    knot_times: npt.ArrayLike,
    joint_knots: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    dt: float = 1e-3,
    duration: float | None = None,
    threads: int | None = None,
    ropes: npt.ArrayLike | None = None,
) -> tuple[F64, F64]:
    """tip(T) of knot-driven rollouts and its exact derivative with respect to the joint knots.

    Args:
        knot_times: (K,) [s], starting at 0 and strictly increasing.
        joint_knots: (B, K, m) joint angles [rad].
        model: the model (default whip20).
        dt: RK4 step [s].
        duration: horizon [s] (default: the last knot time).
        threads: thread count.
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order, as in
            :func:`simulate`.

    Returns:
        ``(tip, jac)``: tip(T) (B, 3) [m] and d tip(T)/d joint_knots (B, 3, K, m) [m/rad].
    """
    kt = _knot_times(knot_times)
    tip, jac, _status = _gvs.rollout_jacobian_joints(
        _native_model(model),
        kt,
        _f64(joint_knots, "joint_knots"),
        _real(dt, "dt"),
        _duration_or_last_knot(duration, kt),
        _threads(threads),
        _f64_opt(ropes, "ropes"),
    )
    return tip, jac


def rope_jacobian_joints(
    knot_times: npt.ArrayLike,
    joint_knots: npt.ArrayLike,
    model: WhipModel | None = None,
    *,
    ropes: npt.ArrayLike | None = None,
    dt: float = 1e-3,
    duration: float | None = None,
    record_every: int = 10,
    threads: int | None = None,
) -> tuple[F64, F64]:
    """:func:`rope_jacobian` for rollouts whose joints follow given paths (as
    :func:`simulate_joints`, the rope starting at rest): the tip path and its exact derivatives
    by the log rope parameters, e.g. of an executed trajectory whose tip was observed.

    Args:
        knot_times: (K,) [s], starting at 0 and strictly increasing.
        joint_knots: (B, K, m) joint angles [rad].
        model: the model (default whip20).
        ropes: (B, 4) per-sample rope parameters in :data:`ROPE_PARAMS` order.
        dt: RK4 step [s].
        duration: horizon [s] (default: the last knot time).
        record_every: record every k-th step (and t = 0).
        threads: thread count.

    Returns:
        ``(tip, jac)``: the tip path (B, F, 3) [m] and d tip / d log ROPE_PARAMS (B, F, 3, 4) [m].
    """
    kt = _knot_times(knot_times)
    tip, jac, _status = _gvs.rope_jacobian_joints(
        _native_model(model),
        kt,
        _f64(joint_knots, "joint_knots"),
        _real(dt, "dt"),
        _duration_or_last_knot(duration, kt),
        _int(record_every, "record_every", 1),
        _f64_opt(ropes, "ropes"),
        _threads(threads),
    )
    return tip, jac
