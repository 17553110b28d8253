"""Mean semi-major axis averaged over the last orbital period (obs-v3's model-error feature).

The observation's mean elements come from the controller's model, nominal J2. When the truth's
J2 differs (the high-perturbation set has J2 x 1.2), the nominal short-period terms no longer
cancel and the "mean" a ripples once per revolution: +-1.9 km at J2 x 1.2 on the 500 km orbit
(measured on the coasting spacecraft), twice the 1 km corridor half-width. That ripple averages
to zero over one period (within 0.02 km over every orbit of the same run), so the
period-averaged a is insensitive to the J2 error, at the price of half an orbit's lag while
thrusting. obs-v3 shows both: the instantaneous error for steering, the average for keeping.

One implementation serves the batched env (N members) and the closed-loop policy (N = 1): both
push one sample per decision, at reset and after every step, so the feature is the same.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import MU_EARTH

Array = NDArray[np.float64]

A_MAX_M = 8.4e6
"""Largest semi-major axis the buffers are sized for [m] (R_E + 2,000 km; period 7.7e3 s)."""
DEFAULT_CAPACITY = 1024
"""Samples kept per member: one period at A_MAX_M with decisions down to 7.5 s."""


def orbital_period_s(a_m: Array) -> Array:
    """Keplerian period (N,) [s] of semi-major axes (N,) [m]."""
    return 2.0 * math.pi * np.sqrt(np.maximum(a_m, 1.0) ** 3 / MU_EARTH)


class OrbitAverage:
    """Per-member ring buffers of (t [s], mean a [m]); the average over the last period.

    :param n: members.
    :param capacity: samples kept per member; a window longer than that averages what is kept
        and reports a fill below 1.
    """

    def __init__(self, n: int, capacity: int = DEFAULT_CAPACITY) -> None:
        if capacity < 2:
            raise ValueError(f"OrbitAverage.capacity: got {capacity}, allowed >= 2")
        self.capacity = int(capacity)
        self.t_s = np.full((n, self.capacity), -np.inf)
        self.a_m = np.zeros((n, self.capacity))
        self.head = np.zeros(n, dtype=np.int64)
        self.t_first_s = np.zeros(n)

    def reset(self, idx: NDArray[np.int64] | slice, t_s: Array, a_m: Array) -> None:
        """Forget the members ``idx`` and start them at (t_s, a_m) (each (len(idx),))."""
        self.t_s[idx] = -np.inf
        self.a_m[idx] = 0.0
        self.head[idx] = 0
        self.t_first_s[idx] = t_s
        self.push(idx, t_s, a_m)

    def push(self, idx: NDArray[np.int64] | slice, t_s: Array, a_m: Array) -> None:
        """Add one sample per member of ``idx``."""
        rows = np.arange(self.head.shape[0])[idx]
        col = self.head[rows]
        self.t_s[rows, col] = t_s
        self.a_m[rows, col] = a_m
        self.head[rows] = (col + 1) % self.capacity

    def average(
        self, idx: NDArray[np.int64] | slice, t_s: Array, a_m: Array
    ) -> tuple[Array, Array]:
        """(average a [m], fill [0, 1]) of the members ``idx`` at t_s with mean a ``a_m`` (whose
        period sets the window): the mean of the samples in (t_s - T, t_s], and the fraction of
        the period the kept samples reach back (below 1 for the first orbit after a reset, or
        when the buffer is too short for the period)."""
        t_now = np.asarray(t_s, dtype=np.float64)
        period = orbital_period_s(np.asarray(a_m, dtype=np.float64))
        rows = np.arange(self.head.shape[0])[idx]
        t_buf = self.t_s[rows]
        in_window = t_buf > (t_now - period)[:, None]
        n_in = np.maximum(in_window.sum(axis=1), 1)
        avg = np.sum(np.where(in_window, self.a_m[rows], 0.0), axis=1) / n_in
        reach = t_now - np.maximum(self.t_first_s[rows], t_buf.min(axis=1))
        return avg, np.clip(reach / period, 0.0, 1.0)
