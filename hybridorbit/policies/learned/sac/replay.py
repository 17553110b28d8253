"""Replay buffer in preallocated numpy arrays (ring buffer), batched adds, typed batches."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from numpy.typing import ArrayLike


class ReplayBatch(NamedTuple):
    """A sampled batch. Shapes: obs (B, D) float32, action (B, A) float32, reward (B,) float32,
    next_obs (B, D) float32, terminated (B,) float32 (1.0 = true termination, no bootstrap),
    gamma_power (B,) float32 or None: the bootstrap is discounted by gamma**gamma_power (a
    semi-MDP transition that spans k base periods has k; None means 1 for every row)."""

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    gamma_power: np.ndarray | None = None


class ReplayBuffer:
    """Ring buffer of transitions (s, a, r, s', terminated).

    Truncated transitions are stored with ``terminated = 0`` and their real final observation as
    ``next_obs``, so the target bootstraps through time limits. Actions are stored normalised
    (the agent's [-1, 1] output), not in the env's units.

    :param capacity: maximum number of transitions kept; the oldest are overwritten.
    :param obs_dim: length of the flat observation.
    :param act_dim: length of the action.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity={capacity} must be >= 1")
        if obs_dim < 1 or act_dim < 1:
            raise ValueError(f"obs_dim={obs_dim}, act_dim={act_dim} must both be >= 1")
        self.capacity = int(capacity)
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.action = np.zeros((capacity, act_dim), dtype=np.float32)
        self.reward = np.zeros((capacity,), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.terminated = np.zeros((capacity,), dtype=np.float32)
        self.gamma_power = np.ones((capacity,), dtype=np.float32)
        self.pos = 0
        """Index the next transition is written to."""
        self.size = 0
        """Number of valid transitions (<= capacity)."""

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: ArrayLike,
        action: ArrayLike,
        reward: ArrayLike,
        next_obs: ArrayLike,
        terminated: ArrayLike,
        gamma_power: ArrayLike | None = None,
    ) -> None:
        """Append N transitions. Shapes: obs (N, D), action (N, A), reward (N,), next_obs (N, D),
        terminated (N,) (bool or 0/1), gamma_power (N,) (None: 1, one base period each). A single
        transition may be passed without the N axis."""
        obs = np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim)
        n = obs.shape[0]
        if n == 0:
            return
        power = np.ones(n) if gamma_power is None else np.asarray(gamma_power).reshape(n)
        if not np.all(np.isfinite(power) & (power > 0)):
            raise ValueError("gamma_power: every entry must be finite and > 0 (base periods)")
        if n > self.capacity:
            # Only the newest `capacity` transitions can survive anyway.
            keep = slice(n - self.capacity, n)
            obs = obs[keep]
            action = np.asarray(action).reshape(n, self.act_dim)[keep]
            reward = np.asarray(reward).reshape(n)[keep]
            next_obs = np.asarray(next_obs).reshape(n, self.obs_dim)[keep]
            terminated = np.asarray(terminated).reshape(n)[keep]
            power = power[keep]
            n = self.capacity
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx] = obs
        self.action[idx] = np.asarray(action, dtype=np.float32).reshape(n, self.act_dim)
        self.reward[idx] = np.asarray(reward, dtype=np.float32).reshape(n)
        self.next_obs[idx] = np.asarray(next_obs, dtype=np.float32).reshape(n, self.obs_dim)
        self.terminated[idx] = np.asarray(terminated, dtype=np.float32).reshape(n)
        self.gamma_power[idx] = power
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch_size: int, rng: np.random.Generator) -> ReplayBatch:
        """Uniformly sample ``batch_size`` transitions (with replacement) using ``rng``."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer (size=0)")
        idx = rng.integers(0, self.size, size=batch_size)
        return ReplayBatch(
            self.obs[idx],
            self.action[idx],
            self.reward[idx],
            self.next_obs[idx],
            self.terminated[idx],
            self.gamma_power[idx],
        )

    def state_dict(self) -> dict[str, torch.Tensor | int]:
        """Tensors and ints only (loadable with ``torch.load(..., weights_only=True)``).

        The arrays are stored in chronological order (oldest first), only the valid part.
        """
        # Oldest first: a full ring starts at `pos`, a partial one at 0.
        start = self.pos if self.size == self.capacity else 0
        order = (start + np.arange(self.size)) % self.capacity
        return {
            "capacity": self.capacity,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "obs": torch.from_numpy(self.obs[order]),
            "action": torch.from_numpy(self.action[order]),
            "reward": torch.from_numpy(self.reward[order]),
            "next_obs": torch.from_numpy(self.next_obs[order]),
            "terminated": torch.from_numpy(self.terminated[order]),
            "gamma_power": torch.from_numpy(self.gamma_power[order]),
        }

    def load_state_dict(self, state: dict[str, torch.Tensor | int]) -> None:
        """Restore from ``state_dict()``; shapes must match this buffer's obs/act dims."""
        for name, mine in (("obs_dim", self.obs_dim), ("act_dim", self.act_dim)):
            if int(state[name]) != mine:
                raise ValueError(f"replay {name}={int(state[name])} in state, buffer has {mine}")
        self.pos = 0
        self.size = 0

        def arr(key: str) -> np.ndarray:
            value = state[key]
            assert isinstance(value, torch.Tensor)
            return value.numpy()

        # Buffers saved before the semi-MDP column existed hold one-period transitions.
        power = arr("gamma_power") if "gamma_power" in state else None
        self.add(
            arr("obs"), arr("action"), arr("reward"), arr("next_obs"), arr("terminated"), power
        )
