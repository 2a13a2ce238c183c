"""Smoke tests of the benchmark and well-posedness commands (tiny sizes; the figures in the README
come from the full-size runs, not from here)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from didp import bench, sim


def test_wellposed_writes_a_complete_report(tmp_path: Path) -> None:
    out = tmp_path / "wp"
    assert bench.main(["wellposed", "--out", str(out), "--n", "6", "--n-dt", "3", "--n-space", "2", "--n-sweep", "3", "--bandwidths", "10"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["main"]["n"] == 6
    assert 0.0 <= report["main"]["diverged_share"] <= 1.0
    # Points 8..48 plus the default and its double, each with a cost and an error.
    points = [r["points"] for r in report["space"]["curve"]]
    assert points == sorted(points) and report["space"]["default"] in points
    assert all(r["ms_per_rollout"] > 0 for r in report["space"]["curve"])
    md = (out / "report.md").read_text()
    assert "diverged at dt = 1 ms" in md and "ω_f" in md
    assert (out / "wellposed.png").stat().st_size > 0 and (out / "bandwidth_sweep.png").stat().st_size > 0


def test_sim_benchmark_reports_rates(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "sim.json"
    assert bench.main(["sim", "--batch", "2", "--repeat", "1", "--json", str(path)]) == 0
    r = json.loads(path.read_text())
    assert r["threads_1"]["rollouts_per_second"] > 0 and r["threads_2"]["rollouts_per_second"] > 0
    assert r["tangent_cost_ratio"] > 1.0  # 8 dual tangents cannot be cheaper than the plain rollout
    paths = ["batch", "generic"] if sim.lane_count() > 1 else ["generic"]
    assert list(r["paths"]) == paths and r["threads_1"] == r["paths"][paths[0]]["threads_1"]
    assert ("batch_path_speedup" in r) == (len(paths) == 2)
    assert list(r["jacobian_paths"]) == paths and ("jacobian_batch_path_speedup" in r) == (len(paths) == 2)
    assert r["rollout_jacobian_ms"] == r["jacobian_paths"][paths[0]]["ms_per_jacobian"]
    assert list(r["torque_paths"]) == paths and ("torque_batch_path_speedup" in r) == (len(paths) == 2)
    assert r["torque_diverged"] == 0  # replaying the torques of rollouts that did not diverge
    printed = capsys.readouterr().out
    assert "rollouts/s" in printed and "Jacobians/s" in printed and all(f"{p} path," in printed for p in paths)
    assert "torque-driven rollouts" in printed
    assert r["simd"] == sim.simd_level() and f"simulator kernels: {r['simd']}" in printed


def test_refine_benchmark_times_both_paths(dataset: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """Both paths refine the same goals to the same bits (the command raises otherwise)."""
    path = tmp_path / "refine.json"
    assert bench.main(["refine", "--data", str(dataset), "--n-goals", "2", "--repeat", "1",
                       "--threads", "1", "--json", str(path)]) == 0
    r = json.loads(path.read_text())
    assert r["n_goals"] == 2 and r["starts"] == 4 and r["batch_path_speedup"] > 0
    assert all(len(v) == 1 and v[0] > 0 for v in r["seconds_per_goal"].values())
    assert r["jacobian_evaluations_per_goal"] >= 1 and 0 <= r["within_2mm"] <= 1
    assert "batch path against the generic path" in capsys.readouterr().out
    assert bench.main(["refine", "--data", str(dataset), "--n-goals", "41"]) == 2
    assert "--n-goals: expected at most 40" in capsys.readouterr().err


def test_bad_sizes_are_refused() -> None:
    with pytest.raises(SystemExit):
        bench.main(["wellposed", "--n", "0"])


def test_train_speed_reports_rates(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "speed.json"
    assert bench.main(["train-speed", "--sizes", "1x32", "--batch", "4", "--steps", "1",
                       "--threads", "1", "--json", str(path)]) == 0
    rows = json.loads(path.read_text())
    assert rows[0]["n_layer"] == 1 and rows[0]["samples_per_s"]["4"] > 0
    assert "| 1 × 32 |" in capsys.readouterr().out


def test_tables_of_runs_and_evaluations(tiny_run: Path, dataset: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from didp import eval as didp_eval

    assert bench.main(["runs", str(tiny_run)]) == 0
    out = capsys.readouterr().out
    assert f"| {tiny_run.name} | full/il | 1×32 | 60 |" in out
    assert didp_eval.main(["--data", str(dataset), "--policy", "nearest", "--n-goals", "2",
                           "--out", str(tmp_path / "near"), "--no-figures"]) == 0
    capsys.readouterr()
    assert bench.main(["evals", str(tmp_path / "near")]) == 0
    assert "| near | 2 |" in capsys.readouterr().out


def test_noise_levels_table(tiny_run: Path, dataset: Path, jacobian_dataset: Path,
                           capsys: pytest.CaptureFixture[str]) -> None:
    """The loss terms by noise level; the tip metric only where the data has a Jacobian layer,
    and the imitation terms the same with or without it (the same trajectories and noise)."""
    plain = bench.print_noise_levels([tiny_run], dataset, 8)[str(tiny_run)]
    out = capsys.readouterr().out
    assert "| loss_q |" in out and "| loss_tip |" not in out
    assert sorted(plain) == sorted(bench.NOISE_LEVEL_STEPS)
    with_layer = bench.print_noise_levels([tiny_run], jacobian_dataset, 8)[str(tiny_run)]
    assert "| loss_tip |" in capsys.readouterr().out
    for step in bench.NOISE_LEVEL_STEPS:
        assert with_layer[step]["loss_q"] == pytest.approx(plain[step]["loss_q"], rel=1e-6)
        assert with_layer[step]["loss_tip"] > 0
    # a 60-step model predicts x0 better from x_t at the clean end than from pure noise
    assert plain[0]["loss_q"] < plain[99]["loss_q"]
    with pytest.raises(SystemExit):
        bench.main(["noise-levels", str(tiny_run), "--data", str(dataset), "--n-traj", "0"])


def test_sampling_study_selects_among_the_same_samples(tiny_run: Path, dataset: Path,
                                                       tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    rows = bench.bench_sampling(tiny_run, dataset, 3, 0, [10, 2], [1, 3], threads=1,
                                temperatures=[1.0, 0.0])
    by = {r.pop("setting"): r for r in rows}
    # one sample with 10 DDIM steps is the first of the K: best of 1 is that sample either way
    assert by["best of 1 by predicted tip"] == by["1 sample, 10 DDIM steps"]
    assert by["best of 1 by executed tip"] == by["1 sample, 10 DDIM steps"]
    assert by["1 sample, temperature 1"] == by["1 sample, 10 DDIM steps"]
    assert by["1 sample, temperature 0"] != by["1 sample, 10 DDIM steps"]
    assert all(r["diverged"] == 0 for r in by.values())
    assert (by["best of 3 by executed tip"]["executed_mean_m"]
            <= by["best of 3 by predicted tip"]["executed_mean_m"])
    assert (by["best of 3 by predicted tip"]["predicted_mean_m"]
            <= by["best of 3 by executed tip"]["predicted_mean_m"])
    assert "correlation of predicted and executed distance" in capsys.readouterr().out
    path = tmp_path / "s.json"
    assert bench.main(["sampling", "--run", str(tiny_run), "--data", str(dataset), "--n-goals",
                       "2", "--goal-offset", "0", "--ddim-steps", "2", "--best-of", "2",
                       "--threads", "1", "--json", str(path)]) == 0
    assert path.is_file()
    assert bench.main(["sampling", "--run", str(tiny_run), "--data", str(dataset),
                       "--best-of", "0"]) == 2
    assert "--best-of: expected integers >= 1, got [0]" in capsys.readouterr().err
