"""Expert demonstrations for the off-policy agents: a classic controller flown in the training env.

Why: from scratch, the v3 SAC policy (280k steps) finished every transfer but spent 3.3x the
Delta-v bound and left the maintain corridor in all 20 test missions, while the same reward
scores the traditional controller 104-134 per test mission against SAC's 27-61. The reward
ranks the behaviours correctly; exploration does not find the good one in the 2-hour budget.
Seeding the replay with a classic controller's transitions and pulling the actor towards its
commands early (a decaying behaviour-cloning term, as in Nair et al. 2018, "Overcoming
Exploration in Reinforcement Learning with Demonstrations", and Fujimoto & Gu 2021, TD3+BC)
starts SAC near a competent policy; the critic learns from the same real rewards, and the
cloning weight decays to zero so the final policy is SAC's own.

The expert acts on a perfect navigation estimate (truth state, visible debris from the env's
simulator, covariances of the default sensors); the stored observation is the env's own (with
the mission's sensor noise), the stored action is the executed command, the reward and
termination are the env's. Nothing here changes the env or the reward.

The run's settings are ``DemoConfig`` (section ``demo`` of ``TrainConfig``); it lives in
``hybridorbit.policies.learned.sac.config``, beside the other frozen configs, so that building a
config does not
import torch, and is re-exported here.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np

from hybridorbit.policies.learned.sac.agent import inverse_deadband
from hybridorbit.policies.learned.sac.config import DEMO_POLICIES, DemoConfig
from hybridorbit.policies.learned.sac.replay import ReplayBuffer

__all__ = [
    "DEMO_POLICIES",
    "DemoConfig",
    "bc_weight_at",
    "collect_demonstrations",
    "perfect_estimate",
]

logger = logging.getLogger(__name__)

_DEBRIS_POS_SIGMA_M = 100.0
_DEBRIS_VEL_SIGMA_M_S = 0.1
"""Debris track covariance handed to the expert (SensorConfig defaults: its Pc test needs one)."""


def perfect_estimate(sim: Any, row: int = 0) -> Any:
    """The navigation estimate a perfect navigator would give for member ``row`` of a BatchSim."""
    from hybridorbit.mission.estimate import NavigationEstimate

    return NavigationEstimate.from_truth(
        sim.t[row],
        sim.state[row],
        sim.rel_pos[row],
        sim.rel_vel[row],
        sim.vis[row],
        covariance=np.diag([1.0] * 3 + [1e-4] * 3),
        debris_covariance=np.diag([_DEBRIS_POS_SIGMA_M**2] * 3 + [_DEBRIS_VEL_SIGMA_M_S**2] * 3),
    )


def collect_demonstrations(
    policy: Any,
    n_steps: int,
    stages: Sequence[int],
    seed: int,
    env_config: Any = None,
    progress: bool = False,
    action_deadband: float = 0.0,
) -> tuple[ReplayBuffer, dict[str, float]]:
    """Fly the expert ``policy`` on training missions of ``stages`` (in turn), ``n_steps``
    transitions in all.

    :param policy: the expert, any `hybridorbit.policies.base.Policy` (the CLI builds it by name,
    one of
        ``DEMO_POLICIES``: this module does not reach up to the composition root).
    :param n_steps: transitions to store (the last episode is cut there; its transitions are
        still real ones, stored with terminated = 0 where it was cut).
    :param stages: curriculum stages whose missions the episodes cycle through.
    :param seed: seeds the mission draws and the env's observation noise.
    :param env_config: the training env's ``EnvConfig`` (None = default).
    :param action_deadband: the agent's deadband: commands are stored as the raw actions that
        map onto them (``inverse_deadband``).
    :return: the filled buffer and a summary (episodes, success rate, mean Delta-v, return).
    """
    from tqdm.auto import tqdm

    from hybridorbit.mission.env import OrbitControlEnv

    policy_name = str(getattr(policy, "name", type(policy).__name__))
    if not (callable(getattr(policy, "act", None)) and callable(getattr(policy, "reset", None))):
        raise ValueError(f"demo_policy: {policy_name!r} is not a Policy (reset and act)")
    if not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"demo_steps: got {n_steps!r}, allowed an integer >= 1")
    if not stages:
        raise ValueError("stages: give at least one curriculum stage")
    env = OrbitControlEnv(config=env_config)
    buf = ReplayBuffer(n_steps, env.layout.dim, 3)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    successes: list[float] = []
    dvs: list[float] = []
    returns: list[float] = []
    episode = 0
    bar = tqdm(total=n_steps, disable=not progress, unit="step", desc=f"demos ({policy_name})")
    while buf.size < n_steps:
        stage = int(stages[episode % len(stages)])
        obs, _ = env.reset(seed=int(rng.integers(2**31)), options={"stage": stage})
        policy.reset(env.mission)
        ep_return = 0.0
        while buf.size < n_steps:
            command = np.asarray(policy.act(perfect_estimate(env.sim)), dtype=np.float64)
            next_obs, reward, terminated, truncated, info = env.step(command.astype(np.float32))
            raw = inverse_deadband(np.asarray(info["command"]), action_deadband)
            buf.add(obs, raw, np.float32(reward), next_obs, terminated)
            bar.update(1)
            ep_return += reward
            obs = next_obs
            if terminated or truncated:
                successes.append(float(info["success"]))
                dvs.append(float(info["episode_dv_m_s"]))
                returns.append(ep_return)
                break
        episode += 1
    bar.close()
    summary = {
        "episodes": float(len(successes)),
        "success_rate": float(np.mean(successes)) if successes else float("nan"),
        "dv_mean_mps": float(np.mean(dvs)) if dvs else float("nan"),
        "return_mean": float(np.mean(returns)) if returns else float("nan"),
    }
    logger.info("demonstrations (%s): %d transitions, %s", policy_name, buf.size, summary)
    return buf, summary


def bc_weight_at(step: int, initial: float, decay_steps: int) -> float:
    """Behaviour-cloning weight after ``step`` transitions: linear from ``initial`` to 0 over
    ``decay_steps`` (0 = constant)."""
    if decay_steps <= 0:
        return float(initial)
    return float(initial) * max(0.0, 1.0 - step / decay_steps)
