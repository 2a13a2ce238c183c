"""Shared fixtures of the Python suite."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from didp import sim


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
