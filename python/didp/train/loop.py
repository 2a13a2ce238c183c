"""The training loop: `train` takes a run (new, or resumed) to its last step or to a stop.

`train` is three steps: `_start` (the request checked, the data loaded, the model, its EMA and
the optimiser built or restored, all in `didp.train.start`; the run directory prepared),
`_step_loop` (the optimiser steps, metrics.jsonl, a checkpoint every ``checkpoint_minutes``, a
stop on a signal or a runtime limit) and `_finish` (the last checkpoint, the final status).
`_checkpoint` writes the files of `didp.train.rundir`. `Runtime` says how a run is executed,
never what it computes: under torchrun every rank draws the whole global batch and takes its
rows rank, rank + world, …, and a resumed run repeats the uninterrupted one bit for bit.
"""

from __future__ import annotations

import json
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import torch

from didp import losses
from didp.atomic import write_json_atomic
from didp.data import Normalizer
from didp.model import Denoiser, ModelConfig
from didp.policy import (CONFIG_FILE, MODEL_FILE, NORMALIZER_FILE, RUN_FORMAT, RUN_FORMAT_VERSION,
                         save_weights)
from didp.train.config import THETA_HORIZON, TrainConfig, TrainError, lr_at
from didp.train.data import TrainingData
from didp.train.heldout import evaluate_heldout
from didp.train.objective import BatchOrder, Objective, seed_dropout, step_draws, train_step
from didp.train.rundir import (METRICS_FILE, STATE_FILE, plot_losses, save_state,
                               truncate_metrics, weight_hash, write_status)
from didp.train.start import build_model, load_request_data, resolve_request


@dataclass
class Runtime:
    """How a run is executed; none of it changes the result (not compared on --resume)."""

    device: str = "auto"
    threads: int | None = None
    progress: bool = True
    stop_after: int | None = None  # stop (as if interrupted) after this many steps this session
    time_limit_minutes: float | None = None  # stop (resumably) after this much wall time


def train(data: str | os.PathLike[str] | None, out: str | os.PathLike[str], cfg: TrainConfig | None,
          *, init: str | os.PathLike[str] | None = None, resume: bool = False,
          runtime: Runtime | None = None) -> dict[str, Any]:
    """Train (or resume) a run in ``out``; returns the final status. See `didp.train`."""
    r = _start(Path(out), data, cfg, init, resume, runtime or Runtime())
    return _finish(r, _step_loop(r))


@dataclass
class _Run:
    """A run in progress: what its steps read, and the step it has reached."""

    dir: Path
    cfg: TrainConfig
    rt: Runtime
    td: TrainingData
    objective: Objective
    model: Denoiser
    ddp_model: torch.nn.Module  # `model`, or its DistributedDataParallel under torchrun
    ema: Denoiser
    opt: torch.optim.Optimizer
    step: int  # optimiser steps done
    elapsed_before: float  # wall time [s] of the sessions before this one
    rank: int
    world: int
    device: torch.device
    t_start: float = 0.0  # time.time() when this session's step loop started

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def elapsed(self) -> float:
        """Wall time [s] of the run so far, every session."""
        return self.elapsed_before + time.time() - self.t_start


# --------------------------------------------------------------------------------------------------
# setup
# --------------------------------------------------------------------------------------------------


def _start(run: Path, data: str | os.PathLike[str] | None, cfg: TrainConfig | None,
           init: str | os.PathLike[str] | None, resume: bool, rt: Runtime) -> _Run:
    """The run ready for its first step of this session (see the module docstring)."""
    rank, world, device = _placement(rt)
    req = resolve_request(run, data, cfg, init, resume)
    td = load_request_data(req, run, world)
    objective = Objective(req.cfg, td.normalizer, td.frame_dt, device)
    model, ema, opt, step, elapsed_before = build_model(req.cfg, req.init, device,
                                                        run / STATE_FILE if resume else None)
    r = _Run(run, req.cfg, rt, td, objective, model, _distributed(model, world, device), ema, opt,
             step, elapsed_before, rank, world, device)
    if r.is_main:
        _prepare_run_dir(r, req.init, resume)
    return r


