"""The dataset card: the README.md written into a finished dataset directory.

It is a function of meta.json only, so a regenerated dataset has the very same card. Its text is
part of every dataset's bytes: keep it byte for byte, or a regenerated dataset no longer equals the
published one (`--verify` does not check the card, but a byte comparison of two copies does).
"""

from __future__ import annotations

from typing import Any

from didp.config import DatagenConfig


def _canonical_command(cfg: DatagenConfig, custom_model: bool) -> str:
    parts = ["python -m didp.datagen --out DIR", f"--preset {cfg.preset}"]
    preset = DatagenConfig.from_preset(cfg.preset)
    if cfg.n != preset.n or cfg.n_test != preset.n_test:
        parts += [f"--n {cfg.n}", f"--n-test {cfg.n_test}"]
    parts += [f"--seed {cfg.seed}"]
    if cfg.shard_size != preset.shard_size:
        parts.append(f"--shard-size {cfg.shard_size}")
    if cfg.stride != preset.stride:
        parts.append(f"--stride {cfg.stride}")
    if custom_model:
        parts.append("--model model.json  # model.json: the \"model\" object of meta.json")
    return " ".join(parts)


def dataset_card(meta: dict[str, Any]) -> str:
    """The README.md written into a finished dataset directory (a function of meta.json only)."""
    c = meta["config"]
    cfg = DatagenConfig(**c)
    counts = meta["counts"]
    default_hash = _default_model_hash()
    custom = default_hash is not None and meta["model_hash"] != default_hash
    size_mb = sum(s["bytes"] for s in meta["shards"]) / 1e6
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    lines = [
        f"# didp whip benchmark dataset ({c['preset']} preset, {c['n']:,} trajectories)",
        "",
        "Simulated trajectories of a two-joint robot arm whipping a "
        + ("rope" if cfg.ropes else "1 m rope") + " in 3D, the benchmark of",
        "the DIDP paper (“Dynamic Manipulation of Deformable Objects in 3D: Simulation, Benchmark and",
        "Learning Strategy”, §4.1), produced by the `didp` package's Geometric Variable Strain (GVS)",
        "simulator. The task: given a goal p ∈ R³, find a joint trajectory whose rope tip passes",
        "through p at t = T. Each trajectory's goal is the rope-tip position at t = T.",
        "",
        "## How it was made",
        "",
        "```",
        _canonical_command(cfg, custom),
        "```",
        "",
        f"- didp {meta['didp_version']}, format `{meta['format']}` version {meta['format_version']}, "
        f"model hash `{meta['model_hash']}` (full description in meta.json).",
        "- θ ∈ R^{2×4}: θ[0, :] ~ U[−π, π], θ[1, :] ~ U[−π/2, π/4], independent; row j holds joint",
        "  j's set points for four equal segments of [0, T]; each joint follows a critically damped",
        "  third-order filter of that reference from rest (docs/benchmark.md).",
        *(_rope_family_lines(meta["rope_family"]) if cfg.ropes else []),
        f"- RK4 with dt = {cfg.dt:g} s over T = {cfg.duration:g} s ({cfg.steps} steps), every "
        f"{cfg.stride}th step recorded: {cfg.n_frames} frames at {cfg.dt * cfg.stride * 1e3:g} ms.",
        f"- Seed {cfg.seed}; shard k (of {cfg.shard_size:,} rows) draws from "
        "`default_rng(SeedSequence(seed, spawn_key=(k,)))`; diverged rollouts are dropped and",
        "  counted. Regenerating with the command above gives the same bytes (sha256 in meta.json),",
        "  whatever the thread count; `--verify` checks a copy.",
        "",
        "## Counts",
        "",
        "| | |",
        "|---|---|",
        f"| accepted trajectories | {counts['accepted']:,} |",
        f"| train / test | {meta['split']['n_train']:,} / {meta['split']['n_test']:,} |",
        f"| candidates simulated | {counts['candidates']:,} |",
        f"| rejected (diverged) | {counts['rejected']:,} |",
        f"| acceptance rate | {counts['acceptance_rate']:.4f} |",
        f"| shards | {len(meta['shards'])} |",
        f"| size of the shards | {size_mb:,.1f} MB |",
        "",
        "Split: " + meta["split"]["rule"] + ".",
        "",
        "## Files",
        "",
        "- `meta.json`: everything above, the model description, the array schema, and each shard's",
        "  rows, candidate and rejection counts, size and sha256.",
        "- `index.parquet`: one row per trajectory (polars / pandas / pyarrow can read it).",
        "- `shards/shard-KKKKK.safetensors`: the arrays of rows K·shard_size … (numpy, torch, …).",
        "- `generation.json`: wall time, threads and peak memory of the run that made this copy.",
        "",
        "### Arrays in every shard (float64 unless stated; n = rows of the shard)",
        "",
        "| name | shape | unit | meaning |",
        "|---|---|---|---|",
    ]
    for name, spec in meta["arrays"].items():
        shape = "(" + ", ".join(str(d) for d in spec["shape"]) + ")"
        lines.append(f"| `{name}` | {shape} | {cell(spec['unit'])} | {cell(spec['description'])} |")
    if "jacobians" in meta:
        lines += _jacobian_lines(meta)
    lines += ["", "### Columns of index.parquet", "", "| column | meaning |", "|---|---|"]
    for name, text in meta["index_columns"].items():
        lines.append(f"| `{name}` | {cell(text)} |")
    lines += [
        "",
        "## Loading",
        "",
        "```python",
        "from didp.data import WhipDataset, Normalizer",
        "",
        "train = WhipDataset(\"DIR\", split=\"train\")     # lazy: reads one row or one shard at a time",
        "item = train[0]                                  # dict: id, theta, q, qd, torque, points, …",
        "q = train.array(\"q\")                            # (n_train, 51, 20) float64",
        *(["ropes = train.ropes()                            # (n_train, 4): length, density, E, damping"]
          if cfg.ropes else []),
        *(["jac = train.goal_jacobians()                     # (n_train, 3, 2, 4): d goal / d θ [m/rad]"]
          if "jacobians" in meta else []),
        "norm = Normalizer.fit(train, fields=(\"q\", \"qd\"))  # per-dimension mean / std",
        "torch_ds = train.as_torch()                      # a torch.utils.data.Dataset",
        "```",
        "",
        "Without didp: `polars.read_parquet(\"DIR/index.parquet\")` and",
        "`safetensors.numpy.load_file(\"DIR/shards/shard-00000.safetensors\")`.",
        "",
        "`python -m didp.datagen --describe DIR` draws the overview figure (goals, state statistics,",
        "the system at a few instants) and prints the goal extent.",
        "",
        "## License",
        "",
        "Generated data, released under the same MIT license as the didp package that produced it;",
        "cite the DIDP paper when you use the benchmark.",
        "",
    ]
    return "\n".join(lines)


