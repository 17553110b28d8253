"""Mean elements corrected for an unknown J2 scale: the keeper's defence against model error.

A keeper's mean elements come from the first-order J2 theory with the nominal J2
(`hybridorbit.astro.elements.mean_elements`; here its batched twin `mean_elements_fast`, equal
to 1e-16 and 5x faster on one state): mean = osculating - J2 f(osculating). When the truth's
J2 is s x nominal (the high-perturbation set has s = 1.2), the subtracted short-period
term is wrong by (s - 1) J2 f, and the "mean" a ripples at twice the orbital rate: +-1.9 km at
s = 1.2 on the 500 km orbit, twice the 1 km corridor half-width. A controller that tracks it
spends fuel chasing a ripple and walks the true orbit out of the corridor.

The shape of the error is known; only its size is not. The theory is linear in J2, so

    d(t)            = osculating - mean_nominal          (the nominal short-period term, known)
    mean_nominal(t) = mean_true(t) + c d(t),     c = s - 1

and c follows from a least-squares fit of the nominal mean a over the last orbit against
[1, t, d_a(t)]: the constant and the trend take the slowly moving true mean a (drag, gentle
thrust), and d_a, which oscillates at 2u, is orthogonal to both over a whole orbit. Every
element's short-period term scales with the same J2, so one c corrects them all:

    mean_corrected = mean_nominal - c d.

The controller's own along-track thrust moves a by 2 dv_T / n (circular Gauss equation); the
caller reports it (``dv_along_m_s``) and the fit sees a with that part taken out, so a window
holding an avoidance impulse still fits. What the caller cannot report (a transfer's larger
burns, thrust error, the safety filter's pushes) shows in the residual: c is a property of the
world, not of the orbit, so it is kept and only re-fitted from windows the model explains (RMS
residual below ``max_residual_m``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.mission.env_kernels import mean_elements_fast
from hybridorbit.mission.orbit_average import orbital_period_s

Array = NDArray[np.float64]

__all__ = ["J2RippleConfig", "J2RippleCorrector"]


@dataclass(frozen=True)
class J2RippleConfig:
    """Window and acceptance of the J2-scale fit."""

    window_orbits: float = 1.0
    """Fit window, in orbital periods (one orbit makes d_a orthogonal to the trend)."""
    min_span_orbits: float = 0.25
    """No fit from a window spanning less than this (half a cycle of the 2u ripple; at 5 m of
    navigation noise a quarter orbit gives c within 0.005). Until the first fit c = 0."""
    max_residual_m: float = 150.0
    """RMS fit residual [m] above which the window is not trusted (a burn inside it)."""
    max_scale_error: float = 0.5
    """|c| = |s - 1| is clipped to this (the truth's J2 is nominal within +-50 %)."""
    trend_min_span_orbits: float = 0.0
    """Fit the trend only from windows spanning at least this [orbits]: over a short window
    the 2u ripple is nearly linear in t, so a trend regressor takes its share and c comes out
    wrong (~0.1 from 0.13 orbit, ~900 m of mean a); the constant alone absorbs the few tens of
    metres of drag decay there."""

    def __post_init__(self) -> None:
        checks = {
            "window_orbits": (self.window_orbits, 0.25, 5.0),
            "min_span_orbits": (self.min_span_orbits, 0.1, self.window_orbits),
            "max_residual_m": (self.max_residual_m, 1.0, 1e4),
            "max_scale_error": (self.max_scale_error, 0.0, 1.0),
            "trend_min_span_orbits": (self.trend_min_span_orbits, 0.0, 5.0),
        }
        for name, (value, lo, hi) in checks.items():
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"J2RippleConfig.{name}: must lie in [{lo}, {hi}], got {value}")


class J2RippleCorrector:
    """Per-episode fit of c = J2_truth / J2_nominal - 1 and the mean elements it corrects
    (module docstring). One sample per decision through `update`."""

    def __init__(self, config: J2RippleConfig | None = None) -> None:
        self.config = config or J2RippleConfig()
        self.reset()

    def reset(self) -> None:
        """Start an episode: no samples, c = 0 (the nominal model)."""
        self.scale_error = 0.0
        """Latest accepted c = J2_truth / J2_nominal - 1 (0 until a window is accepted)."""
        self.fits = 0
        """Windows accepted this episode."""
        self._t: deque[float] = deque()
        self._a: deque[float] = deque()
        self._d: deque[float] = deque()
        self._own_da_m = 0.0  # sum of 2 dv_T / n reported so far
        self.last_nominal = np.zeros(6)
        self.last_short_period = np.zeros(6)

    def update(self, t_s: float, r_m: Array, v_m_s: Array, dv_along_m_s: float = 0.0) -> Array:
        """Add the state at t_s (one orbital period of samples is kept); return its corrected
        mean elements (6,) (as `mean_elements`: a [m], ex, ey, inc, raan [rad], u [rad]).

        :param r_m: position (3,) [m], inertial.
        :param v_m_s: velocity (3,) [m/s].
        :param dv_along_m_s: along-track Delta-v the controller commanded since the previous
            sample [m/s] (signed).
        """
        cfg = self.config
        rv = np.concatenate([np.ravel(r_m), np.ravel(v_m_s)]).astype(np.float64)[None]
        if rv.shape != (1, 6) or not np.all(np.isfinite(rv)):
            raise ValueError(f"r_m, v_m_s: expected finite (3,) vectors, got {r_m!r}, {v_m_s!r}")
        if not math.isfinite(dv_along_m_s):
            raise ValueError(f"dv_along_m_s: must be finite, got {dv_along_m_s!r}")
        mean = mean_elements_fast(rv)[0]
        short_period = mean_elements_fast(rv, MU_EARTH, 0.0)[0] - mean  # d: osculating - mean
        short_period[4] = math.remainder(short_period[4], 2.0 * math.pi)  # raan across 0 / 2 pi
        short_period[5] = 0.0  # u is a phase, not corrected
        period_s = float(orbital_period_s(mean[:1])[0])
        self._own_da_m += 2.0 * float(dv_along_m_s) * period_s / (2.0 * math.pi)  # 2 dv / n
        self._t.append(float(t_s))
        self._a.append(float(mean[0]) - self._own_da_m)
        self._d.append(float(short_period[0]))
        while self._t and self._t[0] < t_s - cfg.window_orbits * period_s + 1e-9:
            self._t.popleft()
            self._a.popleft()
            self._d.popleft()
        self.last_nominal = mean
        """The nominal-J2 mean elements (6,) of the latest sample."""
        self.last_short_period = short_period
        """Its nominal short-period term d (6,) (u's entry 0): corrected = nominal - c d."""
        span = self._t[-1] - self._t[0]
        if span >= cfg.min_span_orbits * period_s:
            self._fit(trend=span >= cfg.trend_min_span_orbits * period_s)
        return mean - self.scale_error * short_period

    def _fit(self, trend: bool = True) -> None:
        t = np.asarray(self._t) - self._t[-1]
        a = np.asarray(self._a)
        cols = (
            [np.ones_like(t), t, np.asarray(self._d)]
            if trend
            else [np.ones_like(t), np.asarray(self._d)]
        )
        regressors = np.column_stack(cols)
        coef, *_ = np.linalg.lstsq(regressors, a, rcond=None)
        rms_m = float(np.sqrt(np.mean((a - regressors @ coef) ** 2)))
        if rms_m <= self.config.max_residual_m:
            bound = self.config.max_scale_error
            self.scale_error = float(np.clip(coef[-1], -bound, bound))
            self.fits += 1