def _placement(rt: Runtime) -> tuple[int, int, torch.device]:
    """(rank, world size, device) of this process; sets torch's threads to ``rt.threads``."""
    rank, world, local_rank = _dist_info()
    device = _device(rt.device)
    if device.type == "cuda":
        device = torch.device("cuda", local_rank)
        torch.cuda.set_device(device)
    if rt.threads is not None:
        torch.set_num_threads(rt.threads)
    return rank, world, device


def _device(name: str) -> torch.device:
    """The torch device of ``--device`` (auto: CUDA when there is one)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise TrainError("--device: expected a machine with CUDA for 'cuda', got none "
                         "(use --device cpu or auto)")
    if name not in ("cpu", "cuda"):
        raise TrainError(f"--device: expected auto, cpu or cuda, got {name!r}")
    return torch.device(name)


def _dist_info() -> tuple[int, int, int]:
    """(rank, world size, local rank) from torchrun's environment (0, 1, 0 without it)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0"))


def _distributed(model: Denoiser, world: int, device: torch.device) -> torch.nn.Module:
    """``model`` in DistributedDataParallel under torchrun (the process group started if it is
    not), ``model`` itself in a single process."""
    if world <= 1:
        return model
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return torch.nn.parallel.DistributedDataParallel(
        model, device_ids=[device.index] if device.type == "cuda" else None)


def _prepare_run_dir(r: _Run, init: str | os.PathLike[str] | None, resume: bool) -> None:
    """Rank 0: the run directory made; for a new run config.json and the normaliser written (and
    an old metrics.jsonl removed), for a resumed one metrics.jsonl cut back to the restored step;
    the run's settings printed."""
    cfg, td, objective, run = r.cfg, r.td, r.objective, r.dir
    config_doc = {
        "format": RUN_FORMAT, "format_version": RUN_FORMAT_VERSION, "space": cfg.space,
        "strategy": cfg.strategy, "model": cfg.model.to_dict(), "training": cfg.to_dict(),
        "dataset": td.identity, "init": None if init is None else str(init),
        "frame_dt": td.frame_dt, "n_train_steps": 100, "horizon": cfg.model.horizon,
        "n_parameters": r.model.n_parameters(), "world_size": r.world,
        "velocity_floor": None,
    }
    run.mkdir(parents=True, exist_ok=True)
    floor = None
    if objective.has_velocity:
        with torch.no_grad():
            phys = td.q[:2048].to(r.device) * objective.q_scale + objective.q_shift
            floor = losses.velocity_floor(phys, td.qd[:2048].to(r.device), td.frame_dt,
                                          objective.qd_scale)
    config_doc["velocity_floor"] = floor
    if not resume:
        td.normalizer.save(run / NORMALIZER_FILE)
        write_json_atomic(run / CONFIG_FILE, config_doc)
        if (run / METRICS_FILE).exists():
            (run / METRICS_FILE).unlink()
    else:
        truncate_metrics(run, r.step)
    print(f"[train] {run}: {cfg.space}/{cfg.strategy}, preset {cfg.preset}, "
          f"{r.model.n_parameters():,} parameters, {td.q.shape[0]:,} trajectories, "
          f"batch {cfg.batch_size}, steps {r.step} → {cfg.steps}, device {r.device}, "
          f"{torch.get_num_threads()} threads, world {r.world}", flush=True)
    if floor is not None:
        print(f"[train] floor of the Q̇ term (true Q against its own Q̇, "
              f"{min(2048, td.q.shape[0])} trajectories): {floor:.3e}", flush=True)


# --------------------------------------------------------------------------------------------------
# the step loop
# --------------------------------------------------------------------------------------------------


