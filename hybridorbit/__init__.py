"""hybridorbit: autonomous low-Earth-orbit control (physics, missions, closed loop, CLIs).

Importing the package registers the Gymnasium id ``hybridorbit/OrbitControl-v0``, so that
``import hybridorbit; gymnasium.make("hybridorbit/OrbitControl-v0")`` works. The entry points
are strings: Gymnasium imports the env module (numpy physics, no torch) only on ``make``.
"""

import gymnasium as _gym

__version__ = "0.1.0"

ENV_ID = "hybridorbit/OrbitControl-v0"
"""Gymnasium id of `hybridorbit.mission.env.OrbitControlEnv` (registered here, once)."""

if ENV_ID not in _gym.registry:
    _gym.register(
        id=ENV_ID,
        entry_point="hybridorbit.mission.env:OrbitControlEnv",
        vector_entry_point="hybridorbit.mission.vector_env:OrbitControlVectorEnv",
    )
