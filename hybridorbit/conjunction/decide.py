"""What a burn decision on the "auto" method shares between the CDM assessment
(`hybridorbit.experiments.assess.plan_avoidance`) and the closed-loop avoidance planner
(`hybridorbit.policies.classic.avoidance`): the burn is sized on a 2D (encounter-plane) model,
cheap enough to search, and verified with the event's chosen method.

- :func:`two_d_target`: the Foster Pc the 2D stage aims at. For an event decided by 3D-Nc, the
  goal divided by the event's 3D-Nc / Foster ratio at the unburned geometry (held fixed for a
  small burn); for a Foster event the goal itself.
- :func:`first_safe_index`: the first index of a monotone grid (burn magnitudes) at which an
  expensive check passes, bracketed by doubling the step from a guess (one batched call) and
  then resolved inside the bracket (one more batched call); or ``lazy``, the same candidates
  one at a time.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["first_safe_index", "two_d_target"]

Array = NDArray[Any]


def two_d_target(
    pc_goal: float | Array, pc_chosen: ArrayLike, pc_foster: ArrayLike, use_3d: ArrayLike
) -> Array:
    """Foster Pc (K,) the 2D sizing aims at so that the chosen method's Pc meets ``pc_goal``.

    ``pc_goal / (pc_chosen / pc_foster)`` where ``use_3d`` and the ratio is finite and > 0,
    else ``pc_goal``; clipped to [1e-300, 0.5].
    """
    chosen = np.asarray(pc_chosen, dtype=np.float64)
    foster = np.asarray(pc_foster, dtype=np.float64)
    flag = np.asarray(use_3d, dtype=bool)
    goal = np.broadcast_to(np.asarray(pc_goal, dtype=np.float64), chosen.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = chosen / foster
        target = np.where(np.isfinite(ratio) & (ratio > 0.0), goal / ratio, goal)
    out: Array = np.where(flag, np.clip(target, 1e-300, 0.5), goal)
    return out


def first_safe_index(
    safe_at: Callable[[NDArray[np.int64]], NDArray[np.bool_]],
    start: int,
    n: int,
    lazy: bool = False,
) -> int:
    """First index i in [start, n) with ``safe_at`` true, assuming safety is monotone in i
    (larger burns are safer) beyond the first unsafe guess; n when none is safe.

    ``safe_at(idx)`` evaluates a batch of indices at once. Calls: start alone (the guess is
    usually right); else start + 1, 2, 4, 8, ... (clipped to n - 1) together, then every index
    strictly between the last unsafe and the first safe one of those.

    ``lazy``: the same candidates, in the same order, one index per call, stopping at the
    first safe one of each stage: the same index (only the first safe candidate counts), with
    fewer evaluations where each costs more than a call (3D-Nc, whose first doubling step
    usually passes).
    """
    if start >= n:
        return n
    if bool(np.asarray(safe_at(np.array([start], dtype=np.int64)), dtype=bool)[0]):
        return start
    steps = [2**j for j in range(int(np.ceil(np.log2(max(n - start, 1)))) + 1)]
    idx = np.unique(np.minimum(start + np.array(steps, dtype=np.int64), n - 1))
    j = _first_true(safe_at, idx, lazy)
    if j is None:
        return n
    last_unsafe = start if j == 0 else int(idx[j - 1])
    between = np.arange(last_unsafe + 1, int(idx[j]), dtype=np.int64)
    if between.size:
        k = _first_true(safe_at, between, lazy)
        if k is not None:
            return int(between[k])
    return int(idx[j])


def _first_true(
    safe_at: Callable[[NDArray[np.int64]], NDArray[np.bool_]], idx: NDArray[np.int64], lazy: bool
) -> int | None:
    """Position of the first index of ``idx`` that ``safe_at`` passes (None: none): all in one
    call, or with ``lazy`` one at a time until one passes."""
    if not lazy:
        ok = np.asarray(safe_at(idx), dtype=bool)
        return int(np.argmax(ok)) if ok.any() else None
    for j in range(idx.size):
        if bool(np.asarray(safe_at(idx[j : j + 1]), dtype=bool)[0]):
            return j
    return None
