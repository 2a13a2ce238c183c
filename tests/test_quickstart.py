"""The quickstart pipeline (`python -m didp.quickstart`) end to end, at a tiny size."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from didp.quickstart import QuickstartConfig, main, run_pipeline, stage_train


def test_pipeline_runs_every_stage_and_reuses_finished_work(tmp_path: Path) -> None:
    cfg = QuickstartConfig(out=tmp_path / "qs", n_traj=100, steps=3, n_goals=2, samples=2,
                           threads=1, train_minutes=10.0)
    index = run_pipeline(cfg)
    text = index.read_text()
    for label in ("nearest training θ", "nearest θ + refine", "DIDP + TTA", "DIDP + refine"):
        assert label in text
    for name in ("rope_trajectories.png", "rollout.gif", "figures/training.png",
                 "figures/distances.png", "figures/policy.png", "data/meta.json",
                 "run/model.safetensors", "eval/didp-refine/paths.safetensors"):
        assert (cfg.out / name).is_file(), name
    refined = json.loads((cfg.out / "eval" / "nearest-refine" / "metrics.json").read_text())
    near = json.loads((cfg.out / "eval" / "nearest" / "metrics.json").read_text())
    assert refined["n_goals"] == 2
    assert refined["executed"]["mean_m"] <= near["executed"]["mean_m"]  # refinement helps

    stamps = {p: p.stat().st_mtime_ns for p in (cfg.out / "run" / "model.safetensors",
                                               cfg.out / "eval" / "didp" / "metrics.json")}
    run_pipeline(cfg)  # everything reused
    assert all(p.stat().st_mtime_ns == t for p, t in stamps.items())


def test_bad_sizes_are_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--out", str(tmp_path), "--n-goals", "500"]) == 2
    assert "--n-goals: expected at most the 200 test goals" in capsys.readouterr().err
    assert main(["--out", str(tmp_path), "--steps", "0"]) == 2
    assert "--steps: expected an integer >= 1, got 0" in capsys.readouterr().err
    assert main(["--out", str(tmp_path), "--train-minutes", "0"]) == 2
    assert "--train-minutes: expected a number of minutes in (0, 10000), got 0" in \
        capsys.readouterr().err


def _status(run: Path) -> dict:
    return json.loads((run / "status.json").read_text())


def test_the_training_budget_stops_a_run_that_would_not_fit(dataset: Path, tmp_path: Path
                                                            ) -> None:
    # A million steps cannot fit in 3 s: the budget stops the run at a step boundary, resumably,
    # and a second call finds the budget spent and reuses the run as it is.
    budget_min = 0.05
    cfg = QuickstartConfig(out=tmp_path / "qs", n_traj=100, n_goals=2, steps=10**6,
                           train_minutes=budget_min,
                           threads=1)
    run = stage_train(cfg, dataset)
    status = _status(run)
    assert status["state"] == "interrupted" and 0 < status["step"] < 10**6
    # one step of the cpu preset and the final checkpoint may end after the limit
    assert status["elapsed_s"] < 60 * budget_min + 5.0
    stamp = (run / "model.safetensors").stat().st_mtime_ns
    stage_train(cfg, dataset)
    assert (run / "model.safetensors").stat().st_mtime_ns == stamp


def test_steps_are_planned_from_the_budget(dataset: Path, tmp_path: Path) -> None:
    cfg = QuickstartConfig(out=tmp_path / "qs", n_traj=100, n_goals=2, train_minutes=0.05,
                           threads=1)
    run = stage_train(cfg, dataset)
    status = _status(run)
    planned = json.loads((run / "config.json").read_text())["training"]["steps"]
    assert planned >= 1 and status["steps"] == planned  # fixed when the run started
    assert status["elapsed_s"] < 60 * cfg.train_minutes + 5.0


def test_a_signal_during_training_stops_the_pipeline(dataset: Path, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    # The run stops (as on Ctrl-C) with most of its budget left: the quickstart stops too,
    # instead of evaluating a half-trained policy, and says how to resume.
    from didp.quickstart import Interrupted
    from didp.train import loop

    def stopped_early(data: Path, run: Path, *args: object, **kwargs: object) -> None:
        run.mkdir(parents=True)
        (run / "status.json").write_text(json.dumps(
            {"state": "interrupted", "step": 1, "steps": 10, "elapsed_s": 1.0}))

    monkeypatch.setattr(loop, "train", stopped_early)
    cfg = QuickstartConfig(out=tmp_path / "qs", n_traj=100, n_goals=2, steps=10, train_minutes=5.0)
    with pytest.raises(Interrupted, match="step 1 of 10 with 5.0 min of its budget left; run the "
                                          "same command again to resume"):
        stage_train(cfg, dataset)