@dataclass
class _Window:
    """The samples trained since the last metrics line and the time they took, the held-out
    evaluation excluded (samples_per_s)."""

    t: float  # time.time() at its start
    n: int = 0
    eval_s: float = 0.0


def _step_loop(r: _Run) -> str:
    """The steps from ``r.step`` to the last, logged to metrics.jsonl, with a checkpoint every
    ``checkpoint_minutes``; returns "finished", or "interrupted" after a stop (a signal,
    --stop-after, --time-limit). An exception checkpoints the run as interrupted and propagates."""
    cfg = r.cfg
    order = BatchOrder(r.td.q.shape[0], cfg.batch_size, cfg.seed)
    shape = (cfg.batch_size, cfg.model.horizon, cfg.model.dim)
    stopped, old_handlers = _catch_stop_signals()
    r.t_start = time.time()
    last_ckpt = r.t_start
    session_steps = 0
    metrics_f = open(r.dir / METRICS_FILE, "a", encoding="utf-8") if r.is_main else None
    if r.is_main:
        write_status(r.dir, "running", r.step, cfg.steps)
    bar = _progress_bar(r)
    if r.is_main and r.step == 0:
        _write_line(metrics_f, _untrained_record(r, order, shape))
    window = _Window(time.time())
    final_state = "finished"
    try:
        while r.step < cfg.steps:
            if _stop_wanted(r, stopped["signal"] is not None, session_steps):
                final_state = "interrupted"
                break
            loss, terms, grad_norm = _one_step(r, order, shape)
            session_steps += 1
            window.n += cfg.batch_size
            if r.is_main and (r.step % cfg.log_every == 0 or r.step == cfg.steps):
                rec, rate = _metrics_record(r, window, loss, terms, grad_norm)
                _write_line(metrics_f, rec)
                if bar is not None:
                    post = {"loss": f"{rec['loss']:.4f}", "samples/s": f"{rate:.0f}"}
                    if "val_executed_mean_m" in rec:
                        post["exec_mm"] = f"{1e3 * rec['val_executed_mean_m']:.0f}"
                    bar.set_postfix(post, refresh=False)
            if bar is not None:
                bar.update(1)
            if time.time() - last_ckpt > 60 * cfg.checkpoint_minutes and r.step < cfg.steps:
                _checkpoint(r, "running")
                last_ckpt = time.time()
    except BaseException:
        if metrics_f is not None:
            metrics_f.close()
            metrics_f = None
        _checkpoint(r, "interrupted")
        raise
    finally:
        if bar is not None:
            bar.close()
        if metrics_f is not None:
            metrics_f.close()
        for s, h in old_handlers.items():
            signal.signal(s, h)
    return final_state


def _catch_stop_signals() -> tuple[dict[str, int | None], dict[signal.Signals, Any]]:
    """SIGINT and SIGTERM recorded instead of acted on (the loop stops before its next step);
    returns the record and the handlers they replaced."""
    stopped: dict[str, int | None] = {"signal": None}

    def on_signal(signum: int, _frame: Any) -> None:
        stopped["signal"] = signum

    old_handlers: dict[signal.Signals, Any] = {}
    for s in (signal.SIGINT, signal.SIGTERM):
        try:
            old_handlers[s] = signal.signal(s, on_signal)
        except ValueError:  # not the main thread
            pass
    return stopped, old_handlers


def _progress_bar(r: _Run) -> Any:
    """Rank 0's tqdm bar over the run's steps, or None (other ranks, or --no-progress)."""
    if not (r.is_main and r.rt.progress):
        return None
    from tqdm import tqdm

    return tqdm(total=r.cfg.steps, initial=r.step, desc="train", unit="step", dynamic_ncols=True,
                mininterval=2.0)


