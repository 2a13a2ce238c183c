"""Tests of the simulator facade didp.sim and the bindings didp._gvs.

Kept fast: small batches and short horizons, except where a property needs the full 0.5 s.
"""

from __future__ import annotations

import hashlib
import json
import math
import pickle
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import didp
from didp import DivergenceError, GvsError, InvalidValueError, ShapeError, sim

DT = 1e-3


def _theta(rng: np.random.Generator, b: int) -> np.ndarray:
    return sim.sample_theta(b, rng)


# ---------------------------------------------------------------------------------------------
# package and exceptions
# ---------------------------------------------------------------------------------------------


def test_exception_hierarchy():
    assert issubclass(ShapeError, GvsError) and issubclass(ShapeError, ValueError)
    assert issubclass(InvalidValueError, GvsError) and issubclass(InvalidValueError, ValueError)
    assert issubclass(DivergenceError, GvsError) and not issubclass(DivergenceError, ValueError)
    assert issubclass(GvsError, Exception)
    assert ShapeError.__module__ == "didp._gvs"
    assert didp.ShapeError is didp._gvs.ShapeError


def test_import_does_not_pull_torch():
    code = "import sys, didp, didp.sim; didp.sim.default_model(); assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_version_is_a_string():
    assert isinstance(didp.__version__, str) and re.match(r"^\d+\.\d+", didp.__version__)


# ---------------------------------------------------------------------------------------------
# model description
# ---------------------------------------------------------------------------------------------


def test_default_model_dimensions(model):
    assert (model.ndof, model.n_joints, model.n_rope, model.n_points) == (20, 2, 18, 21)
    assert model.name == "whip20"
    d = model.to_dict()
    for key in ("length", "radius", "density", "youngs_modulus", "poisson_ratio", "damping", "strains", "order", "points"):
        assert key in d["rope"], key
    assert "filter_bandwidth" in d["actuation"]
    assert d["rope"]["strains"] == ["bend_y", "bend_z"]
    assert d["gravity"] == [0.0, 0.0, -9.81]


def test_model_round_trips_and_hash(model):
    d = model.to_dict()
    assert sim.WhipModel.from_dict(d) == model
    assert sim.WhipModel.from_json(model.to_json()) == model
    assert sim.WhipModel.from_json(model.to_json(indent=2)) == model
    assert pickle.loads(pickle.dumps(model)) == model
    assert re.fullmatch(r"[0-9a-f]{64}", model.hash)
    assert model.hash == hashlib.sha256(model.to_json().encode()).hexdigest()
    assert sim.WhipModel().hash == model.hash
    assert hash(sim.WhipModel()) == hash(model)
    other = sim.WhipModel(rope={"damping": 900.0})
    assert other != model and other.hash != model.hash
    # to_dict returns a fresh copy: mutating it does not touch the model
    d["rope"]["length"] = 123.0
    assert model.to_dict()["rope"]["length"] != 123.0
    assert "WhipModel(" in repr(model) and model.hash[:12] in repr(model)


def test_model_hash_is_stable_across_processes(model):
    code = "from didp import sim; print(sim.WhipModel(rope={'points': 12}).hash)"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout.strip()
    assert out == sim.WhipModel(rope={"points": 12}).hash


def test_model_partial_merge(model):
    base = model.to_dict()
    m = sim.WhipModel(rope={"points": 8}, actuation={"filter_bandwidth": 9.0}, gravity=[0, 0, -9.0])
    d = m.to_dict()
    assert d["rope"] == {**base["rope"], "points": 8}
    assert d["actuation"]["filter_bandwidth"] == 9.0
    assert d["gravity"] == [0.0, 0.0, -9.0]
    assert d["joints"] == base["joints"] and d["limits"] == base["limits"]
    # joints merge element-wise with the default joints
    j = sim.WhipModel(joints=[{}, {"link_length": 0.5}]).to_dict()["joints"]
    assert j[0] == base["joints"][0]
    assert j[1] == {**base["joints"][1], "link_length": 0.5}
    # from_dict is partial too
    assert sim.WhipModel.from_dict({"rope": {"points": 8}}).to_dict()["rope"]["points"] == 8
    assert sim.WhipModel.from_json('{"limits": {"max_abs_q": 100.0}}').to_dict()["limits"]["max_abs_q"] == 100.0


