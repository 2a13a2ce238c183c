"""The simulated system as a value: :class:`WhipModel`, a validated description (rope, actuation,
limits) with its hash, JSON form and native core model."""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from didp import _gvs
from didp._gvs import InvalidValueError

#: The rope parameters that may differ per sample, in the column order of every ``ropes`` (B, 4)
#: argument and of :func:`rope_jacobian`'s derivatives: length [m], density [kg/m³],
#: Young's modulus [Pa], Kelvin–Voigt damping [Pa·s] (the keys of ``WhipModel(rope={...})``).
ROPE_PARAMS: tuple[str, ...] = _gvs.ROPE_PARAMS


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
