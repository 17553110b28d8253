"""Generic off-policy training loop for any gymnasium ``VectorEnv`` (SAC, DDPG).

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
time limits. Actions are stored normalised ([-1, 1]) and mapped affinely to the env's Box.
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

from policies.sac.config import TrainLoopConfig
from policies.sac.replay import ReplayBatch, ReplayBuffer
from policies.torch_utils import configure_torch

logger = logging.getLogger(__name__)


class Agent(Protocol):
    """What the loop needs from an agent (SAC and DDPG satisfy it)."""

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray: ...

    def update(self, batch: ReplayBatch) -> dict[str, torch.Tensor]: ...


@dataclass(frozen=True)
class EpisodeEnd:
    """Passed to ``on_episode_end`` for every finished episode of every sub-env."""

    env_index: int
    """Which sub-env finished."""
    episode_return: float
    """Undiscounted sum of rewards of the episode."""
    episode_length: int
    """Transitions in the episode."""
    terminated: bool
    """True termination (False: time-limit truncation)."""
    total_steps: int
    """Transitions collected so far (all sub-envs)."""
    info: dict[str, Any]
    """The sub-env's info dict of the episode's last step (``final_info`` in SAME_STEP mode)."""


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
    """Wall time of the loop."""
    last_losses: dict[str, float] = field(default_factory=dict)
    """The last update's losses as floats."""

    @property
    def steps_per_s(self) -> float:
        """Collected transitions per second of wall time."""
        return self.steps / self.wall_s if self.wall_s > 0 else float("nan")


def scale_action(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Map a normalised action in [-1, 1] to the Box [low, high] (affine, per axis)."""
    return (low + 0.5 * (np.asarray(action) + 1.0) * (high - low)).astype(np.float32)


def autoreset_mode(env: gym.vector.VectorEnv) -> AutoresetMode:
    """The vector env's declared autoreset mode (gymnasium's default NEXT_STEP if undeclared)."""
    mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
    return mode if isinstance(mode, AutoresetMode) else AutoresetMode(mode)


def _sub_info(info: dict[str, Any], i: int) -> dict[str, Any]:
    """Sub-env ``i``'s entries of a batched vector-env info dict (``_key`` masks respected)."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if key.startswith("_"):
            continue
        mask = info.get("_" + key)
        if mask is not None and not bool(mask[i]):
            continue
        out[key] = _sub_info(value, i) if isinstance(value, dict) else value[i]
    return out


def _final_obs(info: dict[str, Any], done: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
    """SAME_STEP mode: replace the reset observations of ended sub-envs by their final ones."""
    real = next_obs.copy()
    final = info.get("final_obs")
    if final is None:
        raise ValueError("SAME_STEP autoreset env ended an episode without info['final_obs']")
    for i in np.flatnonzero(done):
        real[i] = np.asarray(final[i], dtype=real.dtype)
    return real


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
    :param agent: anything with ``act(obs, deterministic)`` (normalised actions) and
        ``update(batch) -> dict``.
    :param replay: the buffer transitions go to (may already hold data, e.g. after resume).
    :param config: loop settings (learning_starts, utd_ratio, batch_size, threads, progress).
    :param rng: numpy Generator for the random warm-up actions and replay sampling.
    :param seed: passed to ``env.reset(seed=seed)`` once at the start.
    :param on_episode_end: called for each finished episode; returning True stops training
        (after the current vector step), e.g. when a curriculum is done.
    :return: a ``TrainResult`` (steps, updates, episode returns, wall time, last losses).

    Updates: after ``learning_starts`` transitions, each stored transition adds ``utd_ratio``
    gradient updates to a running budget; whole updates are done after every vector step.
    """
    configure_torch(config.num_threads, config.flush_denormal)
    mode = autoreset_mode(env)
    if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
        raise ValueError(f"autoreset_mode={mode} not supported; use NEXT_STEP or SAME_STEP")
    space = env.single_action_space
    if not isinstance(space, gym.spaces.Box):
        raise ValueError(f"single_action_space={space} must be a gymnasium.spaces.Box")
    low, high = space.low.astype(np.float32), space.high.astype(np.float32)
    n_envs, act_dim = env.num_envs, int(np.prod(space.shape))

    obs, _ = env.reset(seed=seed)
    ep_ret = np.zeros(n_envs)
    ep_len = np.zeros(n_envs, dtype=np.int64)
    pending_reset = np.zeros(n_envs, dtype=bool)  # NEXT_STEP: next step of env i is a reset
    result = TrainResult(steps=0, updates=0)
    budget = 0.0
    losses: dict[str, torch.Tensor] = {}
    next_log = config.log_every_steps
    t0 = time.perf_counter()
    bar = tqdm(total=config.total_steps, disable=not config.progress, unit="step")
    stop = False
    try:
        while result.steps < config.total_steps and not stop:
            if replay.size < config.learning_starts:
                action = rng.uniform(-1.0, 1.0, size=(n_envs, act_dim)).astype(np.float32)
            else:
                action = agent.act(obs, deterministic=False)
            next_obs, reward, terminated, truncated, info = env.step(
                scale_action(action, low, high)
            )
            terminated = np.asarray(terminated, dtype=bool)
            done = terminated | np.asarray(truncated, dtype=bool)
            if mode is AutoresetMode.SAME_STEP:
                valid = np.ones(n_envs, dtype=bool)
                real_next = _final_obs(info, done, next_obs) if done.any() else next_obs
                final_info = info.get("final_info", {})
            else:
                valid = ~pending_reset
                real_next = next_obs
                final_info = info
                pending_reset = done
            n_new = int(valid.sum())
            if n_new:
                replay.add(
                    obs[valid], action[valid], reward[valid], real_next[valid], terminated[valid]
                )
            ep_ret[valid] += reward[valid]
            ep_len[valid] += 1
            result.steps += n_new
            for i in np.flatnonzero(done & valid):
                record = EpisodeEnd(
                    env_index=int(i),
                    episode_return=float(ep_ret[i]),
                    episode_length=int(ep_len[i]),
                    terminated=bool(terminated[i]),
                    total_steps=result.steps,
                    info=_sub_info(final_info, int(i)),
                )
                result.episode_returns.append(record.episode_return)
                ep_ret[i] = 0.0
                ep_len[i] = 0
                if on_episode_end is not None and on_episode_end(record):
                    stop = True
            obs = next_obs

            if replay.size >= config.learning_starts:
                budget += n_new * config.utd_ratio
                while budget >= 1.0:
                    losses = agent.update(replay.sample(config.batch_size, rng))
                    result.updates += 1
                    budget -= 1.0
            bar.update(n_new)
            if result.steps >= next_log:
                next_log += config.log_every_steps
                elapsed = time.perf_counter() - t0
                recent = result.episode_returns[-10:]
                mean_ret = float(np.mean(recent)) if recent else float("nan")
                bar.set_postfix(ret=f"{mean_ret:.1f}", sps=f"{result.steps / elapsed:.0f}")
                logger.info(
                    "steps=%d updates=%d sps=%.1f return(last10)=%.2f %s",
                    result.steps,
                    result.updates,
                    result.steps / elapsed,
                    mean_ret,
                    " ".join(f"{k}={float(v):.4g}" for k, v in losses.items()),
                )
    finally:
        bar.close()
    result.wall_s = time.perf_counter() - t0
    result.last_losses = {k: float(v) for k, v in losses.items()}
    return result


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
