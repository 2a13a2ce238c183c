"""The held-out evaluation of a training run (the ``val_*`` keys of metrics.jsonl): the loss on
the held-out trajectories with the EMA weights, and what the policy's 10-step DDIM samples for
the held-out goals do: the predicted tip (the full space) and the tip executed in the simulator
(`didp.execute`), with their mean distances to the goals and the diverged executions.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

from didp import losses
from didp.execute import execute_joint_paths, execute_thetas
from didp.model import Denoiser
from didp.policy import Policy
from didp.train.config import TrainConfig
from didp.train.data import TrainingData
from didp.train.objective import Objective, heldout_draws

# Classifier-free guidance scales also sampled at every held-out evaluation of a model trained
# with p_uncond > 0 (scale 1 is the plain conditional model).
GUIDANCE_PROBES = (2.0, 3.0)


def evaluate_heldout(cfg: TrainConfig, ema: Denoiser, objective: Objective, data: TrainingData,
                     device: torch.device, threads: int | None) -> dict[str, float]:
    """Held-out loss (fixed diffusion steps and noise) and the predicted / executed distances of
    10-step DDIM samples for the first ``val_goals`` held-out goals."""
    ema.eval()
    out: dict[str, float] = {}
    with torch.no_grad():
        n = data.val_q.shape[0]
        t, noise = heldout_draws(cfg, data.val_q.shape)
        t, noise = t.to(device), noise.to(device)
        totals: dict[str, float] = {}
        loss_sum = 0.0
        for lo in range(0, n, 256):
            sl = slice(lo, min(lo + 256, n))
            loss, terms = objective(ema, data.val_q[sl].to(device), data.val_qd[sl].to(device),
                                    data.val_goal[sl].to(device), t[sl], noise[sl],
                                    jac=None if data.val_jac is None
                                    else data.val_jac[sl].to(device))
            w = (sl.stop - sl.start) / n
            loss_sum += float(loss) * w
            for k, v in terms.items():
                totals[k] = totals.get(k, 0.0) + v * w
        out["val_loss"] = loss_sum
        out.update({f"val_{k}": v for k, v in totals.items()})
        # Sampled trajectories: what the policy would output for these goals.
        m = min(cfg.val_goals, n)
        goals = data.val_goal[:m, :3]  # (a rope-conditioned run's condition holds the rope too)
        ropes = None if data.val_ropes is None else data.val_ropes[:m]
        policy = Policy(ema, data.normalizer, {"frame_dt": data.frame_dt, "n_train_steps": 100,
                                               "space": cfg.space}, device)
        scales = [1.0] + (list(GUIDANCE_PROBES) if cfg.model.p_uncond > 0 else [])
        for scale in scales:
            with warnings.catch_warnings():  # held-out goals may lie a little outside the
                # training goals' box: that is what a held-out set is for, not news
                warnings.filterwarnings("ignore", message=".*outside the goals this policy")
                q = policy.sample(goals.numpy().astype(np.float64), ddim_steps=10,
                                  seed=cfg.seed, guidance=scale, ropes=ropes)
            suffix = "" if scale == 1.0 else f"_g{scale:g}"
            if cfg.space == "full" and ropes is None:  # (the kinematics of the nominal rope)
                tip = losses.tip_distance(torch.from_numpy(q[:, -1]), goals.double()).numpy()
                out[f"val_predicted_mean_m{suffix}"] = float(np.mean(tip))
            if cfg.space == "theta":  # the policy's output is θ (B, 2, 4)
                tips, ok = execute_thetas(q, threads=threads, ropes=ropes)
            else:
                tips, ok = execute_joint_paths(q[:, :, :2], data.frame_dt, threads=threads,
                                               ropes=ropes)
            dist = np.linalg.norm(tips - goals.numpy(), axis=1)
            out[f"val_executed_mean_m{suffix}"] = (float(np.nanmean(dist)) if ok.any()
                                                   else float("nan"))
            out[f"val_diverged{suffix}"] = int((~ok).sum())
    return out
