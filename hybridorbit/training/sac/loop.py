"""The off-policy step (collect, store, update) and the plain loop around it, for any gymnasium
``VectorEnv``. Both the curriculum trainer (``hybridorbit.training.sac.trainer``) and the
plain loop below
(Pendulum sanity runs, benchmarks) step through ``off_policy_step``: it is written once.

Autoreset (gymnasium >= 1.0, ``env.metadata["autoreset_mode"]``):

- ``NEXT_STEP`` (gymnasium's default): the step *after* an episode ends resets that sub-env and
  returns its first observation with reward 0 and terminated = truncated = False. That step's
  action is ignored, so the (last obs, action, reset obs) "transition" is not real and is never
  stored; the ending step itself carries the true final observation.
- ``SAME_STEP``: the ending step returns the *new* episode's first observation; the true final
  observation is ``info["final_obs"][i]`` (object array, masked by ``info["_final_obs"]``, or a
  float array). We store that as ``next_obs``.
- ``DISABLED`` is refused (the loop does not reset sub-envs by hand).

Truncated transitions are stored with ``terminated = 0`` so that the target bootstraps through
time limits. Actions are stored normalised ([-1, 1], before the agent's deadband) and the env
gets the deadbanded command mapped affinely to its Box.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from tqdm.auto import tqdm

from hybridorbit.policies.learned.sac.agent import inverse_deadband
from hybridorbit.policies.learned.sac.config import TrainLoopConfig
from hybridorbit.policies.learned.sac.replay import ReplayBatch, ReplayBuffer
from hybridorbit.policies.learned.torch_utils import configure_torch
from hybridorbit.training.vector_env import (
    autoreset_mode,
    box_bounds,
    episode_info,
    scale_action,
)

logger = logging.getLogger(__name__)

Losses = dict[str, torch.Tensor]
AppliedAction = Callable[[dict[str, Any], np.ndarray], np.ndarray]
"""(step info, commanded actions (N, A)) -> the normalised actions the env really applied."""


class Agent(Protocol):
    """What the step needs from an agent (SAC and DDPG satisfy it)."""

    @property
    def action_deadband(self) -> float: ...

    def act(
        self, obs: np.ndarray, deterministic: bool = False, raw: bool = False
    ) -> np.ndarray: ...

    def to_command(self, action: np.ndarray) -> np.ndarray: ...

    def update(self, batch: ReplayBatch) -> Losses: ...


# ---------------------------------------------------------------------------------------------
# the step
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeEnd:
    """One finished episode of one sub-env."""

    env_index: int
    """Which sub-env finished."""
    episode_return: float
    """Undiscounted sum of rewards of the episode (before ``reward_scale``)."""
    episode_length: int
    """Transitions in the episode."""
    terminated: bool
    """True termination (False: time-limit truncation)."""
    total_steps: int
    """Transitions collected so far (all sub-envs)."""
    info: dict[str, Any]
    """The sub-env's info at its episode's end (``episode_info``)."""


class VectorRollout:
    """A vector env between steps: the observation to act on and every sub-env's running
    episode (return, length, and in NEXT_STEP mode whether its next step is a reset)."""

    def __init__(self, env: gym.vector.VectorEnv) -> None:
        self.env = env
        self.mode = autoreset_mode(env)
        if self.mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(
                f"autoreset_mode={self.mode} not supported; use NEXT_STEP or SAME_STEP"
            )
        self.low, self.high = box_bounds(env)
        self.n_envs = int(env.num_envs)
        self.obs = np.zeros((self.n_envs, 0), dtype=np.float32)
        self.episode_return = np.zeros(self.n_envs)
        self.episode_length = np.zeros(self.n_envs, dtype=np.int64)
        self.pending_reset = np.zeros(self.n_envs, dtype=bool)

    def reset(self, seed: int | None) -> None:
        """Reset every sub-env (``env.reset(seed=seed)``) and forget the running episodes."""
        obs, _ = self.env.reset(seed=seed)
        self.obs = np.asarray(obs, dtype=np.float32)
        self.episode_return = np.zeros(self.n_envs)
        self.episode_length = np.zeros(self.n_envs, dtype=np.int64)
        self.pending_reset = np.zeros(self.n_envs, dtype=bool)

    def real_transitions(
        self, next_obs: np.ndarray, done: np.ndarray, info: dict[str, Any]
    ) -> tuple[np.ndarray, np.ndarray]:
        """(valid (N,) bool, the true next observations (N, D)) of a step (module docstring)."""
        if self.mode is AutoresetMode.NEXT_STEP:
            valid = ~self.pending_reset
            self.pending_reset = done.copy()
            return valid, next_obs
        real_next = next_obs.copy()
        if done.any():
            final = info.get("final_obs")
            if final is None:
                raise ValueError("SAME_STEP autoreset env ended an episode without final_obs")
            for i in np.flatnonzero(done):
                real_next[i] = np.asarray(final[i], dtype=np.float32)
        return np.ones(self.n_envs, dtype=bool), real_next


@dataclass
class LoopCounters:
    """The step's running totals (checkpointed by the trainer)."""

    steps: int = 0
    """Transitions collected and stored, summed over the sub-envs."""
    updates: int = 0
    """Gradient updates done."""
    budget: float = 0.0
    """Gradient updates owed (``utd_ratio`` per stored transition once learning started)."""