def test_model_other_strains_and_joint_counts():
    m = sim.WhipModel(rope={"strains": ["torsion", "bend_y", "bend_z"], "order": 4})
    assert (m.n_rope, m.ndof) == (15, 17)
    full = sim.WhipModel().to_dict()["joints"]
    three = sim.WhipModel(joints=[full[0], full[1], {**full[1], "link_length": 0.2}])
    assert (three.n_joints, three.ndof) == (3, 21)
    r = sim.simulate(np.zeros((1, 2, 4)), m, duration=0.01)
    assert r.q.shape == (1, 11, 17) and r.ok.all()


def test_model_is_immutable(model):
    with pytest.raises(AttributeError):
        model.ndof = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "exc", "fragments"),
    [
        ({"rope": {"lenght": 2.0}}, InvalidValueError, ["lenght"]),
        ({"actuation": {"bandwidth": 2.0}}, InvalidValueError, ["bandwidth"]),
        ({"rope": {"strains": ["twist"]}}, InvalidValueError, ["twist"]),
        ({"actuation": {"filter_bandwidth": -1.0}}, InvalidValueError, ["filter_bandwidth"]),
        ({"rope": {"length": float("nan")}}, InvalidValueError, ["rope.length"]),
        ({"rope": {"points": 0}}, InvalidValueError, ["rope.points"]),
        ({"joints": [{"link_length": 0.3}]}, InvalidValueError, ["joints[0]"]),
        ({"rope": 3}, TypeError, ["rope"]),
        ({"joints": [{}, 1]}, TypeError, ["joints[1]"]),
    ],
)
def test_model_bad_descriptions(raises_naming, kwargs, exc, fragments):
    with raises_naming(exc, *fragments):
        sim.WhipModel(**kwargs)


def test_model_unknown_top_level_key(raises_naming):
    with raises_naming(InvalidValueError, "colour"):
        sim.WhipModel.from_dict({"colour": "red"})
    with raises_naming(InvalidValueError, "text"):
        sim.WhipModel.from_json("{not json")


# ---------------------------------------------------------------------------------------------
# shapes, dtypes, zero copy
# ---------------------------------------------------------------------------------------------


def test_simulate_shapes_and_dtypes(rng):
    b, dur, k = 3, 0.05, 5
    r = sim.simulate(_theta(rng, b), dt=DT, duration=dur, record_every=k)
    f = round(dur / DT) // k + 1
    assert len(r) == b and r.batch_size == b and r.n_frames == f
    shapes = {
        "t": (f,),
        "q": (b, f, 20),
        "qd": (b, f, 20),
        "torque": (b, f, 2),
        "points": (b, f, 21, 3),
        "points_vel": (b, f, 21, 3),
        "tip": (b, f, 3),
    }
    for name, shape in shapes.items():
        a = getattr(r, name)
        assert a.shape == shape, name
        assert a.dtype == np.float64, name
    assert r.ok.shape == (b,) and r.ok.dtype == np.bool_ and r.ok.all()
    assert r.status == ["ok"] * b and not r.diverged.any()
    np.testing.assert_allclose(r.t, np.arange(f) * DT * k, rtol=0, atol=1e-12)
    assert r.t[-1] == pytest.approx(dur, abs=1e-12)
    np.testing.assert_array_equal(r.tip, r.points[:, :, -1])
    np.testing.assert_array_equal(r.tip_final, r.points[:, -1, -1])
    assert np.isfinite(r.q).all() and np.isfinite(r.points_vel).all()


def test_outputs_are_not_copies(rng):
    """The arrays own no memory of their own: they wrap the buffers the core returned."""
    r = sim.simulate(_theta(rng, 2), duration=0.01)
    for name in ("t", "q", "qd", "torque", "points", "points_vel"):
        a = getattr(r, name)
        assert not a.flags.owndata and a.base is not None, name
        assert a.flags.c_contiguous, name
    g = sim.tip_pose(np.zeros((2, 20)))
    assert not g.flags.owndata and g.base is not None


def test_any_number_of_segments(rng):
    theta = rng.uniform(-1, 1, (2, 2, 3))
    r = sim.simulate(theta, duration=0.03)
    assert r.q.shape == (2, 31, 20) and r.ok.all()


def test_lists_and_other_dtypes_are_accepted():
    r1 = sim.simulate([[[0.1, 0.2, 0.3, 0.4], [0.0, -0.1, 0.0, 0.1]]], duration=0.01)
    r2 = sim.simulate(np.array([[[0.1, 0.2, 0.3, 0.4], [0.0, -0.1, 0.0, 0.1]]], dtype=np.float64), duration=0.01)
    np.testing.assert_array_equal(r1.q, r2.q)
    r3 = sim.simulate(np.zeros((1, 2, 4), dtype=np.int32), duration=0.01)
    assert r3.q.shape == (1, 11, 20)


