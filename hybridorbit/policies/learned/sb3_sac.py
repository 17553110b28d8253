"""The Stable-Baselines3 SAC baseline behind the ``hybridorbit.policies.base.Policy`` protocol
(``sb3_sac``).

SB3's ``SAC("MlpPolicy")`` trained on the same env, reward, curriculum and data budget as ours
(``python -m hybridorbit.train_sb3``) is what a user would pick instead of the attention
networks; this module runs its actor in the closed loop without SB3.

What inference needs of SB3's actor is small: ``latent_pi`` (Linear-ReLU-...-Linear-ReLU over the
flat observation; SB3's ``FlattenExtractor`` has no weights and does not scale a ``Box``) and
``mu``; the deterministic action is ``tanh(mu(latent_pi(obs)))`` (the ``log_std`` head only
serves exploration). The training CLI writes those weights, the net arch, the observation layout
and the action deadband into a plain-torch file (``save_actor``), so loading needs only torch
(``torch.load(weights_only=True)``). The policy encodes the navigation estimate exactly as the
SAC policy does (``hybridorbit.policies.learned.sac.policy.LearnedPolicy``) and applies the same
deadband
(``hybridorbit.policies.learned.sac.agent.deadband``) to the actor's output.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from hybridorbit.policies.learned.sac.agent import deadband
from hybridorbit.policies.learned.sac.networks import LayoutLike, layout_record
from hybridorbit.policies.learned.sac.policy import (
    PACKAGE_CHECKPOINTS,
    LearnedPolicy,
    checkpoint_layout,
)
from hybridorbit.policies.learned.torch_utils import atomic_save, check_finite_state, safe_load

ACTOR_FORMAT = "hybridorbit-sb3-sac-actor-v1"
"""Format tag of the files ``save_actor`` writes."""
DEFAULT_CHECKPOINT = "sb3_sac.pt"
"""The shipped file in ``hybridorbit/policies/checkpoints`` (its card: ``sb3_sac.json``)."""


class SB3Actor(nn.Module):
    """SB3's SAC actor at inference: ``tanh(mu(latent_pi(obs)))``.

    The module names (``latent_pi.0``, ``latent_pi.2``, ..., ``mu``) are SB3's, so the weights
    of ``model.actor.state_dict()`` load as they are (its ``log_std`` rows are dropped).

    :param obs_dim: flat observation size.
    :param net_arch: hidden widths of ``latent_pi`` (SB3's default for SAC: [256, 256]).
    :param act_dim: action size (3: RTN thrust).
    """

    def __init__(self, obs_dim: int, net_arch: Sequence[int], act_dim: int = 3) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = obs_dim
        for hidden in net_arch:
            layers += [nn.Linear(width, int(hidden)), nn.ReLU()]
            width = int(hidden)
        self.latent_pi = nn.Sequential(*layers)
        self.mu = nn.Linear(width, act_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic normalised action(s) in (-1, 1), before the deadband."""
        return torch.tanh(self.mu(self.latent_pi(obs)))


def inference_state(actor_state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The rows of an SB3 actor ``state_dict`` that ``SB3Actor`` uses (latent_pi, mu)."""
    return {
        k: v.detach().cpu().clone()
        for k, v in actor_state.items()
        if k.startswith(("latent_pi.", "mu."))
    }


class SB3ActorAgent:
    """The rebuilt actor with the agent interface ``LearnedPolicy`` and the evaluators use.

    :param actor: the rebuilt SB3 actor.
    :param layout: observation layout it was trained on.
    :param action_deadband: per-axis deadband of the thrust command in [0, 0.9).
    """

    def __init__(self, actor: SB3Actor, layout: LayoutLike, action_deadband: float) -> None:
        self.actor = actor.eval()
        self.layout = layout
        self.obs_dim = int(layout.dim)
        self.act_dim = int(actor.mu.out_features)
        self.action_deadband = float(action_deadband)

    def act(self, obs: np.ndarray, deterministic: bool = True, raw: bool = False) -> np.ndarray:
        """Thrust command(s) in [-1, 1]: the deadband of ``tanh(mu)``; ``raw`` skips the band.

        Only the deterministic action exists here (the exploration head is not shipped).
        """
        if not deterministic:
            raise ValueError("deterministic=False: the shipped SB3 actor has no log_std head")
        x = np.asarray(obs, dtype=np.float32)
        if x.shape[-1] != self.obs_dim:
            raise ValueError(f"obs last axis={x.shape[-1]} must equal layout dim={self.obs_dim}")
        with torch.inference_mode():
            a = self.actor(torch.from_numpy(x.reshape(-1, self.obs_dim))).numpy()
        out = a if raw else deadband(a, self.action_deadband)
        return out[0] if x.ndim == 1 else out


def save_actor(
    path: str | os.PathLike[str],
    actor_state: Mapping[str, torch.Tensor],
    net_arch: Sequence[int],
    layout: LayoutLike,
    action_deadband: float,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Atomically write the inference file of an SB3 SAC actor (plain torch, weights only).

    :param actor_state: SB3's ``model.actor.state_dict()`` (or ``inference_state`` of it).
    :param extra: plain counters/records (ints, floats, strings) to keep with the weights.
    """
    payload = {
        "format": ACTOR_FORMAT,
        "state_dict": inference_state(actor_state),
        "net_arch": [int(h) for h in net_arch],
        "obs_layout": layout_record(layout),
        "action_deadband": float(action_deadband),
        "extra": extra or {},
    }
    return atomic_save(payload, path)


def load_actor(
    path: str | os.PathLike[str], layout: LayoutLike | None = None
) -> tuple[SB3ActorAgent, dict[str, Any]]:
    """Read ``save_actor``'s file: the rebuilt actor (eval mode) and its ``extra`` record.

    :param layout: the layout the caller's encoder produces; a file trained on another layout
        raises ValueError naming the differing fields. None: the file's own layout (any version
        the env package's encoder knows, with that version's sizes), which the actor then
        encodes with.
    :raises FileNotFoundError: no such file.
    :raises ValueError: a foreign, corrupt, mismatched or non-finite file.
    """
    raw = safe_load(path)
    if not isinstance(raw, dict) or raw.get("format") != ACTOR_FORMAT:
        raise ValueError(f"{path}: not an SB3 SAC actor file (format {ACTOR_FORMAT!r})")
    stored = dict(raw["obs_layout"])
    layout = layout if layout is not None else checkpoint_layout(path, stored)
    expected = layout_record(layout)
    diff = sorted(k for k in expected if stored.get(k) != expected[k])
    if diff:
        got = {k: stored.get(k) for k in diff}
        want = {k: expected[k] for k in diff}
        raise ValueError(f"{path}: trained on another observation layout: {got}, expected {want}")
    check_finite_state(raw["state_dict"], path)
    actor = SB3Actor(int(layout.dim), raw["net_arch"], int(raw["state_dict"]["mu.weight"].shape[0]))
    try:
        actor.load_state_dict(raw["state_dict"])
    except RuntimeError as exc:
        raise ValueError(f"{path}: weights do not fit net_arch {raw['net_arch']}: {exc}") from exc
    return SB3ActorAgent(actor, layout, float(raw["action_deadband"])), dict(raw.get("extra", {}))


class SB3SACPolicy(LearnedPolicy):
    """Stable-Baselines3 SAC (default ``MlpPolicy``) trained on our env: the ``sb3_sac`` baseline.

    Observation, previous-command feature and deadband are those of ``SACPolicy``; only the
    network differs.
    """

    name = "sb3_sac"
    default_checkpoint = DEFAULT_CHECKPOINT

    @classmethod
    def from_checkpoint(
        cls, path: str | os.PathLike[str] | None = None, layout: LayoutLike | None = None
    ) -> SB3SACPolicy:
        """Load ``save_actor``'s file (None: the shipped
        ``hybridorbit/policies/checkpoints/sb3_sac.pt``)."""
        path = Path(path) if path is not None else PACKAGE_CHECKPOINTS / DEFAULT_CHECKPOINT
        if not path.is_file():
            raise FileNotFoundError(f"policy checkpoint {path} does not exist")
        agent, extra = load_actor(path, layout)
        return cls(agent, source=str(path), extra=extra)  # type: ignore[arg-type]


__all__ = [
    "ACTOR_FORMAT",
    "SB3Actor",
    "SB3ActorAgent",
    "SB3SACPolicy",
    "inference_state",
    "load_actor",
    "save_actor",
]