@dataclass(frozen=True)
class StepSettings:
    """The knobs of one off-policy step."""

    learning_starts: int
    """Stored transitions before the first update (and, with ``random_warmup``, with uniform
    random actions)."""
    utd_ratio: float
    """Gradient updates per stored transition."""
    reward_scale: float = 1.0
    """Factor on the stored rewards (not on the episode returns)."""
    intervention_penalty: float = 0.0
    """Reward penalty per unit |applied - commanded|^2 (with ``applied_action``)."""
    random_warmup: bool = True
    """Uniform random actions before ``learning_starts`` (False: the agent acts from the start,
    e.g. after pretraining on demonstrations)."""


@dataclass
class StepResult:
    """What one ``off_policy_step`` did."""

    n_new: int
    """Transitions stored."""
    episodes: list[EpisodeEnd]
    """Episodes that ended in this step."""
    losses: Losses
    """The last update's losses; empty when the step did no update."""


def off_policy_step(
    rollout: VectorRollout,
    agent: Agent,
    replay: ReplayBuffer,
    rng: np.random.Generator,
    counters: LoopCounters,
    settings: StepSettings,
    update_once: Callable[[int], Losses],
    applied_action: AppliedAction | None = None,
) -> StepResult:
    """Collect one vector step, store its real transitions, then do the updates owed.

    :param rng: draws the warm-up actions (the caller's ``update_once`` samples from it too).
    :param update_once: one gradient update given the transitions collected so far (after this
        step's); returns its losses.
    :param applied_action: the env's filtered actions; the replay then stores them (and the
        penalty of ``settings.intervention_penalty`` is charged) instead of the agent's.
    """
    # 1. act
    if settings.random_warmup and replay.size < settings.learning_starts:
        # The replay's action width is the agent's (it may exceed the env's: Pendulum through
        # the orbit trainer acts in 3 axes, the env reads the first).
        action = rng.uniform(-1.0, 1.0, size=(rollout.n_envs, replay.act_dim))
        action = action.astype(np.float32)
    else:
        action = agent.act(rollout.obs, deterministic=False, raw=True)
    command = agent.to_command(action)
    next_obs, reward, terminated, truncated, info = rollout.env.step(
        scale_action(command, rollout.low, rollout.high)
    )
    next_obs = np.asarray(next_obs, dtype=np.float32)
    reward = np.asarray(reward, dtype=np.float64)
    terminated = np.asarray(terminated, dtype=bool)
    done = terminated | np.asarray(truncated, dtype=bool)
    stored_action = action
    if applied_action is not None:
        applied = np.asarray(applied_action(info, command), np.float32)
        if settings.intervention_penalty > 0:
            penalty = np.sum((applied - command) ** 2, axis=1, dtype=np.float64)
            reward = reward - settings.intervention_penalty * penalty
        stored_action = inverse_deadband(applied, agent.action_deadband)

    # 2. store the real transitions, close finished episodes
    valid, real_next = rollout.real_transitions(next_obs, done, info)
    n_new = int(valid.sum())
    if n_new:
        replay.add(
            rollout.obs[valid],
            stored_action[valid],
            reward[valid] * settings.reward_scale,
            real_next[valid],
            terminated[valid],
        )
    rollout.episode_return[valid] += reward[valid]
    rollout.episode_length[valid] += 1
    counters.steps += n_new
    episodes = []
    for i in np.flatnonzero(done & valid):
        episodes.append(
            EpisodeEnd(
                env_index=int(i),
                episode_return=float(rollout.episode_return[i]),
                episode_length=int(rollout.episode_length[i]),
                terminated=bool(terminated[i]),
                total_steps=counters.steps,
                info=episode_info(info, int(i), rollout.mode),
            )
        )
        rollout.episode_return[i] = 0.0
        rollout.episode_length[i] = 0
    rollout.obs = next_obs

    # 3. update
    losses: Losses = {}
    if replay.size >= settings.learning_starts:
        counters.budget += n_new * settings.utd_ratio
        while counters.budget >= 1.0:
            losses = update_once(counters.steps)
            counters.updates += 1
            counters.budget -= 1.0
    return StepResult(n_new=n_new, episodes=episodes, losses=losses)


