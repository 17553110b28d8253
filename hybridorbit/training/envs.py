"""The trainer's env providers (``hybridorbit.training.validation.EnvProvider``): the
mission env
(``hybridorbit.mission``), behind the closed loop's safety filter when asked, and Gymnasium's
Pendulum for sanity runs of the trainer itself."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np


class PendulumProvider:
    """Gymnasium Pendulum-v1 behind the trainer's provider interface (a sanity check of the
    trainer itself: no stages; 'success' = episode return above -200)."""

    def __init__(self) -> None:
        from hybridorbit.policies.learned.sac.networks import TokenLayout

        self.layout = TokenLayout(own_dim=3)

    def make_env(self, stage: int | str, n_envs: int, *, train: bool) -> Any:
        import gymnasium as gym

        env = gym.make_vec("Pendulum-v1", num_envs=n_envs, vectorization_mode="sync")
        return gym.wrappers.vector.RecordEpisodeStatistics(env)

    def make_validation_env(self, stage: int, seeds: Sequence[int]) -> Any:
        return self.make_env(stage, len(seeds), train=False)

    def metrics(self, info: dict[str, Any]) -> Any:
        from hybridorbit.training.validation import EpisodeMetrics

        ret = float(info.get("episode", {}).get("r", np.nan))
        return EpisodeMetrics(dv_mps=float("nan"), success=ret > -200.0, reason="time_limit")

    def applied_action(self, info: dict[str, Any], action: np.ndarray) -> np.ndarray:
        return action

    def set_policy(self, fn: Any) -> None:
        return None


def make_batch_filter(dt_s: float) -> Any:
    """The CBF-QP safety filter as the env's batched hook (``batch_sim.BatchFilter``).

    The filter is ``hybridorbit.closedloop.parts.make_safety_filter(dt_s)`` and the obstacles get
    its ``OBSTACLE_RADIUS_M``: the closed loop's configuration, so that a policy trained with
    ``--filter on`` meets the same filter when judged (issue 14; it used to train behind the
    straight-line crossing prediction and a 10 m radius). ``safety`` certifies one spacecraft
    per call, so members are looped over, but only those with a visible object (the others'
    commands need no certificate beyond the thrust box, which the env applies anyway). The
    hook carries ``safety_filter`` and ``obstacle_radius_m`` for inspection.
    """
    from hybridorbit.closedloop.parts import OBSTACLE_RADIUS_M, make_safety_filter
    from hybridorbit.safety import Obstacles

    flt = make_safety_filter(dt_s)

    def batch_filter(
        t: np.ndarray,
        state: np.ndarray,
        rel_pos: np.ndarray,
        rel_vel: np.ndarray,
        mask: np.ndarray,
        cmd: np.ndarray,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        out = np.array(cmd, dtype=np.float64, copy=True)
        n_active = 0
        for i in np.flatnonzero(np.any(mask, axis=1)):
            ids = np.flatnonzero(mask[i])
            obstacles = Obstacles(
                rel_position=rel_pos[i, ids],
                rel_velocity=rel_vel[i, ids],
                radius=np.full(ids.size, OBSTACLE_RADIUS_M),
            )
            out[i], rec = flt.filter(cmd[i], state[i, :3], state[i, 3:6], float(state[i, 6]),
                                     obstacles)  # fmt: skip
            n_active += int(rec.active)
        return out, {"n_active": n_active}

    batch_filter.safety_filter = flt  # type: ignore[attr-defined]
    batch_filter.obstacle_radius_m = OBSTACLE_RADIUS_M  # type: ignore[attr-defined]
    return batch_filter


class MissionProvider:
    """The mission env (``hybridorbit.mission``) behind the trainer's provider interface.

    Training envs sample missions from the env's per-stage training pools (seeded by the run's
    seed); validation envs get a fixed list of missions drawn from the validation seeds, one per
    member; a scenario-set name ("test", "typical", ...) gives that set, one mission per member.

    Mission success is the env's ``success`` flag: no entry into any object's safety distance,
    the maintain corridor never left, no thrust in a no-thrust window, and every transfer
    reached within its deadline (or, without a transfer, the time limit reached).
    """

    def __init__(
        self,
        filter_on: bool,
        seed: int,
        dt_s: float = 0.0,
        pool_size: int = 256,
        reward: dict[str, float] | None = None,
        randomise: bool = False,
        obs_version: str = "obs-v1",
    ) -> None:
        from hybridorbit.mission import EnvConfig

        env = {"reward": reward_config(reward or {}), "obs_version": obs_version}
        self.env_config = EnvConfig(dt_s=dt_s, **env) if dt_s > 0 else EnvConfig(**env)
        self.layout = self.env_config.layout
        self.filter_on = filter_on
        self.seed = seed
        self.pool_size = pool_size
        self.randomise = randomise
        self._filter = make_batch_filter(self.env_config.dt_s) if filter_on else None

    def demo_policy(self, name: str) -> Any:
        """The expert controller ``name`` (one of ``DEMO_POLICIES``) for demonstrations."""
        from hybridorbit.closedloop.registry import build_policy
        from hybridorbit.policies.learned.sac.config import DEMO_POLICIES

        if name not in DEMO_POLICIES:
            raise ValueError(f"demo_policy: got {name!r}, allowed {list(DEMO_POLICIES)}")
        return build_policy(name)

    def make_env(self, stage: int | str, n_envs: int, *, train: bool) -> Any:
        from hybridorbit.mission import get_scenario_set
        from hybridorbit.mission.vector_env import OrbitControlVectorEnv

        if isinstance(stage, str):
            missions = get_scenario_set(stage)
            return OrbitControlVectorEnv(len(missions) if n_envs <= 0 else n_envs,
                                         missions=missions, config=self.env_config,
                                         action_filter=self._filter)  # fmt: skip
        return OrbitControlVectorEnv(n_envs, stage=stage, config=self.env_config,
                                     pool_size=self.pool_size, pool_seed=self.seed,
                                     action_filter=self._filter,
                                     randomise=self.randomise and train)  # fmt: skip

    def make_validation_env(self, stage: int, seeds: Sequence[int]) -> Any:
        from hybridorbit.mission import sample_training_missions
        from hybridorbit.mission.vector_env import OrbitControlVectorEnv

        missions = [sample_training_missions(np.random.default_rng(s), stage, 1)[0]
                    for s in seeds]  # fmt: skip
        return OrbitControlVectorEnv(len(missions), missions=missions, config=self.env_config,
                                     action_filter=self._filter)  # fmt: skip

    def metrics(self, info: dict[str, Any]) -> Any:
        from hybridorbit.training.validation import EpisodeMetrics

        # The env's own flag (``BatchSim.episode_info``: every vector-env final info holds it),
        # so training, validation and the reports judge success one way.
        reason = str(info.get("reason", ""))
        success = bool(info["success"])
        return EpisodeMetrics(
            dv_mps=float(info.get("episode_dv_m_s", np.nan)), success=success, reason=reason
        )

    def applied_action(self, info: dict[str, Any], action: np.ndarray) -> np.ndarray:
        return np.asarray(info.get("command", action), dtype=np.float32)

    def set_policy(self, fn: Any) -> None:
        return None


def reward_config(overrides: dict[str, float]) -> Any:
    """``RewardConfig`` with ``overrides``; unknown names and bad values raise ValueError."""
    from hybridorbit.mission import RewardConfig

    known = {f.name for f in dataclasses.fields(RewardConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"reward: unknown field(s) {unknown}, allowed {sorted(known)}")
    return RewardConfig(**overrides)


def make_provider(env: str, cfg: Any) -> Any:
    """The env provider of the trainer: the mission env or Pendulum (sanity)."""
    if env == "pendulum":
        return PendulumProvider()
    return MissionProvider(
        filter_on=bool(cfg.filter),
        randomise=bool(cfg.domain_randomisation),
        seed=int(cfg.seed),
        dt_s=float(cfg.dt_s),
        reward=dict(cfg.reward),
        obs_version=str(cfg.obs_version),
    )
