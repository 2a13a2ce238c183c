"""Rope families and throws on a hidden rope (didp.ropes, didp.throws; docs/ropes.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from didp import sim
from didp.ropes import (FACTOR_RANGE, LENGTH_RANGE_M, MAX_DAMPING_RATE, damping_rate,
                        nominal_rope, parse_rope_spec, rope_features, sample_ropes)
from didp.throws import ThrowConfig, _ropes_of, identify_ropes, run_throws, throw_metrics

NOMINAL = nominal_rope()


def test_family_ropes_are_in_their_ranges_and_well_posed() -> None:
    ropes = sample_ropes(400, rng=3)
    assert ropes.shape == (400, 4)
    assert np.all((ropes[:, 0] >= LENGTH_RANGE_M[0]) & (ropes[:, 0] <= LENGTH_RANGE_M[1]))
    f = ropes[:, 1:] / NOMINAL[1:]
    assert np.all((f >= FACTOR_RANGE[0]) & (f <= FACTOR_RANGE[1]))
    assert np.all(damping_rate(ropes) <= MAX_DAMPING_RATE)
    assert damping_rate(ropes).max() > 0.8 * MAX_DAMPING_RATE  # the bound is what cuts
    np.testing.assert_array_equal(ropes, sample_ropes(400, rng=3))


def test_rope_specs_parse_or_name_the_argument(tmp_path: Path) -> None:
    h = parse_rope_spec("density=1.2,youngs_modulus=0.7,damping=1.5", 3)
    np.testing.assert_allclose(h.ropes, np.tile(NOMINAL * [1.0, 1.2, 0.7, 1.5], (3, 1)))
    r = parse_rope_spec("random", 5, seed=2)
    np.testing.assert_array_equal(r.ropes, parse_rope_spec("random", 5, seed=2).ropes)
    assert not np.array_equal(r.ropes, parse_rope_spec("random", 5, seed=3).ropes)
    model = tmp_path / "thick.json"
    model.write_text(sim.WhipModel(rope={"radius": 0.012}).to_json())
    m = parse_rope_spec(str(model), 2)
    assert m.ropes is None and m.model.to_dict()["rope"]["radius"] == 0.012
    for bad, message in (("densty=1.2", "NAME=FACTOR with NAME one of"),
                         ("density=-1", "a finite factor > 0 for density"),
                         ("density=abc", "a finite factor > 0 for density"),
                         ("", "expected 'random'"),
                         (str(tmp_path / "missing.json"), "a readable model JSON file"),
                         ("length=0.8,damping=2", "damping rate η / (ρ L²) is at most 2")):
        with pytest.raises(ValueError, match="--true-rope"):
            parse_rope_spec(bad, 2)
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
            parse_rope_spec(bad, 2)


def test_with_prescribed_joints_only_length_and_the_ratios_to_density_show() -> None:
    # ρ, E and η scaled together leave the rope's equations (joints prescribed) unchanged.
    theta = sim.sample_theta(2, rng=4)
    a = NOMINAL * [0.9, 1.0, 1.3, 0.8]
    b = a * [1.0, 1.7, 1.7, 1.7]
    ta = sim.simulate(theta, record_every=50, ropes=np.tile(a, (2, 1))).tip
    tb = sim.simulate(theta, record_every=50, ropes=np.tile(b, (2, 1))).tip
    np.testing.assert_allclose(ta, tb, rtol=0, atol=1e-12)


def test_identification_recovers_length_and_the_ratios_from_noiseless_throws() -> None:
    true = np.array([NOMINAL * [1.1, 0.8, 1.4, 1.3], NOMINAL * [0.9, 1.5, 0.7, 1.2]])
    thetas = [sim.sample_theta(2, rng=k) for k in (7, 8)]
    paths = [sim.simulate(th, record_every=10, ropes=true).tip for th in thetas]
    z = identify_ropes(np.zeros((2, 3)), thetas, paths, [np.ones(2, bool)] * 2,
                       sim.default_model(), iters=8, threads=1)
    want = np.column_stack([np.log(true[:, 0] / NOMINAL[0]),
                            np.log(true[:, 2] / true[:, 1] * NOMINAL[1] / NOMINAL[2]),
                            np.log(true[:, 3] / true[:, 1] * NOMINAL[1] / NOMINAL[3])])
    np.testing.assert_allclose(z, want, rtol=0, atol=1e-6)


def test_one_throw_identifies_ropes_at_the_corners_of_the_family() -> None:
    # Far from the nominal rope the path is far from linear in z: each goal iterates until its
    # fit has converged, and the single throw determines L, E/ρ, η/ρ.
    true = np.array([NOMINAL * f for f in ([0.8, 2.0, 0.5, 0.5], [1.2, 0.5, 2.0, 1.4],
                                           [1.2, 2.0, 0.5, 2.0], [0.8, 0.5, 2.0, 0.5])])
    assert (damping_rate(true) <= MAX_DAMPING_RATE).all()
    theta = sim.sample_theta(4, rng=11)
    path = sim.simulate(theta, record_every=10, ropes=true).tip
    z = identify_ropes(np.zeros((4, 3)), [theta], [path], [np.ones(4, bool)],
                       sim.default_model(), iters=ThrowConfig().identify_iters, threads=1)
    fitted = _ropes_of(z, NOMINAL)
    np.testing.assert_allclose(rope_features(fitted), rope_features(true), rtol=0, atol=1e-6)


@pytest.fixture(scope="module")
def hidden_case() -> tuple[np.ndarray, np.ndarray, object]:
    """Goals reachable on a hidden rope (its own θ*), the nominal plan from θ* perturbed."""
    hidden = parse_rope_spec("length=1.1,density=1.2,youngs_modulus=0.7,damping=1.5", 3)
    target = sim.sample_theta(3, rng=21)
    goals = sim.simulate(target, record_every=500, ropes=hidden.ropes).tip[:, -1]
    rng = np.random.default_rng(0)
    lo, hi = np.array(sim.THETA_LOW)[:, None], np.array(sim.THETA_HIGH)[:, None]
    plan = np.clip(target + rng.normal(scale=0.02, size=target.shape), lo, hi)
    return goals, plan, hidden


@pytest.mark.parametrize("method", ["ilc", "secant", "identify"])
def test_throws_never_lose_the_best_and_identification_hits(hidden_case, method: str) -> None:
    goals, plan, hidden = hidden_case
    cfg = ThrowConfig(method=method, throws=3, threads=1)
    res = run_throws(goals, plan, hidden, cfg)
    d = np.stack([res.true_distance(k, goals) for k in range(1, 4)], axis=1)
    assert np.all(np.diff(d, axis=1) <= 0)  # noiseless: the best of more throws is no worse
    assert res.thrown[:, 0].all()
    m = throw_metrics(goals, res, sim.simulate(plan, record_every=500).tip[:, -1], hidden, cfg)
    assert [e["throws"] for e in m["by_throw"]] == [0, 1, 2, 3]
    if method == "identify":  # the fitted rope is the hidden one: the plan lands
        assert np.all(d[:, -1] < 2e-3), d
        err = m["by_throw"][3]["identification_error"]
        assert max(err.values()) < 1e-4, err


def test_noise_is_seeded_and_done_goals_are_not_thrown_again(hidden_case) -> None:
    goals, plan, hidden = hidden_case
    cfg = ThrowConfig(method="identify", throws=4, obs_noise=2e-3, seed=1, threads=1)
    a, b = run_throws(goals, plan, hidden, cfg), run_throws(goals, plan, hidden, cfg)
    np.testing.assert_array_equal(a.observed, b.observed)
    seen_error = a.observed[:, 0, -1] - a.true_tip[:, 0]
    assert 0 < np.abs(seen_error).max() < 10e-3
    quiet = run_throws(goals, plan, hidden, ThrowConfig(method="identify", throws=4, threads=1))
    assert not quiet.thrown[:, -1].any()  # all within the tolerance: no further throws


def test_eval_runs_the_protocol_from_the_command_line(dataset: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture) -> None:
    from didp import eval as didp_eval

    out = tmp_path / "t"
    assert didp_eval.main(["--data", str(dataset), "--policy", "secant", "--true-rope",
                           "density=1.2,damping=1.5", "--throws", "2", "--n-goals", "2",
                           "--threads", "1", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert [e["throws"] for e in m["by_throw"]] == [0, 1, 2]
    assert m["hidden_rope"]["spec"] == "density=1.2,damping=1.5"
    assert (out / "results.parquet").is_file() and (out / "paths.safetensors").is_file()
    from didp import bench

    capsys.readouterr()
    assert bench.main(["throws", str(out), "--figure", str(tmp_path / "f.png")]) == 0
    assert "| 0 (nominal plan, nominal model) |" in capsys.readouterr().out
    assert (tmp_path / "f.png").stat().st_size > 0
    assert bench.main(["ropes", "--n-ropes", "3", "--n-theta", "1", "--threads", "1"]) == 0
    assert "within the family's bound" in capsys.readouterr().out
    # the nominal plan of an earlier nearest+refine evaluation is the same plan
    common = ["--data", str(dataset), "--n-goals", "2", "--threads", "1", "--no-figures"]
    assert didp_eval.main(common + ["--policy", "nearest+refine", "--out", str(tmp_path / "nn")]) == 0
    assert didp_eval.main(common + ["--policy", "secant", "--true-rope", "density=1.2,damping=1.5",
                                    "--throws", "2", "--nominal-plan", str(tmp_path / "nn"),
                                    "--out", str(tmp_path / "t2")]) == 0
    again = json.loads((tmp_path / "t2" / "metrics.json").read_text())
    assert again["by_throw"][1:] == [{**e, "planning_seconds_per_goal": f["planning_seconds_per_goal"]}
                                     for e, f in zip(m["by_throw"][1:], again["by_throw"][1:])]
    capsys.readouterr()
    assert didp_eval.main(common + ["--policy", "ilc", "--true-rope", "random", "--nominal-plan",
                                    str(out), "--out", str(tmp_path / "bad")]) == 2
    assert "--nominal-plan: expected a nearest+refine evaluation of these 2 goals (or of more, " \
           "these first), got --policy secant" in capsys.readouterr().err
    assert didp_eval.main(["--data", str(dataset), "--policy", "identify", "--true-rope",
                           "stiffness=2", "--n-goals", "2", "--out", str(tmp_path / "x")]) == 2
    assert "--true-rope: expected comma-separated NAME=FACTOR" in capsys.readouterr().err
    assert didp_eval.main(["--data", str(dataset), "--policy", "nearest", "--true-rope",
                           "random", "--n-goals", "2", "--out", str(tmp_path / "y")]) == 2
    assert "--true-rope: expected --policy ilc, secant or identify" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
