"""Training (`didp.train`) and the deployed policy (`didp.policy`) on a tiny generated dataset.

Each run uses the `tiny` preset (seconds). The properties checked: the held-out loss falls, a
saved policy samples bit for bit as the trained one did, an interrupted and resumed run repeats
the uninterrupted one exactly, two-process DDP keeps identical weights, and every bad request is
refused with a message that says what was expected.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from didp.policy import Policy, PolicyError
from didp.train.cli import main
from didp.train.config import TrainConfig, TrainError
from didp.train.loop import Runtime, train
from didp.train.rundir import load_state

from conftest import run_metrics, tiny_config

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def _cfg(**over: object) -> TrainConfig:
    return tiny_config(**over)


def _rt() -> Runtime:
    return Runtime(threads=1, progress=False)


def test_tiny_run_lowers_its_heldout_loss(tiny_run: Path) -> None:
    val = [r["val_loss"] for r in run_metrics(tiny_run) if "val_loss" in r]
    assert len(val) == 4  # steps 0 (untrained), 20, 40, 60
    assert val[-1] < 0.8 * val[0]
    status = json.loads((tiny_run / "status.json").read_text())
    assert status["state"] == "finished" and status["step"] == 60


def test_run_directory_contents(tiny_run: Path) -> None:
    for f in ("config.json", "normalizer.safetensors", "model.safetensors", "metrics.jsonl",
              "loss.png", "status.json", "state.safetensors"):
        assert (tiny_run / f).is_file(), f
    cfg = json.loads((tiny_run / "config.json").read_text())
    assert cfg["dataset"]["model_hash"] and cfg["dataset"]["simulator_fingerprint"]
    assert cfg["velocity_floor"] > 0  # the rope modes are not resolved by 10 ms frames
    rec = run_metrics(tiny_run)
    assert all("step" in r and "loss" in r for r in rec)
    assert {"loss_q", "loss_qd", "lr", "samples_per_s"} <= set(rec[1])
    assert {"val_loss", "val_predicted_mean_m", "val_executed_mean_m"} <= set(rec[-1])
    assert not list(tiny_run.glob("*.tmp"))


def test_save_load_samples_bit_for_bit(tiny_run: Path, tmp_path: Path) -> None:
    goals = np.array([[0.6, 0.1, -0.5], [0.3, -0.8, 0.2], [0.7, 0.0, -0.9]])
    p1 = Policy.load(tiny_run)
    q1 = p1.sample(goals, ddim_steps=10, seed=3)
    assert q1.shape == (3, 51, 20) and q1.dtype == np.float64
    p1.save(tmp_path / "copy")
    q2 = Policy.load(tmp_path / "copy").sample(goals, ddim_steps=10, seed=3)
    np.testing.assert_array_equal(q1, q2)
    q3 = p1.sample(torch.as_tensor(goals), ddim_steps=10, seed=3)
    assert isinstance(q3, torch.Tensor)
    np.testing.assert_array_equal(q1, q3.numpy())
    assert not np.array_equal(q1, p1.sample(goals, ddim_steps=10, seed=4))
    # A batch is the goals sampled one by one with the same noise rows (bit for bit is not
    # promised across batch sizes, which change the matmul blocking; close is).
    assert p1.sample(goals[:1], seed=3).shape == (1, 51, 20)


def test_policy_sample_rejects_bad_goals(tiny_run: Path) -> None:
    p = Policy.load(tiny_run)
    with pytest.raises(ValueError, match="goals: expected shape"):
        p.sample(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="goals: expected finite"):
        p.sample(np.full((1, 3), np.nan))
    with pytest.raises(ValueError, match="ddim_steps"):
        p.sample(np.zeros((1, 3)), ddim_steps=0)


def test_resume_repeats_the_uninterrupted_run(dataset: Path, tmp_path: Path) -> None:
    full, part = tmp_path / "full", tmp_path / "part"
    train(dataset, full, _cfg(), runtime=_rt())
    rt = _rt()
    rt.stop_after = 12
    status = train(dataset, part, _cfg(), runtime=rt)
    assert status["state"] == "interrupted" and status["step"] == 12
    assert json.loads((part / "status.json").read_text())["state"] == "interrupted"
    train(None, part, None, resume=True, runtime=_rt())
    drop = ("samples_per_s", "elapsed_s")
    a = [{k: v for k, v in r.items() if k not in drop} for r in run_metrics(full)]
    b = [{k: v for k, v in r.items() if k not in drop} for r in run_metrics(part)]
    assert a == b
    sa, sb = (load_state(r / "state.safetensors")[0] for r in (full, part))
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k


def test_il_to_finetunes_from_an_il_run(dataset: Path, tiny_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "ilto"
    train(dataset, run, _cfg(strategy="il+to", steps=10, eval_every=10), init=tiny_run,
          runtime=_rt())
    rec = run_metrics(run)
    assert all("loss_pos" in r and "loss_q" in r for r in rec)
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["init"] == str(tiny_run) and cfg["strategy"] == "il+to"


def test_to_and_kinematic_runs(dataset: Path, tmp_path: Path) -> None:
    train(dataset, tmp_path / "to", _cfg(strategy="to", steps=10, eval_every=10), runtime=_rt())
    rec = run_metrics(tmp_path / "to")
    assert "loss_pos" in rec[0] and "loss_q" not in rec[0]
    train(dataset, tmp_path / "kin", _cfg(space="kinematic", steps=10, eval_every=10),
          runtime=_rt())
    p = Policy.load(tmp_path / "kin")
    assert p.sample(np.zeros((2, 3))).shape == (2, 51, 2) and not p.predicts_rope
    assert "val_predicted_mean_m" not in run_metrics(tmp_path / "kin")[-1]


def test_bad_requests_are_refused(dataset: Path, tiny_run: Path, tmp_path: Path) -> None:
    with pytest.raises(TrainError, match="--strategy to: expected --space full"):
        _cfg(space="kinematic", strategy="to")
    with pytest.raises(TrainError, match="--lr: expected a finite number > 0"):
        _cfg(lr=-1.0)
    with pytest.raises(TrainError, match="--steps: expected an integer >= 1"):
        _cfg(steps=0)
    with pytest.raises(TrainError, match="--init: expected an il run"):
        train(dataset, tmp_path / "a", _cfg(strategy="il+to"), runtime=_rt())
    with pytest.raises(TrainError, match="expected a new run directory"):
        train(dataset, tiny_run, _cfg(), runtime=_rt())
    with pytest.raises(TrainError, match="--data: expected a dataset"):
        train(tmp_path / "nowhere", tmp_path / "b", _cfg(), runtime=_rt())
    # A foreign --init: another space (and so another model) is named in the message.
    kin = tmp_path / "kin"
    train(dataset, kin, _cfg(space="kinematic", steps=5, eval_every=5), runtime=_rt())
    with pytest.raises(TrainError, match="space 'kinematic' there, 'full' here"):
        train(dataset, tmp_path / "c", _cfg(strategy="il+to"), init=kin, runtime=_rt())
    # --resume with settings that differ from the run's own.
    with pytest.raises(TrainError, match="lr"):
        train(dataset, tiny_run, _cfg(lr=1e-2), resume=True, runtime=_rt())


def test_damaged_run_directories_are_refused(tiny_run: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(tiny_run, bad)
    (bad / "model.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(PolicyError, match="model.safetensors: expected a safetensors file"):
        Policy.load(bad)
    (bad / "config.json").write_text("{ torn")
    with pytest.raises(PolicyError, match="config.json: expected JSON"):
        Policy.load(bad)
    with pytest.raises(PolicyError, match="expected a directory with config.json"):
        Policy.load(tmp_path / "empty")
    resumable = tmp_path / "resumable"
    shutil.copytree(tiny_run, resumable)
    (resumable / "state.safetensors").write_bytes(b"\x00" * 40)
    with pytest.raises(TrainError, match="state.safetensors: expected a training state"):
        train(None, resumable, None, resume=True, runtime=_rt())


def test_command_line_errors(dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["--data", str(dataset), "--out", str(tmp_path / "r"), "--preset", "tiny",
                 "--lr", "0"]) == 2
    assert "--lr: expected a finite number > 0, got 0.0" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "r"), "--resume", "--lr", "1e-3"]) == 2
    assert "--resume: expected no settings" in capsys.readouterr().err
    assert main(["--data", str(dataset), "--out", str(tmp_path / "r"), "--preset", "tiny",
                 "--n-emb", "33"]) == 2
    assert "n_emb: expected a multiple of n_head" in capsys.readouterr().err


def test_torchrun_two_ranks_keep_identical_weights(dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
           "--master_port", str(29500 + os.getpid() % 1000), "-m", "didp.train",
           "--data", str(dataset), "--out", str(run), "--preset", "tiny", "--steps", "8",
           "--eval-every", "8", "--threads", "1", "--no-progress"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    status = json.loads((run / "status.json").read_text())
    hashes = status["rank_weight_hashes"]
    assert status["state"] == "finished" and len(hashes) == 2 and hashes[0] == hashes[1]
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["world_size"] == 2
    assert Policy.load(run).sample(np.zeros((1, 3))).shape == (1, 51, 20)


def test_package_names_load_lazily() -> None:
    # The public names are the modules' own, imported when first asked for; reading a run
    # directory (didp.train.rundir) imports neither the training loop nor torch.
    import didp.train
    from didp.train import loop, rundir

    assert didp.train.train is loop.train and didp.train.Runtime is loop.Runtime
    assert didp.train.METRICS_FILE == rundir.METRICS_FILE == "metrics.jsonl"
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        didp.train.nothing  # noqa: B018
    code = ("import sys, didp.train.rundir; "
            "assert not {'didp.train.loop', 'torch'} & set(sys.modules), sorted(sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True)
