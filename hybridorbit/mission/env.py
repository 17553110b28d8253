"""`OrbitControlEnv`: one mission as a Gymnasium env (the batched core with N = 1).

Action: normalised RTN thrust in [-1, 1]^3 (F = a F_max, paper eq. 3); an action outside the box
is clipped to it and its excess charged (reward term pen_limit), and so is an action filter's
output (`batch_sim.clip_to_box`, the one place this happens). Observation: the flat
"obs-v1" vector (`observation.ObsLayout`). Episodes end on mission complete, transfer deadline
missed, altitude floor, collision or propellant exhausted (terminated) or at the mission's
duration (truncated: a time limit); info["reason"] says which.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from hybridorbit.mission.batch_sim import BatchFilter, BatchSim, EnvConfig, MissionPool
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.mission.observation import OBS_BOUND
from hybridorbit.mission.reward import TERMS
from hybridorbit.mission.scenarios import STAGES, get_scenario_set, sample_training_mission
from hybridorbit.mission.tasks import TASK_MODES, Mission

Array = NDArray[np.float64]

ActionFilter = Callable[[NavigationEstimate, Array], tuple[Array, Mapping[str, Any]]]
"""Single-env safety-filter hook: (estimate of truth state and tracked debris, command (3,))
-> (filtered command (3,), record). Receives states, not observations."""


def check_stage(stage: int) -> int:
    """Validate a curriculum stage (1, 2 or 3)."""
    if stage not in STAGES:
        raise ValueError(f"stage: got {stage}, allowed {list(STAGES)}")
    return int(stage)


def batch_filter_from(action_filter: ActionFilter) -> BatchFilter:
    """Adapt a per-estimate filter to the batched hook (loops over members: single env only)."""

    def wrapped(
        t: Array, state: Array, rel_pos: Array, rel_vel: Array, mask: NDArray[np.bool_], cmd: Array
    ) -> tuple[Array, Mapping[str, Any]]:
        out = np.empty_like(cmd)
        records = []
        for i in range(cmd.shape[0]):
            est = NavigationEstimate.from_truth(t[i], state[i], rel_pos[i], rel_vel[i], mask[i])
            c, rec = action_filter(est, cmd[i].copy())
            out[i] = np.asarray(c, dtype=np.float64)
            records.append(rec)
        return out, (records[0] if len(records) == 1 else {"records": records})

    return wrapped


class OrbitControlEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """Autonomous LEO orbit control over one mission timeline (maintain, avoid, transfer).

    :param missions: fixed missions to draw from at reset (random pick), or None for training
        missions sampled from the curriculum ``stage``.
    :param scenario: a scenario-set name instead of ``missions`` (e.g. "typical").
    :param stage: curriculum stage (1, 2, 3) when sampling training missions.
    :param config: `EnvConfig` (dt, substeps, reward weights, limits, noise).
    :param action_filter: optional safety filter applied to every command (`ActionFilter`).
    """

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        missions: Sequence[Mission] | None = None,
        scenario: str | None = None,
        stage: int = 3,
        config: EnvConfig | None = None,
        action_filter: ActionFilter | None = None,
        render_mode: str | None = None,
    ) -> None:
        if missions is not None and scenario is not None:
            raise ValueError("missions and scenario: give at most one of them")
        if render_mode is not None:
            raise ValueError(f"render_mode: got {render_mode!r}, allowed None")
        self.config = config or EnvConfig()
        self.layout = self.config.layout
        self.stage = check_stage(stage)
        if scenario is not None:
            missions = get_scenario_set(scenario)
        self._pool = MissionPool.build(list(missions), self.config) if missions else None
        self._filter = batch_filter_from(action_filter) if action_filter is not None else None
        self._sim = BatchSim(1, self.config, self.layout)
        self.observation_space = gym.spaces.Box(
            -OBS_BOUND, OBS_BOUND, (self.layout.dim,), np.float32
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self._started = False

    @property
    def mission(self) -> Mission:
        """The mission of the current episode."""
        return self._sim.mission(0)

    @property
    def sim(self) -> BatchSim:
        """The batched core (N = 1): truth state, debris, episode sums."""
        return self._sim

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start an episode. options: {"mission": Mission} or {"mission_index": i}."""
        super().reset(seed=seed)
        options = options or {}
        if "mission" in options:
            pool, row = MissionPool.build([options["mission"]], self.config), 0
        elif self._pool is not None:
            pool = self._pool
            row = int(options.get("mission_index", self.np_random.integers(pool.size)))
        else:
            stage = check_stage(int(options.get("stage", self.stage)))
            pool, row = (
                MissionPool.build([sample_training_mission(self.np_random, stage)], self.config),
                0,
            )
        self._sim.load(np.array([0]), pool, np.array([row]))
        self._started = True
        obs = self._sim.observe(self.np_random)[0]
        return obs, {"mission": self.mission.name, "t_s": 0.0}

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """One decision (command held for dt): obs, reward, terminated, truncated, info."""
        if not self._started:
            raise RuntimeError("step() before reset()")
        act = np.asarray(action, dtype=np.float64).reshape(1, 3)
        reward, term, trunc, raw = self._sim.step(act, self._filter)
        obs = self._sim.observe(self.np_random)[0]
        info: dict[str, Any] = {
            "reason": str(raw["reason"][0]),
            "t_s": float(raw["t_s"][0]),
            "reward_terms": {k: float(raw["reward_terms"][k][0]) for k in TERMS},
            "weights": {k: float(v[0]) for k, v in raw["weights"].items()},
            "dv_m_s": float(raw["dv_m_s"][0]),
            "min_distance_m": float(raw["min_distance_m"][0]),
            "command": raw["command"][0].copy(),
            "active_task": TASK_MODES[int(raw["active_mode"][0])],
            "mean_elements": self._sim.mean[0].copy(),
            "state": self._sim.state[0].copy(),
            "filter": raw["filter"],
        }
        if term[0] or trunc[0]:
            ep = self._sim.episode_info(slice(0, 1))
            info["episode_reward_terms"] = {
                k: float(v[0]) for k, v in ep["episode_reward_terms"].items()
            }
            info["episode_return"] = float(ep["episode_return"][0])
            info["episode_dv_m_s"] = float(ep["episode_dv_m_s"][0])
            info["episode_steps"] = int(ep["episode_steps"][0])
            info["transfer_done"] = bool(ep["transfer_done"][0])
            info["n_violations"] = int(ep["n_violations"][0])
            info["left_corridor"] = bool(ep["left_corridor"][0])
            info["success"] = bool(ep["success"][0])
            self._started = False
        return obs, float(reward[0]), bool(term[0]), bool(trunc[0]), info
