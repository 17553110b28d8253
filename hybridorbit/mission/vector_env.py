"""`OrbitControlVectorEnv`: N missions stepped in one numpy call (the fast training path).

All physics is batched: spacecraft states (N, 7) in one RK4 call, debris from precomputed
ephemerides (N, K, W, 6) with visibility masks, rewards and observations as array expressions.
Autoreset is SAME_STEP (gymnasium 1.x `AutoresetMode.SAME_STEP`): on a step where member i
ends, the returned obs row is the first obs of its next episode and the true final obs is
info["final_obs"][i] (valid where info["_final_obs"][i]). Resets draw missions from a pool
precomputed per curriculum stage (cheap: copies of arrays), so the common path has no per-env
Python work.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from hybridorbit.mission.batch_sim import BatchFilter, BatchSim, EnvConfig, MissionPool
from hybridorbit.mission.env import check_stage
from hybridorbit.mission.observation import OBS_BOUND
from hybridorbit.mission.randomisation import randomised_training_missions
from hybridorbit.mission.scenarios import STAGES, get_scenario_set, sample_training_missions
from hybridorbit.mission.tasks import Mission

Array = NDArray[np.float64]


class OrbitControlVectorEnv(VectorEnv):
    """Batched `OrbitControlEnv`.

    :param num_envs: N members.
    :param missions: fixed missions (members take them in turn, cyclically), or None for
        training pools sampled per curriculum stage.
    :param scenario: a scenario-set name instead of ``missions``.
    :param stage: initial curriculum stage of every member (training pools).
    :param config: `EnvConfig`.
    :param pool_size: missions per training-stage pool (built on first use, seeded by
        ``pool_seed``).
    :param pool_seed: seed of the training pools (the same pools for the same seed).
    :param action_filter: optional batched safety filter (`batch_sim.BatchFilter`).
    :param randomise: domain randomisation of the training pools
        (`hybridorbit.mission.randomisation`): every pool mission draws its own truth model,
        actuator errors, observation noise and debris count, over ``stage / 3`` of the full
        ranges (the curriculum widens them with the stage). Fixed missions are never changed.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int,
        missions: Sequence[Mission] | None = None,
        scenario: str | None = None,
        stage: int = 3,
        config: EnvConfig | None = None,
        pool_size: int = 128,
        pool_seed: int = 0,
        action_filter: BatchFilter | None = None,
        randomise: bool = False,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs: got {num_envs}, allowed >= 1")
        if pool_size < 1:
            raise ValueError(f"pool_size: got {pool_size}, allowed >= 1")
        if missions is not None and scenario is not None:
            raise ValueError("missions and scenario: give at most one of them")
        self.num_envs = num_envs
        self.config = config or EnvConfig()
        self.layout = self.config.layout
        if scenario is not None:
            missions = get_scenario_set(scenario)
        self._fixed = MissionPool.build(list(missions), self.config) if missions else None
        self._cursor = 0
        self._pools: dict[int, MissionPool] = {}
        self.pool_size, self.pool_seed = pool_size, pool_seed
        self.randomise = randomise
        self._stages = np.full(num_envs, check_stage(stage), np.int64)
        self._filter = action_filter
        self._sim = BatchSim(num_envs, self.config, self.layout)
        self._rng = np.random.default_rng()
        self.single_observation_space = gym.spaces.Box(
            -OBS_BOUND, OBS_BOUND, (self.layout.dim,), np.float32
        )
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._started = False

    @property
    def sim(self) -> BatchSim:
        """The batched core (truth states, debris, episode sums)."""
        return self._sim

    def pool(self, stage: int) -> MissionPool:
        """The training pool of a stage (built on first use)."""
        stage = check_stage(stage)
        if stage not in self._pools:
            rng = np.random.default_rng([self.pool_seed, stage])
            if self.randomise:
                width = stage / len(STAGES)
                missions = randomised_training_missions(rng, stage, self.pool_size, width)
            else:
                missions = sample_training_missions(rng, stage, self.pool_size)
            self._pools[stage] = MissionPool.build(missions, self.config)
        return self._pools[stage]

    def set_stage(
        self, stage: int, env_ids: Sequence[int] | NDArray[np.int64] | None = None
    ) -> None:
        """Curriculum stage of members ``env_ids`` (all by default), from their next reset."""
        stage = check_stage(stage)
        if env_ids is None:
            self._stages[:] = stage
        else:
            ids = np.asarray(env_ids, dtype=np.int64)
            if np.any((ids < 0) | (ids >= self.num_envs)):
                raise ValueError(f"env_ids: got {ids}, allowed [0, {self.num_envs})")
            self._stages[ids] = stage

    def set_tolerance_scale(
        self, scale: float, env_ids: Sequence[int] | NDArray[np.int64] | None = None
    ) -> None:
        """Loosen the transfer tolerances of members ``env_ids`` (all by default) by ``scale``
        in [1, 100] (curriculum: start loose, tighten step by step to 1).
        Applies at once; the success flag then refers to the loosened tolerances."""
        if not 1.0 <= scale <= 100.0:
            raise ValueError(f"scale: got {scale}, allowed [1, 100]")
        ids = slice(None) if env_ids is None else np.asarray(env_ids, dtype=np.int64)
        self._sim.tol_scale[ids] = scale

    @property
    def stages(self) -> NDArray[np.int64]:
        """Curriculum stage of each member (copy)."""
        return self._stages.copy()

    def _load(self, idx: NDArray[np.int64]) -> None:
        if self._fixed is not None:
            rows = (self._cursor + np.arange(idx.size)) % self._fixed.size
            self._cursor = int((self._cursor + idx.size) % self._fixed.size)
            self._sim.load(idx, self._fixed, rows)
            return
        for stage in np.unique(self._stages[idx]):
            sel = idx[self._stages[idx] == stage]
            pool = self.pool(int(stage))
            self._sim.load(sel, pool, self._rng.integers(0, pool.size, sel.size))

    def _observe(self, idx: NDArray[np.int64] | None = None) -> NDArray[np.float32]:
        return self._sim.observe(self._rng, idx)

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Reset every member. ``seed`` fixes mission draws and noise (same seed, same episodes);
        options {"stage": s} sets all members' stage first."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self._np_random = self._rng
            self._cursor = 0
        options = options or {}
        if "stage" in options:
            self.set_stage(int(options["stage"]))
        self._load(np.arange(self.num_envs))
        self._started = True
        return self._observe(), {"t_s": self._sim.t.copy()}

    def step(
        self, actions: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], Array, NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        """Step all members; finished ones autoreset in the same step (see module docstring)."""
        if not self._started:
            raise RuntimeError("step() before reset()")
        reward, term, trunc, info = self._sim.step(np.asarray(actions), self._filter)
        obs = self._observe()
        done = term | trunc
        info["_final_obs"] = done
        if np.any(done):
            idx = np.flatnonzero(done)
            final_obs = np.zeros_like(obs)
            final_obs[idx] = obs[idx]
            ep = self._sim.episode_info(idx)
            final_info: dict[str, Any] = {}
            for key, val in ep.items():
                if isinstance(val, dict):
                    final_info[key] = {}
                    for name, arr in val.items():
                        full = np.zeros(self.num_envs, dtype=arr.dtype)
                        full[idx] = arr
                        final_info[key][name] = full
                elif val is not None:
                    full = np.zeros(self.num_envs, dtype=np.asarray(val).dtype)
                    full[idx] = val
                    final_info[key] = full
            info["final_obs"] = final_obs
            info["final_info"] = final_info
            info["_final_info"] = done
            self._load(idx)
            obs[idx] = self._observe(idx)
        return obs, reward, term, trunc, info

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release (no subprocesses)."""


__all__ = ["OrbitControlVectorEnv"]