# ---------------------------------------------------------------------------------------------
# the plain loop
# ---------------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    """What ``train_off_policy`` returns."""

    steps: int
    """Transitions collected (and stored)."""
    updates: int
    """Gradient updates done."""
    episode_returns: list[float] = field(default_factory=list)
    """Returns of finished episodes, in finishing order."""
    wall_s: float = 0.0
    """Wall time of the loop [s]."""
    last_losses: dict[str, float] = field(default_factory=dict)
    """The last update's losses as floats."""

    @property
    def steps_per_s(self) -> float:
        """Collected transitions per second of wall time."""
        return self.steps / self.wall_s if self.wall_s > 0 else float("nan")


def train_off_policy(
    env: gym.vector.VectorEnv,
    agent: Agent,
    replay: ReplayBuffer,
    config: TrainLoopConfig,
    rng: np.random.Generator,
    *,
    seed: int | None = None,
    on_episode_end: Callable[[EpisodeEnd], bool | None] | None = None,
) -> TrainResult:
    """Collect ``config.total_steps`` transitions from ``env`` and train ``agent`` off-policy.

    :param env: a gymnasium vector env with a Box action space; NEXT_STEP or SAME_STEP autoreset.
    :param replay: the buffer transitions go to (may already hold data, e.g. after resume).
    :param rng: numpy Generator for the random warm-up actions and replay sampling.
    :param seed: passed to ``env.reset(seed=seed)`` once at the start.
    :param on_episode_end: called for each finished episode; returning True stops training
        (after the current vector step), e.g. when a curriculum is done.

    Updates: after ``learning_starts`` transitions, each stored transition adds ``utd_ratio``
    gradient updates to a running budget; whole updates are done after every vector step.
    """
    configure_torch(config.num_threads, config.flush_denormal)
    rollout = VectorRollout(env)
    rollout.reset(seed)
    settings = StepSettings(learning_starts=config.learning_starts, utd_ratio=config.utd_ratio)
    counters = LoopCounters()
    result = TrainResult(steps=0, updates=0)
    losses: Losses = {}
    next_log = config.log_every_steps
    t0 = time.perf_counter()
    bar = tqdm(total=config.total_steps, disable=not config.progress, unit="step")

    def update_once(_: int) -> Losses:
        return agent.update(replay.sample(config.batch_size, rng))

    stop = False
    try:
        while counters.steps < config.total_steps and not stop:
            step = off_policy_step(rollout, agent, replay, rng, counters, settings, update_once)
            losses = step.losses or losses
            for episode in step.episodes:
                result.episode_returns.append(episode.episode_return)
                if on_episode_end is not None and on_episode_end(episode):
                    stop = True
            bar.update(step.n_new)
            if counters.steps >= next_log:
                next_log += config.log_every_steps
                _log_progress(bar, counters, result.episode_returns, losses, t0)
    finally:
        bar.close()
    result.steps, result.updates = counters.steps, counters.updates
    result.wall_s = time.perf_counter() - t0
    result.last_losses = {k: float(v) for k, v in losses.items()}
    return result


def _log_progress(
    bar: Any, counters: LoopCounters, returns: list[float], losses: Losses, t0: float
) -> None:
    sps = counters.steps / (time.perf_counter() - t0)
    recent = returns[-10:]
    mean_ret = float(np.mean(recent)) if recent else float("nan")
    bar.set_postfix(ret=f"{mean_ret:.1f}", sps=f"{sps:.0f}")
    logger.info(
        "steps=%d updates=%d sps=%.1f return(last10)=%.2f %s",
        counters.steps,
        counters.updates,
        sps,
        mean_ret,
        " ".join(f"{k}={float(v):.4g}" for k, v in losses.items()),
    )


def evaluate(
    env: gym.Env, agent: Agent, n_episodes: int, seed: int, deterministic: bool = True
) -> np.ndarray:
    """Returns of ``n_episodes`` episodes on a single (non-vector) env; seeds seed, seed+1, ...."""
    space = env.action_space
    assert isinstance(space, gym.spaces.Box)
    low, high = space.low.astype(np.float32), space.high.astype(np.float32)
    returns = np.zeros(n_episodes)
    for k in range(n_episodes):
        obs, _ = env.reset(seed=seed + k)
        done = False
        while not done:
            a = agent.act(np.asarray(obs, dtype=np.float32), deterministic=deterministic)
            obs, reward, terminated, truncated, _ = env.step(scale_action(a, low, high))
            returns[k] += float(reward)
            done = bool(terminated or truncated)
    return returns
