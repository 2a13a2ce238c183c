"""Reading datasets (`didp.data.WhipDataset`) and the per-dimension `Normalizer`."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file

from didp import datagen
from didp.config import DatagenConfig
from didp.data import FIELDS, DatasetError, Normalizer, RunningMoments, WhipDataset, frame_moments

# 5 shards of 8; train = ids 0..29, so shard 3 (ids 24..31) holds both splits.
N, N_TEST, SHARD = 36, 6, 8


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("data") / "ds"
    cfg = DatagenConfig.from_preset("small", n=N, n_test=N_TEST, shard_size=SHARD, seed=5)
    datagen.generate(out, cfg, progress=False)
    return out


def shard_rows(root: Path) -> dict[str, np.ndarray]:
    """All shards concatenated (fine at this size), for reference values."""
    parts = [load_file(str(datagen.shard_path(root, k))) for k in range(5)]
    return {name: np.concatenate([p[name] for p in parts]) for name in (*FIELDS, "id")}


def test_lengths_and_ids(root: Path) -> None:
    train, test, full = (WhipDataset(root, s) for s in ("train", "test", "all"))
    assert (len(train), len(test), len(full)) == (N - N_TEST, N_TEST, N)
    assert train.ids.tolist() == list(range(30)) and test.ids.tolist() == list(range(30, 36))
    assert full.n_frames == 51 and full.t.shape == (51,)
    assert "n=30" in repr(train)


def test_items_are_shard_rows(root: Path) -> None:
    ref = shard_rows(root)
    test = WhipDataset(root, "test")
    for i in range(len(test)):
        item = test[i]
        gid = item["id"]
        assert gid == 30 + i
        assert set(item) == {"id", *FIELDS}
        for name in FIELDS:
            assert item[name].dtype == np.float64
            assert np.array_equal(item[name], ref[name][gid]), (name, gid)
    assert test[-1]["id"] == 35
    assert test[0]["q"].shape == (51, 20) and test[0]["points"].shape == (51, 21, 3)
    with pytest.raises(IndexError, match=r"index: expected -6 <= i < 6 \(test split\), got 6"):
        test[6]
    with pytest.raises(TypeError, match="index: expected an int"):
        test[1:3]  # type: ignore[call-overload]


def test_selected_fields(root: Path) -> None:
    ds = WhipDataset(root, "train", fields=("q", "goal"))
    assert set(ds[3]) == {"id", "q", "goal"}
    with pytest.raises(ValueError, match=r"fields: expected names among .* got unknown \['tip'\]"):
        WhipDataset(root, "train", fields=("q", "tip"))


def test_whole_fields(root: Path) -> None:
    ref = shard_rows(root)
    for split, ids in (("train", np.arange(30)), ("test", np.arange(30, 36)), ("all", np.arange(36))):
        ds = WhipDataset(root, split)
        for name in FIELDS:
            a = ds.array(name)
            assert a.shape == (len(ids), *ds.shape(name))
            assert np.array_equal(a, ref[name][ids]), (split, name)
        assert np.array_equal(ds.goals(), ref["goal"][ids])
        assert np.array_equal(ds.thetas(), ref["theta"][ids])
    assert WhipDataset(root, "all").array("q", dtype=np.float32).dtype == np.float32


def test_bad_arguments(root: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"split: expected one of \('train', 'test', 'all'\), got 'val'"):
        WhipDataset(root, "val")
    with pytest.raises(DatasetError, match="no meta.json"):
        WhipDataset(tmp_path / "nothing")
    with pytest.raises(ValueError, match="field: expected one of"):
        WhipDataset(root).array("tip")
    # an unfinished run is not a dataset yet
    partial = tmp_path / "partial"
    shutil.copytree(root, partial)
    meta = json.loads((partial / "meta.json").read_text())
    meta["status"] = "in_progress"
    (partial / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="--resume"):
        WhipDataset(partial)


def test_importing_data_does_not_import_torch() -> None:
    import subprocess
    import sys

    code = "import sys, didp.data, didp.datagen; print('torch' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def test_pickles_for_dataloader_workers(root: Path) -> None:
    ds = WhipDataset(root, "train")
    ds[0]  # opens a shard handle, which cannot be pickled
    clone = pickle.loads(pickle.dumps(ds))
    assert np.array_equal(clone[5]["qd"], ds[5]["qd"])


def test_running_moments_match_numpy() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, size=(57, 11, 4))
    m = RunningMoments(axes=(0, 1))
    for chunk in np.split(x, [1, 9, 30, 31]):
        m.add(chunk)
    flat = x.reshape(-1, 4)
    assert m.count == 57 * 11
    np.testing.assert_allclose(m.mean, flat.mean(0), rtol=1e-13)
    np.testing.assert_allclose(m.std, flat.std(0), rtol=1e-12)
    assert np.array_equal(m.min, flat.min(0)) and np.array_equal(m.max, flat.max(0))


def test_frame_moments(root: Path) -> None:
    ds = WhipDataset(root, "all")
    m = frame_moments(ds, "q")
    q = ds.array("q")
    np.testing.assert_allclose(m.mean, q.mean(0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(m.std, q.std(0), rtol=1e-10, atol=1e-15)


def test_normalizer_fit_matches_numpy(root: Path) -> None:
    train = WhipDataset(root, "train")
    norm = Normalizer.fit(train, fields=("q", "qd"))
    assert norm.fields == ("q", "qd")
    for field in ("q", "qd"):
        flat = train.array(field).reshape(-1, 20)
        s = norm.stats[field]
        np.testing.assert_allclose(s["mean"], flat.mean(0), rtol=1e-11, atol=1e-14)
        np.testing.assert_allclose(s["std"], flat.std(0), rtol=1e-10, atol=1e-14)
        assert np.array_equal(s["min"], flat.min(0)) and np.array_equal(s["max"], flat.max(0))
        z = norm.normalize(field, train.array(field)).reshape(-1, 20)
        varying = flat.std(0) > 1e-8
        np.testing.assert_allclose(z.mean(0)[varying], 0.0, atol=1e-9)
        np.testing.assert_allclose(z.std(0)[varying], 1.0, rtol=1e-9)
    with pytest.raises(ValueError, match="expected the train split"):
        Normalizer.fit(WhipDataset(root, "test"))


def test_normalizer_round_trips(root: Path, tmp_path: Path) -> None:
    train = WhipDataset(root, "train")
    for mode in Normalizer.MODES:
        norm = Normalizer.fit(train, fields=("q", "qd", "points"), mode=mode)
        q = train.array("q")
        np.testing.assert_allclose(norm.unnormalize("q", norm.normalize("q", q)), q, rtol=1e-12,
                                   atol=1e-12)
        path = tmp_path / f"norm-{mode}.safetensors"
        norm.save(path)
        back = Normalizer.load(path)
        assert back.mode == mode and back.fields == norm.fields and back.info == norm.info
        for f in norm.fields:
            for k in ("mean", "std", "min", "max"):
                assert np.array_equal(back.stats[f][k], norm.stats[f][k])
        assert np.array_equal(back.normalize("qd", train.array("qd")),
                              norm.normalize("qd", train.array("qd")))
        if mode == "range":
            z = norm.normalize("q", q).reshape(-1, 20)
            varying = q.reshape(-1, 20).std(0) > 1e-8
            np.testing.assert_allclose(z.min(0)[varying], -1.0, atol=1e-12)
            np.testing.assert_allclose(z.max(0)[varying], 1.0, atol=1e-12)
    # float32 stays float32; a wrong last axis is named
    x32 = train.array("q", dtype=np.float32)
    assert norm.normalize("q", x32).dtype == np.float32
    with pytest.raises(ValueError, match=r"x: expected a last axis of 20 for field 'q', got shape \(51, 3\)"):
        norm.normalize("q", np.zeros((51, 3)))
    with pytest.raises(KeyError, match="field: expected one of"):
        norm.normalize("torque", np.zeros((51, 2)))


def test_torch_adapter(root: Path) -> None:
    torch = pytest.importorskip("torch")
    train = WhipDataset(root, "train")
    tds = train.as_torch(fields=("q", "goal"), dtype=torch.float32)
    assert len(tds) == 30
    item = tds[4]
    assert item["q"].dtype == torch.float32 and tuple(item["q"].shape) == (51, 20)
    assert item["id"] == 4
    batch = next(iter(torch.utils.data.DataLoader(tds, batch_size=7, shuffle=False)))
    assert tuple(batch["q"].shape) == (7, 51, 20)
    assert isinstance(tds, torch.utils.data.Dataset)
    clone = pickle.loads(pickle.dumps(tds))  # what spawned DataLoader workers receive
    assert torch.equal(clone[9]["q"], tds[9]["q"])
    np.testing.assert_allclose(batch["goal"].numpy(), train.goals()[:7], rtol=1e-6)
    norm = Normalizer.fit(train, fields=("q",))
    z = norm.normalize("q", batch["q"].double())
    assert isinstance(z, torch.Tensor)
    np.testing.assert_allclose(z.numpy(), norm.normalize("q", batch["q"].double().numpy()), rtol=1e-12)
    back = norm.unnormalize("q", z)
    np.testing.assert_allclose(back.numpy(), batch["q"].double().numpy(), rtol=1e-12, atol=1e-12)
