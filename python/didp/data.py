"""Reading a whip dataset directory (written by `python -m didp.datagen`) and normalising it.

    from didp.data import WhipDataset, Normalizer

    train = WhipDataset("data/whip-paper", split="train")
    item = train[0]                       # {"id", "theta" (2, 4), "q" (51, 20), "qd", "torque",
                                          #  "points" (51, 21, 3), "points_vel", "goal" (3,)}
    q = train.array("q")                  # (50000, 51, 20) float64, read shard by shard
    norm = Normalizer.fit(train, fields=("q", "qd"))
    norm.save("runs/x/normalizer.safetensors")
    x = norm.normalize("q", q)            # (q - mean) / std per dimension (the last axis)

Nothing is loaded up front but meta.json and the split's rows of index.parquet: items are read
from the shards on demand (safetensors slices), whole fields shard by shard, and statistics are
accumulated shard by shard, so memory stays bounded by one shard whatever the dataset size.
torch is needed only by `WhipDataset.as_torch()` and by `Normalizer` methods given torch tensors.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from safetensors import safe_open
from safetensors.numpy import save_file

FORMAT = "didp-whip-dataset"
FORMAT_VERSION = 1
# Per-trajectory arrays of a shard ("t" is shared by all rows and exposed as WhipDataset.t).
FIELDS = ("theta", "q", "qd", "torque", "points", "points_vel", "goal")
# The array only a rope-family dataset (``--preset ropes``) has: each trajectory's rope (4,).
ROPE_FIELD = "rope"
# Its four parameters: `sim.ROPE_PARAMS` (named here too, so that reading data needs no simulator)
# and their index.parquet columns.
ROPE_PARAMS = ("length", "density", "youngs_modulus", "damping")
ROPE_COLUMNS = tuple(f"rope_{name}" for name in ROPE_PARAMS)
SPLITS = ("train", "test", "all")


class DatasetError(ValueError):
    """A dataset directory that cannot be read as a didp whip dataset (a ``ValueError``, like
    every other bad input)."""


def load_meta(path: str | os.PathLike[str]) -> dict[str, Any]:
    """meta.json of a complete dataset directory (DatasetError if missing, foreign or unfinished)."""
    p = Path(path) / "meta.json"
    if not p.exists():
        raise DatasetError(f"path: expected a dataset directory holding meta.json, got {Path(path)} "
                           "(no meta.json)")
    try:
        meta = json.loads(p.read_text(encoding="utf-8"))
    except ValueError as e:
        raise DatasetError(f"{p}: not valid JSON ({e})") from e
    if meta.get("format") != FORMAT:
        raise DatasetError(f"{p}: format expected {FORMAT!r}, got {meta.get('format')!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{p}: format_version expected {FORMAT_VERSION}, got "
                           f"{meta.get('format_version')!r}")
    if meta.get("status") != "complete":
        raise DatasetError(f"{p}: status expected 'complete', got {meta.get('status')!r} (an "
                           "interrupted run: finish it with `python -m didp.datagen --out DIR --resume`)")
    return meta


class WhipDataset:
    """One split of a dataset directory, read lazily.

    Args:
        path: the dataset directory (meta.json, index.parquet, shards/).
        split: "train", "test" or "all".
        fields: the arrays `__getitem__` returns (default all of FIELDS).

    `len(ds)` is the number of trajectories of the split, `ds[i]` a dict of numpy arrays of the
    i-th one (ids increase with i), `ds.array(name)` a field for the whole split, `ds.index` the
    split's rows of index.parquet (a polars DataFrame), `ds.t` the frame times (F,) [s],
    `ds.ropes()` each trajectory's rope (n, 4). A rope-family dataset (`has_ropes`) also has the
    field "rope"; a dataset with the Jacobian layer (`has_jacobians`, made by ``python -m
    didp.datagen … --jacobians``) gives `ds.goal_jacobians()`, each trajectory's d goal / d θ.
    """

    def __init__(self, path: str | os.PathLike[str], split: str = "train",
                 fields: Sequence[str] | None = None) -> None:
        if split not in SPLITS:
            raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
        self.path = Path(path)
        self.meta = load_meta(self.path)
        self.split = split
        self.has_ropes = ROPE_FIELD in self.meta["arrays"]
        self.has_jacobians = "jacobians" in self.meta
        self.available_fields = FIELDS + ((ROPE_FIELD,) if self.has_ropes else ())
        self.fields = tuple(self.available_fields if fields is None else fields)
        unknown = [f for f in self.fields if f not in self.available_fields]
        if unknown:
            raise ValueError(f"fields: expected names among {self.available_fields}, got unknown "
                             f"{unknown}")
        index = pl.read_parquet(self.path / "index.parquet")
        self.index = index if split == "all" else index.filter(pl.col("split") == split)
        self._shard = self.index["shard"].to_numpy().astype(np.int64)
        self._row = self.index["row"].to_numpy().astype(np.int64)
        self._ids = self.index["id"].to_numpy()
        self._files = {s["shard"]: self.path / s["file"] for s in self.meta["shards"]}
        self._handles: dict[int, Any] = {}
        self._t: np.ndarray | None = None

    # -- basics ---------------------------------------------------------------------------------

    def __len__(self) -> int:
        return self.index.height

    def __repr__(self) -> str:
        return f"WhipDataset({str(self.path)!r}, split={self.split!r}, n={len(self)})"

    @property
    def ids(self) -> np.ndarray:
        """Trajectory ids of the split, (n,) int64."""
        return self._ids.copy()

    @property
    def n_frames(self) -> int:
        """Frames per trajectory (51 for the benchmark)."""
        return int(self.meta["simulation"]["n_frames"])

    @property
    def t(self) -> np.ndarray:
        """Frame times (F,) [s]."""
        if self._t is None:
            first = min(self._files)
            self._t = self._open(first).get_tensor("t")
        return self._t

    def shape(self, field: str) -> tuple[int, ...]:
        """Shape of one trajectory's `field`, e.g. (51, 20) for "q"."""
        self._check_field(field)
        spec = self.meta["arrays"][field]["shape"]
        return tuple(int(d) for d in spec[1:])

    def _check_field(self, field: str) -> None:
        if field not in self.available_fields:
            extra = (f" ({ROPE_FIELD!r} is in rope-family datasets only: --preset ropes)"
                     if field == ROPE_FIELD else "")
            raise ValueError(f"field: expected one of {self.available_fields}, got "
                             f"{field!r}{extra}")

    def _open(self, shard: int) -> Any:
        handle = self._handles.get(shard)
        if handle is None:
            file = self._files.get(shard)
            if file is None or not file.exists():
                raise DatasetError(f"shard {shard}: file {file} is missing")
            handle = safe_open(str(file), framework="np")
            self._handles[shard] = handle
        return handle

    def __getstate__(self) -> dict[str, Any]:
        # safetensors handles cannot be pickled (DataLoader workers); each process reopens its own.
        state = dict(self.__dict__)
        state["_handles"] = {}
        return state

    def close(self) -> None:
        """Drop the open shard handles (they are reopened on demand)."""
        self._handles.clear()

    # -- items ----------------------------------------------------------------------------------

    def __getitem__(self, i: int) -> dict[str, Any]:
        n = len(self)
        if not isinstance(i, (int, np.integer)):
            raise TypeError(f"index: expected an int, got {type(i).__name__}")
        if not -n <= i < n:
            raise IndexError(f"index: expected -{n} <= i < {n} ({self.split} split), got {i}")
        i = int(i) % n
        handle = self._open(int(self._shard[i]))
        row = int(self._row[i])
        item: dict[str, Any] = {"id": int(self._ids[i])}
        for field in self.fields:
            item[field] = handle.get_slice(field)[row]
        return item

    # -- whole fields, streamed -----------------------------------------------------------------

    def iter_shards(self, fields: Sequence[str]) -> Iterator[tuple[np.ndarray, dict[str, np.ndarray]]]:
        """Yield, shard by shard, (positions in the split, {field: rows of that shard}).

        Only the split's rows are returned; each shard is read once and released before the next.
        """
        for f in fields:
            self._check_field(f)
        order = np.arange(len(self))
        for shard in sorted(set(self._shard.tolist())):
            sel = order[self._shard == shard]
            rows = self._row[sel]
            handle = self._open(shard)
            contiguous = rows.size > 0 and np.array_equal(rows, np.arange(rows[0], rows[0] + rows.size))
            arrays = {}
            for f in fields:
                if contiguous:
                    arrays[f] = handle.get_slice(f)[int(rows[0]):int(rows[-1]) + 1]
                else:
                    arrays[f] = handle.get_tensor(f)[rows]
            yield sel, arrays

    def array(self, field: str, dtype: Any = np.float64) -> np.ndarray:
        """`field` for every trajectory of the split, (n, *shape(field)), read shard by shard."""
        self._check_field(field)
        out = np.empty((len(self), *self.shape(field)), dtype=dtype)
        for sel, arrays in self.iter_shards([field]):
            out[sel] = arrays[field]
        return out

    def goals(self) -> np.ndarray:
        """Goals (n, 3) [m] (from index.parquet; identical to array("goal"))."""
        return self.index.select("goal_x", "goal_y", "goal_z").to_numpy()

    def ropes(self) -> np.ndarray:
        """Each trajectory's rope (n, 4) in ``sim.ROPE_PARAMS`` order [m, kg/m³, Pa, Pa s]: the
        rope columns of index.parquet for a rope-family dataset, else the model's one rope on
        every row."""
        if self.has_ropes:
            return self.index.select(ROPE_COLUMNS).to_numpy()
        rope = self.meta["model"]["rope"]
        row = [float(rope[k]) for k in ROPE_PARAMS]
        return np.tile(np.asarray(row, dtype=np.float64), (len(self), 1))

    def goal_jacobians(self) -> np.ndarray:
        """d goal / d θ of every trajectory of the split, (n, 3, 2, 4) [m/rad]: exact tangents of
        its rollout, from the dataset's Jacobian layer (DatasetError if it has none)."""
        if not self.has_jacobians:
            raise DatasetError(f"{self.path}: this dataset has no Jacobian layer; add it with "
                               f"`python -m didp.datagen --out {self.path} --jacobians`")
        layer = self.meta["jacobians"]
        name = layer["array"]
        files = {f["shard"]: self.path / f["file"] for f in layer["files"]}
        out = np.empty((len(self), *(int(d) for d in layer["shape"][1:])))
        order = np.arange(len(self))
        for shard in sorted(set(self._shard.tolist())):
            sel = order[self._shard == shard]
            file = files.get(shard)
            if file is None or not file.exists():
                raise DatasetError(f"shard {shard}: Jacobian file {file} is missing")
            with safe_open(str(file), framework="np") as f:
                out[sel] = f.get_tensor(name)[self._row[sel]]
        return out

    def thetas(self) -> np.ndarray:
        """θ (n, 2, 4) [rad] (from index.parquet; identical to array("theta"))."""
        cols = [f"theta_{j}_{s}" for j in range(2) for s in range(4)]
        return self.index.select(cols).to_numpy().reshape(-1, 2, 4)

    # -- torch ----------------------------------------------------------------------------------

    def as_torch(self, fields: Sequence[str] | None = None, dtype: Any = None) -> Any:
        """A `torch.utils.data.Dataset` (`TorchWhipDataset`) over this split: item i is
        {field: tensor, "id": int}. `dtype` (e.g. torch.float32) converts the float arrays;
        default keeps float64. Picklable, so DataLoader workers can use it."""
        base = self if fields is None else WhipDataset(self.path, self.split, fields)
        return _torch_dataset_class()(base, dtype)