def _stop_wanted(r: _Run, signalled: bool, session_steps: int) -> bool:
    """Whether to stop before the next step: on a signal, after ``stop_after`` steps of this
    session or past ``time_limit_minutes``. Under torchrun all ranks stop at the same step when
    one of them wants to (a signal or the clock may reach one rank only)."""
    rt = r.rt
    want_stop = signalled or (rt.stop_after is not None and session_steps >= rt.stop_after) or (
        rt.time_limit_minutes is not None
        and time.time() - r.t_start > 60 * rt.time_limit_minutes)
    if r.world > 1:
        import torch.distributed as dist

        flag = torch.tensor([float(want_stop)], device=r.device)
        dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        want_stop = bool(flag.item())
    return want_stop


def _one_step(r: _Run, order: BatchOrder, shape: tuple[int, int, int]
              ) -> tuple[torch.Tensor, dict[str, float], float]:
    """Optimiser step ``r.step`` on this rank's rows of the global batch, then ``r.step`` + 1;
    returns `train_step`'s (loss, its terms, gradient norm)."""
    cfg, td, device = r.cfg, r.td, r.device
    r.model.train()
    idx = order.indices(r.step)
    t_all, noise_all, drop_all = step_draws(cfg, r.step, shape)
    mine = slice(r.rank, None, r.world)
    idx, t, noise = idx[mine], t_all[mine].to(device), noise_all[mine].to(device)
    drop = None if drop_all is None else drop_all[mine].to(device)
    x0, qd, goal = (td.q[idx].to(device), td.qd[idx].to(device), td.goal[idx].to(device))
    jac = None if td.jac is None else td.jac[idx].to(device)
    seed_dropout(cfg, r.step)
    out = train_step(cfg, r.step, r.model, r.ddp_model, r.ema, r.opt, r.objective, x0, qd, goal,
                     t, noise, drop, jac)
    r.step += 1
    return out


def _untrained_record(r: _Run, order: BatchOrder, shape: tuple[int, int, int]) -> dict[str, Any]:
    """Metrics line 0, the start of the learning curve: step 0's batch and the held-out set, with
    the untrained weights."""
    cfg, td, device = r.cfg, r.td, r.device
    with torch.no_grad():
        idx = order.indices(0)
        t0, noise0, drop0 = step_draws(cfg, 0, shape)
        loss0, terms0 = r.objective(r.model, td.q[idx].to(device), td.qd[idx].to(device),
                                    td.goal[idx].to(device), t0.to(device), noise0.to(device),
                                    None if drop0 is None else drop0.to(device),
                                    None if td.jac is None else td.jac[idx].to(device))
    return {"step": 0, "loss": float(loss0), **terms0, "lr": 0.0, "elapsed_s": 0.0,
            **evaluate_heldout(cfg, r.ema, r.objective, td, device, r.rt.threads)}


def _metrics_record(r: _Run, window: _Window, loss: torch.Tensor, terms: dict[str, float],
                    grad_norm: float) -> tuple[dict[str, Any], float]:
    """The metrics line of step ``r.step`` (with the held-out evaluation every ``eval_every``
    steps and at the last) and the samples per second since the previous line; starts a new
    window."""
    cfg = r.cfg
    now = time.time()
    rate = window.n / max(now - window.t - window.eval_s, 1e-9)
    rec = {"step": r.step, "loss": float(loss.detach()), **terms,
           "lr": lr_at(cfg, r.step - 1), "grad_norm": grad_norm,
           "samples_per_s": round(rate, 1),
           "elapsed_s": round(r.elapsed_before + now - r.t_start, 2)}
    window.t, window.n, window.eval_s = now, 0, 0.0
    if r.step % cfg.eval_every == 0 or r.step == cfg.steps:
        t0 = time.time()
        rec.update(evaluate_heldout(cfg, r.ema, r.objective, r.td, r.device, r.rt.threads))
        window.eval_s = time.time() - t0
    return rec, rate


def _write_line(f: IO[str] | None, rec: dict[str, Any]) -> None:
    """Appends ``rec`` to metrics.jsonl (rank 0's open file) as one JSON line, flushed."""
    assert f is not None
    f.write(json.dumps(rec) + "\n")
    f.flush()


