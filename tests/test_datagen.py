"""The benchmark dataset writer `python -m didp.datagen` (docs/benchmark.md, "Dataset").

Small runs (tens of trajectories, the real 0.5 s horizon) in temporary directories.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from safetensors.numpy import load_file

from didp import datagen, sim
from didp.config import DatagenConfig
from didp.data import WhipDataset
from didp.datagen import INDEX_SCHEMA, main

# One small dataset shared by most tests: 5 shards of 8 (the last one mixes train and test).
REF = {"n": 40, "n_test": 8, "shard_size": 8, "seed": 11}
REF_ARGS = ["--n", "40", "--n-test", "8", "--shard-size", "8", "--seed", "11"]


def ref_config(**kw: object) -> DatagenConfig:
    return DatagenConfig.from_preset("small", **{**REF, **kw})


def snapshot(d: Path, skip: tuple[str, ...] = ()) -> dict[str, str]:
    """{relative path: sha256} of every file under d."""
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file() and p.name not in skip}


def snapshot_stat(d: Path) -> dict[str, tuple[str, int]]:
    return {k: (v, (d / k).stat().st_mtime_ns) for k, v in snapshot(d).items()}


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "didp.datagen", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def ref(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "ds"
    datagen.generate(out, ref_config(threads=1), progress=False)
    return out


@pytest.fixture()
def copy(ref: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(ref, dst)
    return dst


# --------------------------------------------------------------------------------------------------
# files and schema
# --------------------------------------------------------------------------------------------------


def test_files_meta_and_schema(ref: Path) -> None:
    names = {p.name for p in ref.iterdir()}
    assert names == {"meta.json", "index.parquet", "README.md", "generation.json", "shards"}
    assert sorted(p.name for p in (ref / "shards").iterdir()) == [
        f"shard-{k:05d}.safetensors" for k in range(5)]

    meta = json.loads((ref / "meta.json").read_text())
    assert meta["status"] == "complete"
    assert meta["format"] == "didp-whip-dataset" and meta["format_version"] == 1
    assert meta["config"] == {"preset": "small", "n": 40, "n_test": 8, "seed": 11, "shard_size": 8,
                              "stride": 10, "dt": 1e-3, "duration": 0.5}
    model = sim.WhipModel()
    assert meta["model_hash"] == model.hash
    assert meta["model"] == model.to_dict()
    import didp
    assert meta["didp_version"] == didp.__version__
    c = meta["counts"]
    assert (c["accepted"], c["train"], c["test"]) == (40, 32, 8)
    assert c["candidates"] == c["accepted"] + c["rejected"]
    assert c["acceptance_rate"] == pytest.approx(40 / c["candidates"])
    assert meta["simulation"]["n_frames"] == 51
    assert [s["rows"] for s in meta["shards"]] == [8] * 5
    for s in meta["shards"]:
        p = ref / s["file"]
        assert p.stat().st_size == s["bytes"]
        assert hashlib.sha256(p.read_bytes()).hexdigest() == s["sha256"]
    assert hashlib.sha256((ref / "index.parquet").read_bytes()).hexdigest() == meta["index"]["sha256"]

    index = pl.read_parquet(ref / "index.parquet")
    assert dict(index.schema) == INDEX_SCHEMA
    assert index["id"].to_list() == list(range(40))
    assert index["split"].to_list() == ["train"] * 32 + ["test"] * 8
    assert index["shard"].to_list() == [i // 8 for i in range(40)]
    assert index["row"].to_list() == [i % 8 for i in range(40)]

    expected = {"id": ((8,), np.int64), "theta": ((8, 2, 4), np.float64),
                "q": ((8, 51, 20), np.float64), "qd": ((8, 51, 20), np.float64),
                "torque": ((8, 51, 2), np.float64), "points": ((8, 51, 21, 3), np.float64),
                "points_vel": ((8, 51, 21, 3), np.float64), "goal": ((8, 3), np.float64),
                "t": ((51,), np.float64)}
    for k in range(5):
        arrays = load_file(str(datagen.shard_path(ref, k)))
        assert {n: (a.shape, a.dtype) for n, a in arrays.items()} == expected
        assert np.array_equal(arrays["id"], np.arange(8 * k, 8 * k + 8))
        np.testing.assert_allclose(arrays["t"], np.arange(51) * 0.01, rtol=0, atol=1e-12)
        for name, a in arrays.items():
            assert np.isfinite(a).all(), name
        th = arrays["theta"]
        assert (th[:, 0] >= -np.pi).all() and (th[:, 0] <= np.pi).all()
        assert (th[:, 1] >= -np.pi / 2).all() and (th[:, 1] <= np.pi / 4).all()
        # The goal is the rope tip at t = T, i.e. the last of the 21 points at the last frame.
        np.testing.assert_allclose(arrays["goal"], arrays["points"][:, -1, -1], rtol=0, atol=1e-12)


def test_dataset_card(ref: Path) -> None:
    card = (ref / "README.md").read_text()
    assert "python -m didp.datagen --out DIR --preset small --n 40 --n-test 8 --seed 11 " \
           "--shard-size 8" in card
    assert "| accepted trajectories | 40 |" in card
    assert "| train / test | 32 / 8 |" in card
    meta = json.loads((ref / "meta.json").read_text())
    assert f"| acceptance rate | {meta['counts']['acceptance_rate']:.4f} |" in card
    for name in ("theta", "q", "qd", "torque", "points", "points_vel", "goal"):
        assert f"| `{name}` |" in card
    assert "WhipDataset" in card


def test_goals_equal_resimulated_tip(ref: Path) -> None:
    """Every goal is tip(T) of re-simulating its θ (bit for bit: same simulator, same settings)."""
    meta = json.loads((ref / "meta.json").read_text())
    model = sim.WhipModel.from_dict(meta["model"])
    ds = WhipDataset(ref, split="all")
    pick = [0, 7, 8, 21, 33, 39]
    theta = np.stack([ds[i]["theta"] for i in pick])
    r = sim.simulate(theta, model, dt=1e-3, duration=0.5, record_every=10, threads=2)
    assert r.ok.all()
    for j, i in enumerate(pick):
        item = ds[i]
        assert np.array_equal(r.tip[j, -1], item["goal"]), i
        assert np.array_equal(r.q[j], item["q"]), i
        assert np.array_equal(r.points_vel[j], item["points_vel"]), i
    goals = ds.goals()
    assert np.array_equal(goals[pick], r.tip[:, -1])


def test_index_agrees_with_shards(ref: Path) -> None:
    index = pl.read_parquet(ref / "index.parquet")
    theta_cols = [f"theta_{j}_{s}" for j in range(2) for s in range(4)]
    for k in range(5):
        a = load_file(str(datagen.shard_path(ref, k)))
        rows = index.filter(pl.col("shard") == k).sort("row")
        assert rows["id"].to_list() == a["id"].tolist()
        assert np.array_equal(rows.select(theta_cols).to_numpy(), a["theta"].reshape(-1, 8))
        assert np.array_equal(rows.select("goal_x", "goal_y", "goal_z").to_numpy(), a["goal"])
        # summary statistics, recomputed independently
        np.testing.assert_allclose(rows["peak_qd1"], np.abs(a["qd"][:, :, 0]).max(1), rtol=1e-14)
        np.testing.assert_allclose(rows["peak_qd2"], np.abs(a["qd"][:, :, 1]).max(1), rtol=1e-14)
        np.testing.assert_allclose(rows["peak_torque2"], np.abs(a["torque"][:, :, 1]).max(1),
                                   rtol=1e-14)
        speed = np.linalg.norm(a["points_vel"][:, :, 20], axis=-1)
        np.testing.assert_allclose(rows["peak_tip_speed"], speed.max(1), rtol=1e-12)
        np.testing.assert_allclose(rows["tip_speed_T"], speed[:, -1], rtol=1e-12)


def test_verify_accepts_intact_dataset(ref: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert datagen.verify(ref) == []
    assert main(["--verify", str(ref)]) == 0
    assert "OK" in capsys.readouterr().out


# --------------------------------------------------------------------------------------------------
# determinism, interruption, resume
# --------------------------------------------------------------------------------------------------


def test_thread_count_changes_no_byte(ref: Path, tmp_path: Path) -> None:
    out = tmp_path / "t2"
    datagen.generate(out, ref_config(threads=2), progress=False)
    assert snapshot(out, skip=("generation.json",)) == snapshot(ref, skip=("generation.json",))


def test_sampling_is_per_shard_and_seeded() -> None:
    a = datagen.sample_theta(datagen.shard_rng(5, 3), 10)
    b = datagen.sample_theta(datagen.shard_rng(5, 3), 10)
    c = datagen.sample_theta(datagen.shard_rng(5, 4), 10)
    d = datagen.sample_theta(datagen.shard_rng(6, 3), 10)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(a, d)
    assert a.shape == (10, 2, 4)
    big = datagen.sample_theta(datagen.shard_rng(0, 0), 20000)
    assert big[:, 0].min() >= -np.pi and big[:, 0].max() <= np.pi
    assert big[:, 1].min() >= -np.pi / 2 and big[:, 1].max() <= np.pi / 4
    # uniform: the means sit in the middle of the ranges
    assert abs(big[:, 0].mean()) < 0.05
    assert abs(big[:, 1].mean() - (-np.pi / 8)) < 0.03


def test_sigkill_then_resume_is_byte_identical(ref: Path, tmp_path: Path) -> None:
    out = tmp_path / "killed"
    args = ["--out", str(out), *REF_ARGS, "--threads", "1", "--quiet"]
    proc = subprocess.Popen([sys.executable, "-m", "didp.datagen", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = datagen.shard_path(out, 0)
    deadline = time.monotonic() + 120
    while not first.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no shard appeared"
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL

    meta = json.loads((out / "meta.json").read_text())
    assert meta["status"] == "in_progress", "the run finished before it could be killed"
    assert not (out / "index.parquet").exists()
    problems = datagen.verify(out)
    assert len(problems) == 1 and "did not finish" in problems[0] and "--resume" in problems[0]

    # Without --resume the interrupted run is refused and left alone.
    before = snapshot(out)
    r = run_cli("--out", str(out), *REF_ARGS, "--quiet")
    assert r.returncode == 2 and "--resume" in r.stderr
    assert snapshot(out) == before

    # Debris a crash can leave: a half-written temporary file and a damaged finished shard.
    (out / "shards" / "shard-00001.safetensors.tmp").write_bytes(b"half a shard")
    blob = bytearray(first.read_bytes())
    blob[-3] ^= 0xFF
    first.write_bytes(bytes(blob))

    r = run_cli("--out", str(out), "--resume", "--quiet", "--threads", "2")
    assert r.returncode == 0, r.stderr
    assert snapshot(out, skip=("generation.json",)) == snapshot(ref, skip=("generation.json",))
    assert not (out / ".progress").exists()
    assert datagen.verify(out) == []
    runs = json.loads((out / "generation.json").read_text())
    assert runs["sessions"][-1]["finished"] is True


# --------------------------------------------------------------------------------------------------
# split generation: --shards ranges in concurrent processes, then --finalize (docs/scaling.md)
# --------------------------------------------------------------------------------------------------


def test_meta_written_by_another_process_meanwhile_is_checked_not_refused(ref: Path,
                                                                         tmp_path: Path) -> None:
    """The race of two processes starting one directory: meta.json was absent when this run read
    it and is there when it lists the directory. The run checks that meta.json, as if it had
    read it first, instead of calling the directory foreign."""
    from didp.datagen.generation import _check_target
    from didp.datagen.meta import read_meta

    out = tmp_path / "joined"
    out.mkdir()
    shutil.copy(ref / "meta.json", out / "meta.json")
    meta = read_meta(ref)
    assert meta is not None
    _check_target(out, None, meta, resume=False, joining=True)  # the same dataset: joined
    other = {**meta, "config": {**meta["config"], "seed": meta["config"]["seed"] + 1}}
    with pytest.raises(datagen.DatagenError, match="already holds a different dataset"):
        _check_target(out, None, other, resume=False, joining=True)


def test_concurrent_ranges_then_finalize_equal_one_run(ref: Path, tmp_path: Path) -> None:
    """Two processes fill one (new) directory at the same time; --finalize gives ref's bytes."""
    out = tmp_path / "split"
    base = [sys.executable, "-m", "didp.datagen", "--out", str(out), *REF_ARGS, "--threads", "1",
            "--quiet"]
    procs = [subprocess.Popen([*base, "--shards", r], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for r in ("0:2", "2:5")]
    for p in procs:
        stdout, stderr = p.communicate(timeout=120)
        assert p.returncode == 0, stderr
        assert "--finalize" in stdout
    meta = json.loads((out / "meta.json").read_text())
    assert meta["status"] == "in_progress"
    assert not (out / "index.parquet").exists() and not (out / "README.md").exists()

    r = run_cli("--finalize", str(out))
    assert r.returncode == 0, r.stderr
    assert "40 trajectories (32 train / 8 test)" in r.stdout
    assert snapshot(out, skip=("generation.json",)) == snapshot(ref, skip=("generation.json",))
    assert not (out / ".progress").exists()
    assert datagen.verify(out) == []
    sessions = json.loads((out / "generation.json").read_text())["sessions"]
    assert sorted(str(s["shards"]) for s in sessions) == ["0:2", "2:5", "None"]
    assert all(s["finished"] for s in sessions)
    # Finalizing a finished dataset changes nothing.
    before = snapshot_stat(out)
    assert run_cli("--finalize", str(out)).returncode == 0
    assert snapshot_stat(out) == before


def test_finalize_names_missing_and_bad_shards(ref: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "partial"
    for shards in (range(0, 2), range(3, 5)):
        datagen.generate(out, ref_config(threads=1), progress=False, shards=shards)
    blob = bytearray(datagen.shard_path(out, 4).read_bytes())
    blob[-5] ^= 0x01
    datagen.shard_path(out, 4).write_bytes(bytes(blob))
    before = snapshot(out)

    assert main(["--finalize", str(out)]) == 2
    err = capsys.readouterr().err
    assert "cannot finalize: 2 of 5 shards are not done" in err
    assert "missing (not finished): shards 2:3" in err
    assert "bad: shard 4: checksum mismatch in shards/shard-00004.safetensors" in err
    assert f"--out {out} --resume --shards 2:3" in err
    assert f"--out {out} --resume --shards 4:5" in err
    assert snapshot(out) == before  # nothing written

    # The suggested commands repair it: shard 2 is made, shard 4 made again, the others kept.
    assert main(["--out", str(out), "--resume", "--shards", "2:5", "--quiet"]) == 0
    assert main(["--finalize", str(out)]) == 0
    assert snapshot(out, skip=("generation.json",)) == snapshot(ref, skip=("generation.json",))


def test_shards_being_written_are_refused(tmp_path: Path) -> None:
    """An overlapping range, and --finalize, while another process holds shards: refused."""
    from didp.datagen.locks import shard_locks

    out = tmp_path / "busy"
    datagen.generate(out, ref_config(threads=1), progress=False, shards=range(0, 1))
    before = snapshot(out)
    with shard_locks(out, range(1, 3)):  # this test process plays the other run
        r = run_cli("--out", str(out), *REF_ARGS, "--shards", "2:4", "--quiet")
        assert r.returncode == 2
        assert "shards 2:3 are being written by another `didp.datagen` process" in r.stderr
        r = run_cli("--finalize", str(out))
        assert r.returncode == 2 and "shards 1:3 are being written" in r.stderr
    assert snapshot(out) == before


def test_shards_option_is_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x"
    for bad in ("3:9", "2:2", "4:1", "x", "5"):
        assert main(["--out", str(out), *REF_ARGS, "--shards", bad, "--quiet"]) == 2
        err = capsys.readouterr().err
        assert "--shards: expected START:STOP with 0 <= START < STOP <= 5" in err
        assert repr(bad) in err
    assert main(["--verify", str(out), "--shards", "0:1"]) == 2
    assert "--shards: expected with --out DIR" in capsys.readouterr().err
    assert main(["--finalize", str(out)]) == 2
    assert "expected a dataset directory" in capsys.readouterr().err
    assert not out.exists()
    assert datagen.parse_shard_range(":2", 5) == range(0, 2)
    assert datagen.parse_shard_range("3:", 5) == range(3, 5)


# --------------------------------------------------------------------------------------------------
# --verify on damaged copies
# --------------------------------------------------------------------------------------------------


def verify_cli(d: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    rc = main(["--verify", str(d)])
    cap = capsys.readouterr()
    return rc, cap.out + cap.err


def test_verify_catches_truncated_shard(copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = copy / "shards" / "shard-00002.safetensors"
    size = p.stat().st_size
    with open(p, "r+b") as f:
        f.truncate(size // 2)
    rc, msg = verify_cli(copy, capsys)
    assert rc == 1
    assert f"truncated shard shards/shard-00002.safetensors: {size // 2} bytes, expected {size}" in msg


def test_verify_catches_flipped_byte(copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = copy / "shards" / "shard-00001.safetensors"
    blob = bytearray(p.read_bytes())
    blob[len(blob) // 2] ^= 0x01
    p.write_bytes(bytes(blob))
    rc, msg = verify_cli(copy, capsys)
    assert rc == 1
    assert "checksum mismatch in shards/shard-00001.safetensors" in msg
    assert "shard-00000" not in msg and "shard-00002" not in msg


@pytest.mark.parametrize("victim", ["shards/shard-00003.safetensors", "index.parquet", "meta.json"])
def test_verify_catches_missing_file(copy: Path, victim: str,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    (copy / victim).unlink()
    rc, msg = verify_cli(copy, capsys)
    assert rc == 1
    assert f"missing file {victim}" in msg


def test_verify_catches_index_that_disagrees(copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    index = pl.read_parquet(copy / "index.parquet")
    index = index.with_columns(pl.when(pl.col("id") == 9).then(pl.col("goal_x") + 1e-9)
                               .otherwise(pl.col("goal_x")).alias("goal_x"))
    index.write_parquet(copy / "index.parquet")
    rc, msg = verify_cli(copy, capsys)
    assert rc == 1
    assert "checksum mismatch in index.parquet" in msg
    assert "index.parquet disagrees with shards/shard-00001.safetensors in columns goal_x" in msg


def test_verify_reports_stray_shard(copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    shutil.copy(copy / "shards" / "shard-00000.safetensors", copy / "shards" / "shard-00099.safetensors")
    rc, msg = verify_cli(copy, capsys)
    assert rc == 1 and "unexpected file shards/shard-00099.safetensors" in msg


# --------------------------------------------------------------------------------------------------
# output directories that must not be written
# --------------------------------------------------------------------------------------------------


def test_uncreatable_output_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    out = blocker / "ds"
    rc = main(["--out", str(out), *REF_ARGS, "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert f"--out {out}: cannot create the directory" in err
    assert blocker.read_text() == "not a directory"

    rc = main(["--out", str(blocker), *REF_ARGS, "--quiet"])
    assert rc == 2 and "exists and is not a directory" in capsys.readouterr().err
    assert blocker.read_text() == "not a directory"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through chmod 0o500; the uncreatable-"
                                              "path test above covers the error path")
def test_read_only_output_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        rc = main(["--out", str(ro / "ds"), *REF_ARGS, "--quiet"])
        assert rc == 2 and "cannot create the directory" in capsys.readouterr().err
    finally:
        ro.chmod(0o700)


@pytest.mark.parametrize("change", [["--seed", "12"], ["--n", "48"], ["--shard-size", "10"],
                                    ["--stride", "20"], ["--preset", "paper"]])
@pytest.mark.parametrize("resume", [False, True])
def test_different_dataset_is_refused(copy: Path, change: list[str], resume: bool,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    before = snapshot_stat(copy)
    args = dict(zip(REF_ARGS[::2], REF_ARGS[1::2]))
    args.update({change[0]: change[1]})
    argv = ["--out", str(copy), *[x for kv in args.items() for x in kv], "--quiet"]
    rc = main(argv + (["--resume"] if resume else []))
    err = capsys.readouterr().err
    assert rc == 2
    assert "already holds a different dataset" in err and "nothing was changed" in err
    key = {"--seed": "seed", "--n": "n", "--shard-size": "shard_size", "--stride": "stride",
           "--preset": "preset"}[change[0]]
    assert f"{key}: " in err
    assert snapshot_stat(copy) == before


def test_simulator_fingerprint_is_recorded_and_stable(ref: Path) -> None:
    meta = json.loads((ref / "meta.json").read_text())
    fp = datagen.simulator_fingerprint(sim.WhipModel())
    assert meta["simulator_fingerprint"] == fp and len(fp) == 16
    # A different model simulates different bits.
    assert datagen.simulator_fingerprint(sim.WhipModel(rope={"damping": 2e3})) != fp


def test_resume_by_another_simulator_is_refused(copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # An interrupted run whose recorded fingerprint is not this build's: continuing it would mix
    # shards computed by two simulators.
    meta_path = copy / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta.update(status="in_progress", simulator_fingerprint="0123456789abcdef")
    meta_path.write_text(json.dumps(meta))
    before = snapshot_stat(copy)
    assert main(["--out", str(copy), *REF_ARGS, "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "computes different bits" in err and "0123456789abcdef" in err and "nothing was changed" in err
    assert snapshot_stat(copy) == before


def test_complete_identical_dataset_is_left_alone(copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = snapshot_stat(copy)
    assert main(["--out", str(copy), *REF_ARGS, "--quiet"]) == 0
    assert "already holds this complete dataset" in capsys.readouterr().out
    assert main(["--out", str(copy), "--resume", "--quiet"]) == 0
    assert snapshot_stat(copy) == before


def test_foreign_directory_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("keep me")
    assert main(["--out", str(d), *REF_ARGS, "--quiet"]) == 2
    assert "not empty and holds no meta.json" in capsys.readouterr().err
    assert [p.name for p in d.iterdir()] == ["notes.txt"]


def test_bad_options_are_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cases = [(["--n", "0"], "n: expected an integer >= 1, got 0"),
             (["--n", "10", "--n-test", "10"], "n_test: expected an integer in [0, n) = [0, 10), got 10"),
             (["--stride", "7"], "stride: expected a divisor of the 500 RK4 steps, got 7"),
             (["--shard-size", "-1"], "shard_size: expected an integer >= 1, got -1")]
    for extra, message in cases:
        assert main(["--out", str(tmp_path / "x"), *extra, "--quiet"]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert main(["--quiet"]) == 2
    assert "--out" in capsys.readouterr().err


def test_preset_sizes() -> None:
    paper = DatagenConfig.from_preset("paper")
    assert (paper.n, paper.n_train, paper.n_test, paper.n_frames) == (55_000, 50_000, 5_000, 51)
    small = DatagenConfig.from_preset("small")
    assert (small.n, small.n_train, small.n_test) == (2_000, 1_800, 200)
    assert DatagenConfig.from_preset("small", n=500).n_test == 50
    assert DatagenConfig.from_preset("paper", n=1100).n_test == 100


# --------------------------------------------------------------------------------------------------
# --describe (Figure 3)
# --------------------------------------------------------------------------------------------------


def test_describe_draws_figure3(ref: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    figs = tmp_path / "figs"
    assert main(["--describe", str(ref), "--out", str(figs)]) == 0
    out = capsys.readouterr().out
    assert "40 trajectories (32 train / 8 test)" in out
    assert "goal extent" in out and "  x: " in out and "  z: " in out
    names = ["fig3a_goals.png", "fig3b_kinematic.png", "fig3c_dynamic.png", "fig3d_system.png",
             "fig3.png"]
    assert sorted(p.name for p in figs.iterdir()) == sorted(names)
    for name in names:
        data = (figs / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name


def test_drawn_arm_meets_the_rope(ref: Path) -> None:
    """Figure 3(d)'s arm kinematics put the link-2 tip where the simulator's rope starts."""
    from didp import viz

    ds = WhipDataset(ref, split="all", fields=("q", "points"))
    meta = json.loads((ref / "meta.json").read_text())
    for i in (0, 17, 39):
        item = ds[i]
        arm = viz.arm_points(item["q"], meta["model"])
        np.testing.assert_allclose(arm[:, -1], item["points"][:, 0], rtol=0, atol=1e-12)
