"""Quickstart: simulate a batch of random θ, print the tip positions at T, draw a few ropes.

Usage::

    python -m didp.quickstart [--n 8] [--seed 0] [--out out/quickstart] [--threads K]

θ is drawn from the benchmark distribution (SPEC §3.1), each rollout runs 0.5 s at dt = 1 ms on
the default model (whip20), and the picture ``rope_trajectories.png`` shows, for the first few
samples, the rope at several instants and the path of its tip.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from didp import sim


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m didp.quickstart", description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=8, help="number of random θ to simulate (default 8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the θ sampler (default 0)")
    p.add_argument("--out", type=Path, default=Path("out/quickstart"), help="output directory")
    p.add_argument("--plot", type=int, default=4, help="how many rollouts to draw (default 4)")
    p.add_argument("--threads", type=int, default=None, help="worker threads (default: all cores)")
    return p


def print_table(theta: np.ndarray, r: sim.Rollout) -> None:
    """One line per sample: θ, tip(T) and the status."""
    tip = r.tip_final
    print(f"{'#':>3}  {'theta joint 1 [rad]':^27}  {'theta joint 2 [rad]':^27}  {'tip(T) x, y, z [m]':^24}  status")
    for i in range(len(r)):
        t1 = " ".join(f"{v:+.2f}" for v in theta[i, 0])
        t2 = " ".join(f"{v:+.2f}" for v in theta[i, 1])
        p = " ".join(f"{v:+.3f}" for v in tip[i])
        print(f"{i:>3}  {t1:>27}  {t2:>27}  {p:>24}  {r.status[i]}")


def plot_rollouts(r: sim.Rollout, path: Path, count: int, instants: int = 6) -> Path:
    """Draws, for the first ``count`` samples, the rope at ``instants`` times and the tip path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    count = max(1, min(count, len(r)))
    cols = min(count, 2)
    rows = (count + cols - 1) // cols
    fig = plt.figure(figsize=(5.5 * cols, 5.0 * rows))
    frames = np.linspace(0, r.n_frames - 1, instants).round().astype(int)
    cmap = plt.get_cmap("viridis")
    for k in range(count):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        pts = r.points[k]  # (F, P, 3)
        for j, f in enumerate(frames):
            c = cmap(j / max(1, len(frames) - 1))
            ax.plot(pts[f, :, 0], pts[f, :, 1], pts[f, :, 2], color=c, lw=1.8, label=f"t = {r.t[f]:.2f} s")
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
    fig.suptitle("Rope at several instants and the tip path (whip20, θ from SPEC §3.1)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)  # atomic: never a half-written picture under the final name
    return path


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.n < 1:
        raise SystemExit("--n: expected an integer >= 1")
    model = sim.default_model()
    theta = sim.sample_theta(args.n, rng=args.seed)
    t0 = time.perf_counter()
    r = sim.simulate(theta, model, dt=1e-3, duration=0.5, record_every=10, threads=args.threads)
    wall = time.perf_counter() - t0
    print(f"model {model.name} ({model.ndof} DoF, hash {model.hash[:12]}): {args.n} rollouts of 0.5 s at dt = 1 ms "
          f"in {wall:.2f} s, {int(r.diverged.sum())} diverged")
    print_table(theta, r)
    out = plot_rollouts(r, args.out / "rope_trajectories.png", args.plot)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