def theta_frames(theta: Any) -> Any:
    """θ (…, 2, 4) [joint, set point] as the θ learning space's frames (…, 4, 2) [set point,
    joint], and back: the transpose of the last two axes is its own inverse. A torch tensor stays
    a tensor (a view); anything else becomes a NumPy array."""
    if type(theta).__module__.split(".")[0] == "torch":
        return theta.transpose(-1, -2)
    return np.swapaxes(np.asarray(theta), -1, -2)


_TORCH_CLASS: Any = None


def _torch_dataset_class() -> Any:
    """Builds (once) the torch Dataset class; torch is imported only here."""
    global _TORCH_CLASS
    if _TORCH_CLASS is None:
        import torch

        class TorchWhipDataset(torch.utils.data.Dataset):  # type: ignore[misc]
            """torch view of a WhipDataset: item i is {field: tensor, "id": int}."""

            def __init__(self, base: WhipDataset, dtype: Any = None) -> None:
                self.base = base
                self.dtype = dtype

            def __len__(self) -> int:
                return len(self.base)

            def __getitem__(self, i: int) -> dict[str, Any]:
                item = self.base[i]
                return {k: (torch.as_tensor(v, dtype=self.dtype) if isinstance(v, np.ndarray) else v)
                        for k, v in item.items()}

        # Pickle finds the class as didp.data.TorchWhipDataset (module __getattr__ below).
        TorchWhipDataset.__module__ = __name__
        TorchWhipDataset.__qualname__ = "TorchWhipDataset"
        _TORCH_CLASS = TorchWhipDataset
    return _TORCH_CLASS


