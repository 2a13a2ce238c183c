"""Shared fixtures of the Python suite."""

from __future__ import annotations

import os

# The suite compares torch results bit for bit across separately allocated models (a run's
# logged held-out distances against its loaded policy). On CPUs without AVX-512, MKL's matrix
# products round differently with the alignment of their buffers unless its conditional
# numerical reproducibility is on; set before torch loads MKL (README, "What is deterministic").
os.environ.setdefault("MKL_CBWR", "AUTO,STRICT")

from collections.abc import Callable, Iterator  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from didp import sim  # noqa: E402


@pytest.fixture(scope="session")
def model() -> sim.WhipModel:
    """The benchmark default (whip20)."""
    return sim.default_model()


@pytest.fixture
def rng(request: pytest.FixtureRequest) -> np.random.Generator:
    """A generator seeded from the test's name: reproducible, different per test."""
    seed = sum(request.node.name.encode()) * 7919
    return np.random.default_rng(seed)


@contextmanager
def _raises_naming(exc_type: type[BaseException], *fragments: str) -> Iterator[pytest.ExceptionInfo]:
    with pytest.raises(exc_type) as info:
        yield info
    msg = str(info.value)
    for f in fragments:
        assert f in msg, f"message {msg!r} does not mention {f!r}"
    assert "expected" in msg, f"message {msg!r} does not say what was expected"


@pytest.fixture
def raises_naming() -> Callable[..., contextmanager]:
    """``with raises_naming(ShapeError, "theta"):`` asserts the type, the argument and "expected"."""
    return _raises_naming


# --------------------------------------------------------------------------------------------------
# the learning stack: a tiny dataset and a tiny trained run, shared by the training, TTA and
# evaluation tests (built once per session: a few seconds)
# --------------------------------------------------------------------------------------------------


def tiny_config(**over: object) -> Any:
    """The `tiny` training preset with short schedules for tests."""
    from didp.train.config import config_from_preset

    over = {"steps": 30, "eval_every": 15, "log_every": 5, **over}
    return config_from_preset("tiny", **over)  # type: ignore[arg-type]


@pytest.fixture(scope="session")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """120 trajectories (80 train / 40 test)."""
    from didp import datagen
    from didp.config import DatagenConfig

    out = tmp_path_factory.mktemp("ds") / "whip"
    datagen.generate(out, DatagenConfig(n=120, n_test=40, shard_size=60, seed=5), progress=False)
    return out


@pytest.fixture(scope="session")
def rope_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """90 trajectories (60 train / 30 test), each on its own rope of the rope family."""
    from didp import datagen
    from didp.config import DatagenConfig

    out = tmp_path_factory.mktemp("ds") / "ropes"
    datagen.generate(out, DatagenConfig(preset="ropes", n=90, n_test=30, shard_size=30, seed=2,
                                        ropes=True), progress=False)
    return out


def train_tiny(dataset: Path, tmp_path_factory: pytest.TempPathFactory, name: str,
               **over: object) -> Path:
    """A new run NAME of the `tiny` preset (``tiny_config(**over)``) on `dataset`, one thread."""
    from didp.train.loop import Runtime, train

    run = tmp_path_factory.mktemp("runs") / name
    train(dataset, run, tiny_config(**over), runtime=Runtime(threads=1, progress=False))
    return run


def run_metrics(run: Path) -> list[dict[str, Any]]:
    """The records of a run's metrics.jsonl."""
    import json

    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="session")
def tiny_run(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 60-step full/IL run of the tiny preset on `dataset`."""
    return train_tiny(dataset, tmp_path_factory, "tiny", steps=60, eval_every=20)


@pytest.fixture(scope="session")
def jacobian_dataset(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`dataset` with its Jacobian layer (python -m didp.datagen --out DIR --jacobians)."""
    import shutil

    from didp.datagen.jacobians import add_jacobians

    out = tmp_path_factory.mktemp("ds") / "whip-jacobians"
    shutil.copytree(dataset, out)
    add_jacobians(out, threads=2, progress=False)
    return out
