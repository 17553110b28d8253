"""Soft Actor-Critic agent: attention + residual networks, replay, curriculum.

Public API (see docs/SAC_API.md): ``SAC`` (agent), ``SACConfig``/``NetworkConfig``/
``DDPGConfig``/``TrainLoopConfig`` (frozen configs), ``TokenLayout`` (ObsLayout stand-in),
``ReplayBuffer``/``ReplayBatch``, ``train_off_policy``/``evaluate``/``EpisodeEnd`` (the loop).
"""

from hybridorbit.policies.learned.sac.agent import SAC, OffPolicyAgent
from hybridorbit.policies.learned.sac.config import (
    DDPGConfig,
    NetworkConfig,
    SACConfig,
    TrainLoopConfig,
)
from hybridorbit.policies.learned.sac.loop import (
    EpisodeEnd,
    TrainResult,
    evaluate,
    train_off_policy,
)
from hybridorbit.policies.learned.sac.networks import Actor, Critic, TokenEncoder, TokenLayout
from hybridorbit.policies.learned.sac.replay import ReplayBatch, ReplayBuffer

__all__ = [
    "SAC",
    "Actor",
    "Critic",
    "DDPGConfig",
    "EpisodeEnd",
    "NetworkConfig",
    "OffPolicyAgent",
    "ReplayBatch",
    "ReplayBuffer",
    "SACConfig",
    "TokenEncoder",
    "TokenLayout",
    "TrainLoopConfig",
    "TrainResult",
    "evaluate",
    "train_off_policy",
]