def __getattr__(name: str) -> Any:
    if name == "TorchWhipDataset":  # built lazily, so importing didp.data never imports torch
        return _torch_dataset_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --------------------------------------------------------------------------------------------------
# statistics
# --------------------------------------------------------------------------------------------------


class RunningMoments:
    """Count, mean, sum of squared deviations, min and max, merged batch by batch (Chan et al.).

    `add(x)` reduces `x` over `axes` (the remaining axes are the statistic's shape), in float64.
    The merge order is the call order, so the result is deterministic for a fixed data order.
    """

    def __init__(self, axes: tuple[int, ...]) -> None:
        self.axes = axes
        self.count = 0
        self.mean: np.ndarray | None = None
        self.m2: np.ndarray | None = None
        self.min: np.ndarray | None = None
        self.max: np.ndarray | None = None

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64)
        n = int(np.prod([x.shape[a] for a in self.axes]))
        if n == 0:
            return
        mean = x.mean(axis=self.axes)
        m2 = ((x - np.expand_dims(mean, self.axes)) ** 2).sum(axis=self.axes)
        lo, hi = x.min(axis=self.axes), x.max(axis=self.axes)
        if self.mean is None:
            self.count, self.mean, self.m2, self.min, self.max = n, mean, m2, lo, hi
            return
        assert self.m2 is not None and self.min is not None and self.max is not None
        total = self.count + n
        delta = mean - self.mean
        self.mean = self.mean + delta * (n / total)
        self.m2 = self.m2 + m2 + delta * delta * (self.count * n / total)
        self.min = np.minimum(self.min, lo)
        self.max = np.maximum(self.max, hi)
        self.count = total

    @property
    def std(self) -> np.ndarray:
        """Population standard deviation."""
        if self.m2 is None:
            raise ValueError("RunningMoments: no data added")
        return np.sqrt(self.m2 / self.count)


