"""The Jacobian layer of a dataset (``python -m didp.datagen … --jacobians``, didp.datagen.jacobians):
exact d goal / d θ per trajectory beside the shards, verified, resumable, split across processes.

Tiny datasets (16 trajectories, 2 shards of 8; a tangent rollout costs about 8 plain ones).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file

from didp import datagen, sim
from didp.config import DatagenConfig
from didp.data import DatasetError, WhipDataset
from didp.datagen import main
from didp.datagen.jacobians import JACOBIAN_DIR, add_jacobians, jacobian_path

ARGS = ["--n", "16", "--n-test", "4", "--shard-size", "8", "--seed", "3", "--quiet"]


def config(**kw: object) -> DatagenConfig:
    return DatagenConfig.from_preset("small", n=16, n_test=4, shard_size=8, seed=3, **kw)


def files(d: Path) -> dict[str, str]:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file() and p.name != "generation.json"}


@pytest.fixture(scope="module")
def plain(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("plain") / "ds"
    datagen.generate(out, config(threads=1), progress=False)
    return out


@pytest.fixture(scope="module")
def layered(plain: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("layered") / "ds"
    shutil.copytree(plain, out)
    add_jacobians(out, threads=2, progress=False)
    return out


def test_layer_holds_the_exact_jacobian_of_every_trajectory(layered: Path) -> None:
    ds = WhipDataset(layered, "all")
    assert ds.has_jacobians
    jac = ds.goal_jacobians()
    tip, fresh = sim.rollout_jacobian(ds.thetas(), threads=1)
    assert jac.shape == (16, 3, 2, 4)
    np.testing.assert_array_equal(jac, fresh)
    np.testing.assert_allclose(tip, ds.goals(), rtol=0, atol=1e-12)
    # The split's rows only, in its order.
    np.testing.assert_array_equal(WhipDataset(layered, "test").goal_jacobians(), jac[12:])


def test_layer_leaves_the_dataset_bytes_alone(plain: Path, layered: Path) -> None:
    before, after = files(plain), files(layered)
    changed = {k for k in before if after.get(k) != before[k]}
    assert changed == {"meta.json", "README.md"}  # the layer is listed, nothing else moves
    assert sorted(k for k in after if k not in before) == [
        f"{JACOBIAN_DIR}/jac-00000.safetensors", f"{JACOBIAN_DIR}/jac-00001.safetensors"]
    meta = json.loads((layered / "meta.json").read_text())
    plain_meta = json.loads((plain / "meta.json").read_text())
    assert {k: v for k, v in meta.items() if k != "jacobians"} == plain_meta
    assert "goal_jacobians()" in (layered / "README.md").read_text()
    assert not (layered / ".progress").exists()
    session = json.loads((layered / "generation.json").read_text())["sessions"][-1]
    assert session["jacobian_files_written"] == 2 and session["trajectories_differentiated"] == 16
    assert session["finished"] is True


def test_made_with_the_dataset_equals_added_later(layered: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    assert main(["--out", str(out), *ARGS, "--jacobians", "--threads", "1"]) == 0
    assert files(out) == files(layered)


def test_dataset_without_layer_works_and_says_how_to_add_it(plain: Path) -> None:
    ds = WhipDataset(plain)
    assert not ds.has_jacobians
    assert ds.goals().shape == (12, 3)
    with pytest.raises(DatasetError, match="--jacobians"):
        ds.goal_jacobians()


def test_verify_accepts_the_layer(layered: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--verify", str(layered)]) == 0
    assert "Jacobian layer" in capsys.readouterr().out


def test_verify_catches_a_flipped_byte(layered: Path, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ds"
    shutil.copytree(layered, out)
    path = jacobian_path(out, 1)
    raw = bytearray(path.read_bytes())
    raw[-3] ^= 0x10
    path.write_bytes(bytes(raw))
    assert main(["--verify", str(out)]) == 1
    assert "checksum mismatch in jacobians/jac-00001.safetensors" in capsys.readouterr().err


def test_verify_recomputes_a_jacobian_whose_checksum_was_forged(
        layered: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A wrong value written with a matching checksum (a buggy writer) is caught by recomputing."""
    out = tmp_path / "ds"
    shutil.copytree(layered, out)
    path = jacobian_path(out, 0)
    arrays = load_file(str(path))
    from safetensors import safe_open
    with safe_open(str(path), framework="np") as f:
        metadata = f.metadata()
    arrays["goal_jacobian"] = arrays["goal_jacobian"] * (1 + 1e-6)
    save_file(arrays, str(path), metadata=metadata)
    meta = json.loads((out / "meta.json").read_text())
    entry = meta["jacobians"]["files"][0]
    entry["bytes"] = path.stat().st_size
    entry["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    (out / "meta.json").write_text(json.dumps(meta))
    assert main(["--verify", str(out)]) == 1
    assert "differs from a fresh tangent rollout" in capsys.readouterr().err


def test_interrupted_layer_continues_with_the_missing_files(layered: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    shutil.copytree(layered, out)
    meta = json.loads((out / "meta.json").read_text())
    del meta["jacobians"]
    (out / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=False))
    jacobian_path(out, 1).unlink()
    kept = jacobian_path(out, 0).stat().st_mtime_ns
    assert main(["--out", str(out), "--jacobians", "--quiet", "--threads", "1"]) == 0
    assert jacobian_path(out, 0).stat().st_mtime_ns == kept  # not recomputed
    assert files(out) == {k: v for k, v in files(layered).items()} | {
        "meta.json": files(out)["meta.json"]}
    assert json.loads((out / "meta.json").read_text())["jacobians"] == \
        json.loads((layered / "meta.json").read_text())["jacobians"]


def test_split_runs_then_finalize_equal_one_run(layered: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ds"
    for r in ("0:1", "1:2"):
        assert main(["--out", str(out), *ARGS, "--shards", r, "--jacobians", "--threads", "1"]) == 0
    assert "--finalize" in capsys.readouterr().out
    assert main(["--finalize", str(out), "--jacobians"]) == 0
    assert files(out) == files(layered)


def test_finalize_names_a_missing_jacobian_file(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ds"
    assert main(["--out", str(out), *ARGS, "--shards", "0:1", "--jacobians", "--threads", "1"]) == 0
    assert main(["--out", str(out), *ARGS, "--shards", "1:2", "--threads", "1"]) == 0
    assert main(["--finalize", str(out), "--jacobians"]) == 2
    err = capsys.readouterr().err
    assert "shard 1: jacobians/jac-00001.safetensors is missing" in err
    assert "--jacobians" in err


def test_rope_family_layer_differentiates_each_trajectory_on_its_own_rope(tmp_path: Path) -> None:
    out = tmp_path / "ropes"
    assert main(["--out", str(out), "--preset", "ropes", *ARGS, "--jacobians",
                 "--threads", "2"]) == 0
    ds = WhipDataset(out, "test")
    _, own = sim.rollout_jacobian(ds.thetas(), ropes=ds.ropes(), threads=1)
    _, nominal = sim.rollout_jacobian(ds.thetas(), threads=1)
    np.testing.assert_array_equal(ds.goal_jacobians(), own)
    assert np.abs(own - nominal).max() > 1e-3  # the rope matters: a nominal J would be caught
