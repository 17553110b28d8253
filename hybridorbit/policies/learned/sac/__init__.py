"""Soft Actor-Critic agent: attention + residual networks, replay, the inference policy.

Public API (see docs/SAC_API.md): ``SAC`` (agent), ``SACConfig``/``NetworkConfig``/
``DDPGConfig``/``TrainLoopConfig`` (frozen configs), ``TokenLayout`` (ObsLayout stand-in),
``ReplayBuffer``/``ReplayBatch``. Training (the off-policy step, the plain loop
``train_off_policy``, the curriculum trainer) is the training layer's:
``hybridorbit.training.sac``.
"""

from hybridorbit.policies.learned.sac.agent import SAC, OffPolicyAgent
from hybridorbit.policies.learned.sac.config import (
    DDPGConfig,
    NetworkConfig,
    SACConfig,
    TrainLoopConfig,
)
from hybridorbit.policies.learned.sac.networks import Actor, Critic, TokenEncoder, TokenLayout
from hybridorbit.policies.learned.sac.replay import ReplayBatch, ReplayBuffer

__all__ = [
    "SAC",
    "Actor",
    "Critic",
    "DDPGConfig",
    "NetworkConfig",
    "OffPolicyAgent",
    "ReplayBatch",
    "ReplayBuffer",
    "SACConfig",
    "TokenEncoder",
    "TokenLayout",
    "TrainLoopConfig",
]
