"""Benchmarks and the well-posedness study of the benchmark system (docs/wellposedness.md, docs/performance.md).

Commands::

    python -m didp.bench sim        [--batch 64] [--repeat 5]        # rollouts per second, 1 and 2 threads, both paths
    python -m didp.bench refine --data DIR [--n-goals 200]            # nearest + refine on both paths
    python -m didp.bench wellposed  [--out runs/wellposed] [--n 2000] # the well-posedness study + ω_f sweep
    python -m didp.bench train-speed [--sizes 4x128 ...] [--batch 128]  # training samples/s per size
    python -m didp.bench runs RUN [RUN ...]                              # a table of training runs
    python -m didp.bench noise-levels RUN [RUN ...] --data DIR           # their loss terms by noise level
    python -m didp.bench evals DIR [DIR ...]                             # a table of evaluations
    python -m didp.bench paper-tables --data DIR --runs DIR [--n-goals 1000]  # the paper's 4 tables
    python -m didp.bench sampling --run RUN --data DIR                   # DDIM steps, temperature, best of K
    python -m didp.bench ropes [--n-ropes 40] [--n-theta 25]            # divergence of the rope family's box
    python -m didp.bench ropes --sensitivity data/whip-ropes            # the tip's sensitivity to the rope
    python -m didp.bench throws DIR [DIR ...] [--figure PNG]           # throw evaluations against throws

``wellposed`` writes ``report.md``, ``report.json`` and PNG figures into ``--out`` and prints the
report. It measures, for θ drawn from the benchmark's box (fixed seeds):

1. divergence: the share of rollouts that diverge at dt = 1 ms;
2. time step: |tip(T) at dt = 1 ms − tip(T) at dt = 0.25 ms|;
3. space: tip(T) at the default number of integration points vs twice as many, plus the curve of
   error and cost against the number of points (reference: 48 points);
4. coverage: the extent of the goals tip(T);
5. a sweep of the filter bandwidth ω_f with the same measures on fewer samples.

Speed numbers are wall-clock on whatever machine runs this; the README says which one it was.

One module per command or family of commands: ``simulator`` (sim), ``refinement`` (refine),
``wellposed``, ``training`` (train-speed, runs, noise-levels), ``evaluations`` (evals,
sampling), ``ropes`` (ropes, throws), ``first_order``; ``cli`` parses the command line.
"""

from didp.bench.cli import main
from didp.bench.evaluations import bench_sampling, print_evals
from didp.bench.first_order import print_first_order
from didp.bench.machine import machine_description
from didp.bench.refinement import bench_refine, print_refine
from didp.bench.ropes import print_ropes, print_sensitivity, print_throws
from didp.bench.simulator import bench_sim, print_sim
from didp.bench.training import (NOISE_LEVEL_STEPS, bench_train_speed, print_noise_levels,
                                 print_runs, summarize_run)
from didp.bench.wellposed import Measures, measure, space_convergence, wellposed

__all__ = ["NOISE_LEVEL_STEPS", "Measures", "bench_refine", "bench_sampling", "bench_sim",
           "bench_train_speed", "machine_description", "main", "measure", "print_evals",
           "print_first_order", "print_noise_levels", "print_refine", "print_ropes",
           "print_runs", "print_sensitivity", "print_sim", "print_throws", "space_convergence",
           "summarize_run", "wellposed"]
