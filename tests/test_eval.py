"""Evaluation executed in the simulator (`didp.eval`, `didp.execute`, `didp.metrics`).

Properties: the metrics are right on synthetic outcomes with known distances (diverged goals
fail every threshold), the executed paths written to paths.safetensors replay to the tips in
results.parquet, and an evaluation is deterministic for a seed and independent of the thread
count.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from safetensors.numpy import load_file

from didp import eval as didp_eval
from didp import sim
from didp.execute import execute_joint_paths
from didp.metrics import distance_summary


def test_summary_on_known_distances() -> None:
    d = np.array([0.005, 0.015, 0.03, 0.07, 0.2, np.nan])
    ok = np.array([True, True, True, True, True, False])
    s = distance_summary(d, ok)
    assert s["diverged"] == 1
    assert s["mean_m"] == pytest.approx(np.mean(d[:5]))
    assert s["median_m"] == pytest.approx(0.03)
    # over all six goals, the diverged one failing every threshold
    assert s["success"] == {"10cm": 4 / 6, "5cm": 3 / 6, "2cm": 2 / 6, "1cm": 1 / 6}
    # a diverged goal fails even when a (stale) finite distance is recorded for it
    s2 = distance_summary(np.array([0.001, 0.001]), np.array([True, False]))
    assert s2["success"]["1cm"] == 0.5 and s2["diverged"] == 1
    with pytest.raises(ValueError, match="distances: expected at least one goal"):
        distance_summary(np.array([]))


def test_execute_joint_paths_reaches_the_dataset_goals(dataset: Path) -> None:
    from didp.data import WhipDataset

    ds = WhipDataset(dataset, split="test")
    q, goals = ds.array("q")[:4], ds.goals()[:4]
    tips, ok = execute_joint_paths(q[:, :, :2], float(ds.t[1] - ds.t[0]))
    assert ok.all()
    # the spline through the 10 ms frames is not the θ filter itself, so the tips differ a little
    assert np.linalg.norm(tips - goals, axis=1).max() < 0.05
    with pytest.raises(ValueError, match="joint_path: expected shape"):
        execute_joint_paths(q[:, :, :3], 0.01)


@pytest.fixture(scope="module")
def evaluated(dataset: Path, tiny_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("eval") / "tiny"
    assert didp_eval.main(["--data", str(dataset), "--run", str(tiny_run), "--n-goals", "6",
                           "--out", str(out), "--threads", "1"]) == 0
    return out


def test_outputs(evaluated: Path) -> None:
    m = json.loads((evaluated / "metrics.json").read_text())
    assert m["policy"] == "didp" and m["n_goals"] == 6
    assert set(m["executed"]) == {"mean_m", "median_m", "success"}
    assert set(m["executed"]["success"]) == {"10cm", "5cm", "2cm", "1cm"}
    assert m["predicted"] is not None and m["diverged"] >= 0 and m["seconds_per_goal"] > 0
    assert "python -m didp.eval" in m["command"]
    t = pl.read_parquet(evaluated / "results.parquet")
    assert t.columns == ["goal_x", "goal_y", "goal_z", "tip_x", "tip_y", "tip_z", "distance",
                         "predicted_distance", "ok"]
    assert t.height == 6
    d = np.linalg.norm(t.select("tip_x", "tip_y", "tip_z").to_numpy()
                       - t.select("goal_x", "goal_y", "goal_z").to_numpy(), axis=1)
    np.testing.assert_allclose(t["distance"].to_numpy(), d)
    assert m["executed"]["mean_m"] == pytest.approx(float(np.nanmean(d)))
    for f in ("report.md", "distance_hist.png", "executed_vs_predicted.png", "rope_at_T.png"):
        assert (evaluated / f).stat().st_size > 0, f


def test_paths_replay_to_the_recorded_tips(evaluated: Path) -> None:
    paths = load_file(str(evaluated / "paths.safetensors"))
    t = pl.read_parquet(evaluated / "results.parquet")
    r = sim.simulate_joints(paths["knot_times"], paths["joint_knots"], record_every=500)
    np.testing.assert_array_equal(r.tip[:, -1], t.select("tip_x", "tip_y", "tip_z").to_numpy())


def test_deterministic_and_thread_independent(dataset: Path, tiny_run: Path, evaluated: Path,
                                              tmp_path: Path) -> None:
    goals = didp_eval.load_goals(dataset, "test", 6)
    a = didp_eval.evaluate(goals, run=tiny_run, seed=0, threads=2)
    ref = pl.read_parquet(evaluated / "results.parquet")
    np.testing.assert_array_equal(a.arrays["tip"], ref.select("tip_x", "tip_y", "tip_z").to_numpy())
    b = didp_eval.evaluate(goals, run=tiny_run, seed=1, threads=1)
    assert not np.array_equal(a.arrays["tip"], b.arrays["tip"])


def test_bad_arguments(dataset: Path, tiny_run: Path, tmp_path: Path,
                       capsys: pytest.CaptureFixture) -> None:
    assert didp_eval.main(["--data", str(dataset), "--n-goals", "2", "--out", str(tmp_path / "x")]) == 2
    assert "--run: expected a run" in capsys.readouterr().err
    assert didp_eval.main(["--data", str(dataset), "--run", str(tiny_run), "--n-goals", "999",
                           "--out", str(tmp_path / "x")]) == 2
    assert "--n-goals: expected an integer in [1, 40]" in capsys.readouterr().err
    assert didp_eval.main(["--data", str(dataset), "--run", str(tiny_run), "--goal-offset", "40",
                           "--out", str(tmp_path / "x")]) == 2
    assert "--goal-offset: expected an integer in [0, 40)" in capsys.readouterr().err


def test_each_policy_defaults_to_its_documented_setting(dataset: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    import json

    # the settings behind the README's rows
    assert didp_eval.policy_settings("nearest+refine") == (4, None, 1)
    assert didp_eval.policy_settings("didp+refine") == (8, 4, 3)
    assert didp_eval.policy_settings("didp+refine", samples=2) == (2, 2, 3)
    assert didp_eval.policy_settings("didp") == (1, None, 1)
    out = tmp_path / "nn"
    assert didp_eval.main(["--data", str(dataset), "--policy", "nearest+refine", "--n-goals", "2",
                           "--refine-iters", "1", "--no-figures", "--out", str(out)]) == 0
    settings = json.loads((out / "metrics.json").read_text())["settings"]
    assert settings["starts"] == 4 and settings["rounds"] == 1
    assert settings["refine"]["config"]["starts"] == 4
    capsys.readouterr()
    assert didp_eval.main(["--data", "/nonexistent", "--policy", "nearest", "--out",
                           str(tmp_path / "x")]) == 2
    assert capsys.readouterr().err.startswith("error: --data: expected a dataset directory")


def test_paper_tables_on_tiny_runs(dataset: Path, tiny_run: Path, tmp_path: Path) -> None:
    from didp.paper_tables import paper_tables

    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "didp-cpu-full-il").symlink_to(tiny_run)  # the other three runs are missing
    text = paper_tables(dataset, runs, tmp_path / "out", n_goals=3, n_goals_full=2, threads=1)
    assert "missing run `didp-cpu-kin-il`" in text and "missing run `didp-cpu-full-to`" in text
    assert text.count("| executed |") == 13  # every row of the full/IL run, and the baselines
    assert "nearest θ + refine" in text and "DIDP + refine" in text
    assert "first-order lookup (stored Jacobians, no rollout) | – | needs the Jacobian layer" in text
    assert "| 2 | executed |" in text  # full adaptation on its own, smaller goal set
    assert (tmp_path / "out" / "tables.md").read_text().strip() == text.strip()
    before = (tmp_path / "out" / "full" / "metrics.json").stat().st_mtime_ns
    paper_tables(dataset, runs, tmp_path / "out", n_goals=3, n_goals_full=2, threads=1)
    assert (tmp_path / "out" / "full" / "metrics.json").stat().st_mtime_ns == before  # reused


def test_nearest_and_refined_policies(dataset: Path, tiny_run: Path, tmp_path: Path) -> None:
    from safetensors.numpy import load_file

    goals = didp_eval.load_goals(dataset, "test", 3)
    near = didp_eval.evaluate(goals, policy="nearest", data=dataset, threads=1)
    assert near["predicted"] is None and near.arrays["theta"].shape == (3, 2, 4)
    refined = didp_eval.evaluate(goals, policy="nearest+refine", data=dataset, threads=1,
                                 samples=1, refine_options={"max_iter": 3})
    assert np.all(refined.arrays["distance"] <= near.arrays["distance"] + 1e-12)
    assert refined["settings"]["refine"]["iterations_max"] <= 3
    # a θ policy replays through sim.simulate(theta)
    didp_eval.write_outputs(tmp_path / "r", refined, "test", figures=False)
    paths = load_file(str(tmp_path / "r" / "paths.safetensors"))
    tips = sim.simulate(paths["theta"], record_every=500).tip[:, -1]
    np.testing.assert_array_equal(tips, refined.arrays["tip"])
    d = didp_eval.evaluate(goals, policy="didp+refine", run=tiny_run, threads=1, samples=1,
                           rounds=1, refine_options={"max_iter": 2})
    assert d["predicted"] is not None and d.arrays["theta"].shape == (3, 2, 4)


def test_didp_refined_on_joint_knots_replays(dataset: Path, tiny_run: Path, tmp_path: Path
                                             ) -> None:
    from safetensors.numpy import load_file

    goals = didp_eval.load_goals(dataset, "test", 2)
    plain = didp_eval.evaluate(goals, policy="didp", run=tiny_run, threads=1)
    k = didp_eval.evaluate(goals, policy="didp+refine", run=tiny_run, threads=1, samples=2,
                           refine_space="knots", refine_options={"max_iter": 3})
    assert k.arrays["joint_knots"].shape == (2, 11, 2) and "theta" not in k.arrays
    assert k["settings"]["refine_space"] == {"space": "knots", "knot_every": 5}
    didp_eval.write_outputs(tmp_path / "k", k, "test", figures=False)
    paths = load_file(str(tmp_path / "k" / "paths.safetensors"))
    tips = sim.simulate_joints(paths["knot_times"], paths["joint_knots"], record_every=500).tip
    np.testing.assert_array_equal(tips[:, -1], k.arrays["tip"])  # replays to the same tips
    assert np.nanmean(k.arrays["distance"]) < np.nanmean(plain.arrays["distance"])
    with pytest.raises(ValueError, match="--refine-space knots: expected --policy didp"):
        didp_eval.evaluate(goals, policy="nearest+refine", data=dataset, refine_space="knots")


def test_further_rounds_of_proposals_only_help_unconverged_goals(dataset: Path, tiny_run: Path
                                                                 ) -> None:
    goals = didp_eval.load_goals(dataset, "test", 4)
    # one exact evaluation per start and no step: no goal converges, every goal goes on
    opts = {"max_iter": 1, "jacobian": "exact"}
    one = didp_eval.evaluate(goals, policy="nearest+refine", data=dataset, threads=1, samples=2,
                             refine_options=opts)
    two = didp_eval.evaluate(goals, policy="nearest+refine", data=dataset, threads=1, samples=2,
                             rounds=2, refine_options=opts)
    assert np.all(two.arrays["distance"] <= one.arrays["distance"])
    assert two["settings"]["rounds"] == 2
    # the second round's proposals are the 3rd and 4th nearest θ: with them alone, the goals
    # that the second round improved land where the two-round evaluation says
    near = didp_eval.evaluate(goals, policy="nearest+refine", data=dataset, threads=1, samples=4,
                              refine_options=opts)
    assert np.all(near.arrays["distance"] <= two.arrays["distance"] + 1e-15)
    assert (two["settings"]["refine"]["iterations_mean"]
            == 2 * one["settings"]["refine"]["iterations_mean"])
    d = didp_eval.evaluate(goals[:2], policy="didp+refine", run=tiny_run, threads=1, samples=2,
                           rounds=3, refine_options=opts)
    d1 = didp_eval.evaluate(goals[:2], policy="didp+refine", run=tiny_run, threads=1, samples=2,
                            rounds=1, refine_options=opts)
    assert np.all(d.arrays["distance"] <= d1.arrays["distance"])
    with pytest.raises(ValueError, match="--rounds: expected an integer >= 1, and 1 unless"):
        didp_eval.evaluate(goals, policy="nearest", data=dataset, rounds=2)


def test_merged_refine_results_keep_the_better_goal() -> None:
    from didp.refine import RefineResult

    def res(err: list[float], start: list[int]) -> RefineResult:
        n = len(err)
        return RefineResult(np.full((n, 2, 4), err[0]), np.zeros((n, 3)), np.array(err),
                            np.ones(n, dtype=np.int64), np.array(start), 1.0, screen_rollouts=n)

    a = res([0.1, 0.2, 0.3], [0, 1, 0])
    b = res([0.05, 0.5], [1, 0])  # refines goals 0 and 2 again
    m = a.merged(np.array([0, 2]), b, start_offset=2)
    np.testing.assert_array_equal(m.error, [0.05, 0.2, 0.3])
    np.testing.assert_array_equal(m.start, [3, 1, 0])
    np.testing.assert_array_equal(m.evaluations, [2, 1, 2])
    assert m.seconds == 2.0 and m.screen_rollouts == 5
    np.testing.assert_array_equal(a.error, [0.1, 0.2, 0.3])  # unchanged


def test_rounds_are_logged(dataset: Path) -> None:
    goals = didp_eval.load_goals(dataset, "test", 3)
    r = didp_eval.evaluate(goals, policy="nearest+refine", data=dataset, threads=1, samples=1,
                           rounds=2, refine_options={"max_iter": 1, "jacobian": "exact"})
    log = r["settings"]["refine"]["by_round"]
    assert len(log) == 2 and log[0]["above_tolerance"] == 3  # one evaluation: nobody converges
    assert log[1]["seconds_per_goal"] >= log[0]["seconds_per_goal"]
    assert log[1]["within_1cm"] >= log[0]["within_1cm"]
    assert log[1]["within_1cm"] == r["executed"]["success"]["1cm"]


def test_refinement_options_from_the_command_line(dataset: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    import json

    common = ["--data", str(dataset), "--policy", "nearest+refine", "--samples", "1",
              "--n-goals", "2", "--no-figures", "--threads", "1"]  # one start: per-start bounds
    assert didp_eval.main(common + ["--refine-jacobian", "exact", "--refine-iters", "2",
                                    "--out", str(tmp_path / "exact")]) == 0
    ref = json.loads((tmp_path / "exact" / "metrics.json").read_text())["settings"]["refine"]
    assert ref["config"]["jacobian"] == "exact" and ref["config"]["max_iter"] == 2
    assert ref["iterations_max"] <= 2 and ref["trial_rollouts_mean"] == 0
    assert didp_eval.main(common + ["--refine-rollouts", "3", "--out", str(tmp_path / "b")]) == 0
    ref = json.loads((tmp_path / "b" / "metrics.json").read_text())["settings"]["refine"]
    assert ref["config"]["jacobian"] == "broyden" and ref["trial_rollouts_mean"] <= 3
    capsys.readouterr()
    assert didp_eval.main(common + ["--refine-refresh-above", "2", "--out",
                                    str(tmp_path / "bad")]) == 2
    assert "refresh_above: expected a share in (0, 1], got 2.0" in capsys.readouterr().err
