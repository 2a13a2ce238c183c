"""Ropes per sample: ``ropes=`` on the rollouts and exact derivatives by the rope parameters.

Kept fast: a few samples and horizons of 0.05–0.2 s (the Rust tests of gvs-core check the
derivatives on full-length rollouts and several ropes).
"""

from __future__ import annotations

import numpy as np
import pytest

from didp import InvalidValueError, ShapeError, sim

BASE = (1.0, 1100.0, 1e6, 1e3)  # whip20's rope, in ROPE_PARAMS order
ROPES = np.array([BASE, (0.8, 1400.0, 2e6, 5e2), (1.3, 900.0, 6e5, 0.0)])


def _model_of(row: np.ndarray) -> sim.WhipModel:
    return sim.WhipModel(rope=dict(zip(sim.ROPE_PARAMS, map(float, row))))


def test_rope_params_are_the_rope_keys_in_column_order(model):
    assert sim.ROPE_PARAMS == ("length", "density", "youngs_modulus", "damping")
    rope = model.to_dict()["rope"]
    assert tuple(rope[k] for k in sim.ROPE_PARAMS) == BASE


def test_per_sample_ropes_equal_one_model_per_sample_bit_for_bit(rng):
    theta = sim.sample_theta(3, rng)
    r = sim.simulate(theta, duration=0.1, record_every=10, ropes=ROPES, threads=2)
    assert r.ok.all()
    for b, row in enumerate(ROPES):
        one = sim.simulate(theta[b : b + 1], _model_of(row), duration=0.1, record_every=10, threads=1)
        np.testing.assert_array_equal(r.q[b], one.q[0])
        np.testing.assert_array_equal(r.points[b], one.points[0])
    # Row 0 is whip20's own rope: the same bits as no ropes at all.
    np.testing.assert_array_equal(r.q[0], sim.simulate(theta[:1], duration=0.1, record_every=10).q[0])
    # The lighter, stiffer, shorter rope moves differently.
    assert not np.array_equal(r.tip[1], sim.simulate(theta[1:2], duration=0.1, record_every=10).tip[0])


def test_joint_paths_and_theta_jacobians_take_ropes_too(rng):
    theta = sim.sample_theta(3, rng)
    knots = np.linspace(0.0, 0.1, 6)
    joints = sim.theta_joint_path(theta, knots, duration=0.1)[..., 0]  # (B, K, m) angles
    r = sim.simulate_joints(knots, joints, ropes=ROPES, record_every=10)
    tip, jac = sim.rollout_jacobian(theta, duration=0.05, ropes=ROPES)
    for b, row in enumerate(ROPES):
        m = _model_of(row)
        np.testing.assert_array_equal(r.q[b], sim.simulate_joints(knots, joints[b : b + 1], m, record_every=10).q[0])
        t1, j1 = sim.rollout_jacobian(theta[b : b + 1], m, duration=0.05)
        np.testing.assert_array_equal(tip[b], t1[0])
        np.testing.assert_array_equal(jac[b], j1[0])


def test_torques_and_knot_jacobians_take_ropes_too(rng):
    knots = np.linspace(0.0, 0.05, 4)
    torques = rng.normal(0.0, 2.0, (3, 4, 2))
    r = sim.simulate_torques(knots, torques, ropes=ROPES, record_every=10)
    joints = rng.normal(0.0, 0.3, (3, 4, 2))
    joints[:, 0] = 0.0
    tip, jac = sim.rollout_jacobian_joints(knots, joints, ropes=ROPES)
    path, dpath = sim.rope_jacobian_joints(knots, joints, ropes=ROPES, record_every=25)
    assert path.shape == (3, 3, 3) and dpath.shape == (3, 3, 3, 4)
    np.testing.assert_array_equal(path, sim.simulate_joints(knots, joints, ropes=ROPES, record_every=25).tip)
    for b, row in enumerate(ROPES):
        m = _model_of(row)
        np.testing.assert_array_equal(r.q[b], sim.simulate_torques(knots, torques[b : b + 1], m, record_every=10).q[0])
        t1, j1 = sim.rollout_jacobian_joints(knots, joints[b : b + 1], m)
        np.testing.assert_array_equal(jac[b], j1[0])
        np.testing.assert_array_equal(dpath[b], sim.rope_jacobian_joints(knots, joints[b : b + 1], m, record_every=25)[1][0])


