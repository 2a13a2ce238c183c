"""The DIDP denoiser (`didp.model.Denoiser`) and its `ModelConfig`.

Tiny models (1–2 layers, 2 heads, 32 features) on the benchmark horizon of 51 frames: shapes, the
causal mask, the conditioning inputs, argument checking, and the parameter groups that training
(AdamW) and test-time adaptation (the head) rely on.
"""

from __future__ import annotations

import os
from dataclasses import replace

import pytest

if os.environ.get("CI"):
    import torch  # CI installs torch (scripts/setup.sh): its absence is a failure, not a skip
else:
    torch = pytest.importorskip("torch")
from didp.model import Denoiser, ModelConfig  # noqa: E402  (needs torch)

N = 51
B = 3
TINY = ModelConfig(n_layer=2, n_head=2, n_emb=32, horizon=N, dim=20)


def build(cfg: ModelConfig = TINY, seed: int = 0) -> Denoiser:
    torch.manual_seed(seed)
    return Denoiser(cfg).eval()


def inputs(cfg: ModelConfig = TINY,
           seed: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    x_t = torch.randn(B, cfg.horizon, cfg.dim, generator=g)
    t = torch.tensor([0, 42, 99])
    goal = torch.randn(B, cfg.goal_dim, generator=g)
    return x_t, t, goal


@pytest.mark.parametrize("dim", [20, 2])
def test_output_and_feature_shapes(dim: int) -> None:
    """forward gives (B, N, D), features (B, N, E), and head(features) is forward exactly."""
    cfg = replace(TINY, dim=dim)
    model = build(cfg)
    x_t, t, goal = inputs(cfg)
    with torch.no_grad():
        out = model(x_t, t, goal)
        feats = model.features(x_t, t, goal)
        assert out.shape == (B, N, dim)
        assert feats.shape == (B, N, cfg.n_emb)
        assert bool(torch.isfinite(out).all())
        assert torch.equal(model.head(feats), out)


@pytest.mark.parametrize(("cond_in_frames", "film"), [(True, False), (False, False),
                                                      (True, True)])
@pytest.mark.parametrize("goal_fourier", [0, 4])
def test_causal_mask(cond_in_frames: bool, film: bool, goal_fourier: int) -> None:
    """Changing frame k of x_t leaves output frames < k bit-for-bit unchanged and changes frames
    k and later."""
    cfg = replace(TINY, cond_in_frames=cond_in_frames, goal_fourier=goal_fourier, p_drop_emb=0.1,
                  p_drop_attn=0.1, film=film)
    model = build(cfg)  # eval(): dropout off
    for lin in model.film or []:  # FiLM starts as the identity: make it act
        torch.nn.init.normal_(lin.weight, std=0.1)
    x_t, t, goal = inputs(cfg)
    with torch.no_grad():
        ref = model(x_t, t, goal)
        for k in (0, 1, 25, N - 1):
            x2 = x_t.clone()
            x2[:, k] += 1.0
            out = model(x2, t, goal)
            assert torch.equal(out[:, :k], ref[:, :k]), f"frame {k} leaks into earlier frames"
            assert not torch.allclose(out[:, k], ref[:, k]), f"frame {k} does not affect itself"
            if k + 1 < N:  # and later frames attend to it
                assert not torch.allclose(out[:, k + 1:], ref[:, k + 1:])


@pytest.mark.parametrize("goal_fourier", [0, 4])
def test_goal_and_time_matter(goal_fourier: int) -> None:
    """The output depends on the goal and on the diffusion step (per sample)."""
    cfg = replace(TINY, goal_fourier=goal_fourier)
    model = build(cfg)
    x_t, t, goal = inputs(cfg)
    with torch.no_grad():
        ref = model(x_t, t, goal)
        other_goal = goal.clone()
        other_goal[1] += 0.5
        out = model(x_t, t, other_goal)
        assert torch.equal(out[[0, 2]], ref[[0, 2]])  # the samples are independent
        assert (out[1] - ref[1]).abs().max().item() > 1e-4
        other_t = t.clone()
        other_t[2] = 5
        out = model(x_t, other_t, goal)
        assert torch.equal(out[:2], ref[:2])
        assert (out[2] - ref[2]).abs().max().item() > 1e-4


def test_film_starts_as_the_identity_and_then_carries_the_goal() -> None:
    """Zero-initialised FiLM leaves the trunk what it is without FiLM (the layers run one by one
    equal nn.TransformerDecoder's forward); once trained, the goal acts through it."""
    cfg = replace(TINY, film=True)
    model = build(cfg)
    x_t, t, goal = inputs(cfg)
    with torch.no_grad():
        with_film = model(x_t, t, goal)
        film, model.film = model.film, None
        torch.testing.assert_close(model(x_t, t, goal), with_film, rtol=1e-6, atol=1e-6)
        model.film = film
        torch.nn.init.normal_(film[0].weight, std=0.1)
        assert (model(x_t, t, goal) - with_film).abs().max().item() > 1e-4
    assert build(TINY).film is None


def test_goal_matters_without_cond_in_frames() -> None:
    """Through the cross-attention memory alone, the goal and the step still change the output."""
    cfg = replace(TINY, cond_in_frames=False)
    model = build(cfg)
    x_t, t, goal = inputs(cfg)
    with torch.no_grad():
        ref = model(x_t, t, goal)
        assert (model(x_t, t, goal + 0.5) - ref).abs().max().item() > 1e-5
        assert (model(x_t, t.flip(0), goal) - ref).abs().max().item() > 1e-5


def test_t_forms_agree() -> None:
    """t as a Python int, a 0-d tensor and a (B,) tensor give the same output."""
    model = build()
    x_t, _, goal = inputs()
    with torch.no_grad():
        a = model(x_t, 17, goal)
        b = model(x_t, torch.tensor(17), goal)
        c = model(x_t, torch.full((B,), 17, dtype=torch.long), goal)
        d = model(x_t, 18, goal)
    assert torch.equal(a, b) and torch.equal(a, c)
    assert not torch.equal(a, d)


@pytest.mark.parametrize(("name", "x_shape", "t", "goal_shape"), [
    ("x_t", (B, N, 19), 0, (B, 3)),
    ("x_t", (B, N - 1, 20), 0, (B, 3)),
    ("x_t", (N, 20), 0, (B, 3)),
    ("goal", (B, N, 20), 0, (B, 2)),
    ("goal", (B, N, 20), 0, (B + 1, 3)),
    ("goal", (B, N, 20), 0, (3,)),
    ("t", (B, N, 20), torch.zeros(B + 1, dtype=torch.long), (B, 3)),
    ("t", (B, N, 20), torch.zeros(B, 1, dtype=torch.long), (B, 3)),
    ("t", (B, N, 20), torch.zeros(B, dtype=torch.float32), (B, 3)),  # steps are integers
])
def test_bad_shapes_rejected(name: str, x_shape: tuple[int, ...], t: object,
                             goal_shape: tuple[int, ...], raises_naming) -> None:
    """A wrong x_t, goal or t shape raises a ValueError naming the argument (forward and
    features)."""
    model = build()
    x_t, goal = torch.zeros(x_shape), torch.zeros(goal_shape)
    with raises_naming(ValueError, name):
        model(x_t, t, goal)  # type: ignore[arg-type]
    with raises_naming(ValueError, name):
        model.features(x_t, t, goal)  # type: ignore[arg-type]


@pytest.mark.parametrize(("name", "kwargs"), [
    ("n_emb", {"n_emb": 30, "n_head": 4}),
    ("n_emb", {"n_emb": 33, "n_head": 3}),  # odd: the time embedding is sin/cos pairs
    ("n_layer", {"n_layer": 0}),
    ("n_head", {"n_head": 0}),
    ("horizon", {"horizon": 2.5}),
    ("dim", {"dim": True}),
    ("goal_fourier", {"goal_fourier": -1}),
    ("goal_fourier", {"goal_fourier": True}),
    ("p_drop_emb", {"p_drop_emb": 1.0}),
    ("p_drop_attn", {"p_drop_attn": -0.1}),
])
def test_config_rejects_bad_values(name: str, kwargs: dict, raises_naming) -> None:
    """ModelConfig validates its fields with a ValueError naming the field and what was expected."""
    with raises_naming(ValueError, name):
        ModelConfig(**kwargs)


def test_config_round_trip() -> None:
    """from_dict(to_dict()) is the identity; unknown keys are rejected by name."""
    cfg = replace(TINY, goal_fourier=3, cond_in_frames=False, p_drop_attn=0.25)
    d = cfg.to_dict()
    assert d["goal_fourier"] == 3 and d["cond_in_frames"] is False
    assert ModelConfig.from_dict(d) == cfg
    assert ModelConfig.from_dict({}) == ModelConfig()
    with pytest.raises(ValueError, match="unknown keys.*n_embd"):
        ModelConfig.from_dict({**d, "n_embd": 64})


def test_trunk_parameters_exclude_only_head() -> None:
    """trunk_parameters is every parameter but head.weight and head.bias, each once."""
    model = build()
    trunk = {id(p) for p in model.trunk_parameters()}
    assert len(trunk) == len(model.trunk_parameters())
    for name, p in model.named_parameters():
        assert (id(p) in trunk) == (name not in ("head.weight", "head.bias")), name
    assert sum(p.numel() for p in model.trunk_parameters()) + model.head.weight.numel() + \
        model.head.bias.numel() == model.n_parameters()


def test_optimizer_groups_partition_parameters() -> None:
    """Every parameter is in exactly one group: Linear (and attention projection) weights decay;
    biases, LayerNorms and the positional embeddings do not."""
    model = build()
    decay, no_decay = model.optimizer_groups(0.1)
    assert decay["weight_decay"] == 0.1 and no_decay["weight_decay"] == 0.0
    d = {id(p) for p in decay["params"]}
    nd = {id(p) for p in no_decay["params"]}
    assert len(d) == len(decay["params"]) and len(nd) == len(no_decay["params"])
    assert not d & nd
    params = dict(model.named_parameters())
    assert d | nd == {id(p) for p in params.values()}

    for mname, m in model.named_modules():
        if isinstance(m, torch.nn.Linear):
            assert id(m.weight) in d, f"{mname}.weight"
            if m.bias is not None:
                assert id(m.bias) in nd, f"{mname}.bias"
        elif isinstance(m, torch.nn.LayerNorm):
            assert id(m.weight) in nd and id(m.bias) in nd, mname
        elif isinstance(m, torch.nn.MultiheadAttention):
            assert id(m.in_proj_weight) in d and id(m.in_proj_bias) in nd, mname
    for name in ("pos_emb", "cond_pos_emb"):
        assert id(params[name]) in nd, name
    # AdamW accepts the groups.
    torch.optim.AdamW(model.optimizer_groups(0.1), lr=1e-3)


def test_same_seed_same_weights() -> None:
    """Two models built after the same torch.manual_seed are identical; another seed differs."""
    a, b, c = build(seed=7).state_dict(), build(seed=7).state_dict(), build(seed=8).state_dict()
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)
