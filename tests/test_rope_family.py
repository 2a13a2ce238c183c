"""Datasets of many ropes and the policies told the rope (`--preset ropes`; docs/ropes.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from safetensors.numpy import load_file

from didp import datagen, sim
from didp.config import DatagenConfig
from didp.data import WhipDataset
from didp.refine import nearest_thetas
from didp.ropes import (FACTOR_RANGE, FEATURE_SCALE_M, LENGTH_RANGE_M, MAX_DAMPING_RATE,
                        damping_rate, nominal_rope, rope_features, rope_key, tip_sensitivity)

NOMINAL = nominal_rope()


# --------------------------------------------------------------------------------------------------
# the dataset
# --------------------------------------------------------------------------------------------------


def test_each_trajectory_is_its_theta_on_its_own_family_rope(rope_dataset: Path) -> None:
    ds = WhipDataset(rope_dataset, split="all")
    ropes = ds.ropes()
    assert ds.has_ropes and ropes.shape == (90, 4)
    np.testing.assert_array_equal(ropes, ds.array("rope"))  # index columns = the shards' array
    assert len(np.unique(ropes[:, 0])) == 90  # one rope per trajectory
    assert ((ropes[:, 0] >= LENGTH_RANGE_M[0]) & (ropes[:, 0] <= LENGTH_RANGE_M[1])).all()
    f = ropes[:, 1:] / NOMINAL[1:]
    assert ((f >= FACTOR_RANGE[0]) & (f <= FACTOR_RANGE[1])).all()
    assert (damping_rate(ropes) <= MAX_DAMPING_RATE).all()
    # the goal is exactly the tip that re-simulating θ on the trajectory's rope gives
    r = sim.simulate(ds.thetas()[:12], record_every=500, threads=1, ropes=ropes[:12])
    np.testing.assert_array_equal(r.tip[:, -1], ds.goals()[:12])
    on_nominal = sim.simulate(ds.thetas()[:12], record_every=500, threads=1)
    assert np.linalg.norm(on_nominal.tip[:, -1] - ds.goals()[:12], axis=1).max() > 1e-2
    assert ds[0]["rope"].shape == (4,)


def test_the_readers_rope_names_are_the_simulators() -> None:
    from didp import data

    assert data.ROPE_PARAMS == sim.ROPE_PARAMS
    assert data.ROPE_COLUMNS == tuple(f"rope_{k}" for k in sim.ROPE_PARAMS)


def test_rope_dataset_verifies_resumes_and_says_so(rope_dataset: Path, tmp_path: Path) -> None:
    assert datagen.verify(rope_dataset) == []
    meta = json.loads((rope_dataset / "meta.json").read_text())
    assert meta["config"]["ropes"] is True and meta["rope_family"]["length_m"] == [0.8, 1.2]
    assert meta["arrays"]["rope"]["shape"] == ["n", 4]
    card = (rope_dataset / "README.md").read_text()
    assert "--preset ropes" in card and "Every trajectory has its own rope" in card
    # the same dataset on two threads and after an interruption: the same bytes
    cfg = DatagenConfig(preset="ropes", n=90, n_test=30, shard_size=30, seed=2, ropes=True,
                        threads=2)
    again = tmp_path / "again"
    datagen.generate(again, cfg, progress=False, shards=range(0, 1))
    datagen.generate(again, cfg, progress=False, resume=True)
    for name in ("index.parquet", "shards/shard-00001.safetensors", "README.md"):
        assert (again / name).read_bytes() == (rope_dataset / name).read_bytes()
    # a one-rope run never continues a rope-family dataset of the same sizes
    with pytest.raises(datagen.DatagenError, match="ropes: True on disk, None requested"):
        datagen.generate(again, DatagenConfig(preset="ropes", n=90, n_test=30, shard_size=30,
                                              seed=2), progress=False, resume=True)


def test_one_rope_datasets_keep_their_meta_and_report_the_models_rope(dataset: Path) -> None:
    meta = json.loads((dataset / "meta.json").read_text())
    assert "ropes" not in meta["config"] and "rope_family" not in meta
    assert "rope" not in meta["arrays"]
    ds = WhipDataset(dataset, split="test")
    assert not ds.has_ropes
    np.testing.assert_array_equal(ds.ropes(), np.tile(NOMINAL, (len(ds), 1)))
    with pytest.raises(ValueError, match="in rope-family datasets only: --preset ropes"):
        ds.array("rope")
    with pytest.raises(ValueError, match="ropes: expected a bool, got 1"):
        DatagenConfig(ropes=1)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------------
# nearest by goal and rope
# --------------------------------------------------------------------------------------------------


def test_nearest_weighs_the_rope_by_how_far_it_moves_the_tip(raises_naming) -> None:
    goal = np.array([[0.5, 0.2, -0.3]])
    longer = NOMINAL * np.array([1.05, 1, 1, 1])  # 5 % longer: ~0.1 m at the tip
    train_goals = np.array([[0.5, 0.2, -0.3], [0.5, 0.2, -0.35]])
    train_thetas = np.arange(16, dtype=float).reshape(2, 2, 4)
    train_ropes = np.stack([longer, NOMINAL])
    # by goal alone the first is nearest; with the goal's rope the second (5 cm off, same rope)
    assert nearest_thetas(goal, train_goals, train_thetas)[0, 0, 0, 0] == 0
    told = nearest_thetas(goal, train_goals, train_thetas, ropes=NOMINAL[None],
                          train_ropes=train_ropes)
    assert told[0, 0, 0, 0] == 8
    # density alone does not move a tip whose joints are prescribed: it is not in the key
    heavier = NOMINAL * np.array([1, 2, 2, 2])
    np.testing.assert_allclose(rope_key(heavier[None]), rope_key(NOMINAL[None]), atol=1e-15)
    with raises_naming(ValueError, "ropes, train_ropes: expected both"):
        nearest_thetas(goal, train_goals, train_thetas, ropes=NOMINAL[None])
    with raises_naming(ValueError, "train_ropes: expected shape (2, 4)", "(2, 3)"):
        nearest_thetas(goal, train_goals, train_thetas, ropes=NOMINAL[None],
                       train_ropes=train_ropes[:, :3])


def test_feature_scales_are_the_measured_tip_sensitivities(rope_dataset: Path) -> None:
    train = WhipDataset(rope_dataset, split="train")
    median = np.median(tip_sensitivity(train.thetas()[:40], train.ropes()[:40], threads=1),
                       axis=0)
    # the constants come from 256 trajectories of the full dataset; 40 must agree within a factor
    ratio = median / np.asarray(FEATURE_SCALE_M)
    assert ((ratio > 0.5) & (ratio < 2.0)).all(), ratio
    assert median[0] > 10 * median[1] > 10 * median[2] / 2  # length matters most, damping least
    assert rope_features(train.ropes()).shape == (len(train), 3)


# --------------------------------------------------------------------------------------------------
# told the rope: nearest + refine, and DIDP conditioned on the rope
# --------------------------------------------------------------------------------------------------


def test_told_the_rope_plans_and_executes_on_the_goals_own_rope(rope_dataset: Path,
                                                                 tmp_path: Path) -> None:
    from didp import eval as didp_eval

    out = tmp_path / "nn"
    assert didp_eval.main(["--data", str(rope_dataset), "--policy", "nearest+refine",
                           "--n-goals", "6", "--threads", "1", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["settings"]["ropes"] == "own" and m["predicted"] is None
    paths = load_file(str(out / "paths.safetensors"))
    table = pl.read_parquet(out / "results.parquet")
    ropes = WhipDataset(rope_dataset, split="test").ropes()[:6]
    np.testing.assert_array_equal(paths["rope"], ropes)
    np.testing.assert_array_equal(table["rope_length"].to_numpy(), ropes[:, 0])
    replay = sim.simulate(paths["theta"], record_every=500, threads=1, ropes=ropes).tip[:, -1]
    np.testing.assert_array_equal(replay, table.select("tip_x", "tip_y", "tip_z").to_numpy())
    assert m["executed"]["success"]["1cm"] >= 5 / 6
    nominal = tmp_path / "nominal"
    assert didp_eval.main(["--data", str(rope_dataset), "--policy", "nearest", "--rope",
                           "nominal", "--n-goals", "3", "--threads", "1", "--no-figures",
                           "--out", str(nominal)]) == 0
    assert json.loads((nominal / "metrics.json").read_text())["settings"]["ropes"] == "nominal"


def test_rope_conditioned_didp_samples_for_the_rope_it_is_told(rope_dataset: Path,
                                                               dataset: Path, tmp_path_factory,
                                                               raises_naming) -> None:
    from conftest import train_tiny

    from didp import eval as didp_eval
    from didp.policy import Policy
    from didp.train.config import TrainError

    run = train_tiny(rope_dataset, tmp_path_factory, "rope-theta", space="theta",
                     rope_condition=True, steps=20, eval_every=10)
    pol = Policy.load(run)
    assert pol.rope_conditioned and pol.model.config.goal_dim == 6
    goals = WhipDataset(rope_dataset, split="test").goals()[:4]
    ropes = WhipDataset(rope_dataset, split="test").ropes()[:4]
    a = pol.sample(goals, ropes=ropes, seed=1)
    b = pol.sample(goals, ropes=np.tile(NOMINAL, (4, 1)), seed=1)
    assert a.shape == (4, 2, 4) and not np.array_equal(a, b)  # the rope changes the sample
    with raises_naming(ValueError, "ropes: expected the goals' ropes (B, 4)", "got None"):
        pol.sample(goals)
    with raises_naming(ValueError, "ropes: expected shape (4, 4)", "(4, 3)"):
        pol.sample(goals, ropes=ropes[:, :3])
    out = tmp_path_factory.mktemp("ev") / "didp"
    assert didp_eval.main(["--data", str(rope_dataset), "--run", str(run), "--n-goals", "4",
                           "--threads", "1", "--no-figures", "--out", str(out)]) == 0
    theta = load_file(str(out / "paths.safetensors"))["theta"]
    np.testing.assert_array_equal(theta, pol.sample(goals, ropes=ropes, seed=0))
    # a one-rope dataset cannot teach the rope, nor can L_pos use it; a run without it refuses ropes
    with raises_naming(TrainError, "--rope-condition: expected a rope-family dataset"):
        train_tiny(dataset, tmp_path_factory, "no", space="theta", rope_condition=True)
    with raises_naming(TrainError, "--rope-condition: expected --strategy il"):
        train_tiny(rope_dataset, tmp_path_factory, "no2", strategy="il+to", rope_condition=True)
    plain = Policy.load(train_tiny(rope_dataset, tmp_path_factory, "plain", space="theta",
                                   steps=4, eval_every=4))
    with raises_naming(ValueError, "ropes: expected None for a policy trained without"):
        plain.sample(goals, ropes=ropes)


def test_reach_is_each_goals_own_rope_length() -> None:
    import warnings

    from didp.goals import warn_beyond_reach

    goal = np.array([[0.0, 1.8, 0.0]])  # beyond whip20's 1.70 m, within a 1.2 m rope's 1.90 m
    with pytest.warns(UserWarning, match="beyond the reach of the arm and rope \\(1.70 m"):
        warn_beyond_reach(goal)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_beyond_reach(goal, ropes=(NOMINAL * [1.2, 1, 1, 1])[None])
    with pytest.warns(UserWarning, match="\\(1.50 m from the base joint\\)"):
        warn_beyond_reach(goal * 0.9, ropes=(NOMINAL * [0.8, 1, 1, 1])[None])
