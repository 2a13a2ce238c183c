"""The run directory: the files training writes there, how they are written and read back::

    RUN/config.json             the run's settings (`didp.policy.read_config`): training config,
                                dataset identity, --init, frame_dt, world size, velocity floor
    RUN/normalizer.safetensors  the normaliser (`didp.data.Normalizer`)
    RUN/model.safetensors       the EMA weights: the deployed model (`didp.policy.Policy.load`)
    RUN/state.safetensors       weights, EMA, optimiser, step: what ``--resume`` continues from
    RUN/metrics.jsonl           one JSON object per logged step (a torn last line is dropped)
    RUN/loss.png                the losses and held-out distances against the step
    RUN/status.json             running / finished / interrupted, the step, the pid

Each file is written to a temporary name and renamed (`didp.atomic`), so it is old or new, never
half; metrics.jsonl is appended to, line by line. Importing this module imports neither torch nor
the training loop, so a run can be read without them; the functions that need torch import it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from didp.atomic import commit, tmp_name, write_json_atomic

if TYPE_CHECKING:
    import torch

    from didp.model import Denoiser

STATE_FILE = "state.safetensors"
METRICS_FILE = "metrics.jsonl"
STATUS_FILE = "status.json"
LOSS_PLOT_FILE = "loss.png"


def save_state(path: Path, step: int, model: Denoiser, ema: Denoiser,
               opt: torch.optim.Optimizer, extra: dict[str, Any]) -> None:
    """One file with everything ``--resume`` needs (atomic: it is old or new, never half)."""
    from safetensors.torch import save_file

    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    tensors.update({f"ema.{k}": v.detach().cpu().contiguous() for k, v in ema.state_dict().items()})
    opt_tensors, opt_meta = _flatten_optimizer(opt)
    tensors.update(opt_tensors)
    meta = {"didp.train_state": json.dumps({"step": step, "optimizer": opt_meta, **extra})}
    tmp = tmp_name(path)
    save_file(tensors, str(tmp), metadata=meta)
    commit(tmp, path)


def load_state(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The tensors (keys ``model.*``, ``ema.*``, ``opt.*``) and the metadata (step, optimiser
    groups, elapsed_s) of a state file written by `save_state`."""
    from safetensors import safe_open

    from didp.train.config import TrainError

    try:
        with safe_open(str(path), framework="pt") as f:
            tensors = {k: f.get_tensor(k) for k in f.keys()}
            meta = json.loads((f.metadata() or {})["didp.train_state"])
    except Exception as e:
        raise TrainError(f"{path}: expected a training state written by didp.train, got a "
                         f"damaged or foreign file ({e})") from e
    return tensors, meta


def restore_state(path: Path, model: Denoiser, ema: Denoiser, opt: torch.optim.Optimizer
                  ) -> dict[str, Any]:
    """Loads a state file into ``model``, ``ema`` and ``opt``; returns its metadata."""
    tensors, meta = load_state(path)
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    ema.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("ema.")})
    opt.load_state_dict(_unflatten_optimizer(
        {k: v for k, v in tensors.items() if k.startswith("opt.")}, meta["optimizer"]))
    return meta


def _flatten_optimizer(opt: torch.optim.Optimizer
                       ) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    import torch

    sd = opt.state_dict()
    tensors = {}
    for idx, st in sd["state"].items():
        for k, v in st.items():
            tensors[f"opt.{idx}.{k}"] = torch.as_tensor(v).detach().cpu().contiguous()
    return tensors, {"param_groups": sd["param_groups"]}


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], groups: dict[str, Any]
                         ) -> dict[str, Any]:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, v in tensors.items():
        _, idx, name = key.split(".", 2)
        state.setdefault(int(idx), {})[name] = v
    return {"state": state, "param_groups": groups["param_groups"]}


def write_status(run: Path, state: str, step: int, steps: int, **extra: Any) -> None:
    """status.json: the state (running, finished, interrupted), the step, this process, now."""
    write_json_atomic(run / STATUS_FILE, {"state": state, "step": step, "steps": steps,
                                          "pid": os.getpid(), "updated": time.time(), **extra})


def read_metrics_lines(run: Path, up_to_step: int) -> list[str]:
    """The lines of metrics.jsonl with step <= up_to_step (a torn last line is dropped)."""
    p = run / METRICS_FILE
    if not p.exists():
        return []
    keep = []
    for line in p.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if rec.get("step", math.inf) <= up_to_step:
            keep.append(line)
    return keep


def truncate_metrics(run: Path, up_to_step: int) -> None:
    """Cuts metrics.jsonl back to the lines with step <= up_to_step (what a resumed run continues
    from: the lines logged after its last checkpoint are logged again)."""
    kept = read_metrics_lines(run, up_to_step)
    tmp = tmp_name(run / METRICS_FILE)
    tmp.write_text("".join(x + "\n" for x in kept), encoding="utf-8")
    commit(tmp, run / METRICS_FILE)


def plot_losses(run: Path) -> None:
    """loss.png from metrics.jsonl: train and held-out loss against step, and held-out distances."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = [json.loads(x) for x in read_metrics_lines(run, 1 << 62)]
    if not recs:
        return
    train = [r for r in recs if "loss" in r]
    val = [r for r in recs if "val_loss" in r]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    ax = axes[0]
    ax.semilogy([r["step"] for r in train], [r["loss"] for r in train], lw=0.8, label="train loss")
    if val:
        ax.semilogy([r["step"] for r in val], [r["val_loss"] for r in val], "o-", ms=3,
                    label="held-out loss (EMA)")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.legend()
    ax.grid(alpha=0.3)
    ax = axes[1]
    if val and "val_predicted_mean_m" in val[0]:
        steps = [r["step"] for r in val]
        ax.plot(steps, [1e3 * r["val_predicted_mean_m"] for r in val], "o-", ms=3,
                label="predicted ‖FK(Q̂) − goal‖")
        if "val_executed_mean_m" in val[0]:
            ax.plot(steps, [1e3 * r["val_executed_mean_m"] for r in val], "s-", ms=3,
                    label="executed ‖tip_sim − goal‖")
        ax.set_ylabel("mean distance on held-out goals [mm]")
        ax.legend()
    elif val and "val_executed_mean_m" in val[0]:
        ax.plot([r["step"] for r in val], [1e3 * r["val_executed_mean_m"] for r in val], "s-",
                ms=3, label="executed ‖tip_sim − goal‖")
        ax.set_ylabel("mean distance on held-out goals [mm]")
        ax.legend()
    ax.set_xlabel("step")
    ax.grid(alpha=0.3)
    fig.suptitle(run.name)
    fig.tight_layout()
    tmp = tmp_name(run / LOSS_PLOT_FILE)
    fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    commit(tmp, run / LOSS_PLOT_FILE)


def weight_hash(model: torch.nn.Module) -> str:
    """sha256 of a module's parameters' bytes (in state-dict order)."""
    h = hashlib.sha256()
    for v in model.state_dict().values():
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]
