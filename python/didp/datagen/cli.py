"""The command line, ``python -m didp.datagen`` (the commands are listed in `didp.datagen`)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from didp.config import DATAGEN_PRESETS, DatagenConfig
from didp.data import DatasetError
from didp.datagen.finalization import finalize
from didp.datagen.generation import generate
from didp.datagen.jacobians import add_jacobians, finish_jacobians, layer_summary
from didp.datagen.layout import META_FILE, DatagenError, parse_shard_range, record_path
from didp.datagen.meta import read_meta
from didp.datagen.summary import describe
from didp.datagen.verification import verify


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m didp.datagen",
        description="Generate (--out), finish (--finalize), check (--verify) or describe "
                    "(--describe) the whip benchmark dataset (docs/benchmark.md; splitting the "
                    "generation across machines: docs/scaling.md).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--verify", metavar="DIR", help="check a dataset directory; exit 1 on damage")
    mode.add_argument("--describe", metavar="DIR", help="draw Figure 3 and print a summary")
    mode.add_argument("--finalize", metavar="DIR",
                      help="finish a dataset whose shards --shards runs wrote: check that every "
                           "shard is done and intact, then write index.parquet, README.md and "
                           "meta.json")
    p.add_argument("--out", metavar="DIR",
                   help="dataset directory to write (with --describe: the figure directory, "
                        "default DIR/figures)")
    p.add_argument("--shards", metavar="START:STOP", default=None,
                   help="generate only shards START … STOP-1 (half-open; 0:8 is the first 8) into "
                        "--out and leave the dataset unfinished; runs over disjoint ranges may "
                        "share --out at the same time, on one machine or many; then --finalize "
                        "DIR. Without it a run makes all shards and finishes the dataset")
    p.add_argument("--preset", choices=sorted(DATAGEN_PRESETS), default=None,
                   help="small (2,000 trajectories), paper (55,000, the benchmark) or ropes "
                        "(55,000, each on its own rope of the rope family: docs/ropes.md); "
                        "default small, or the recorded one with --resume")
    p.add_argument("--n", type=int, default=None, help="accepted trajectories (overrides the preset)")
    p.add_argument("--n-test", type=int, default=None,
                   help="test-split size (default: the preset's fraction of --n)")
    p.add_argument("--seed", type=int, default=None, help="master seed (default 0)")
    p.add_argument("--threads", type=int, default=None,
                   help="simulator threads (default: all cores); never changes the output")
    p.add_argument("--shard-size", type=int, default=None, help="trajectories per shard (default 1000)")
    p.add_argument("--stride", type=int, default=None, help="record every STRIDE-th 1 ms step (default 10)")
    p.add_argument("--model", metavar="JSON", default=None,
                   help="a sim.WhipModel description (JSON) instead of the default model")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run in --out, with its recorded settings")
    p.add_argument("--jacobians", action="store_true",
                   help="also store each trajectory's exact d goal / d θ (3 × 8, forward-mode "
                        "tangents) in DIR/jacobians/; adds them to a finished dataset given by "
                        "--out, continues an interrupted layer, and with --finalize lists them "
                        "(docs/benchmark.md, First-order track)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _config_from_args(args: argparse.Namespace, out: Path) -> tuple[DatagenConfig, Any]:
    from didp import sim

    given = {"n": args.n, "n_test": args.n_test, "seed": args.seed, "shard_size": args.shard_size,
             "stride": args.stride, "threads": args.threads}
    preset = args.preset
    model = None
    if args.model is not None:
        try:
            model = sim.WhipModel.from_dict(json.loads(Path(args.model).read_text(encoding="utf-8")))
        except (OSError, ValueError) as e:
            raise DatagenError(f"--model {args.model}: cannot load a model description ({e})") from e
    old = read_meta(out) if (args.resume or args.jacobians) and out.is_dir() else None
    if old is not None:
        # --resume (and --jacobians, which adds to the dataset there): whatever was not given on
        # the command line is what the run started with.
        recorded = old["config"]
        preset = preset or recorded["preset"]
        for key in ("n", "n_test", "seed", "shard_size", "stride"):
            if given[key] is None:
                given[key] = recorded[key]
        if model is None:
            model = sim.WhipModel.from_dict(old["model"])
    cfg = DatagenConfig.from_preset(preset or "small", **given)
    return cfg, model


def _print_counts(out: Path | str, meta: dict[str, Any]) -> None:
    c = meta["counts"]
    print(f"{out}: {c['accepted']:,} trajectories ({c['train']:,} train / {c['test']:,} test), "
          f"{c['rejected']:,} diverged candidate(s) dropped, acceptance rate "
          f"{c['acceptance_rate']:.4f}")


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status (0 ok, 1 damaged dataset, 2 error)."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    command = ["python", "-m", "didp.datagen", *(sys.argv[1:] if argv is None else argv)]
    try:
        other_mode = any(x is not None for x in (args.verify, args.describe, args.finalize))
        if args.shards is not None and (args.out is None or other_mode):
            raise DatagenError("--shards: expected with --out DIR (it chooses which shards a "
                               "generating run writes)")
        if args.verify is not None:
            problems = verify(args.verify)
            if problems:
                print(f"{args.verify}: {len(problems)} problem(s):", file=sys.stderr)
                for prob in problems:
                    print(f"  - {prob}", file=sys.stderr)
                return 1
            meta = json.loads((Path(args.verify) / META_FILE).read_text(encoding="utf-8"))
            layer = (f"; Jacobian layer: {layer_summary(meta)}, checksums match and "
                     "recomputed Jacobians agree" if "jacobians" in meta else "")
            print(f"{args.verify}: OK ({meta['counts']['accepted']:,} trajectories in "
                  f"{len(meta['shards'])} shards; checksums, schema and index match{layer})")
            return 0
        if args.describe is not None:
            print(describe(args.describe, args.out))
            return 0
        if args.jacobians and (args.verify is not None or args.describe is not None):
            raise DatagenError("--jacobians: expected with --out DIR or --finalize DIR")
        if args.finalize is not None:
            meta = finalize(args.finalize, argv=command)
            if args.jacobians:
                meta = finish_jacobians(args.finalize)
            _print_counts(args.finalize, meta)
            return 0
        if args.out is None:
            raise DatagenError("--out: expected the dataset directory to write, got nothing "
                               "(or use --verify DIR / --describe DIR / --finalize DIR)")
        out = Path(args.out)
        cfg, model = _config_from_args(args, out)
        shards = None if args.shards is None else parse_shard_range(args.shards, cfg.n_shards)
        meta = generate(out, cfg, resume=args.resume, model=model, progress=not args.quiet,
                        argv=command, shards=shards)
        if args.jacobians:
            meta = add_jacobians(out, threads=cfg.threads, shards=shards,
                                 progress=not args.quiet, argv=command)
            if "jacobians" in meta:
                print(f"{out}: Jacobian layer complete: {layer_summary(meta)}")
        if meta.get("status") == "complete":
            _print_counts(out, meta)
        else:
            done = sum(record_path(out, k).exists() for k in range(cfg.n_shards))
            assert shards is not None
            print(f"{out}: shards {shards.start}:{shards.stop} done; {done} of {cfg.n_shards} "
                  "shards of the dataset are done. Once all are, finish it with "
                  f"`python -m didp.datagen --finalize {out}{' --jacobians' * args.jacobians}`")
        return 0
    except (DatagenError, DatasetError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except ValueError as e:  # bad option values (DatagenConfig) and the like
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted; continue with the same command plus --resume", file=sys.stderr)
        return 130