def test_rope_jacobian_shapes_values_and_threads(rng):
    theta = sim.sample_theta(3, rng)
    tip, jac = sim.rope_jacobian(theta, ropes=ROPES, duration=0.1, record_every=20, threads=1)
    assert tip.shape == (3, 6, 3) and jac.shape == (3, 6, 3, 4)
    r = sim.simulate(theta, ropes=ROPES, duration=0.1, record_every=20)
    np.testing.assert_array_equal(tip, r.tip)
    tip2, jac2 = sim.rope_jacobian(theta, ropes=ROPES, duration=0.1, record_every=20, threads=2)
    np.testing.assert_array_equal(jac, jac2)
    np.testing.assert_array_equal(tip, tip2)
    # At t = 0 the rope hangs at rest whatever its parameters, but its tip sits L below the arm.
    np.testing.assert_array_equal(jac[:, 0, :, 1:], 0.0)
    np.testing.assert_allclose(jac[:, 0, 2, 0], -ROPES[:, 0], rtol=1e-14)
    # Only E/ρ, η/ρ and L matter with prescribed joints; the undamped rope has no η column.
    assert np.abs(jac[..., 1:].sum(-1)).max() < 1e-11 * np.abs(jac[..., 1]).max()
    np.testing.assert_array_equal(jac[2, ..., 3], 0.0)


def test_rope_jacobian_matches_finite_differences(rng):
    # h = 1e-4 in log p: the centred differences' truncation error (∝ h²) is ≈ 1e-7 of a
    # column there and their rounding error (∝ 1/h) ≈ 1e-9 (crates/gvs-core/tests/ropes.rs).
    theta = sim.sample_theta(1, rng)
    row = ROPES[1]
    _, jac = sim.rope_jacobian(theta, ropes=row[None], duration=0.2, record_every=50)
    h = 1e-4
    for k, name in enumerate(sim.ROPE_PARAMS):
        up, down = row.copy(), row.copy()
        up[k] *= np.exp(h)
        down[k] *= np.exp(-h)
        tips = sim.simulate(np.repeat(theta, 2, axis=0), ropes=np.stack([up, down]), duration=0.2, record_every=50).tip
        fd = (tips[0] - tips[1]) / (2 * h)
        err = np.linalg.norm(jac[0, ..., k] - fd) / np.linalg.norm(fd)
        assert err < 1e-6, f"d tip / d log {name}: relative error {err:.2e}"


def test_ropes_errors_name_the_argument_expected_and_given(raises_naming):
    theta = np.zeros((3, 2, 4))
    with raises_naming(ShapeError, "ropes", "(B, 4)", "B = 3", "(2, 4)"):
        sim.simulate(theta, duration=0.01, ropes=ROPES[:2])
    with raises_naming(ShapeError, "ropes", "(B, 4)", "(4,)"):
        sim.rope_jacobian(theta, duration=0.01, ropes=ROPES[0])
    bad = ROPES.copy()
    bad[1, 1] = -1.0
    with raises_naming(InvalidValueError, "ropes[1].density", "a finite positive number", "-1"):
        sim.simulate(theta, duration=0.01, ropes=bad)
    bad = ROPES.copy()
    bad[2, 0] = np.nan
    with raises_naming(InvalidValueError, "ropes[2].length", "NaN"):
        sim.rope_jacobian(theta, duration=0.01, ropes=bad)
    bad = ROPES.copy()
    bad[0, 3] = -5.0
    with raises_naming(InvalidValueError, "ropes[0].damping", "≥ 0", "-5"):
        sim.rollout_jacobian(theta, duration=0.01, ropes=bad)
    with raises_naming(InvalidValueError, "ropes[0].youngs_modulus"):
        sim.simulate_joints([0.0, 0.01], np.zeros((3, 2, 2)), ropes=ROPES * [1, 1, 0, 1])
    with pytest.raises(TypeError, match="ropes"):
        sim.simulate(theta, duration=0.01, ropes=[["a"] * 4] * 3)
