"""The DIDP denoiser: a goal-conditioned Transformer over the frames of a trajectory (paper §3).

Shapes: B samples, N frames (``horizon`` = 51 on the benchmark), D = ``dim`` coordinates per
frame (20 for the full learning space [q1, q2, 18 rope modes], 2 for the kinematic one),
E = ``n_emb`` features. Everything is in *normalised* units (:class:`didp.data.Normalizer`); the
network never sees metres or radians.

::

    x_t (B, N, D) ──input_emb──► + pos_emb [+ cond] ─► n_layer × pre-LN decoder layer ─► ln_f ─► head ─► Q̂0 (B, N, D)
                                                         │ causal self-attention over the frames
                                                         │ cross-attention to the memory
    t (B,)   ──sinusoid──► MLP ─► time token ─┐          │
    goal (B, 3) ──[Fourier]──► MLP ─► goal token ─┴─ memory (B, 2, E) ─┘

- ``features(x_t, t, goal)`` is everything up to and including ``ln_f``: (B, N, E).
- ``head`` is one ``nn.Linear(E, D)``: the projection layer that test-time adaptation tunes
  (:mod:`didp.tta`). Because the trunk does not depend on it, an adapted head can be applied to
  features computed once.
- Self-attention is causal: output frame i depends on input frames 0..i only (and on the memory).

Choices beyond the reference architecture (measured in ``docs/training.md``): the goal can
enter through random-free Fourier features (``goal_fourier`` octaves, so that the network can
represent goal → trajectory maps that vary quickly with the goal), and the conditioning (time +
goal embedding) can also be added to every frame token (``cond_in_frames``), not only offered as
cross-attention memory. A third, ``film``, scales and shifts the frame tokens by the conditioning
before every decoder layer (FiLM; zero-initialised, so the model starts as without it).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
from torch import nn

__all__ = ["Denoiser", "ModelConfig", "SinusoidalEmbedding"]


@dataclass(frozen=True)
class ModelConfig:
    """Size and shape of a :class:`Denoiser` (every field is saved in a run's ``config.json``)."""

    n_layer: int = 4  # decoder layers
    n_head: int = 4  # attention heads (n_emb must be a multiple)
    n_emb: int = 128  # feature width E
    p_drop_emb: float = 0.0  # dropout on the frame tokens after the embeddings
    p_drop_attn: float = 0.0  # dropout inside the decoder layers (attention and MLP)
    horizon: int = 51  # frames N
    dim: int = 20  # coordinates per frame D: 20 (full) or 2 (kinematic)
    goal_dim: int = 3  # goal position [x, y, z] (normalised)
    goal_fourier: int = 0  # Fourier octaves of the goal (0: the goal enters linearly)
    cond_in_frames: bool = True  # also add the time + goal embedding to every frame token
    film: bool = False  # before every decoder layer, scale and shift the frame tokens by the
    #                     time + goal embedding (FiLM, zero-initialised: the identity at start)
    p_uncond: float = 0.0  # training: share of samples whose goal is replaced by a learned null
    #                        goal, so the model also learns p(Q) (classifier-free guidance)

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> ValueError:
            return ValueError(f"{name}: expected {expected}, got {getattr(self, name)!r}")

        for name in ("n_layer", "n_head", "n_emb", "horizon", "dim", "goal_dim"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise bad(name, "an integer >= 1")
        if self.n_emb % self.n_head:
            raise bad("n_emb", f"a multiple of n_head = {self.n_head}")
        if self.n_emb % 2:
            raise bad("n_emb", "an even number (the time embedding is sin/cos pairs)")
        if (not isinstance(self.goal_fourier, int) or isinstance(self.goal_fourier, bool)
                or self.goal_fourier < 0):
            raise bad("goal_fourier", "an integer >= 0")
        for name in ("p_drop_emb", "p_drop_attn", "p_uncond"):
            if not 0.0 <= float(getattr(self, name)) < 1.0:
                raise bad(name, "a probability in [0, 1)")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"model config: unknown keys {unknown}; expected a subset of "
                             f"{sorted(known)}")
        return cls(**d)


class SinusoidalEmbedding(nn.Module):
    """t (B,) ↦ [sin(t ω_k), cos(t ω_k)] (B, E), ω_k = 10000^(−k/(E/2 − 1)) (Vaswani et al.)."""

    def __init__(self, n_emb: int) -> None:
        super().__init__()
        half = n_emb // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half) / max(half - 1, 1))
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        arg = t.to(self.freqs.dtype)[:, None] * self.freqs[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class GoalEmbedding(nn.Module):
    """goal (B, 3) ↦ (B, E): [goal, sin(2^k π goal), cos(2^k π goal) for k < octaves] → MLP."""

    def __init__(self, goal_dim: int, n_emb: int, octaves: int) -> None:
        super().__init__()
        self.octaves = octaves
        self.register_buffer("scales", math.pi * 2.0 ** torch.arange(octaves), persistent=False)
        width = goal_dim * (1 + 2 * octaves)
        self.mlp = nn.Sequential(nn.Linear(width, 4 * n_emb), nn.Mish(), nn.Linear(4 * n_emb, n_emb))

    def forward(self, goal: torch.Tensor) -> torch.Tensor:
        parts = [goal]
        if self.octaves:
            arg = (goal[:, :, None] * self.scales).flatten(1)
            parts += [arg.sin(), arg.cos()]
        return self.mlp(torch.cat(parts, dim=-1))


class Denoiser(nn.Module):
    """x0-prediction network f(x_t, t, goal) → Q̂0 (see the module docstring for the layout)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = c = config
        self.input_emb = nn.Linear(c.dim, c.n_emb)
        self.pos_emb = nn.Parameter(torch.zeros(1, c.horizon, c.n_emb))
        self.drop = nn.Dropout(c.p_drop_emb)
        self.time_emb = nn.Sequential(SinusoidalEmbedding(c.n_emb), nn.Linear(c.n_emb, 4 * c.n_emb),
                                      nn.Mish(), nn.Linear(4 * c.n_emb, c.n_emb))
        self.goal_emb = GoalEmbedding(c.goal_dim, c.n_emb, c.goal_fourier)
        self.cond_pos_emb = nn.Parameter(torch.zeros(1, 2, c.n_emb))
        # The "no goal" embedding of classifier-free guidance (trained only when p_uncond > 0).
        self.null_goal = nn.Parameter(torch.zeros(c.n_emb)) if c.p_uncond > 0 else None
        layer = nn.TransformerDecoderLayer(
            d_model=c.n_emb, nhead=c.n_head, dim_feedforward=4 * c.n_emb, dropout=c.p_drop_attn,
            activation="gelu", batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, num_layers=c.n_layer)
        # FiLM: per layer, cond (B, E) -> (scale, shift) (B, 2E); applied as h (1 + scale) + shift
        self.film = (nn.ModuleList(nn.Linear(c.n_emb, 2 * c.n_emb) for _ in range(c.n_layer))
                     if c.film else None)
        mask = torch.triu(torch.full((c.horizon, c.horizon), float("-inf")), diagonal=1)
        self.register_buffer("causal_mask", mask, persistent=False)
        self.ln_f = nn.LayerNorm(c.n_emb)
        self.head = nn.Linear(c.n_emb, c.dim)
        self.apply(self._init_weights)
        nn.init.normal_(self.pos_emb, std=0.02)
        nn.init.normal_(self.cond_pos_emb, std=0.02)
        for lin in self.film or []:
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)

    @staticmethod
    def _init_weights(m: nn.Module) -> None:
        if isinstance(m, nn.Linear):
            nn.init.normal_(m.weight, std=0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)

    def _check(self, x_t: torch.Tensor, t: torch.Tensor | int, goal: torch.Tensor) -> torch.Tensor:
        c = self.config
        if x_t.ndim != 3 or x_t.shape[1:] != (c.horizon, c.dim):
            raise ValueError(f"x_t: expected shape (B, {c.horizon}, {c.dim}), got {tuple(x_t.shape)}")
        b = x_t.shape[0]
        if goal.shape != (b, c.goal_dim):
            raise ValueError(f"goal: expected shape ({b}, {c.goal_dim}), got {tuple(goal.shape)}")
        t = torch.as_tensor(t, device=x_t.device)
        if t.ndim == 0:
            t = t.expand(b)
        if t.shape != (b,):
            raise ValueError(f"t: expected a scalar or shape ({b},), got {tuple(t.shape)}")
        if t.is_floating_point() or t.dtype == torch.bool:
            raise ValueError(f"t: expected integer diffusion steps, got dtype {t.dtype}")
        return t

    def features(self, x_t: torch.Tensor, t: torch.Tensor | int, goal: torch.Tensor,
                 drop_goal: torch.Tensor | None = None) -> torch.Tensor:
        """The trunk: (B, N, D) noisy frames, (B,) diffusion steps, (B, 3) goals → (B, N, E),
        after the final LayerNorm. ``drop_goal`` (B,) bool replaces those goals by the learned
        null goal (classifier-free guidance; needs ``p_uncond > 0``)."""
        t = self._check(x_t, t, goal)
        time_tok = self.time_emb(t).to(x_t.dtype)
        goal_tok = self.goal_emb(goal)
        if drop_goal is not None:
            if self.null_goal is None:
                raise ValueError("drop_goal: expected a model trained with p_uncond > 0, got "
                                 "p_uncond = 0")
            goal_tok = torch.where(drop_goal[:, None], self.null_goal.to(goal_tok), goal_tok)
        memory = torch.stack([time_tok, goal_tok], dim=1) + self.cond_pos_emb
        h = self.input_emb(x_t) + self.pos_emb
        if self.config.cond_in_frames:
            h = h + (time_tok + goal_tok)[:, None, :]
        h = self.drop(h)
        if self.film is None:
            h = self.decoder(h, memory, tgt_mask=self.causal_mask, tgt_is_causal=True)
        else:
            cond = nn.functional.silu(time_tok + goal_tok)
            for layer, film in zip(self.decoder.layers, self.film):
                scale, shift = film(cond)[:, None, :].chunk(2, dim=-1)
                h = layer(h * (1.0 + scale) + shift, memory, tgt_mask=self.causal_mask,
                          tgt_is_causal=True)
        return self.ln_f(h)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor | int, goal: torch.Tensor,
                drop_goal: torch.Tensor | None = None) -> torch.Tensor:
        """Q̂0|t (B, N, D) = head(features(x_t, t, goal))."""
        return self.head(self.features(x_t, t, goal, drop_goal))

    def guided_features(self, x_t: torch.Tensor, t: torch.Tensor | int, goal: torch.Tensor,
                        scale: float) -> torch.Tensor:
        """Classifier-free guided features (1 − s) f(x_t, t, ∅) + s f(x_t, t, goal), s = ``scale``.

        The head is affine, so head(guided features) = x̂0(∅) + s (x̂0(goal) − x̂0(∅)): the guided
        prediction, with the head still applied to features computed once. s = 1 is the plain
        conditional model (one pass)."""
        if scale == 1.0:
            return self.features(x_t, t, goal)
        b = x_t.shape[0]
        t = self._check(x_t, t, goal)
        drop = torch.cat([torch.zeros(b, dtype=torch.bool), torch.ones(b, dtype=torch.bool)])
        both = self.features(torch.cat([x_t, x_t]), torch.cat([t, t]), torch.cat([goal, goal]),
                             drop.to(x_t.device))
        return both[b:] + scale * (both[:b] - both[b:])

    def trunk_parameters(self) -> list[nn.Parameter]:
        """Every parameter except the head's."""
        head = {id(p) for p in self.head.parameters()}
        return [p for p in self.parameters() if id(p) not in head]

    def optimizer_groups(self, weight_decay: float) -> list[dict[str, Any]]:
        """AdamW groups: decay on the weights of Linear layers and attention projections; none on
        biases, LayerNorms and the learned embeddings (as the reference implementation does)."""
        decay, no_decay = [], []
        for name, p in self.named_parameters():
            is_weight = name.endswith("weight") and p.ndim == 2
            (decay if is_weight else no_decay).append(p)
        return [{"params": decay, "weight_decay": weight_decay},
                {"params": no_decay, "weight_decay": 0.0}]

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