# --------------------------------------------------------------------------------------------------
# checkpoints and the end of a run
# --------------------------------------------------------------------------------------------------


def _checkpoint(r: _Run, state: str, **extra: Any) -> None:
    """Rank 0: state.safetensors (what --resume continues from), the EMA weights (the deployed
    model), status.json (``state``, ``extra``) and loss.png."""
    if not r.is_main:
        return
    save_state(r.dir / STATE_FILE, r.step, r.model, r.ema, r.opt, {"elapsed_s": r.elapsed()})
    save_weights(r.ema, r.dir / MODEL_FILE)
    write_status(r.dir, state, r.step, r.cfg.steps, elapsed_s=round(r.elapsed(), 1), **extra)
    plot_losses(r.dir)


def _finish(r: _Run, final_state: str) -> dict[str, Any]:
    """The last checkpoint (with every rank's weight hash under torchrun); the final status."""
    status: dict[str, Any] = {"state": final_state, "step": r.step, "steps": r.cfg.steps,
                              "elapsed_s": r.elapsed()}
    if r.world > 1:
        status["rank_weight_hashes"] = _gather_weight_hashes(r.model, r.world)
    _checkpoint(r, final_state, **{k: v for k, v in status.items() if k == "rank_weight_hashes"})
    if r.world > 1:
        import torch.distributed as dist

        dist.barrier()
    if r.is_main:
        print(f"[train] {final_state} at step {r.step}/{r.cfg.steps} after "
              f"{status['elapsed_s'] / 60:.1f} min; deployed EMA weights in {r.dir / MODEL_FILE}",
              flush=True)
    return status


def _gather_weight_hashes(model: torch.nn.Module, world: int) -> list[str]:
    """Every rank's weight hash (DDP keeps the ranks' weights identical; this checks it)."""
    import torch.distributed as dist

    hashes: list[Any] = [None] * world
    dist.all_gather_object(hashes, weight_hash(model))
    return [str(x) for x in hashes]


# --------------------------------------------------------------------------------------------------
# the cost of a step
# --------------------------------------------------------------------------------------------------


def measure_throughput(model_cfg: ModelConfig, batch_size: int, steps: int = 20,
                       warmup: int = 3) -> float:
    """Training samples per second of the il objective for a model size, on synthetic
    trajectories of the benchmark's shape (the cost does not depend on the values)."""
    d, n = model_cfg.dim, model_cfg.horizon
    stats = {f: {"mean": np.zeros(k), "std": np.ones(k), "min": -np.ones(k), "max": np.ones(k)}
             for f, k in (("q", 20), ("qd", 20), ("goal", 3), ("theta_frames", 2))}
    space = "theta" if n == THETA_HORIZON else ("full" if d == 20 else "kinematic")
    cfg = TrainConfig(preset="cpu", space=space, model=model_cfg, batch_size=batch_size)
    objective = Objective(cfg, Normalizer(stats), 0.01, torch.device("cpu"))
    torch.manual_seed(0)
    model, ema = Denoiser(model_cfg), Denoiser(model_cfg)
    ema.requires_grad_(False)
    opt = torch.optim.AdamW(model.optimizer_groups(cfg.weight_decay), lr=cfg.lr)
    x0 = torch.randn(batch_size, n, d)
    qd = torch.randn(batch_size, n, d) if space != "theta" else torch.zeros(batch_size, 0)
    goal = torch.randn(batch_size, 3)
    t0 = 0.0
    for k in range(warmup + steps):
        if k == warmup:
            t0 = time.perf_counter()
        t, noise, drop = step_draws(cfg, k, (batch_size, n, d))
        train_step(cfg, k, model, model, ema, opt, objective, x0, qd, goal, t, noise, drop)
    return steps * batch_size / (time.perf_counter() - t0)
