"""Actor and critic networks: token encoder + one attention layer + residual MLP (paper 3.1-3.2).

The flat observation is split by a layout object (duck-typed on ``own_dim``, ``task_dim``,
``n_tasks``, ``debris_dim``, ``n_debris_max`` and ``dim``; see docs/OBS_CONTRACT.md)::

    flat = [own | task_0 .. task_{n_tasks-1} | debris_0 .. debris_{n_debris_max-1} | mask]

Encoder (``TokenEncoder``):

- each token type gets its own ``nn.Linear`` to ``d_model``; task tokens also get a learned
  slot embedding (slot 0 = current task, slot 1 = next task: their order carries meaning);
  debris tokens get none, so the encoder is invariant to permuting debris slots;
- one pre-norm multi-head self-attention layer (``nn.MultiheadAttention``, batch_first) with a
  residual connection; ``key_padding_mask`` hides padded debris slots. The own and task tokens are
  never masked, so every query row has at least one valid key and the softmax cannot be 0/0;
- pooling: ``concat(own-token output, mean over the valid tokens)`` -> ``2 * d_model`` features.
  The own token is the query that matters most (the spacecraft's state); the masked mean gives a
  permutation-invariant summary of the whole scene (own, tasks, real debris).

Heads are residual MLPs (``Linear -> act``, then ``n_res_blocks`` of ``h + act(Linear(LN(h)))``,
then a linear output). The critic members are stored as one *ensemble* (weights of shape
``(E, in, out)`` applied with ``torch.baddbmm``) so that q1 and q2 are computed in one fused
forward/backward instead of two.

Encoder sharing (``NetworkConfig.share_encoder``): the actor can read the critic's encoder output,
detached, instead of owning an encoder (SAC-AE, Yarats et al. 2021; DrQ): only the critic loss
trains the encoder, and one update runs the attention 3 times forward and once backward (not 5
and 2), which is where the attention network's update cost goes (benchmarks/results/sac.md).

Critic design choice: the action is concatenated to the pooled encoding (not fed as a token).
That keeps the attention at ``1 + n_tasks + n_debris_max`` tokens and lets both Q members share
one encoder pass; the twin heads stay independent, which is what the clipped double-Q target
needs (the encoder sharing follows DrQ / SAC-AE). With ``network="mlp"`` there is no encoder and
each critic member is a full independent MLP on ``[obs, action]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import torch
import torch.nn.functional as F
from torch import nn

from hybridorbit.policies.learned.sac.config import NetworkConfig

LOG_2 = math.log(2.0)
HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


class LayoutLike(Protocol):
    """What the networks read from ``hybridorbit.mission.observation.ObsLayout`` (duck-typed)."""

    @property
    def own_dim(self) -> int: ...
    @property
    def task_dim(self) -> int: ...
    @property
    def n_tasks(self) -> int: ...
    @property
    def debris_dim(self) -> int: ...
    @property
    def n_debris_max(self) -> int: ...
    @property
    def dim(self) -> int: ...


@dataclass(frozen=True)
class TokenLayout:
    """Stand-in for ``ObsLayout`` (same five integers, ``dim`` and ``version``).

    ``TokenLayout(own_dim=3)`` is a plain vector observation (e.g. Pendulum-v1).
    """

    own_dim: int
    """Features of the own-spacecraft token (or the whole vector for a plain observation)."""
    task_dim: int = 0
    """Features per task token."""
    n_tasks: int = 0
    """Number of task tokens."""
    debris_dim: int = 0
    """Features per debris token."""
    n_debris_max: int = 0
    """Number of debris slots (each with a mask entry at the end of the vector)."""
    version: str = "plain"
    """Layout version string stored in checkpoints."""

    def __post_init__(self) -> None:
        if self.own_dim < 1:
            raise ValueError(f"own_dim={self.own_dim} must be >= 1")
        for name in ("task_dim", "n_tasks", "debris_dim", "n_debris_max"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)} must be >= 0")

    @property
    def dim(self) -> int:
        """Length of the flat observation vector."""
        return layout_dim(self)


def layout_dim(layout: LayoutLike) -> int:
    """Flat observation length implied by the five layout integers (OBS_CONTRACT.md)."""
    return (
        layout.own_dim
        + layout.n_tasks * layout.task_dim
        + layout.n_debris_max * layout.debris_dim
        + layout.n_debris_max
    )


def layout_record(layout: LayoutLike) -> dict[str, int | str]:
    """The five integers and the version of a layout, as stored in checkpoints."""
    return {
        "own_dim": int(layout.own_dim),
        "task_dim": int(layout.task_dim),
        "n_tasks": int(layout.n_tasks),
        "debris_dim": int(layout.debris_dim),
        "n_debris_max": int(layout.n_debris_max),
        "version": str(getattr(layout, "version", "unversioned")),
    }


def describe_layout(record: Mapping[str, object]) -> str:
    """One line naming a stored layout record (`layout_record`): version, debris slots, flat
    dim and the block sizes, e.g. ``obs-v1 n_debris_max=5 dim=92 (own_dim=16, n_tasks=2 x
    task_dim=11, debris_dim=12)``; a field the record lacks reads ``?`` (and so does dim)."""
    names = ("own_dim", "task_dim", "n_tasks", "debris_dim", "n_debris_max")
    value = {k: record.get(k, "?") for k in (*names, "version")}
    try:
        ints = {k: int(str(value[k])) for k in names}
        dim: object = (
            ints["own_dim"]
            + ints["n_tasks"] * ints["task_dim"]
            + ints["n_debris_max"] * (ints["debris_dim"] + 1)
        )
    except (TypeError, ValueError):
        dim = "?"
    return (
        f"{value['version']} n_debris_max={value['n_debris_max']} dim={dim} "
        f"(own_dim={value['own_dim']}, n_tasks={value['n_tasks']} x task_dim={value['task_dim']}, "
        f"debris_dim={value['debris_dim']})"
    )


def _activation(name: str) -> nn.Module:
    return {"relu": nn.ReLU, "gelu": nn.GELU, "silu": nn.SiLU, "tanh": nn.Tanh}[name]()


class EnsembleLinear(nn.Module):
    """E independent linear maps applied in one ``baddbmm``. Shapes: x (E, B, in) -> (E, B, out)."""

    def __init__(self, n_members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n_members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(n_members, 1, out_features))
        # Same scale as nn.Linear's default init: U(-1/sqrt(in), 1/sqrt(in)).
        bound = 1.0 / math.sqrt(in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over the last axis with a separate affine per ensemble member."""

    def __init__(self, n_members: int, features: int) -> None:
        super().__init__()
        self.features = features
        self.weight = nn.Parameter(torch.ones(n_members, 1, features))
        self.bias = nn.Parameter(torch.zeros(n_members, 1, features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.addcmul(self.bias, F.layer_norm(x, (self.features,)), self.weight)


class ResidualMLP(nn.Module):
    """Ensemble of E residual MLPs. Shapes: x (E, B, in) -> (E, B, out).

    ``h = act(W_in x)``; per block ``h = h + act(W_k LN_k(h))``; ``y = W_out h``.
    """

    def __init__(
        self, n_members: int, in_dim: int, out_dim: int, hidden: int, n_blocks: int, activation: str
    ) -> None:
        super().__init__()
        self.inp = EnsembleLinear(n_members, in_dim, hidden)
        self.norms = nn.ModuleList(EnsembleLayerNorm(n_members, hidden) for _ in range(n_blocks))
        self.blocks = nn.ModuleList(
            EnsembleLinear(n_members, hidden, hidden) for _ in range(n_blocks)
        )
        self.out = EnsembleLinear(n_members, hidden, out_dim)
        self.act = _activation(activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.act(self.inp(x))
        for norm, block in zip(self.norms, self.blocks, strict=True):
            h = h + self.act(block(norm(h)))
        return self.out(h)


def multi_head_attention(
    x: torch.Tensor, attn: nn.MultiheadAttention, key_bias: torch.Tensor | None
) -> torch.Tensor:
    """Self-attention with ``attn``'s weights, sequence-first. Shapes: x (T, B, D) -> (T, B, D).

    Same maths as ``attn(x, x, x, key_padding_mask=...)`` (Vaswani et al. 2017 eq. 1; tested
    equal), written out because torch's CPU kernels are slow at our shapes (8 tokens, batch 256):
    measured on the 2-core machine, ``softmax`` over 8-wide rows costs 1.16 ms vs 0.18 ms for
    the explicit max-exp-sum, and the batch-first head permutes cost ~0.4 ms per copy. Sequence-
    first with separate q/k/v projections lets (B * heads, T, d_head) be a strided *view* that
    ``bmm`` takes without a copy.

    :param key_bias: (B * heads, 1, T) additive mask, 0 for valid keys and -inf for padding.
    """
    t, b, d = x.shape
    h = attn.num_heads
    dh = d // h
    w, bias = attn.in_proj_weight, attn.in_proj_bias
    q = F.linear(x, w[:d], bias[:d]).view(t, b * h, dh).transpose(0, 1)
    k = F.linear(x, w[d : 2 * d], bias[d : 2 * d]).view(t, b * h, dh).transpose(0, 1)
    v = F.linear(x, w[2 * d :], bias[2 * d :]).view(t, b * h, dh).transpose(0, 1)
    scale = dh**-0.5
    if key_bias is None:
        s = torch.bmm(q, k.transpose(1, 2)) * scale
    else:
        s = torch.baddbmm(key_bias, q, k.transpose(1, 2), alpha=scale)
    # Every row has a valid key (own and task tokens are never padded), so the max is finite
    # and exp(-inf - max) = 0 exactly: no 0/0 for an all-padded debris set.
    e = (s - s.amax(dim=-1, keepdim=True).detach()).exp()
    p = e / e.sum(dim=-1, keepdim=True)
    o = torch.bmm(p, v).transpose(0, 1).reshape(t, b, d)
    return attn.out_proj(o)


class TokenEncoder(nn.Module):
    """Flat observation -> tokens -> one attention layer -> pooled features.

    Shapes: obs (B, layout.dim) -> (B, 2 * d_model). See the module docstring for the design.
    The ``nn.MultiheadAttention`` module holds the attention weights (and is the reference the
    tests compare with); the forward uses ``multi_head_attention`` for speed.
    """

    def __init__(self, layout: LayoutLike, d_model: int, n_heads: int) -> None:
        super().__init__()
        self.own_dim = int(layout.own_dim)
        self.task_dim = int(layout.task_dim)
        self.n_tasks = int(layout.n_tasks)
        self.debris_dim = int(layout.debris_dim)
        self.n_debris = int(layout.n_debris_max)
        self.obs_dim = layout_dim(layout)
        self.d_model = d_model
        self.n_heads = n_heads
        self.own_proj = nn.Linear(self.own_dim, d_model)
        self.task_proj = nn.Linear(self.task_dim, d_model) if self.n_tasks else None
        self.task_slot = (
            nn.Parameter(torch.zeros(self.n_tasks, 1, d_model)) if self.n_tasks else None
        )
        self.debris_proj = nn.Linear(self.debris_dim, d_model) if self.n_debris else None
        self.norm = nn.LayerNorm(d_model)
        self.attn = nn.MultiheadAttention(d_model, n_heads, batch_first=True)
        self.out_dim = 2 * d_model

    def tokens(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Projected tokens (T, B, d_model) and the debris validity mask (B, n_debris) or None."""
        b = obs.shape[0]
        o, nt, td, nd, dd = (
            self.own_dim,
            self.n_tasks,
            self.task_dim,
            self.n_debris,
            self.debris_dim,
        )
        tokens = [self.own_proj(obs[:, :o]).unsqueeze(0)]
        if self.task_proj is not None:
            tasks = obs[:, o : o + nt * td].reshape(b, nt, td).transpose(0, 1)
            tokens.append(self.task_proj(tasks) + self.task_slot)
        valid = None
        if self.debris_proj is not None:
            start = o + nt * td
            debris = obs[:, start : start + nd * dd].reshape(b, nd, dd).transpose(0, 1)
            tokens.append(self.debris_proj(debris))
            valid = obs[:, start + nd * dd :] > 0.5
        x = torch.cat(tokens, dim=0) if len(tokens) > 1 else tokens[0]
        return x, valid

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x, valid = self.tokens(obs)
        if valid is None:
            key_bias = None
        else:
            b = obs.shape[0]
            pad_bias = torch.zeros(b, x.shape[0], dtype=x.dtype, device=x.device)
            pad_bias[:, 1 + self.n_tasks :].masked_fill_(~valid, float("-inf"))
            key_bias = pad_bias.repeat_interleave(self.n_heads, dim=0).unsqueeze(1)
        x = x + multi_head_attention(self.norm(x), self.attn, key_bias)  # pre-norm residual
        if valid is None:
            pooled = x.mean(dim=0)
        else:
            # Padded query rows have finite outputs (valid keys exist); they are left out here.
            weight = torch.cat(
                [torch.ones(1 + self.n_tasks, b, dtype=x.dtype), valid.T.to(x.dtype)], dim=0
            ).unsqueeze(-1)
            pooled = (x * weight).sum(dim=0) / weight.sum(dim=0)
        return torch.cat([x[0], pooled], dim=1)


def _make_encoder(layout: LayoutLike, net: NetworkConfig) -> tuple[nn.Module, int]:
    if net.network == "attention":
        enc = TokenEncoder(layout, net.d_model, net.n_heads)
        return enc, enc.out_dim
    return nn.Identity(), layout_dim(layout)


class Actor(nn.Module):
    """Gaussian (SAC) or deterministic (DDPG) actor over ``act_dim`` normalised axes.

    With ``net.share_encoder`` the actor owns no encoder and its input is the critic encoder's
    features (B, 2 d_model) instead of the observation. ``forward(obs)`` returns the pre-tanh
    mean and the clamped log std, each (B, act_dim);
    for a deterministic actor, ``log_std`` is None and the action is ``tanh(mean)``.
    """

    def __init__(
        self, layout: LayoutLike, act_dim: int, net: NetworkConfig, *, stochastic: bool = True
    ) -> None:
        super().__init__()
        self.act_dim = act_dim
        self.stochastic = stochastic
        self.log_std_min = net.log_std_min
        self.log_std_max = net.log_std_max
        if net.share_encoder:
            # The agent feeds the critic encoder's features (``OffPolicyAgent.actor_input``).
            self.encoder: nn.Module = nn.Identity()
            feat_dim = 2 * net.d_model
        else:
            self.encoder, feat_dim = _make_encoder(layout, net)
        out = 2 * act_dim if stochastic else act_dim
        self.head = ResidualMLP(1, feat_dim, out, net.hidden, net.n_res_blocks, net.activation)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        out = self.head(self.encoder(obs).unsqueeze(0)).squeeze(0)
        if not self.stochastic:
            return out, None
        mean, log_std = out.chunk(2, dim=-1)
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)

    def sample(
        self, obs: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised tanh-Gaussian sample and its log-probability. Shapes: (B, A), (B,)."""
        mean, log_std = self(obs)
        assert log_std is not None, "sample() needs a stochastic actor"
        return squashed_gaussian_sample(mean, log_std, generator)

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        """The mode of the squashed Gaussian, tanh(mean) (or the deterministic head). (B, A)."""
        mean, _ = self(obs)
        return torch.tanh(mean)


class Critic(nn.Module):
    """``n_q`` Q-functions fused as one ensemble. ``forward(obs, act)`` -> (n_q, B)."""

    def __init__(self, layout: LayoutLike, act_dim: int, net: NetworkConfig, n_q: int = 2) -> None:
        super().__init__()
        self.n_q = n_q
        self.encoder, feat_dim = _make_encoder(layout, net)
        self.head = ResidualMLP(
            n_q, feat_dim + act_dim, 1, net.hidden, net.n_res_blocks, net.activation
        )

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.q_from_features(self.encoder(obs), act)

    def q_from_features(self, features: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Q values from precomputed ``encoder(obs)`` features. Shapes: (B, F), (B, A) -> (n_q, B).

        The actor loss needs dQ/da only, so SAC/DDPG compute the encoder under ``no_grad`` and
        skip the attention backward there.
        """
        x = torch.cat([features, act], dim=-1)
        return self.head(x.unsqueeze(0).expand(self.n_q, -1, -1)).squeeze(-1)


def tanh_log_det_jacobian(u: torch.Tensor) -> torch.Tensor:
    """log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), stable for large |u|.

    Haarnoja et al. 2018 (SAC) appendix C, eq. 21; the softplus form avoids log(0) when tanh
    saturates in float32.
    """
    return 2.0 * (LOG_2 - u - F.softplus(-2.0 * u))


def squashed_gaussian_log_prob(
    mean: torch.Tensor, log_std: torch.Tensor, u: torch.Tensor
) -> torch.Tensor:
    """log pi(a) for a = tanh(u), u ~ N(mean, exp(log_std)^2), summed over the last axis.

    log pi(a|s) = sum_i [log N(u_i; mu_i, sigma_i) - log(1 - tanh(u_i)^2)]
    (Haarnoja et al. 2018, appendix C, eq. 21). Shapes: (..., A) -> (...).
    """
    z = (u - mean) * torch.exp(-log_std)
    log_normal = -0.5 * z.square() - log_std - HALF_LOG_2PI
    return (log_normal - tanh_log_det_jacobian(u)).sum(dim=-1)


def squashed_gaussian_sample(
    mean: torch.Tensor, log_std: torch.Tensor, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reparameterised sample a = tanh(mean + sigma * eps) and log pi(a). Shapes: (B, A), (B,)."""
    eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
    std = log_std.exp()
    u = mean + std * eps
    # z = eps exactly here, so the Gaussian term needs no division.
    log_normal = -0.5 * eps.square() - log_std - HALF_LOG_2PI
    log_prob = (log_normal - tanh_log_det_jacobian(u)).sum(dim=-1)
    return torch.tanh(u), log_prob
