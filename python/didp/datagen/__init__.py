"""Generate, verify and describe the whip benchmark dataset (docs/benchmark.md, paper §4.1).

Commands::

    python -m didp.datagen --out data/whip-small                      # preset small: 2,000 trajectories
    python -m didp.datagen --out data/whip-paper --preset paper       # the benchmark: 55,000 (50k/5k)
    python -m didp.datagen --out data/whip-paper --resume             # continue an interrupted run
    python -m didp.datagen --verify data/whip-paper                   # schema, counts, checksums
    python -m didp.datagen --describe data/whip-paper [--out FIGDIR]  # Figure 3 (PNGs) + text summary
    python -m didp.datagen --out data/whip-paper --jacobians          # add each d goal/dθ (a layer)

Split across processes or machines that share the output directory (docs/scaling.md)::

    python -m didp.datagen --out /shared/whip --preset paper --shards 0:28    # machine 1
    python -m didp.datagen --out /shared/whip --preset paper --shards 28:55   # machine 2
    python -m didp.datagen --finalize /shared/whip                            # once, after both

Options of a run: ``--n N`` (accepted trajectories), ``--n-test N``, ``--seed S``, ``--threads T``,
``--shard-size K``, ``--stride 10``, ``--model model.json`` (a `sim.WhipModel` description),
``--shards START:STOP`` (only these shards, half-open; the dataset is left for ``--finalize``),
``--quiet`` (no progress bar).

What a run does: every shard k draws its θ from its own seeded generator and keeps the rollouts
that did not diverge (`didp.datagen.shards`), so shards are independent: a resumed run, a run on
any number of threads, and ranges of shards made by different processes all write the bytes of
one uninterrupted run. ``--resume`` refuses to continue a run whose simulator fingerprint (the
bits of two fixed rollouts, `meta.simulator_fingerprint`) differs from this build's on this CPU,
so a dataset never mixes shards from two simulators.

Split. Ids 0 … n_train − 1 are the train split, the last n_test ids the test split. The θ are
i.i.d., so this is a uniformly random split, and it is a function of (seed, n, n_test, K) only.

The files of a dataset directory are described in `didp.datagen.layout`. The modules:

- `layout`: file names, shard numbering and ranges, `DatagenError`;
- `shards`: one shard: θ sampling, simulation, its safetensors file, its index rows;
- `meta`: meta.json, the simulator fingerprint, the dataset identity; `card`: the dataset card;
- `locks`: the directory and shard locks that let processes share a directory;
- `generation`: `generate` (all shards, or a range); `finalization`: `finalize` (check all
  shards, write index, card, meta.json); `sessions`: generation.json;
- `jacobians`: the Jacobian layer (each trajectory's exact d goal/dθ beside its shard);
- `verification`: `verify`; `summary`: `describe`; `cli`: `main`.
"""

from didp.datagen.card import dataset_card
from didp.datagen.cli import main
from didp.datagen.finalization import finalize
from didp.datagen.generation import generate
from didp.datagen.layout import (CARD_FILE, FORMAT, FORMAT_VERSION, INDEX_FILE, META_FILE,
                                 PROGRESS_DIR, RUN_FILE, SHARD_DIR, DatagenError,
                                 parse_shard_range, shard_path)
from didp.datagen.meta import IDENTITY_KEYS, base_meta, simulator_fingerprint
from didp.datagen.shards import (ARRAYS, INDEX_COLUMNS_DOC, INDEX_SCHEMA, THETA_COLUMNS,
                                 read_shard, sample_theta, shard_index, shard_rng, simulate_shard,
                                 write_shard)
from didp.datagen.summary import describe
from didp.datagen.verification import verify

__all__ = [
    "ARRAYS",
    "CARD_FILE",
    "FORMAT",
    "FORMAT_VERSION",
    "IDENTITY_KEYS",
    "INDEX_COLUMNS_DOC",
    "INDEX_FILE",
    "INDEX_SCHEMA",
    "META_FILE",
    "PROGRESS_DIR",
    "RUN_FILE",
    "SHARD_DIR",
    "THETA_COLUMNS",
    "DatagenError",
    "base_meta",
    "dataset_card",
    "describe",
    "finalize",
    "generate",
    "main",
    "parse_shard_range",
    "read_shard",
    "sample_theta",
    "shard_index",
    "shard_path",
    "shard_rng",
    "simulate_shard",
    "simulator_fingerprint",
    "verify",
    "write_shard",
]