def _jacobian_lines(meta: dict[str, Any]) -> list[str]:
    layer = meta["jacobians"]
    shape = "(" + ", ".join(str(d) for d in layer["shape"]) + ")"
    total = sum(f["bytes"] for f in layer["files"])
    return [
        "",
        "### The Jacobian layer (`jacobians/jac-KKKKK.safetensors`, one file per shard)",
        "",
        "Added by `python -m didp.datagen --out DIR --jacobians`; each file holds `id` and the array",
        f"below for the rows of its shard ({total / 1e6:,.1f} MB in all, "
        f"{total / meta['counts']['accepted']:.0f} bytes per trajectory; tangent fingerprint",
        f"`{layer['tangent_fingerprint']}`). `--verify` checks the checksums and recomputes one",
        "trajectory's Jacobian per file.",
        "",
        "| name | shape | unit | meaning |",
        "|---|---|---|---|",
        f"| `{layer['array']}` | {shape} | {layer['unit']} | {layer['description']} |",
    ]


def _rope_family_lines(family: dict[str, Any]) -> list[str]:
    lo, hi = family["length_m"]
    f_lo, f_hi = family["factor_range"]
    return [
        "- Every trajectory has its own rope (the `rope` array, the `rope_*` columns): length",
        f"  U({lo:g}, {hi:g}) m; density, Young's modulus and damping log-uniform factors "
        f"×{f_lo:g}–{f_hi:g} of the",
        "  nominal rope's, kept where the damping rate η / (ρ L²) is at most "
        f"{family['max_damping_rate']:g} × the nominal",
        "  one's, so that every rope is well posed at dt = 1 ms (`rope_family` in meta.json).",
    ]


def _default_model_hash() -> str | None:
    try:
        from didp import sim

        return str(sim.WhipModel().hash)
    except Exception:  # the card is still valid without this one comparison
        return None
