"""Gymnasium vector-env helpers every learner's rollout and validation use: the affine action
map onto a Box, the declared autoreset mode, and one sub-env's entries of a batched info dict
(at its episode's end, with ``final_info`` in SAME_STEP mode)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode


def scale_action(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Map a normalised action in [-1, 1] to the Box [low, high] (affine, per axis)."""
    return (low + 0.5 * (np.asarray(action) + 1.0) * (high - low)).astype(np.float32)


def autoreset_mode(env: gym.vector.VectorEnv) -> AutoresetMode:
    """The vector env's declared autoreset mode (gymnasium's default NEXT_STEP if undeclared)."""
    mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
    return mode if isinstance(mode, AutoresetMode) else AutoresetMode(mode)


def box_bounds(env: gym.vector.VectorEnv) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 of the env's per-sub-env Box action space."""
    space = env.single_action_space
    if not isinstance(space, gym.spaces.Box):
        raise ValueError(f"single_action_space={space} must be a gymnasium.spaces.Box")
    return space.low.astype(np.float32), space.high.astype(np.float32)


def sub_info(info: dict[str, Any], i: int) -> dict[str, Any]:
    """Sub-env ``i``'s entries of a batched vector-env info dict (``_key`` masks respected)."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if key.startswith("_"):
            continue
        mask = info.get("_" + key)
        if mask is not None and not bool(np.asarray(mask)[i]):
            continue
        if isinstance(value, dict):
            out[key] = sub_info(value, i)
        else:
            try:
                out[key] = value[i]
            except (TypeError, IndexError, KeyError):
                out[key] = value
    return out


def episode_info(info: dict[str, Any], i: int, mode: AutoresetMode) -> dict[str, Any]:
    """Sub-env ``i``'s info at the end of its episode: the step's entries (e.g. "reason"),
    updated with ``final_info`` in SAME_STEP mode (episode sums)."""
    out = sub_info({k: v for k, v in info.items() if k not in ("final_info", "final_obs")}, i)
    if mode is AutoresetMode.SAME_STEP and "final_info" in info:
        out.update(sub_info(info["final_info"], i))
    return out
