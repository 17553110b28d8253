"""Missions, debris encounters, scenario sets, composite reward, observation and the envs.

Never imports torch. The Gymnasium id ``hybridorbit.ENV_ID`` is registered by the parent package,
which Python imports first. API summary: docs/ENV_API.md.
"""

from __future__ import annotations

from hybridorbit.mission.batch_sim import (
    REASONS,
    BatchSim,
    EnvConfig,
    MissionPool,
    hermite_min_distance,
)
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.mission.observation import (
    DEFAULT_LAYOUT,
    ObsLayout,
    compile_missions,
    encode_observation,
    split_tokens,
)
from hybridorbit.mission.perturbations import Perturbation
from hybridorbit.mission.reward import TERMS, RewardConfig
from hybridorbit.mission.scenarios import (
    SCENARIO_SETS,
    get_scenario_set,
    sample_training_mission,
    sample_training_missions,
)
from hybridorbit.mission.tasks import Avoid, Debris, Maintain, Mission, Task, Transfer

__all__ = [
    "DEFAULT_LAYOUT",
    "REASONS",
    "SCENARIO_SETS",
    "TERMS",
    "Avoid",
    "BatchSim",
    "Debris",
    "EnvConfig",
    "Maintain",
    "Mission",
    "MissionPool",
    "NavigationEstimate",
    "ObsLayout",
    "Perturbation",
    "RewardConfig",
    "Task",
    "Transfer",
    "compile_missions",
    "encode_observation",
    "get_scenario_set",
    "hermite_min_distance",
    "sample_training_mission",
    "sample_training_missions",
    "split_tokens",
]
