"""The paper's four tables, re-run on one fixed goal set: ``python -m didp.bench paper-tables``.

::

    python -m didp.bench paper-tables --data data/whip-paper --runs checkpoints [--n-goals 1000]

``--runs`` holds the four training runs (or committed checkpoints) by name:

- ``didp-cpu-full-il`` (full space, IL), ``didp-cpu-kin-il`` (kinematic space, IL),
- ``didp-cpu-full-to`` (full, TO from scratch), ``didp-cpu-full-ilto`` (full, IL+TO).

Tables (paper §4): 1 — learning space (kinematic / full, with and without TTA); 2 — strategy
(IL / TO / IL+TO); 3 — priors of TTA (none / DDP / DDP+KBC); 4 — head vs full adaptation, with
seconds per goal; and a fifth, the baselines: the nearest training θ, the first-order lookup
with stored Jacobians (a dataset made with ``--jacobians``: `didp.firstorder`), either proposal
refined in the simulator (`didp.refine`), beside DIDP itself. Every row is an evaluation executed in the simulator (`didp.eval`) on the first
``--n-goals`` test goals; executed and predicted numbers stand side by side with the paper's
(which are predicted-style numbers: the paper scores its own final configurations). A row whose
run is missing is listed as missing. Each evaluation is kept in ``--out/ROW/`` and reused when
the tables are made again with the same settings.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from didp.eval import POLICY_DEFAULTS
from didp.metrics import SUCCESS_THRESHOLDS_M

__all__ = ["PAPER", "paper_tables"]

# The paper's numbers: (distance [m], success at 10 / 5 / 2 / 1 cm).
PAPER = {
    "kinematic": (0.065, (0.773, 0.699, 0.434, 0.107)),
    "full": (0.041, (0.884, 0.800, 0.616, 0.190)),
    "full+tta": (0.036, (0.939, 0.843, 0.623, 0.208)),
    "to": (0.206, (0.155, 0.068, 0.018, 0.007)),
    "ddp": (0.189, (0.304, 0.124, 0.038, 0.020)),
    "none": (0.057, (0.884, 0.800, 0.616, 0.190)),
    "tune-all": (0.096, (0.864, 0.678, 0.146, 0.020)),
}
PAPER_SECONDS = {"head": 10.39, "full": 14.22}

# The refinement rows' proposals: the policies' defaults (measured in docs/refine.md); the DIDP
# row takes one round of proposals, the README's three-round row comes from didp.eval's default.
NN_SAMPLES = int(POLICY_DEFAULTS["nearest+refine"]["samples"] or 1)
DIDP_SAMPLES = int(POLICY_DEFAULTS["didp+refine"]["samples"] or 1)
DIDP_STARTS = POLICY_DEFAULTS["didp+refine"]["starts"]

RUNS = {"full-il": "didp-cpu-full-il", "kin-il": "didp-cpu-kin-il", "full-to": "didp-cpu-full-to",
        "full-ilto": "didp-cpu-full-ilto"}


@dataclass(frozen=True)
class Row:
    """One evaluation: a label, the run it needs, and the didp.eval settings."""

    key: str
    label: str
    run: str | None  # a key of RUNS, or None for a policy that needs no trained run
    tta: str = "none"
    priors: tuple[str, ...] = ("ddp", "kbc")
    paper: str | None = None
    n_goals: int | None = None  # None: the tables' --n-goals
    options: dict[str, Any] = field(default_factory=dict)
    policy: str = "didp"  # didp.eval's --policy
    samples: int = 1  # proposals per goal (+refine)
    starts: int | None = None  # proposals refined in turn (+refine; None: all)
    rounds: int = 1  # sets of proposals for goals still above the tolerance (+refine)


def _rows(n_full: int) -> dict[str, list[Row]]:
    return {
        "Table 1 — learning space": [
            Row("kin", "kinematic, DDIM", "kin-il", paper="kinematic"),
            Row("full", "kinematic + dynamics, DDIM", "full-il", paper="full"),
            Row("full-tta", "kinematic + dynamics, DDIM + TTA (head, DDP + KBC)", "full-il",
                tta="head", paper="full+tta"),
        ],
        "Table 2 — learning strategy": [
            Row("full", "IL", "full-il", paper="full"),
            Row("to", "TO", "full-to", paper="to"),
            Row("ilto", "IL + TO", "full-ilto", paper="full+tta"),
        ],
        "Table 3 — priors of test-time adaptation (head)": [
            Row("full", "none", "full-il", paper="none"),
            Row("tta-ddp", "DDP", "full-il", tta="head", priors=("ddp",), paper="ddp"),
            Row("full-tta", "DDP + KBC", "full-il", tta="head", paper="full+tta"),
            Row("tta-dyn", "DDP + KBC + dynamics residual (beyond the paper)", "full-il",
                tta="head", priors=("ddp", "kbc", "dyn"), n_goals=n_full),
        ],
        "Table 4 — what is adapted": [
            Row("full-tta", "projection layer (head)", "full-il", tta="head", paper="full+tta"),
            Row("tta-full", "every parameter", "full-il", tta="full", n_goals=n_full,
                paper="tune-all"),
        ],
        "Baselines — executed in the simulator, and refined with exact derivatives": [
            Row("nn", "nearest training θ", None, policy="nearest"),
            Row("fo", "first-order lookup (stored Jacobians, no rollout)", None,
                policy="first-order"),
            Row("nn-refine", f"nearest θ + refine ({NN_SAMPLES} starts)", None,
                policy="nearest+refine", samples=NN_SAMPLES),
            Row("full", "DIDP (kinematic + dynamics, IL)", "full-il"),
            Row("full-refine", f"DIDP + refine ({DIDP_SAMPLES} samples, best {DIDP_STARTS} "
                "refined)", "full-il", policy="didp+refine", samples=DIDP_SAMPLES,
                starts=DIDP_STARTS),
        ],
    }


def _fmt(summary: dict[str, Any] | None) -> list[str]:
    if summary is None:
        return ["–"] * (1 + len(SUCCESS_THRESHOLDS_M))
    return [f"{summary['mean_m']:.3f}"] + [f"{summary['success'][k]:.3f}"
                                          for k in SUCCESS_THRESHOLDS_M]


def _evaluate_row(row: Row, data: str, runs: Path, out: Path, n_goals: int, seed: int,
                  threads: int | None) -> dict[str, Any] | None:
    from didp import eval as didp_eval

    from didp.data import WhipDataset

    run = None if row.run is None else runs / RUNS[row.run]
    if run is not None and not (run / "config.json").is_file():
        return None
    layer = WhipDataset(data, split="test").has_jacobians
    if row.policy == "first-order" and not layer:
        return None
    n = row.n_goals or n_goals
    settings = {"policy": row.policy, "run": None if run is None else str(run), "tta": row.tta,
                "priors": list(row.priors), "n_goals": n, "seed": seed, "options": row.options,
                "samples": row.samples, "starts": row.starts, "rounds": row.rounds,
                "stored_jacobians": layer}
    cmd = (f"python -m didp.eval --data {data} --policy {row.policy}"
           + (f" --run {run}" if run is not None else "") + f" --n-goals {n}"
           + (f" --tta {row.tta} --priors {','.join(row.priors)}" if row.tta != "none" else "")
           + (f" --samples {row.samples}" if row.samples != 1 else "")
           + (f" --starts {row.starts}" if row.starts is not None else "")
           + (f" --rounds {row.rounds}" if row.policy.endswith("+refine") else "")
           + f" --seed {seed} --out {out / row.key}")
    return didp_eval.cached_evaluation(
        out / row.key, settings, cmd, didp_eval.load_goals(data, "test", n), policy=row.policy,
        run=run, data=data, tta=row.tta, priors=row.priors, seed=seed, threads=threads,
        tta_options=row.options, samples=row.samples, starts=row.starts, rounds=row.rounds)


def paper_tables(data: str | os.PathLike[str], runs: str | os.PathLike[str],
                 out: str | os.PathLike[str], n_goals: int = 1000, n_goals_full: int = 200,
                 seed: int = 0, threads: int | None = None) -> str:
    """Evaluate every row (reusing finished ones), write ``tables.md`` into ``out``, return it."""
    out, runs = Path(out), Path(runs)
    out.mkdir(parents=True, exist_ok=True)
    done: dict[str, dict[str, Any] | None] = {}
    lines = ["# The paper's tables, executed in the simulator", "",
             f"Goals: the first {n_goals} of the test split of `{data}` (Table 4's full "
             f"adaptation and the dynamics prior: the first {n_goals_full}). Distances in metres, 10 DDIM steps, seed "
             f"{seed}. **executed**: the joint path run in the simulator; **predicted**: the tip of "
             "the prediction's own final configuration (what the paper reports); **paper**: the "
             "paper's figure for the row.", ""]
    thr = " | ".join(f"< {k}" for k in SUCCESS_THRESHOLDS_M)
    for title, rows in _rows(n_goals_full).items():
        with_time = title.startswith(("Table 4", "Baselines"))
        lines += [f"## {title}", "",
                  f"| setting | goals | | distance | {thr} |" + (" s / goal |" if with_time else ""),
                  "|---|---|---|---|" + "---|" * len(SUCCESS_THRESHOLDS_M)
                  + ("---|" if with_time else "")]
        for row in rows:
            if row.key not in done:
                done[row.key] = _evaluate_row(row, str(data), runs, out, n_goals, seed, threads)
            m = done[row.key]
            if m is None:
                lack = (f"missing run `{RUNS[row.run]}`" if row.run is not None else
                        f"needs the Jacobian layer (`python -m didp.datagen --out {data} "
                        "--jacobians`)")
                lines.append(f"| {row.label} | – | {lack} | "
                             + " | ".join("–" for _ in range(5)) + " |" + (" – |" if with_time else ""))
                continue
            secs = f" {m['seconds_per_goal']:.3f} |" if with_time else ""
            lines.append(f"| {row.label} | {m['n_goals']} | executed | "
                         + " | ".join(_fmt(m["executed"])) + " |" + secs)
            lines.append("| | | predicted | " + " | ".join(_fmt(m["predicted"])) + " |"
                         + (" |" if with_time else ""))
            if row.paper:
                dist, succ = PAPER[row.paper]
                psecs = (f" {PAPER_SECONDS[row.tta]} |" if with_time and row.tta in PAPER_SECONDS
                         else (" |" if with_time else ""))
                lines.append(f"| | | paper | {dist:.3f} | " + " | ".join(f"{s:.3f}" for s in succ)
                             + " |" + psecs)
        lines.append("")
    text = "\n".join(lines)
    (out / "tables.md").write_text(text + "\n")
    return text
