"""hybridorbit: autonomous low-Earth-orbit control (physics, missions, closed loop, CLIs).

Importing the package registers the Gymnasium id ``hybridorbit/OrbitControl-v0``, so that
``import hybridorbit; gymnasium.make("hybridorbit/OrbitControl-v0")`` works. The entry points
are strings: Gymnasium imports the env module (numpy physics, no torch) only on ``make``.
"""

import gymnasium as _gym

__version__ = "0.1.0"

# Kept equal to hybridorbit.mission.ENV_ID and its registration (that module skips registering
# when this one already has).
_ENV_ID = "hybridorbit/OrbitControl-v0"

if _ENV_ID not in _gym.registry:
    _gym.register(
        id=_ENV_ID,
        entry_point="hybridorbit.mission.env:OrbitControlEnv",
        vector_entry_point="hybridorbit.mission.vector_env:OrbitControlVectorEnv",
    )
