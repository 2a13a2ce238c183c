"""Configurations of the runnable commands, one dataclass each (every field commented).

`DatagenConfig` drives `python -m didp.datagen` (see that module's docstring for the commands).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

# Named datasets. `paper` is the benchmark (docs/benchmark.md, paper §4.1); `small` is the
# quickstart's; `ropes` is the benchmark's size with every trajectory on its own rope of the rope
# family (docs/ropes.md).
DATAGEN_PRESETS: dict[str, dict[str, int | bool]] = {
    "paper": {"n": 55_000, "n_test": 5_000},
    "small": {"n": 2_000, "n_test": 200},
    "ropes": {"n": 55_000, "n_test": 5_000, "ropes": True},
}


@dataclass(frozen=True)
class DatagenConfig:
    """Everything that determines the bytes of a generated dataset (plus `threads`, which does not)."""

    preset: str = "small"  # name recorded in meta.json; the sizes below are what counts
    n: int = 2_000  # accepted trajectories in all (train + test); diverged candidates don't count
    n_test: int = 200  # the last n_test ids form the test split, the first n - n_test the train split
    seed: int = 0  # master seed; shard k draws θ from numpy PCG64(SeedSequence(seed, spawn_key=(k,)))
    shard_size: int = 1_000  # trajectories per shard file; changes the bytes, so it is recorded
    stride: int = 10  # record every `stride`-th RK4 step (and t = 0): frames every stride·dt seconds
    dt: float = 1e-3  # RK4 step [s] (1 ms for the benchmark, docs/benchmark.md)
    duration: float = 0.5  # horizon T [s] (0.5 s, 500 steps for the benchmark)
    threads: int | None = None  # simulator threads (None: all cores); never changes a single byte
    # each trajectory on its own rope, drawn from the rope family (`didp.ropes.sample_ropes`);
    # False: every trajectory on the model's rope
    ropes: bool = False

    def __post_init__(self) -> None:
        def bad(name: str, expected: str, actual: object) -> ValueError:
            return ValueError(f"{name}: expected {expected}, got {actual!r}")

        if self.preset not in DATAGEN_PRESETS:
            raise bad("preset", f"one of {sorted(DATAGEN_PRESETS)}", self.preset)
        for name in ("n", "shard_size", "stride"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise bad(name, "an integer >= 1", value)
        if not isinstance(self.n_test, int) or not 0 <= self.n_test < self.n:
            raise bad("n_test", f"an integer in [0, n) = [0, {self.n})", self.n_test)
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise bad("seed", "an integer >= 0", self.seed)
        if not isinstance(self.ropes, bool):
            raise bad("ropes", "a bool", self.ropes)
        if self.threads is not None and (not isinstance(self.threads, int) or self.threads < 1):
            raise bad("threads", "None or an integer >= 1", self.threads)
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise bad("dt", "a finite number > 0", self.dt)
        steps = self.duration / self.dt
        if not (math.isfinite(steps) and steps >= 1 and abs(steps - round(steps)) < 1e-9 * steps):
            raise bad("duration", f"a whole number (>= 1) of steps of dt = {self.dt}", self.duration)
        if round(steps) % self.stride != 0:
            raise bad("stride", f"a divisor of the {round(steps)} RK4 steps", self.stride)

    @classmethod
    def from_preset(cls, preset: str, **overrides: object) -> DatagenConfig:
        """The preset's sizes with `overrides` (None values are ignored). A custom `n` without
        `n_test` keeps the preset's test fraction (rounded): paper 1/11, small 1/10."""
        if preset not in DATAGEN_PRESETS:
            raise ValueError(f"preset: expected one of {sorted(DATAGEN_PRESETS)}, got {preset!r}")
        sizes = dict(DATAGEN_PRESETS[preset])
        given = {k: v for k, v in overrides.items() if v is not None}
        if "n" in given and "n_test" not in given:
            fraction = sizes["n_test"] / sizes["n"]
            given["n_test"] = min(int(round(fraction * int(given["n"]))), int(given["n"]) - 1)
        return cls(preset=preset, **{**sizes, **given})  # type: ignore[arg-type]

    @property
    def n_train(self) -> int:
        """Size of the train split (ids 0 … n_train − 1)."""
        return self.n - self.n_test

    @property
    def n_shards(self) -> int:
        """Number of shard files: ceil(n / shard_size)."""
        return -(-self.n // self.shard_size)

    @property
    def steps(self) -> int:
        """RK4 steps per rollout."""
        return round(self.duration / self.dt)

    @property
    def n_frames(self) -> int:
        """Recorded frames per trajectory, t = 0 included (51 for the benchmark)."""
        return self.steps // self.stride + 1

    def identity(self) -> dict[str, object]:
        """The fields that determine the dataset's bytes (all but `threads`; `ropes` only when set,
        so that a one-rope dataset's meta.json keeps its bytes)."""
        d = asdict(self)
        d.pop("threads")
        if not self.ropes:
            d.pop("ropes")
        return d
