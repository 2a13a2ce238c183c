"""The command line of ``python -m didp.bench`` (the commands are listed in :mod:`didp.bench`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from didp.bench.evaluations import bench_sampling, print_evals
from didp.bench.first_order import print_first_order
from didp.bench.refinement import bench_refine, print_refine
from didp.bench.ropes import print_ropes, print_sensitivity, print_throws
from didp.bench.simulator import bench_sim, print_sim
from didp.bench.training import bench_train_speed, print_noise_levels, print_runs, summarize_run
from didp.bench.wellposed import wellposed


def main(argv: list[str] | None = None) -> int:
    import didp.bench

    parser = argparse.ArgumentParser(prog="python -m didp.bench",
                                     description=(didp.bench.__doc__ or "").split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("sim", help="rollouts per second on 1 and 2 threads, on the batch and the generic path")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    p = sub.add_parser("refine", help="nearest + refine on the batch and the generic path")
    p.add_argument("--data", type=Path, required=True, help="the dataset whose train split is "
                                                            "looked up")
    p.add_argument("--n-goals", type=int, default=200)
    p.add_argument("--goal-offset", type=int, default=0,
                   help="first test goal (default 0: the reported goals)")
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    p = sub.add_parser("wellposed", help="the well-posedness study of the benchmark system")
    p.add_argument("--out", type=Path, default=Path("runs/wellposed"))
    p.add_argument("--n", type=int, default=2000, help="θ for the divergence share")
    p.add_argument("--n-dt", type=int, default=500, help="θ for the dt study")
    p.add_argument("--n-space", type=int, default=300, help="θ for the integration-point study")
    p.add_argument("--n-sweep", type=int, default=400, help="θ per filter bandwidth")
    p.add_argument("--bandwidths", type=float, nargs="+", default=[7.0, 10.0, 12.5, 15.0])
    p.add_argument("--seed", type=int, default=2024)
    p = sub.add_parser("train-speed", help="training samples/s for a few model sizes and batches")
    p.add_argument("--sizes", nargs="+", default=["2x64", "4x128", "4x192", "6x128", "8x256"],
                   help="model sizes as LAYERSxWIDTH (4 heads)")
    p.add_argument("--batch", type=int, nargs="+", default=[64, 128, 256])
    p.add_argument("--steps", type=int, default=15)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    p = sub.add_parser("paper-tables", help="the paper's four tables, executed in the simulator")
    p.add_argument("--data", required=True)
    p.add_argument("--runs", required=True, help="folder with the four runs or checkpoints")
    p.add_argument("--n-goals", type=int, default=1000)
    p.add_argument("--n-goals-full", type=int, default=200,
                   help="goals for full adaptation (Table 4), which is much slower")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", type=Path, default=Path("runs/paper-tables"))
    p = sub.add_parser("sampling", help="a policy's executed distance against DDIM steps, "
                                        "temperature and best-of-K sample selection")
    p.add_argument("--run", type=Path, required=True, help="a full-space run or checkpoint")
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--n-goals", type=int, default=256)
    p.add_argument("--goal-offset", type=int, default=2000,
                   help="first test goal (default: outside the reported first 1,000)")
    p.add_argument("--ddim-steps", type=int, nargs="+", default=[10, 25, 100])
    p.add_argument("--temperatures", type=float, nargs="*", default=[0.6, 0.4, 0.0],
                   help="scales of the initial noise to try (10 DDIM steps; 1 is the default)")
    p.add_argument("--best-of", type=int, nargs="+", default=[2, 4, 8, 16])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--json", type=Path, default=None, help="also write the rows here")
    p = sub.add_parser("evals", help="a table of evaluations (their metrics.json)")
    p.add_argument("dirs", type=Path, nargs="+")
    p = sub.add_parser("runs", help="a table of training runs (their metrics.jsonl)")
    p.add_argument("runs", type=Path, nargs="+")
    p = sub.add_parser("noise-levels", help="training runs' held-out loss terms at a few "
                                            "diffusion steps (the tip metric too, with --data's "
                                            "Jacobian layer)")
    p.add_argument("runs", type=Path, nargs="+")
    p.add_argument("--data", type=Path, required=True, help="the dataset the runs trained on")
    p.add_argument("--n-traj", type=int, default=256, help="held-out trajectories (default 256)")
    p = sub.add_parser("ropes", help="divergence of the rope family's box at dt = 1 ms")
    p.add_argument("--n-ropes", type=int, default=40)
    p.add_argument("--n-theta", type=int, default=25)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--sensitivity", type=Path, default=None, metavar="DATA",
                   help="instead: the tip's sensitivity to the rope's features over the first "
                        "--n-theta training trajectories of the rope-family dataset DATA")
    p = sub.add_parser("first-order", help="the first-order lookup's candidates executed: "
                                           "each rule and K against the best of K")
    p.add_argument("--data", type=Path, required=True, help="a dataset with a Jacobian layer")
    p.add_argument("--n-goals", type=int, default=300)
    p.add_argument("--goal-offset", type=int, default=2000,
                   help="first test goal (default: outside the reported first 1,000)")
    p.add_argument("--neighbours", type=int, default=16)
    p.add_argument("--threads", type=int, default=None)
    p = sub.add_parser("throws", help="throw evaluations on hidden ropes against the throws")
    p.add_argument("dirs", type=Path, nargs="+")
    p.add_argument("--figure", type=Path, default=None, help="also draw success against throws")
    args = parser.parse_args(argv)
    if args.command == "ropes" and args.sensitivity is not None:
        print_sensitivity(args.sensitivity, args.n_theta, args.threads)
        return 0
    if args.command == "ropes":
        print_ropes(args.n_ropes, args.n_theta, args.seed, args.threads)
        return 0
    if args.command == "throws":
        print_throws(args.dirs, args.figure)
        return 0
    if args.command == "first-order":
        try:
            print_first_order(args.data, args.n_goals, args.goal_offset, args.neighbours,
                              args.threads)
        except (ValueError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        return 0
    if args.command == "refine":
        try:
            r = bench_refine(args.data, args.n_goals, args.goal_offset, args.repeat, args.threads)
        except (ValueError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print_refine(r)
        if args.json:
            args.json.write_text(json.dumps(r, indent=2))
        return 0
    if args.command == "paper-tables":
        from didp.paper_tables import paper_tables

        print(paper_tables(args.data, args.runs, args.out, args.n_goals, args.n_goals_full,
                           args.seed, args.threads))
        return 0
    if args.command == "evals":
        print_evals(args.dirs)
        return 0
    if args.command == "sampling":
        try:
            rows = bench_sampling(args.run, args.data, args.n_goals, args.goal_offset,
                                  args.ddim_steps, args.best_of, args.seed, args.threads,
                                  args.temperatures)
        except (ValueError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if args.json:
            args.json.write_text(json.dumps(rows, indent=2))
        return 0
    if args.command == "runs":
        rows = [summarize_run(r) for r in args.runs if (r / "metrics.jsonl").is_file()]
        print_runs(rows)
        return 0
    if args.command == "noise-levels":
        if args.n_traj < 1:
            parser.error(f"--n-traj: expected an integer >= 1, got {args.n_traj}")
        print_noise_levels(args.runs, args.data, args.n_traj)
        return 0
    if args.command == "train-speed":
        rows = bench_train_speed(args.sizes, args.batch, args.steps, args.threads)
        if args.json:
            args.json.write_text(json.dumps(rows, indent=2))
        return 0
    if args.command == "sim":
        r = bench_sim(args.batch, args.repeat, args.seed)
        print_sim(r)
        if args.json:
            args.json.write_text(json.dumps(r, indent=2))
    else:
        for name in ("n", "n_dt", "n_space", "n_sweep"):
            if getattr(args, name) < 1:
                parser.error(f"--{name.replace('_', '-')}: expected an integer >= 1, got {getattr(args, name)}")
        wellposed(args.out, args.n, args.n_dt, args.n_space, args.n_sweep, args.bandwidths, args.seed)
    return 0
