"""Figures and animations (`python -m didp.viz`).

Each subcommand writes a non-empty image of the pixel size its --size and --dpi ask for (and,
for an animation, the expected number of frames); the policy figure proposes and executes the
trajectory exactly as `didp.eval` does; bad input is refused with a message naming the argument.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import train_tiny
from PIL import Image

from didp import eval as didp_eval
from didp import sim
from didp.viz import policy as vp
from didp.viz.__main__ import main
from didp.viz.rollout import parse_theta


def _image(path: Path) -> Image.Image:
    assert path.is_file() and path.stat().st_size > 0, path
    assert not list(path.parent.glob("*.tmp*")), "a temporary file was left behind"
    return Image.open(path)


def _fails(argv: list[str], capsys: pytest.CaptureFixture, *fragments: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    for f in fragments:
        assert f in err, f"{err!r} does not mention {f!r}"
    assert "expected" in err, err


@pytest.fixture(scope="module")
def kinematic_run(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return train_tiny(dataset, tmp_path_factory, "kin", space="kinematic", steps=5, eval_every=5)


@pytest.fixture(scope="module")
def evals(dataset: Path, tiny_run: Path, tmp_path_factory: pytest.TempPathFactory
          ) -> list[Path]:
    """A DIDP evaluation (predicts the rope) and a nearest-neighbour one (does not)."""
    root = tmp_path_factory.mktemp("evals")
    goals = didp_eval.load_goals(dataset, "test", 4)
    out = []
    for name, kw in (("didp", {"run": tiny_run}), ("nearest", {"data": dataset})):
        res = didp_eval.evaluate(goals, policy=name, threads=1, **kw)  # type: ignore[arg-type]
        didp_eval.write_outputs(root / name, res, "test", figures=False)
        out.append(root / name)
    return out


# --------------------------------------------------------------------------------------------------
# rollout
# --------------------------------------------------------------------------------------------------


def test_rollout_gif(tmp_path: Path) -> None:
    out = tmp_path / "r.gif"
    assert main(["rollout", "--seed", "1", "--duration", "0.1", "--every", "20", "--size", "3,2",
                 "--dpi", "40", "--out", str(out)]) == 0
    im = _image(out)
    assert im.size == (120, 80) and im.n_frames == 100 // 20 + 1


def test_rollout_theta_and_goal(tmp_path: Path) -> None:
    out = tmp_path / "sub" / "r.gif"
    assert main(["rollout", "--theta", "0 1 2 3; 0 -0.5 -1 0", "--goal", "0.5,0,0.1",
                 "--duration", "0.1", "--every", "50", "--size", "2,2", "--dpi", "30",
                 "--out", str(out)]) == 0
    im = _image(out)
    assert im.size == (60, 60) and im.n_frames == 3


def test_rollout_mp4_needs_ffmpeg(tmp_path: Path, capsys: pytest.CaptureFixture,
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil

    argv = ["rollout", "--seed", "0", "--duration", "0.02", "--every", "10", "--size", "2,2",
            "--dpi", "32", "--out", str(tmp_path / "r.mp4")]
    if shutil.which("ffmpeg") is not None:
        assert main(argv) == 0 and (tmp_path / "r.mp4").stat().st_size > 0
    monkeypatch.setattr("didp.viz.common.shutil.which", lambda name: None)
    _fails(argv, capsys, "ffmpeg")


def test_parse_theta(raises_naming) -> None:
    np.testing.assert_array_equal(parse_theta("0 1 2 3; -1,-2,-3,-4"),
                                  [[0, 1, 2, 3], [-1, -2, -3, -4]])
    for bad in ("0 1 2 3", "0 1 2 3; 0 1 2", "0 1 x 3; 0 1 2 3", "0 1 2 3; 0 1 2 nan",
                "1; 2; 3"):
        with raises_naming(ValueError, "--theta"):
            parse_theta(bad)


def test_rollout_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    base = ["rollout", "--seed", "0", "--duration", "0.1"]
    _fails(base + ["--every", "7", "--out", str(tmp_path / "r.gif")], capsys, "--every", "100")
    _fails(base + ["--out", str(tmp_path / "r.png")], capsys, "--out", ".gif")
    _fails(base + ["--goal", "1,2", "--out", str(tmp_path / "r.gif")], capsys, "--goal")
    _fails(base + ["--size", "0,2", "--out", str(tmp_path / "r.gif")], capsys, "--size")
    _fails(base + ["--fps", "0", "--out", str(tmp_path / "r.gif")], capsys, "--fps")
    _fails(["rollout", "--theta", "1 2; 3", "--out", str(tmp_path / "r.gif")], capsys, "--theta")
    assert not list(tmp_path.iterdir())


# --------------------------------------------------------------------------------------------------
# policy
# --------------------------------------------------------------------------------------------------


def test_rope_points_are_the_simulator_kinematics(rng: np.random.Generator) -> None:
    q = np.concatenate([rng.normal(size=(4, 2)), 0.5 * rng.normal(size=(4, 18))], axis=1)
    pts = vp.rope_points(q)
    assert pts.shape == (4, sim.default_model().n_points, 3)
    np.testing.assert_allclose(pts[:, -1], sim.tip_pose(q)[:, :3, 3], atol=1e-12)
    np.testing.assert_allclose(pts[:, 0], sim.arm_points(q)[:, -1], atol=1e-12)
    with pytest.raises(ValueError, match=r"q: expected shape \(B, 20\)"):
        vp.rope_points(q[:, :2])


def test_policy_trajectory_is_what_eval_executes(dataset: Path, tiny_run: Path) -> None:
    goal = didp_eval.load_goals(dataset, "test", 1, offset=3)
    traj = vp.policy_trajectory(tiny_run, goal[0], seed=0)
    res = didp_eval.evaluate(goal, run=tiny_run, seed=0, threads=1)
    np.testing.assert_array_equal(traj.q[:, :2], res.arrays["joint_knots"][0])
    np.testing.assert_array_equal(traj.executed.points[0, -1, -1], res.arrays["tip"][0])
    assert traj.executed_distance == res.arrays["distance"][0]
    assert traj.predicted_distance == pytest.approx(res.arrays["predicted_distance"][0], abs=1e-12)
    assert traj.executed_points.shape[0] == traj.predicted_points.shape[0] == len(traj.t) == 51


def test_policy_png(dataset: Path, tiny_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "p.png"
    assert main(["policy", "--run", str(tiny_run), "--data", str(dataset), "--index", "2",
                 "--instants", "3", "--size", "6,4", "--dpi", "30", "--out", str(out)]) == 0
    assert _image(out).size == (180, 120)


def test_policy_gif(tiny_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "p.gif"
    assert main(["policy", "--run", str(tiny_run), "--goal", "0.5,0.2,0.1", "--every", "25",
                 "--size", "4,2", "--dpi", "30", "--out", str(out)]) == 0
    im = _image(out)
    assert im.size == (120, 60) and im.n_frames == 50 // 25 + 1


def test_policy_kinematic_space(kinematic_run: Path, tmp_path: Path) -> None:
    traj = vp.policy_trajectory(kinematic_run, np.array([0.5, 0.2, 0.1]))
    assert traj.predicted_points is None and traj.predicted_distance is None
    assert "predicted" not in traj.summary()
    for name in ("k.png", "k.gif"):
        assert main(["policy", "--run", str(kinematic_run), "--goal", "0.5,0.2,0.1",
                     "--instants", "2", "--every", "50", "--size", "3,2", "--dpi", "30",
                     "--out", str(tmp_path / name)]) == 0
        assert _image(tmp_path / name).size == (90, 60)


def test_policy_bad_input(dataset: Path, tiny_run: Path, tmp_path: Path,
                          capsys: pytest.CaptureFixture) -> None:
    out = str(tmp_path / "p.png")
    run = ["policy", "--run", str(tiny_run)]
    _fails(run + ["--data", str(dataset), "--index", "999", "--out", out], capsys,
           "--index", "[0, 40)", "999")
    _fails(run + ["--goal", "1,2,3", "--index", "1", "--out", out], capsys, "--index")
    _fails(run + ["--goal", "1,2,x", "--out", out], capsys, "--goal")
    _fails(run + ["--goal", "1,2,3", "--out", str(tmp_path / "p.txt")], capsys, "--out")
    _fails(run + ["--goal", "1,2,3", "--instants", "0", "--out", out], capsys, "--instants")
    _fails(run + ["--goal", "1,2,3", "--every", "3", "--out", str(tmp_path / "p.gif")], capsys,
           "--every")
    _fails(["policy", "--run", str(tmp_path), "--goal", "1,2,3", "--out", out], capsys,
           "config.json")
    _fails(run + ["--data", str(tmp_path / "nope"), "--out", out], capsys, "meta.json")
    assert not list(tmp_path.iterdir())


# --------------------------------------------------------------------------------------------------
# training, eval, dataset
# --------------------------------------------------------------------------------------------------


def test_training_png(tiny_run: Path, kinematic_run: Path, tmp_path: Path) -> None:
    for run in (tiny_run, kinematic_run):  # the kinematic run records no predicted distance
        out = tmp_path / f"{run.name}.png"
        assert main(["training", "--run", str(run), "--size", "10,3", "--dpi", "30",
                     "--out", str(out)]) == 0
        assert _image(out).size == (300, 90)


def test_training_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _fails(["training", "--run", str(tmp_path), "--out", str(tmp_path / "t.png")], capsys,
           "--run", "metrics.jsonl")
    (tmp_path / "metrics.jsonl").write_text("")
    _fails(["training", "--run", str(tmp_path), "--out", str(tmp_path / "t.png")], capsys,
           "--run", "at least one record")


def test_eval_png(evals: list[Path], tmp_path: Path) -> None:
    from didp.viz.evaluation import load_eval

    didp, nearest = (load_eval(e) for e in evals)
    assert didp.predicted is not None and nearest.predicted is None
    assert didp.name.startswith("didp") and nearest.name == "nearest"
    out = tmp_path / "e.png"
    argv = ["eval", "--size", "5,3", "--dpi", "40", "--out", str(out)]
    assert main(argv + ["--eval", str(evals[0]), "--eval", str(evals[1])]) == 0
    assert _image(out).size == (200, 120)
    assert main(argv + ["--eval", str(evals[1]), "--eval", str(evals[1])]) == 0  # same twice


def test_eval_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _fails(["eval", "--eval", str(tmp_path), "--out", str(tmp_path / "e.png")], capsys,
           "--eval", "results.parquet")


def test_dataset_figures(dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["dataset", "--data", str(dataset), "--out", str(tmp_path / "fig")]) == 0
    names = sorted(p.name for p in (tmp_path / "fig").iterdir())
    assert names == ["fig3.png", "fig3a_goals.png", "fig3b_kinematic.png", "fig3c_dynamic.png",
                     "fig3d_system.png"]
    assert _image(tmp_path / "fig" / "fig3b_kinematic.png").size == (780, 520)  # 6 × 4 in, 130 dpi
    _fails(["dataset", "--data", str(dataset), "--out", str(tmp_path / "f.png")], capsys, "--out")
    _fails(["dataset", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "g")], capsys,
           "meta.json")
