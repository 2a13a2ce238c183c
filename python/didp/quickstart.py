"""The whole pipeline on a small default, in one command: ``python -m didp.quickstart``.

::

    python -m didp.quickstart                       # ~5 min on 2 cores, into out/quickstart/
    python -m didp.quickstart --train-minutes 20 --n-goals 200 --out out/longer
    python -m didp.quickstart --fresh               # start over

Five stages, each with its progress shown, each reused when the command is run again (``--fresh``
deletes ``--out`` first):

1. **simulate**: a few random θ of the benchmark's action distribution (docs/benchmark.md), their
   tips at T and a picture of the ropes (``rope_trajectories.png``) and an animation of one
   whip (``rollout.gif``);
2. **data**: a small dataset (``--n-traj`` trajectories, the last tenth the test split) with
   ``python -m didp.datagen``'s generator;
3. **train**: a short DIDP run of the ``cpu`` model size with ``python -m didp.train``'s
   trainer, within a wall-clock budget (``--train-minutes``): its step count is planned from the
   step time measured on this machine (or fixed by ``--steps``), and the budget stops it if the
   machine is slower than measured;
4. **evaluate**: on the first ``--n-goals`` test goals, executed in the simulator — the nearest
   training θ, DIDP, DIDP with test-time adaptation, and both proposals refined with exact
   derivatives;
5. **report**: ``index.md``, a table of the results with the command of every row, and figures
   (training curves, distance histograms, a predicted-vs-executed trajectory).

What to expect with the defaults (2 cores: 5 min 18 s on an AVX-512 Xeon, within 15 minutes
with the install on a machine half as fast): the short run's DIDP trajectories land about 27 cm
from their goals when executed, the nearest training θ about 4.5 cm (a small dataset covers the
workspace sparsely), and refinement brings lookup to about 0.7 mm and DIDP to a few
millimetres. A policy trained on the full 55,000-trajectory benchmark is in
``checkpoints/`` (see the README).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from didp import sim

__all__ = ["Interrupted", "QuickstartConfig", "main", "run_pipeline", "stage_train"]


@dataclass(frozen=True)
class QuickstartConfig:
    """Sizes of the quickstart. The training stage has a wall-clock budget, so the defaults end
    within 15 minutes of a fresh clone on a 2-core machine of either CPU kind (docs in the
    README); a slower machine trains fewer steps in the same time."""

    out: Path = Path("out/quickstart")
    n_traj: int = 2_000  # trajectories in the dataset (train + test)
    train_minutes: float = 4.0  # the training stage's wall-clock budget, resumed runs included
    steps: int | None = None  # training steps (batch 128); None: as many as the budget allows
    n_goals: int = 50  # test goals evaluated
    samples: int = 4  # proposals per goal for the refined policies
    seed: int = 0
    threads: int | None = None

    def __post_init__(self) -> None:
        for name, low in (("n_traj", 100), ("steps", 1), ("n_goals", 1), ("samples", 1)):
            v = getattr(self, name)
            if name == "steps" and v is None:
                continue
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise ValueError(f"--{name.replace('_', '-')}: expected an integer >= {low}, "
                                 f"got {v!r}")
        if not (isinstance(self.train_minutes, (int, float)) and 0 < self.train_minutes < 1e4):
            raise ValueError(f"--train-minutes: expected a number of minutes in (0, 10000), got "
                             f"{self.train_minutes!r}")
        n_test = self.n_traj // 10
        if self.n_goals > n_test:
            raise ValueError(f"--n-goals: expected at most the {n_test} test goals of "
                             f"--n-traj {self.n_traj}, got {self.n_goals}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"--threads: expected an integer >= 1, got {self.threads}")


def _stage(k: int, name: str, what: str) -> float:
    print(f"\n[{k}/5] {name}: {what}", flush=True)
    return time.perf_counter()


def _done(t0: float) -> None:
    print(f"      done in {time.perf_counter() - t0:.1f} s", flush=True)


# --------------------------------------------------------------------------------------------------
# 1. simulate
# --------------------------------------------------------------------------------------------------


def print_table(theta: np.ndarray, r: sim.Rollout) -> None:
    """One line per sample: θ, tip(T) and the status."""
    tip = r.tip_final
    print(f"{'#':>3}  {'theta joint 1 [rad]':^27}  {'theta joint 2 [rad]':^27}  "
          f"{'tip(T) x, y, z [m]':^24}  status")
    for i in range(len(r)):
        t1 = " ".join(f"{v:+.2f}" for v in theta[i, 0])
        t2 = " ".join(f"{v:+.2f}" for v in theta[i, 1])
        p = " ".join(f"{v:+.3f}" for v in tip[i])
        print(f"{i:>3}  {t1:>27}  {t2:>27}  {p:>24}  {r.status[i]}")


def plot_rollouts(r: sim.Rollout, path: Path, count: int, instants: int = 6) -> Path:
    """Draws, for the first ``count`` samples, the rope at ``instants`` times and the tip path."""
    from matplotlib.figure import Figure

    from didp.viz.common import save_figure

    count = max(1, min(count, len(r)))
    cols = min(count, 2)
    rows = (count + cols - 1) // cols
    fig = Figure(figsize=(5.5 * cols, 5.0 * rows))
    frames = np.linspace(0, r.n_frames - 1, instants).round().astype(int)
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    for k in range(count):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        pts = r.points[k]  # (F, P, 3)
        for j, f in enumerate(frames):
            c = cmap(j / max(1, len(frames) - 1))
            ax.plot(pts[f, :, 0], pts[f, :, 1], pts[f, :, 2], color=c, lw=1.8,
                    label=f"t = {r.t[f]:.2f} s")
            ax.scatter(*pts[f, 0], color=c, s=10)
        tip = r.tip[k]
        ax.plot(tip[:, 0], tip[:, 1], tip[:, 2], "k--", lw=0.9, label="tip path")
        ax.scatter(*tip[-1], color="red", marker="*", s=60, label="tip(T)")
        finite = pts[np.isfinite(pts).all(axis=-1)]
        if finite.size:
            centre = 0.5 * (finite.max(axis=0) + finite.min(axis=0))
            half = 0.5 * float((finite.max(axis=0) - finite.min(axis=0)).max()) + 0.05
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[1] - half, centre[1] + half)
            ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.set_title(f"sample {k}: {r.status[k]}", fontsize=9)
        if k == 0:
            ax.legend(fontsize=7, loc="upper left")
    fig.suptitle("Rope at several instants and the tip path (whip20, random θ)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    return path


def stage_simulate(cfg: QuickstartConfig, n: int = 8) -> dict[str, Any]:
    from didp.viz.rollout import rollout_animation, simulate_rollout

    theta = sim.sample_theta(n, rng=cfg.seed)
    t0 = time.perf_counter()
    r = sim.simulate(theta, dt=1e-3, duration=0.5, record_every=10, threads=cfg.threads)
    wall = time.perf_counter() - t0
    model = sim.default_model()
    print(f"      model {model.name} ({model.ndof} DoF): {n} rollouts of 0.5 s at dt = 1 ms in "
          f"{wall:.2f} s, {int(r.diverged.sum())} diverged")
    print_table(theta, r)
    picture = plot_rollouts(r, cfg.out / "rope_trajectories.png", 4)
    gif = cfg.out / "rollout.gif"
    if not gif.is_file():
        rollout_animation(simulate_rollout(theta[0]), gif, every=20, dpi=80,
                          title="a whip: θ sample 0")
    return {"rollouts_seconds": wall, "picture": picture.name, "animation": gif.name}


# --------------------------------------------------------------------------------------------------
# 2. data, 3. train
# --------------------------------------------------------------------------------------------------


def stage_data(cfg: QuickstartConfig) -> Path:
    from didp.config import DatagenConfig
    from didp.datagen import generate

    data = cfg.out / "data"
    dcfg = DatagenConfig.from_preset("small", n=cfg.n_traj, seed=cfg.seed, threads=cfg.threads)
    generate(data, dcfg, resume=(data / "meta.json").is_file())
    return data


def train_config(cfg: QuickstartConfig, steps: int) -> Any:
    """The cpu preset's model, trained for ``steps`` steps with a warm-up to match."""
    from didp.train.config import config_from_preset

    return config_from_preset(
        "cpu", warmup_steps=min(100, max(steps // 10, 1)), steps=steps,
        val_size=min(128, cfg.n_traj // 10), val_goals=min(64, cfg.n_traj // 10),
        eval_every=max(steps // 4, 1), checkpoint_minutes=2.0, seed=cfg.seed)


#: Share of the training budget planned for training steps; the rest is left for the held-out
#: evaluations, checkpoints and start-up, which the throughput measurement does not see.
PLANNED_SHARE = 0.9


def planned_steps(cfg: QuickstartConfig, budget_s: float) -> int:
    """Training steps that fit ``budget_s`` seconds on this machine: the cpu preset's step
    time measured on synthetic batches (a few steps), times :data:`PLANNED_SHARE`."""
    import torch

    from didp.train.config import config_from_preset
    from didp.train.loop import measure_throughput

    tc = config_from_preset("cpu")
    before = torch.get_num_threads()
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)  # as the run will (didp.train.loop.Runtime)
    try:
        rate = measure_throughput(tc.model, tc.batch_size, steps=4, warmup=1)  # samples/s
    finally:
        torch.set_num_threads(before)
    return max(1, int(PLANNED_SHARE * budget_s * rate / tc.batch_size))


def stage_train(cfg: QuickstartConfig, data: Path) -> Path:
    """A run trained within ``cfg.train_minutes`` of wall time (across resumptions): its step
    count is fixed when it starts (``cfg.steps``, or what the measured speed allows) and saved
    in its config.json, and the budget stops it if the machine turns out slower."""
    from didp.train.loop import Runtime, train

    run = cfg.out / "run"
    status_file = run / "status.json"
    status = json.loads(status_file.read_text()) if status_file.is_file() else {}
    resume = (run / "state.safetensors").is_file()
    budget_s = 60.0 * cfg.train_minutes
    spent_s = float(status.get("elapsed_s", 0.0)) if resume else 0.0
    if status.get("state") == "finished" or (resume and spent_s >= budget_s):
        print(f"      reusing the run {run} ({status.get('state')} at step {status.get('step')} "
              f"of {status.get('steps')}, {spent_s / 60:.1f} of {cfg.train_minutes:g} min)")
        return run
    if not resume and run.exists():
        shutil.rmtree(run)  # never reached a checkpoint: start it again
    tcfg = None
    if not resume:  # (the few seconds of the speed measurement are not counted)
        steps = cfg.steps or planned_steps(cfg, budget_s)
        print(f"      {steps} steps planned for the budget of {cfg.train_minutes:g} min"
              + ("" if cfg.steps else " (the step time measured on this machine)"), flush=True)
        tcfg = train_config(cfg, steps)
    train(data, run, tcfg, resume=resume,
          runtime=Runtime(threads=cfg.threads, time_limit_minutes=(budget_s - spent_s) / 60))
    status = json.loads(status_file.read_text())
    if status["state"] != "finished" and status["elapsed_s"] < budget_s:  # not the time limit
        raise Interrupted(f"training stopped at step {status['step']} of {status['steps']} "
                          f"with {(budget_s - status['elapsed_s']) / 60:.1f} min of its budget "
                          "left; run the same command again to resume it")
    return run


class Interrupted(Exception):
    """The pipeline was stopped by a signal (Ctrl-C); a rerun resumes where it stopped."""


# --------------------------------------------------------------------------------------------------
# 4. evaluate, 5. report
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Entry:
    """One evaluation of the quickstart: its folder name, label and didp.eval settings."""

    key: str
    label: str
    policy: str
    tta: str = "none"
    samples: int = 1
    rounds: int | None = None  # None: the policy's default (didp.eval.POLICY_DEFAULTS)

    def command(self, cfg: QuickstartConfig, data: Path, run: Path) -> str:
        return (f"python -m didp.eval --data {data} --policy {self.policy}"
                + (f" --run {run}" if self.policy.startswith("didp") else "")
                + f" --n-goals {cfg.n_goals}"
                + (f" --tta {self.tta} --priors ddp,kbc" if self.tta != "none" else "")
                + (f" --samples {self.samples}" if self.samples > 1 else "")
                + (f" --rounds {self.rounds}" if self.rounds is not None else "")
                + f" --seed {cfg.seed} --out {cfg.out / 'eval' / self.key}")


def entries(cfg: QuickstartConfig) -> list[Entry]:
    return [Entry("nearest", "nearest training θ", "nearest"),
            Entry("nearest-refine", f"nearest θ + refine ({cfg.samples} starts)", "nearest+refine",
                  samples=cfg.samples),
            Entry("didp", "DIDP", "didp"),
            Entry("didp-tta", "DIDP + TTA (head, DDP + KBC)", "didp", tta="head"),
            # one round of proposals (the policy's default is three): the quickstart's budget
            Entry("didp-refine", f"DIDP + refine ({cfg.samples} samples, 1 round)",
                  "didp+refine", samples=cfg.samples, rounds=1)]


def stage_evaluate(cfg: QuickstartConfig, data: Path, run: Path) -> dict[str, dict[str, Any]]:
    from didp.eval import cached_evaluation, load_goals

    goals = load_goals(data, "test", cfg.n_goals)
    results = {}
    for e in entries(cfg):
        t0 = time.perf_counter()
        cmd = e.command(cfg, data, run)
        key = {"command": cmd, "run_weights": _file_stamp(run / "model.safetensors")}
        m = cached_evaluation(cfg.out / "eval" / e.key, key, cmd, goals, policy=e.policy,
                              run=run if e.policy.startswith("didp") else None, data=data,
                              tta=e.tta, seed=cfg.seed, threads=cfg.threads, samples=e.samples,
                              rounds=e.rounds)
        ex = m["executed"]
        print(f"      {e.label:<34} executed mean {1e3 * ex['mean_m']:8.1f} mm, within 1 cm "
              f"{ex['success']['1cm']:.3f}   ({time.perf_counter() - t0:.1f} s)", flush=True)
        results[e.key] = m
    return results


def _file_stamp(path: Path) -> list[int]:
    st = path.stat()
    return [st.st_size, st.st_mtime_ns]


def _fmt_summary(s: dict[str, Any] | None) -> str:
    if s is None:
        return "– | – | – | – | –"
    return (f"{1e3 * s['mean_m']:.1f} mm | "
            + " | ".join(f"{s['success'][k]:.3f}" for k in ("10cm", "5cm", "2cm", "1cm")))


def stage_report(cfg: QuickstartConfig, sim_info: dict[str, Any], data: Path, run: Path,
                 results: dict[str, dict[str, Any]]) -> Path:
    from didp.eval import load_goals
    from didp.viz.evaluation import eval_figure
    from didp.viz.policy import policy_figure, policy_trajectory
    from didp.viz.training import training_figure

    figures = cfg.out / "figures"
    training_figure(run, figures / "training.png")
    eval_figure([cfg.out / "eval" / e.key for e in entries(cfg)], figures / "distances.png")
    goal = load_goals(data, "test", 1)[0]
    policy_figure(policy_trajectory(run, goal, seed=cfg.seed), figures / "policy.png")
    status = json.loads((run / "status.json").read_text())
    lines = [
        "# didp quickstart", "",
        f"A dataset of {cfg.n_traj} trajectories, a DIDP run of {status['step']} steps "
        f"({status.get('elapsed_s', 0) / 60:.1f} min), and five policies on the first "
        f"{cfg.n_goals} test goals, each **executed** in the simulator (the joint path run by "
        "`sim.simulate_joints`, the rope tip at T compared with the goal); **predicted** is the "
        "tip of the policy's own final configuration, for policies that predict the rope.", "",
        "| policy | | mean distance | < 10 cm | < 5 cm | < 2 cm | < 1 cm | s / goal |",
        "|---|---|---|---|---|---|---|---|"]
    for e in entries(cfg):
        m = results[e.key]
        lines.append(f"| [{e.label}](eval/{e.key}/report.md) | executed | "
                     f"{_fmt_summary(m['executed'])} | {m['seconds_per_goal']:.3f} |")
        if m.get("predicted") is not None:
            lines.append(f"| | predicted | {_fmt_summary(m['predicted'])} | |")
    lines += ["", "Commands (each row's folder holds its metrics.json, results.parquet, "
              "paths.safetensors and figures):", "", "```"]
    lines += [e.command(cfg, data, run) for e in entries(cfg)]
    lines += ["```", "",
              f"## The run\n\n`{run}` (trained by `python -m didp.quickstart`; the same as "
              f"`python -m didp.train --data {data} --out {run} --steps {status['steps']} "
              f"...`, settings in its config.json; {status['state']} at step {status['step']}"
              + (", where the training budget ran out" if status["state"] != "finished" else "")
              + ").", "",
              "![training curves](figures/training.png)", "",
              "## Executed distances", "", "![distances](figures/distances.png)", "",
              "## One goal: predicted vs executed", "",
              "The DIDP trajectory for the first test goal: the rope the model predicts (top) and "
              "the rope the simulator produces from its joint path (bottom).", "",
              "![policy](figures/policy.png)", "",
              "## The simulator", "",
              f"![ropes]({sim_info['picture']})", "", f"![a whip]({sim_info['animation']})", ""]
    index = cfg.out / "index.md"
    from didp.atomic import write_text_atomic

    write_text_atomic(index, "\n".join(lines))
    return index


def run_pipeline(cfg: QuickstartConfig, fresh: bool = False) -> Path:
    """All five stages; returns the path of ``index.md``."""
    if fresh and cfg.out.exists():
        shutil.rmtree(cfg.out)
    cfg.out.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    t0 = _stage(1, "simulate", "random θ through the simulator")
    sim_info = stage_simulate(cfg)
    _done(t0)
    t0 = _stage(2, "data", f"{cfg.n_traj} trajectories into {cfg.out / 'data'}")
    data = stage_data(cfg)
    _done(t0)
    t0 = _stage(3, "train", f"DIDP for {cfg.train_minutes:g} min"
                + (f" or {cfg.steps} steps" if cfg.steps else "") + f", into {cfg.out / 'run'}")
    run = stage_train(cfg, data)
    _done(t0)
    t0 = _stage(4, "evaluate", f"{cfg.n_goals} test goals, executed in the simulator")
    results = stage_evaluate(cfg, data, run)
    _done(t0)
    t0 = _stage(5, "report", "table and figures")
    index = stage_report(cfg, sim_info, data, run, results)
    _done(t0)
    print(f"\nall stages in {(time.perf_counter() - t_all) / 60:.1f} min; open {index}")
    return index


def _parser() -> argparse.ArgumentParser:
    d = QuickstartConfig()
    p = argparse.ArgumentParser(prog="python -m didp.quickstart",
                                description=(__doc__ or "").splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=d.out, help=f"output folder (default {d.out})")
    p.add_argument("--n-traj", type=int, default=d.n_traj,
                   help=f"dataset size, train + test (default {d.n_traj})")
    p.add_argument("--train-minutes", type=float, default=d.train_minutes,
                   help=f"wall-clock budget of the training stage, resumed runs included "
                        f"(default {d.train_minutes:g})")
    p.add_argument("--steps", type=int, default=d.steps,
                   help="training steps (default: as many as --train-minutes allows on this "
                        "machine, measured when the run starts)")
    p.add_argument("--n-goals", type=int, default=d.n_goals,
                   help=f"test goals evaluated (default {d.n_goals})")
    p.add_argument("--samples", type=int, default=d.samples,
                   help=f"proposals per goal for the refined policies (default {d.samples})")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--threads", type=int, default=None, help="worker threads (default: all cores)")
    p.add_argument("--fresh", action="store_true", help="delete --out first and start over")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        cfg = QuickstartConfig(out=args.out, n_traj=args.n_traj, steps=args.steps,
                               train_minutes=args.train_minutes, n_goals=args.n_goals,
                               samples=args.samples, seed=args.seed, threads=args.threads)
        run_pipeline(cfg, fresh=args.fresh)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Interrupted as e:
        print(f"interrupted: {e}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
