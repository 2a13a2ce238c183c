"""The command line, ``python -m didp.train`` (the commands are listed in `didp.train`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

import didp.train
from didp.policy import PolicyError
from didp.train.config import PRESETS, SPACES, STRATEGIES, TrainError, config_from_preset
from didp.train.loop import Runtime, train

# The settings a flag overrides (None: the preset's value): (field, type, help). A `bool` field
# is given as 0 or 1.
_Flags = tuple[tuple[str, type, str | None], ...]
_CONFIG_FLAGS: _Flags = (  # TrainConfig's
    ("steps", int, None), ("batch_size", int, None), ("lr", float, None),
    ("warmup_steps", int, None), ("min_lr_ratio", float, None), ("weight_decay", float, None),
    ("grad_clip", float, None),
    ("lambda_q", float, "weight of ‖Q − Q̂0‖² (default 1)"),
    ("lambda_qd", float, "weight of ‖Q̇ − dQ̂0/dt‖² (default 0.1)"),
    ("lambda_pos", float, "weight of L_pos in metres (default 1)"),
    ("lambda_tip", float, "weight of the tip-metric loss ‖J (θ̂ − θ)‖² / σ_goal², J the stored "
                          "d goal/dθ (a dataset made with --jacobians; then --lambda-q is the "
                          "ridge; default 0)"),
    ("tip_signal_weighted", bool, "weigh each sample's tip-metric term by ᾱ_t, the signal "
                                  "fraction of its noise level (default 0)"),
    ("joint_weight", float, "relative weight of the joint rows (default 1)"),
    ("n_train", int, "use only the first N training trajectories"),
    ("val_size", int, None), ("val_goals", int, None), ("eval_every", int, None),
    ("log_every", int, None), ("checkpoint_minutes", float, None), ("seed", int, None),
    ("rope_condition", bool, "condition on each trajectory's rope as well as its goal (a "
                             "rope-family dataset: --preset ropes of didp.datagen; default 0)"),
)
_MODEL_FLAGS: _Flags = (  # ModelConfig's
    ("n_layer", int, None), ("n_head", int, None), ("n_emb", int, None),
    ("p_drop_emb", float, None), ("p_drop_attn", float, None), ("goal_fourier", int, None),
    ("cond_in_frames", bool, None),
    ("film", bool, "FiLM the frame tokens by time + goal before every layer (default 0)"),
    ("p_uncond", float, "share of goals dropped in training (classifier-free guidance; default 0)"),
)


def _add_flags(group: argparse._ActionsContainer, flags: _Flags) -> None:
    """One optional flag per field: ``--batch-size`` for ``batch_size``."""
    for name, kind, text in flags:
        flag = "--" + name.replace("_", "-")
        if kind is bool:
            group.add_argument(flag, type=int, choices=(0, 1), help=text)
        else:
            group.add_argument(flag, type=kind, help=text)


def _flag_values(args: argparse.Namespace, flags: _Flags) -> dict[str, Any]:
    """The flags' values by field (None where not given)."""
    values = {}
    for name, kind, _ in flags:
        v = getattr(args, name)
        values[name] = bool(v) if kind is bool and v is not None else v
    return values


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m didp.train",
                                description=(didp.train.__doc__ or "").split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data",
                   help="dataset directory (python -m didp.datagen); not needed with --resume")
    p.add_argument("--out", required=True, help="run directory (new, or the run to --resume)")
    p.add_argument("--preset", choices=sorted(PRESETS), default=None, help="sizes (default cpu)")
    p.add_argument("--space", choices=sorted(SPACES), default="full")
    p.add_argument("--strategy", choices=list(STRATEGIES), default="il")
    p.add_argument("--init", default=None, help="an il run to fine-tune (--strategy il+to)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    _add_flags(p, _CONFIG_FLAGS)
    _add_flags(p.add_argument_group("model (defaults from the preset)"), _MODEL_FLAGS)
    r = p.add_argument_group("runtime (never changes the result)")
    r.add_argument("--device", default="auto", help="auto (default), cpu or cuda")
    r.add_argument("--threads", type=int, default=None, help="torch and simulator threads")
    r.add_argument("--stop-after", type=int, default=None,
                   help="stop resumably after this many steps of this session")
    r.add_argument("--time-limit", type=float, default=None,
                   help="stop resumably after this many minutes")
    r.add_argument("--no-progress", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.threads is not None and args.threads < 1:
        print(f"error: --threads: expected an integer >= 1, got {args.threads}", file=sys.stderr)
        return 2
    rt = Runtime(device=args.device, threads=args.threads, progress=not args.no_progress,
                 stop_after=args.stop_after, time_limit_minutes=args.time_limit)
    model_over = _flag_values(args, _MODEL_FLAGS)
    over = _flag_values(args, _CONFIG_FLAGS)
    try:
        if args.resume:
            given = [k for k, v in {**over, **model_over}.items() if v is not None]
            given += [k for k in ("preset", "init") if getattr(args, k) is not None]
            if given:
                raise TrainError(f"--resume: expected no settings (the run's own are used), got "
                                 f"{', '.join('--' + g.replace('_', '-') for g in given)}")
            train(args.data, args.out, None, resume=True, runtime=rt)
        else:
            cfg = config_from_preset(args.preset or "cpu", args.space, args.strategy,
                                     model_overrides=model_over, **over)
            train(args.data, args.out, cfg, init=args.init, runtime=rt)
    except (TrainError, PolicyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