def test_non_contiguous_input_is_read_in_logical_order():
    base = np.zeros((2, 4, 2))
    base[0, :, 0] = [0.1, 0.2, 0.3, 0.4]
    base[1, :, 0] = [0.0, -0.1, 0.0, 0.1]
    view = np.transpose(base[:, :, 0:1], (2, 0, 1))  # (1, 2, 4), not C-contiguous
    assert not view.flags.c_contiguous
    a = sim._gvs.simulate_theta(sim.default_model().native, view, DT, 0.01, 1)
    b = sim._gvs.simulate_theta(sim.default_model().native, np.ascontiguousarray(view), DT, 0.01, 1)
    np.testing.assert_array_equal(a["q"], b["q"])


def test_rest_state_and_hanging_rope(model):
    """At q = 0 the rope hangs straight down from the tip of the arm (0.3 + 0.4 m along x)."""
    g = sim.tip_pose(np.zeros((1, 20)), model)[0]
    np.testing.assert_allclose(g[:3, 3], [0.7, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(g[:3, 0], [0.0, 0.0, -1.0], atol=1e-12)  # local x along world −z
    np.testing.assert_allclose(g[3], [0, 0, 0, 1], atol=0)
    # θ = 0: nothing moves, the rope stays at its hanging equilibrium
    r = sim.simulate(np.zeros((1, 2, 4)), model, duration=0.05)
    np.testing.assert_allclose(r.q, 0.0, atol=1e-12)
    x = np.linspace(0, 1, 21)
    np.testing.assert_allclose(r.points[0, -1], np.stack([np.full(21, 0.7), np.zeros(21), -x], axis=1), atol=1e-12)


def test_rollout_starts_at_rest(rng):
    r = sim.simulate(_theta(rng, 3), duration=0.05)
    np.testing.assert_array_equal(r.q[:, 0], 0.0)
    np.testing.assert_array_equal(r.qd[:, 0], 0.0)


def test_theta_joint_path_matches_simulate(rng, model):
    theta = _theta(rng, 2)
    r = sim.simulate(theta, model, duration=0.5, record_every=25)
    path = sim.theta_joint_path(theta, r.t, model, duration=0.5)
    assert path.shape == (2, r.n_frames, 2, 3) and path.dtype == np.float64
    np.testing.assert_allclose(path[..., 0], r.q[:, :, :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(path[..., 1], r.qd[:, :, :2], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(path[:, 0], 0.0)  # q, q̇, q̈ start at 0
    # linear in θ
    p2 = sim.theta_joint_path(2.0 * theta, r.t, model, duration=0.5)
    np.testing.assert_allclose(p2, 2.0 * path, rtol=1e-12, atol=1e-12)


def test_configuration_functions_shapes(rng, model):
    q = rng.normal(0, 0.3, (4, 20))
    qd = rng.normal(0, 0.3, (4, 20))
    g = sim.tip_pose(q, model)
    assert g.shape == (4, 4, 4) and g.dtype == np.float64
    r = g[:, :3, :3]
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-10)
    mm = sim.mass_matrix(q, model)
    assert mm.shape == (4, 20, 20) and mm.dtype == np.float64
    np.testing.assert_allclose(mm, np.swapaxes(mm, 1, 2), rtol=1e-12, atol=1e-14)
    assert (np.linalg.eigvalsh(mm) > 0).all()
    e = sim.energy(q, qd, model)
    assert e.shape == (4,) and e.dtype == np.float64 and np.isfinite(e).all()
    # kinetic energy ½ q̇ᵀ M q̇ is the only part that depends on q̇
    e0 = sim.energy(q, np.zeros_like(qd), model)
    kin = 0.5 * np.einsum("bi,bij,bj->b", qd, mm, qd)
    np.testing.assert_allclose(e - e0, kin, rtol=1e-9)


def test_tip_pose_matches_rollout_points(rng, model):
    r = sim.simulate(_theta(rng, 2), model, duration=0.2, record_every=50)
    g = sim.tip_pose(r.q[:, -1], model)
    np.testing.assert_allclose(g[:, :3, 3], r.tip_final, atol=2e-3)


def test_simulate_torques_shapes(model):
    kt = np.array([0.0, 0.02, 0.05])
    tk = np.zeros((2, 3, 2))
    tk[1, :, 0] = 0.5
    r = sim.simulate_torques(kt, tk, model)
    assert r.q.shape == (2, 51, 20) and r.torque.shape == (2, 51, 2) and r.ok.all()
    assert np.isfinite(r.q).all()
    assert np.abs(r.q[1, -1, 0]) > 0  # a torque on joint 1 turns it
    r0 = sim.simulate_torques(kt, tk, model, q0=np.zeros((2, 20)), qd0=np.zeros((2, 20)), duration=0.05)
    np.testing.assert_array_equal(r0.q, r.q)


def test_empty_batch_is_a_shape_error(raises_naming, model):
    with raises_naming(ShapeError, "theta", "B >= 1"):
        sim.simulate(np.zeros((0, 2, 4)), model, duration=0.01)
    with raises_naming(ShapeError, "q", "B >= 1"):
        sim.tip_pose(np.zeros((0, 20)), model)


# ---------------------------------------------------------------------------------------------
# bad inputs: the type and a message naming the argument
# ---------------------------------------------------------------------------------------------

GOOD_THETA = np.zeros((2, 2, 4))


@pytest.mark.parametrize(
    ("theta", "exc", "name"),
    [
        (np.zeros((2, 4)), ShapeError, "theta"),
        (np.zeros((2, 3, 4)), ShapeError, "theta"),
        (np.zeros((2, 2, 0)), ShapeError, "theta"),
        (np.zeros((1, 2, 2, 4)), ShapeError, "theta"),
        (np.array([[[0, 0, 0, np.nan], [0, 0, 0, 0]]]), InvalidValueError, "theta"),
        (np.array([[[0, 0, 0, 0], [0, np.inf, 0, 0]]]), InvalidValueError, "theta"),
        (np.array([[["a", "b", "c", "d"], ["a", "b", "c", "d"]]]), TypeError, "theta"),
        (np.zeros((1, 2, 4), dtype=complex), TypeError, "theta"),
        (None, TypeError, "theta"),
    ],
)
def test_simulate_bad_theta(raises_naming, theta, exc, name):
    with raises_naming(exc, name):
        sim.simulate(theta, duration=0.01)


def test_shape_error_message_shows_both_shapes(raises_naming):
    with raises_naming(ShapeError, "theta", "(B, 2, S)", "(2, 3, 4)"):
        sim.simulate(np.zeros((2, 3, 4)))
    with raises_naming(InvalidValueError, "theta", "NaN", "[0, 1, 2]"):
        t = np.zeros((1, 2, 4))
        t[0, 1, 2] = np.nan
        sim.simulate(t)


@pytest.mark.parametrize(
    ("kwargs", "exc", "name"),
    [
        ({"dt": 0.0}, InvalidValueError, "dt"),
        ({"dt": -1e-3}, InvalidValueError, "dt"),
        ({"dt": float("nan")}, InvalidValueError, "dt"),
        ({"dt": "1e-3"}, TypeError, "dt"),
        ({"duration": 0.0}, InvalidValueError, "duration"),
        ({"duration": -0.5}, InvalidValueError, "duration"),
        ({"duration": 0.0105}, InvalidValueError, "duration"),
        ({"duration": float("inf")}, InvalidValueError, "duration"),
        ({"duration": None}, TypeError, "duration"),
        ({"record_every": 3}, InvalidValueError, "record_every"),
        ({"record_every": 0}, InvalidValueError, "record_every"),
        ({"record_every": -2}, InvalidValueError, "record_every"),
        ({"record_every": 1.5}, TypeError, "record_every"),
        ({"threads": 0}, InvalidValueError, "threads"),
        ({"threads": -1}, InvalidValueError, "threads"),
        ({"threads": "2"}, TypeError, "threads"),
        ({"model": "whip20"}, TypeError, "model"),
    ],
)
def test_simulate_bad_options(raises_naming, kwargs, exc, name):
    kwargs = {"duration": 0.01, **kwargs}
    model = kwargs.pop("model", None)
    with raises_naming(exc, name):
        sim.simulate(GOOD_THETA, model, **kwargs)


def test_native_layer_checks_too(raises_naming, model):
    """The extension checks on its own (the facade is not the only guard)."""
    native = model.native
    with raises_naming(TypeError, "theta", "float64"):
        sim._gvs.simulate_theta(native, np.zeros((1, 2, 4), dtype=np.float32), DT, 0.01, 1)
    with raises_naming(ShapeError, "theta"):
        sim._gvs.simulate_theta(native, np.zeros((1, 2)), DT, 0.01, 1)
    with raises_naming(InvalidValueError, "record_every"):
        sim._gvs.simulate_theta(native, np.zeros((1, 2, 4)), DT, 0.01, 0)
    with raises_naming(InvalidValueError, "threads"):
        sim._gvs.simulate_theta(native, np.zeros((1, 2, 4)), DT, 0.01, 1, 0)


def _knots(b: int = 2, k: int = 5, t_end: float = 0.04):
    kt = np.linspace(0.0, t_end, k)
    jk = np.zeros((b, k, 2))
    return kt, jk


@pytest.mark.parametrize(
    ("change", "exc", "name"),
    [
        ({"knot_times": np.zeros((2, 5))}, ShapeError, "knot_times"),
        ({"knot_times": np.zeros(0)}, ShapeError, "knot_times"),
        ({"joint_knots": np.zeros((2, 6, 2))}, ShapeError, "joint_knots"),
        ({"joint_knots": np.zeros((2, 5, 3))}, ShapeError, "joint_knots"),
        ({"joint_knots": np.zeros((5, 2))}, ShapeError, "joint_knots"),
        ({"knot_times": np.array([0.0, 0.01, 0.01, 0.03, 0.04])}, InvalidValueError, "knot_times"),
        ({"knot_times": np.array([0.01, 0.02, 0.03, 0.04, 0.05])}, InvalidValueError, "knot_times"),
        ({"knot_times": np.array([0.0, 0.01, np.nan, 0.03, 0.04])}, InvalidValueError, "knot_times"),
        ({"joint_knots": np.full((2, 5, 2), np.nan)}, InvalidValueError, "joint_knots"),
        ({"rope_q0": np.zeros((2, 17))}, ShapeError, "rope_q0"),
        ({"rope_q0": np.zeros((3, 18))}, ShapeError, "rope_q0"),
        ({"rope_qd0": np.zeros(18)}, ShapeError, "rope_qd0"),
        ({"rope_q0": np.full((2, 18), np.inf)}, InvalidValueError, "rope_q0"),
        ({"duration": 0.0405}, InvalidValueError, "duration"),
        ({"dt": 0.0}, InvalidValueError, "dt"),
        ({"record_every": 7}, InvalidValueError, "record_every"),
    ],
)
def test_simulate_joints_bad_inputs(raises_naming, change, exc, name):
    kt, jk = _knots()
    args = {"knot_times": kt, "joint_knots": jk, **change}
    with raises_naming(exc, name):
        sim.simulate_joints(args.pop("knot_times"), args.pop("joint_knots"), **args)


@pytest.mark.parametrize(
    ("change", "exc", "name"),
    [
        ({"torque_knots": np.zeros((2, 4, 2))}, ShapeError, "torque_knots"),
        ({"q0": np.zeros((2, 18))}, ShapeError, "q0"),
        ({"qd0": np.zeros((1, 20))}, ShapeError, "qd0"),
        ({"q0": np.full((2, 20), np.nan)}, InvalidValueError, "q0"),
        ({"torque_knots": np.full((2, 5, 2), np.inf)}, InvalidValueError, "torque_knots"),
    ],
)
def test_simulate_torques_bad_inputs(raises_naming, change, exc, name):
    kt, tk = _knots()
    args = {"knot_times": kt, "torque_knots": tk, **change}
    with raises_naming(exc, name):
        sim.simulate_torques(args.pop("knot_times"), args.pop("torque_knots"), **args)


def test_duration_none_needs_a_positive_last_knot(raises_naming):
    with raises_naming(InvalidValueError, "duration"):
        sim.simulate_joints(np.array([0.0]), np.zeros((1, 1, 2)))


@pytest.mark.parametrize(
    ("fn", "args", "exc", "name"),
    [
        (sim.tip_pose, (np.zeros(20),), ShapeError, "q"),
        (sim.tip_pose, (np.zeros((2, 19)),), ShapeError, "q"),
        (sim.tip_pose, (np.full((2, 20), np.nan),), InvalidValueError, "q"),
        (sim.mass_matrix, (np.zeros((2, 21)),), ShapeError, "q"),
        (sim.energy, (np.zeros((2, 20)), np.zeros((3, 20))), ShapeError, "qd"),
        (sim.energy, (np.zeros((2, 20)), np.full((2, 20), np.inf)), InvalidValueError, "qd"),
        (sim.theta_joint_path, (np.zeros((1, 2, 4)), np.zeros((2, 2))), ShapeError, "times"),
        (sim.theta_joint_path, (np.zeros((1, 3, 4)), np.zeros(3)), ShapeError, "theta"),
    ],
)
def test_configuration_bad_inputs(raises_naming, fn, args, exc, name):
    with raises_naming(exc, name):
        fn(*args)


# ---------------------------------------------------------------------------------------------
# determinism and threads
# ---------------------------------------------------------------------------------------------

FIELDS = ("t", "q", "qd", "torque", "points", "points_vel", "ok")


def _assert_same(a: sim.Rollout, b: sim.Rollout) -> None:
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert a.status == b.status


def test_deterministic_and_thread_independent(rng):
    theta = _theta(rng, 6)
    a = sim.simulate(theta, duration=0.1, threads=1)
    b = sim.simulate(theta, duration=0.1, threads=1)
    c = sim.simulate(theta, duration=0.1, threads=2)
    d = sim.simulate(theta, duration=0.1)
    _assert_same(a, b)
    _assert_same(a, c)
    _assert_same(a, d)


def test_both_kernels_give_the_same_bits(rng, model):
    # A ragged batch (not a multiple of any lane count) on both paths, θ-driven, joint-driven
    # from per-sample rope states and torque-driven from per-sample states, on 1 and 2 threads.
    theta = _theta(rng, 7)
    kt = np.array([0.0, 0.05, 0.1])
    jk = rng.uniform(-0.5, 0.5, (7, 3, 2))
    jk[:, 0] = 0.0
    tk = rng.uniform(-10.0, 10.0, (7, 3, 2))
    x0 = np.zeros((7, 20))
    x0[:, 0] = np.linspace(0.0, 0.6, 7)
    q0 = np.zeros((7, 18))
    q0[:, 0] = np.linspace(0.0, 0.3, 7)
    for threads in (1, 2):
        runs = {k: sim.simulate(theta, duration=0.1, threads=threads, kernels=k) for k in sim.KERNELS}
        _assert_same(runs["generic"], runs["batch"])
        _assert_same(runs["generic"], runs["auto"])
        joints = {k: sim.simulate_joints(kt, jk, model, rope_q0=q0, threads=threads, kernels=k)
                  for k in ("generic", "batch")}
        _assert_same(joints["generic"], joints["batch"])
        torques = {k: sim.simulate_torques(kt, tk, model, q0=x0, threads=threads, kernels=k)
                   for k in sim.KERNELS}
        _assert_same(torques["generic"], torques["batch"])
        _assert_same(torques["generic"], torques["auto"])


def test_bad_kernels_are_named(raises_naming, model):
    theta = np.zeros((2, 2, 4))
    with raises_naming(InvalidValueError, "kernels", "'auto', 'generic' or 'batch'", "'fast'"):
        sim.simulate(theta, kernels="fast")
    with raises_naming(TypeError, "kernels"):
        sim.simulate(theta, kernels=1)
    full = model.to_dict()["joints"]
    big = sim.WhipModel(joints=[full[0]] + [{**full[1], "link_length": 0.05}] * 8)
    with raises_naming(InvalidValueError, "kernels", "9 joints", "'batch'"):
        sim.simulate(np.zeros((1, 9, 4)), big, duration=0.01, kernels="batch")


def test_both_kernels_give_the_same_bits_on_different_ropes(rng, model):
    # Each lane of the batch path on its own sample's rope.
    theta = _theta(rng, 6)
    base = [model.to_dict()["rope"][p] for p in sim.ROPE_PARAMS]
    ropes = np.array(base) * rng.uniform(0.8, 1.25, (6, 4))
    runs = {k: sim.simulate(theta, duration=0.1, ropes=ropes, kernels=k) for k in sim.KERNELS}
    _assert_same(runs["generic"], runs["batch"])
    _assert_same(runs["generic"], runs["auto"])


def test_both_kernels_give_the_same_jacobian_bits(rng, model):
    # Exact d tip(T)/dθ and d tip(T)/d knots of a ragged batch of different ropes on both paths,
    # on 1 and 2 threads: the tangents on the batch path are each sample's generic bits.
    theta = _theta(rng, 5)
    base = [model.to_dict()["rope"][p] for p in sim.ROPE_PARAMS]
    ropes = np.array(base) * rng.uniform(0.8, 1.25, (5, 4))
    kt = np.array([0.0, 0.05, 0.1])
    jk = rng.uniform(-0.5, 0.5, (5, 3, 2))
    jk[:, 0] = 0.0
    for threads in (1, 2):
        runs = {k: sim.rollout_jacobian(theta, duration=0.1, ropes=ropes, threads=threads, kernels=k) for k in sim.KERNELS}
        joints = {k: sim.rollout_jacobian_joints(kt, jk, model, threads=threads, kernels=k) for k in sim.KERNELS}
        for k in ("batch", "auto"):
            for got, want in zip((*runs[k], *joints[k]), (*runs["generic"], *joints["generic"]), strict=True):
                assert got.tobytes() == want.tobytes(), k
    with pytest.raises(InvalidValueError, match="kernels"):
        sim.rollout_jacobian(theta, duration=0.1, kernels="fast")


def test_samples_are_independent_of_the_batch(rng):
    theta = _theta(rng, 4)
    whole = sim.simulate(theta, duration=0.1, threads=2)
    alone = sim.simulate(theta[2:3], duration=0.1, threads=1)
    np.testing.assert_array_equal(whole.q[2:3], alone.q)
    np.testing.assert_array_equal(whole.points[2:3], alone.points)


def test_gil_is_released_during_simulate(rng):
    """A Python thread keeps running while the main thread is inside a long simulate call."""
    stamps: list[float] = []
    stop = threading.Event()

    def spin() -> None:
        n = 0
        while not stop.is_set():
            n += 1
            if n % 1000 == 0:
                stamps.append(time.perf_counter())

    theta = _theta(rng, 16)
    worker = threading.Thread(target=spin, daemon=True)
    worker.start()
    try:
        time.sleep(0.05)
        t0 = time.perf_counter()
        r = sim.simulate(theta, duration=0.5, threads=1)
        t1 = time.perf_counter()
    finally:
        stop.set()
        worker.join()
    assert r.ok.all()
    elapsed = t1 - t0
    assert elapsed > 0.05, f"simulate took only {elapsed:.3f} s; the test needs a longer call"
    # Count progress strictly inside the call, away from its ends (where the GIL changes hands
    # in any case). With the GIL held for the whole call there would be none at all.
    lo, hi = t0 + 0.1 * elapsed, t1 - 0.1 * elapsed
    inside = sum(lo < s < hi for s in stamps)
    assert inside >= 20, f"the other thread advanced {inside * 1000} steps during a {elapsed:.2f} s call"


def test_the_type_stubs_match_the_native_module(tmp_path):
    """``_gvs.pyi`` documents every native signature; mypy's stubtest compares it with the built
    module (names, parameters, defaults, classes), so the stubs cannot drift from the code."""
    done = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "didp._gvs"], capture_output=True, text=True, cwd=tmp_path, timeout=600
    )
    assert done.returncode == 0, done.stdout + done.stderr


_FORK_SCRIPT = """
import multiprocessing as mp
import sys

from didp import sim

theta = sim.sample_theta(4, rng=0)
parent = sim.simulate(theta, duration=0.05)  # starts the default thread pool in the parent


def child(queue):
    queue.put(sim.simulate(theta, duration=0.05).tip[:, -1].tolist())


ctx = mp.get_context("fork")
queue = ctx.Queue()
worker = ctx.Process(target=child, args=(queue,))
worker.start()
worker.join(60)
if worker.is_alive():
    worker.kill()
    sys.exit("the forked child hung in simulate")
if queue.get(timeout=5) != parent.tip[:, -1].tolist():
    sys.exit("the forked child computed other tips")
"""


@pytest.mark.skipif(sys.platform == "win32", reason="fork() is POSIX-only")
def test_a_forked_child_can_simulate():
    """A process forked after the parent simulated (a multiprocessing or DataLoader worker on
    Linux) simulates too. rayon's global pool would hang there: its threads are not forked."""
    done = subprocess.run([sys.executable, "-c", _FORK_SCRIPT], capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr


# ---------------------------------------------------------------------------------------------
# physics-level consistency through the bindings
# ---------------------------------------------------------------------------------------------


def test_simulate_joints_reproduces_simulate(rng, model):
    theta = _theta(rng, 3)
    r = sim.simulate(theta, model, dt=DT, duration=0.5, record_every=1)
    assert r.ok.all()
    r2 = sim.simulate_joints(r.t, r.q[:, :, :2], model, dt=DT)  # duration: the last knot, 0.5 s
    assert r2.n_frames == r.n_frames and r2.ok.all()
    err = np.linalg.norm(r2.tip_final - r.tip_final, axis=-1)
    assert err.max() <= 1e-3, f"tip(T) differs by {err.max() * 1e3:.3f} mm"
    # the joints follow the knots (the spline interpolates them)
    np.testing.assert_allclose(r2.q[:, :, :2], r.q[:, :, :2], atol=1e-9)


def test_simulate_joints_rope_initial_state(model):
    kt, jk = _knots(b=2, k=3, t_end=0.02)
    q0 = np.zeros((2, 18))
    q0[1, 0] = 0.2
    r = sim.simulate_joints(kt, jk, model, rope_q0=q0, rope_qd0=np.zeros((2, 18)))
    np.testing.assert_array_equal(r.q[:, 0, 2:], q0)
    np.testing.assert_allclose(r.q[0], 0.0, atol=1e-12)  # at rest, hanging: stays put
    assert np.abs(r.q[1, -1, 2:] - q0[1]).max() > 0  # a bent rope moves


def test_divergence_is_reported_per_sample(model):
    tiny = sim.WhipModel(limits={"max_abs_q": 1e-3})
    theta = np.zeros((3, 2, 4))
    theta[1] = [[2.0, -1.0, 1.5, 0.5], [-1.0, 0.5, -0.5, 0.2]]
    theta[2] = 0.5 * theta[1]
    r = sim.simulate(theta, tiny, duration=0.2, record_every=10)
    assert r.ok.tolist() == [True, False, False]
    assert r.status[0] == "ok"
    for i in (1, 2):
        assert "diverged" in r.status[i]
        m = re.search(r"t = ([0-9.]+) s", r.status[i])
        assert m, r.status[i]
        t_div = float(m.group(1))
        after = r.t > t_div + 1e-9
        before = r.t < t_div - 1e-3
        assert after.any() and before.any()
        assert np.isnan(r.q[i, after]).all() and np.isnan(r.points[i, after]).all()
        assert np.isfinite(r.q[i, before]).all() and np.isfinite(r.points[i, before]).all()
    assert np.isfinite(r.q[0]).all()
    assert r.diverged.tolist() == [False, True, True]
    # the default limits let the same motion through
    assert sim.simulate(theta, model, duration=0.2, record_every=10).ok.all()


def test_energy_of_a_swinging_rope_decays_with_damping(model):
    """Joints held at 0, the rope released bent: damped → the energy never rises (beyond RK4 error)."""
    kt = np.array([0.0, 0.2])
    q0 = np.zeros((1, 18))
    q0[0, 0] = 0.3
    r = sim.simulate_joints(kt, np.zeros((1, 2, 2)), model, rope_q0=q0, record_every=20)
    e = sim.energy(r.q[0], r.qd[0], model)
    assert np.isfinite(e).all()
    assert e[-1] < e[0]
    assert (np.diff(e) <= 1e-9 * abs(e[0]) + 1e-12).all(), np.diff(e)


def test_sample_theta_distribution():
    th = sim.sample_theta(4000, 0)
    assert th.shape == (4000, 2, 4)
    assert th[:, 0].min() >= -math.pi and th[:, 0].max() <= math.pi
    assert th[:, 1].min() >= -math.pi / 2 and th[:, 1].max() <= math.pi / 4
    assert th[:, 0].min() < -3.0 and th[:, 0].max() > 3.0
    assert th[:, 1].min() < -1.5 and th[:, 1].max() > 0.7
    np.testing.assert_array_equal(sim.sample_theta(5, 1), sim.sample_theta(5, np.random.default_rng(1)))


def test_model_json_is_canonical(model):
    text = model.to_json()
    assert json.loads(text) == model.to_dict()
    assert sim.WhipModel.from_dict(json.loads(text)).to_json() == text


def test_arm_points_end_where_the_rope_starts(rng, model, raises_naming):
    """The drawn arm (base, elbow, link-2 tip) ends at the rope's first material point."""
    theta = sim.sample_theta(2, rng)
    r = sim.simulate(theta, model, duration=0.2, record_every=50)
    q = r.q.reshape(-1, model.ndof)
    arm = sim.arm_points(q, model)
    assert arm.shape == (q.shape[0], model.n_joints + 1, 3)
    np.testing.assert_array_equal(arm[:, 0], 0.0)
    np.testing.assert_allclose(np.linalg.norm(arm[:, 1] - arm[:, 0], axis=1), 0.3, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(arm[:, 2] - arm[:, 1], axis=1), 0.4, atol=1e-14)
    np.testing.assert_allclose(arm[:, -1], r.points.reshape(-1, model.n_points, 3)[:, 0], atol=1e-14)
    with raises_naming(ShapeError, "q"):
        sim.arm_points(np.zeros((2, 19)), model)