def frame_moments(dataset: WhipDataset, field: str) -> RunningMoments:
    """Per-frame, per-dimension moments of `field` over the split's trajectories (shape (F, …))."""
    m = RunningMoments(axes=(0,))
    for _, arrays in dataset.iter_shards([field]):
        m.add(arrays[field])
    return m


class Normalizer:
    """Per-dimension affine normalisation of dataset fields, fitted on the train split.

    For field f with last-axis dimension D, `mean`, `std`, `min`, `max` are (D,) vectors over all
    trajectories and frames. mode "standard": x ↦ (x − mean) / scale with scale = std; mode
    "range": x ↦ 2 (x − min) / scale − 1 with scale = max − min, so the data span [−1, 1]. A
    dimension whose scale is below `eps` (constant in the data) gets scale 1, so it is only shifted.
    """

    MODES = ("standard", "range")

    def __init__(self, stats: dict[str, dict[str, np.ndarray]], mode: str = "standard",
                 eps: float = 1e-8, info: dict[str, str] | None = None) -> None:
        if mode not in self.MODES:
            raise ValueError(f"mode: expected one of {self.MODES}, got {mode!r}")
        for field, s in stats.items():
            missing = {"mean", "std", "min", "max"} - set(s)
            if missing:
                raise ValueError(f"stats[{field!r}]: missing {sorted(missing)}")
        self.stats = {f: {k: np.asarray(v, dtype=np.float64) for k, v in s.items()}
                      for f, s in stats.items()}
        self.mode = mode
        self.eps = float(eps)
        self.info = dict(info or {})

    @property
    def fields(self) -> tuple[str, ...]:
        """The normalised fields."""
        return tuple(self.stats)

    @classmethod
    def fit(cls, dataset: WhipDataset, fields: Sequence[str] = ("q", "qd"), mode: str = "standard",
            eps: float = 1e-8) -> Normalizer:
        """Fit on `dataset` (a train split), streaming its shards."""
        if dataset.split == "test":
            raise ValueError("dataset: expected the train split (fitting on test data leaks it), "
                             "got split 'test'")
        stats = {}
        for field in fields:
            ndim = 1 + len(dataset.shape(field))
            m = RunningMoments(axes=tuple(range(ndim - 1)))
            for _, arrays in dataset.iter_shards([field]):
                m.add(arrays[field])
            if m.mean is None:
                raise ValueError(f"dataset: the {dataset.split} split is empty")
            stats[field] = {"mean": m.mean, "std": m.std, "min": m.min, "max": m.max,
                            "count": np.array([m.count], dtype=np.float64)}
        info = {"dataset": str(dataset.path), "split": dataset.split,
                "model_hash": str(dataset.meta.get("model_hash")),
                "dataset_seed": str(dataset.meta["config"]["seed"]),
                "n_trajectories": str(len(dataset))}
        return cls(stats, mode=mode, eps=eps, info=info)

    def with_arrays(self, arrays: dict[str, np.ndarray]) -> Normalizer:
        """A copy that also normalises each ``arrays[name]`` (n, …, D), fitted on it over every
        axis but the last (for fields that are not stored in this layout, such as θ as frames:
        :func:`theta_frames`)."""
        stats = dict(self.stats)
        for name, x in arrays.items():
            x = np.asarray(x, dtype=np.float64)
            m = RunningMoments(axes=tuple(range(x.ndim - 1)))
            m.add(x)
            if m.mean is None:
                raise ValueError(f"arrays[{name!r}]: expected data, got an empty array")
            stats[name] = {"mean": m.mean, "std": m.std, "min": m.min, "max": m.max,
                           "count": np.array([m.count], dtype=np.float64)}
        return Normalizer(stats, mode=self.mode, eps=self.eps, info=self.info)

    def affine(self, field: str) -> tuple[np.ndarray, np.ndarray]:
        """(shift, scale) of `field`: normalised = (x − shift) / scale."""
        if field not in self.stats:
            raise KeyError(f"field: expected one of {self.fields}, got {field!r}")
        s = self.stats[field]
        if self.mode == "standard":
            scale = s["std"]
            shift = s["mean"]
        else:
            scale = (s["max"] - s["min"]) / 2.0
            shift = (s["max"] + s["min"]) / 2.0
        scale = np.where(scale < self.eps, 1.0, scale)
        return shift, scale

    def _check(self, field: str, x: Any) -> tuple[Any, Any, Any]:
        """(x as an array, shift and scale as arrays of x's kind, dtype and device)."""
        shift, scale = self.affine(field)
        if type(x).__module__.split(".")[0] == "torch":
            import torch

            dtype = x.dtype if x.is_floating_point() else torch.float64
            x = x.to(dtype)
            shift = torch.as_tensor(shift, dtype=dtype, device=x.device)
            scale = torch.as_tensor(scale, dtype=dtype, device=x.device)
        else:
            x = np.asarray(x)
            if x.dtype not in (np.float16, np.float32, np.float64):
                x = x.astype(np.float64)
            shift, scale = shift.astype(x.dtype), scale.astype(x.dtype)
        d = shift.shape[0]
        if x.ndim == 0 or x.shape[-1] != d:
            raise ValueError(f"x: expected a last axis of {d} for field {field!r}, got shape "
                             f"{tuple(x.shape)}")
        return x, shift, scale

    def normalize(self, field: str, x: Any) -> Any:
        """Normalised `x` (numpy array or torch tensor whose last axis is the field's dimensions);
        float32/float16 input stays in its dtype, torch tensors on their device."""
        x, shift, scale = self._check(field, x)
        return (x - shift) / scale

    def unnormalize(self, field: str, x: Any) -> Any:
        """Inverse of `normalize`."""
        x, shift, scale = self._check(field, x)
        return x * scale + shift

    # -- persistence ----------------------------------------------------------------------------

    def tensors(self) -> dict[str, np.ndarray]:
        """Flat {"<field>.<stat>": array} (what `save` writes; embeddable in a checkpoint)."""
        return {f"{field}.{k}": np.ascontiguousarray(v) for field, s in self.stats.items()
                for k, v in s.items()}

    def metadata(self) -> dict[str, str]:
        """String metadata saved beside the tensors: one key (safetensors writes several keys in
        hash-map order, so one key keeps the file's bytes reproducible)."""
        spec = {"kind": "didp.data.Normalizer", "mode": self.mode, "eps": self.eps,
                "fields": list(self.fields), "info": self.info}
        return {"didp.normalizer": json.dumps(spec, sort_keys=True)}

    @classmethod
    def from_tensors(cls, tensors: dict[str, np.ndarray], metadata: dict[str, str]) -> Normalizer:
        """Inverse of (`tensors()`, `metadata()`)."""
        try:
            spec = json.loads(metadata["didp.normalizer"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError("metadata: expected a 'didp.normalizer' JSON entry (written by "
                             f"Normalizer.save), got keys {sorted(metadata or {})}") from e
        stats: dict[str, dict[str, np.ndarray]] = {}
        for field in spec["fields"]:
            stats[field] = {k.split(".", 1)[1]: np.asarray(v) for k, v in tensors.items()
                            if k.split(".", 1)[0] == field}
        return cls(stats, mode=spec["mode"], eps=float(spec["eps"]), info=spec["info"])

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write to a safetensors file (atomically: temporary name, then rename)."""
        from didp.atomic import commit, tmp_name

        path = Path(path)
        tmp = tmp_name(path)
        save_file(self.tensors(), str(tmp), metadata=self.metadata())
        commit(tmp, path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Normalizer:
        """Read a file written by `save`."""
        with safe_open(str(path), framework="np") as f:
            tensors = {k: f.get_tensor(k) for k in f.keys()}
            metadata = f.metadata() or {}
        return cls.from_tensors(tensors, metadata)
