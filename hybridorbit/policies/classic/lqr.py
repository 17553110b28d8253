"""LQR station keeping on mean relative orbital elements (discrete Riccati, scipy).

Design (why this and not a CW regulator on the osculating state):

* The corridor is on MEAN a and i. The osculating CW state of a J2 orbit carries a
  ~19 km short-period swing of a; a regulator on it either spends fuel fighting J2 or must be
  detuned until it is useless. The error here is the mean-element error (`astro.elements.
  mean_elements`), further averaged over the last orbit (a boxcar of one period removes every
  harmonic of the argument of latitude that the first-order theory leaves, and the estimator
  noise with it; its T/2 lag is small against the loop's hours-long time constant).
* The state is the rotated mean-ROE vector X = [da, a eps1, a eps2, a iota1, a iota2]
  (`hybridorbit.policies.classic.relative_motion.roe_model`): Gauss's variational equations made
  time-invariant
  by turning the e and i vectors with the argument of latitude. Along-track position is not a
  state (the corridor does not constrain it) and RAAN is not steered (no corridor on it; its
  error is defined as zero), so no fuel goes to either.
* Drag is the only secular disturbance on a: it is fed forward from the atmosphere model at the
  estimated state (Vallado eq. 8-28, nominal Cd*A/m), so the feedback only trims the model
  error (density scale, Cd). Feedback alone would let a sag until the error pays for the drag.
* A deadband on each error (soft threshold, metres) removes the chatter that estimator noise
  would otherwise turn into Delta-v of both signs.

Weights (Bryson's rule): Q = diag(1/da^2, 1/(a de)^2 x2, 1/(a di)^2 x2) with da = 1 km (the
corridor half-width), di = 0.004 deg and de = 2e-4 (fractions of the i corridor and of the e
tolerance, for a brisk hand-over after a transfer); R = I / u_scale^2 with u_scale = 7.7e-5
m/s^2 per axis. That u_scale sets the a-loop time constant to n / (2 sqrt(q/r)) ~ 2 h: slow
enough that averaged-noise feedback stays below the drag level, fast enough that a 1 km hand-
over error (after a transfer) is removed in a few orbits.
The discrete gain comes from `scipy.linalg.solve_discrete_are` on the zero-order-hold model at
the decision period; the output acceleration is converted to the normalised RTN command and
clipped to [-1, 1].
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_discrete_are

from hybridorbit.astro.constants import DEG
from hybridorbit.astro.dynamics import Spacecraft, accel_drag
from hybridorbit.astro.frames import rtn_basis
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.policies.classic.j2_ripple import J2RippleConfig, J2RippleCorrector
from hybridorbit.policies.classic.relative_motion import (
    discretise,
    mean_motion,
    roe_error,
    roe_model,
)

Array = NDArray[np.float64]

_log = logging.getLogger(__name__)

__all__ = [
    "HeldReference",
    "LQRConfig",
    "LQRStationKeeper",
    "MeanElementFilter",
    "checked_reference",
    "checked_state",
    "clocked_command",
    "in_no_thrust_window",
    "lqr_gain",
    "reference_of",
]


@dataclass(frozen=True)
class LQRConfig:
    """Weights and settings of the mean-ROE LQR station keeper."""

    dt_s: float = 30.0
    """Decision period assumed before two estimates have been seen [s]."""
    da_scale_m: float = 1000.0
    """Bryson scale of the mean-a error [m] (the corridor half-width)."""
    ecc_scale: float = 2.0e-4
    """Bryson scale of the mean e-vector error [-] (a fifth of the transfer tolerance)."""
    inc_scale_rad: float = 0.004 * DEG
    """Bryson scale of the mean-i error [rad] (0.4 of the corridor half-width: i costs ~v di
    wherever it is corrected, so a faster loop buys margin, not fuel)."""
    u_scale_m_s2: float = 7.7e-5
    """Bryson scale of each RTN acceleration [m/s^2]; smaller = slower, thriftier loop."""
    deadband_a_m: float = 20.0
    """Soft threshold on |da| before feedback [m] (noise must not buy Delta-v)."""
    deadband_ecc: float = 1.0e-5
    """Soft threshold on |de| before feedback [-]."""
    deadband_inc_rad: float = 2.0e-4 * DEG
    """Soft threshold on |di| before feedback [rad]."""
    drag_feedforward: bool = True
    """Cancel the modelled drag (nominal atmosphere and Cd*A/m) along-track."""
    average_window_orbits: float = 1.0
    """Length of the boxcar average of mean elements, in orbital periods (0: no average)."""
    transfer_gain_factor: float = 3.0
    """u_scale multiplier while the mission's orbit task is a Transfer (standalone "lqr"): the
    keeping loop's 2 h time constant misses the typical transfer deadline (3.5 orbits); 3x
    meets it with margin (17.3e3 s of 24.9e3 s, 142.7 m/s; 5x: 153 m/s, 10x: 183 m/s, measured),
    a linear-feedback low-thrust transfer."""
    average_below_m: float = 5000.0
    """Average only while |da| and a |di| are below this [m]: during a transfer-size error the
    orbit changes faster than the window and its T/2 lag would mislead the loop."""
    j2_ripple: J2RippleConfig | None = field(
        default_factory=lambda: J2RippleConfig(min_span_orbits=0.1, trend_min_span_orbits=0.5)
    )
    """Fit of the truth's J2 scale from the estimates (`hybridorbit.policies.classic.j2_ripple`)
    whose corrected mean elements are averaged and kept (None: the nominal model's, which
    under J2 x 1.2 ripple by +-1.9 km in a until a whole orbit is averaged, and by all of it
    right after a burn clears the window). A tenth of an orbit is enough to fit: avoidance
    windows open ~800 s into a mission, and a corridor check there on the nominal mean a
    misjudged by ~1 km took the orbit out (high-perturbation-200 #8, hybrid_zero)."""

    def __post_init__(self) -> None:
        for name in ("dt_s", "da_scale_m", "ecc_scale", "inc_scale_rad", "u_scale_m_s2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"LQRConfig.{name}: must be finite and > 0, got {v}")
        for name in ("deadband_a_m", "deadband_ecc", "deadband_inc_rad", "average_window_orbits"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"LQRConfig.{name}: must be finite and >= 0, got {v}")


def lqr_gain(a_ref: float, dt_s: float, config: LQRConfig) -> Array:
    """Discrete LQR gain K (3, 5), u = -K X, for the rotated mean-ROE model at ``a_ref``.

    Solves the discrete algebraic Riccati equation P = A'PA - A'PB (R + B'PB)^-1 B'PA + Q
    (`scipy.linalg.solve_discrete_are`) and returns K = (R + B'PB)^-1 B'PA.
    """
    n = mean_motion(a_ref)
    a_c, b_c = roe_model(n)
    ad, bd = discretise(a_c, b_c, dt_s)
    ae = a_ref * config.ecc_scale
    ai = a_ref * config.inc_scale_rad
    q = np.diag(1.0 / np.array([config.da_scale_m, ae, ae, ai, ai]) ** 2)
    r = np.eye(3) / config.u_scale_m_s2**2
    p = solve_discrete_are(ad, bd, q, r)
    return np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad)


def in_no_thrust_window(mission: object, t_s: float, dt_s: float = 0.0) -> bool:
    """True when the step [t_s, t_s + dt_s) touches one of ``mission.no_thrust_windows``
    (communication passes: any thrust during the overlap is penalised): the rule the safety
    filter applies (``Mission.thrust_blocked``), on any object with the windows attribute."""
    from hybridorbit.mission.tasks import windows_touched

    return windows_touched(getattr(mission, "no_thrust_windows", ()), t_s, t_s + max(dt_s, 1e-9))


class DecisionClock:
    """The decision period seen so far [s]: the gap between the last two decision times
    (``default_s`` until a second decision arrives)."""

    def __init__(self, default_s: float = 30.0) -> None:
        self.last_s: float | None = None
        self.period_s = default_s

    def tick(self, t_s: float) -> float:
        """Record a decision at ``t_s``; return the current period estimate [s]."""
        if self.last_s is not None and t_s > self.last_s:
            self.period_s = t_s - self.last_s
        self.last_s = t_s
        return self.period_s


def command_from_accel(
    accel_rtn: Array, mass_kg: float, f_max_n: float, mission: object, t_s: float, dt_s: float
) -> Array:
    """Normalised RTN command (3,) in [-1, 1] for an RTN acceleration [m/s^2]: F = m a / F_max,
    clipped per axis, and zero when the step touches a no-thrust window (shared by every
    acceleration-level controller: lqr, the classic planners, mpc)."""
    if in_no_thrust_window(mission, t_s, dt_s):
        return np.zeros(3)
    return np.clip(np.asarray(accel_rtn) * mass_kg / f_max_n, -1.0, 1.0)


def clocked_command(
    estimate: NavigationEstimate,
    clock: DecisionClock,
    accel_command: Callable[[NavigationEstimate], Array],
    f_max_n: float,
    mission: object,
) -> Array:
    """Normalised RTN command (3,) of a planner's ``accel_command`` at ``estimate``: the clock
    ticks first (the decision period the no-thrust check spans), then ``command_from_accel``."""
    t = float(estimate.t_s)
    dt = clock.tick(t)
    accel = accel_command(estimate)
    return command_from_accel(accel, float(estimate.state[6]), f_max_n, mission, t, dt)


def checked_state(estimate: NavigationEstimate) -> Array:
    """The estimate's state (7,) = r m, v m/s, mass kg as floats; ValueError unless finite."""
    state = np.asarray(estimate.state, dtype=np.float64)
    if state.shape != (7,) or not np.all(np.isfinite(state)):
        raise ValueError(f"estimate.state: expected finite (7,) r, v, mass, got {state!r}")
    return state


def checked_reference(a_ref: float, inc_ref: float) -> tuple[float, float]:
    """(a_ref [m], inc_ref [rad]) as floats, or ValueError naming the one out of range."""
    if not (math.isfinite(a_ref) and a_ref > 6.5e6):
        raise ValueError(f"a_ref: must be finite and > 6.5e6 m, got {a_ref}")
    if not (math.isfinite(inc_ref) and 0.0 <= inc_ref <= math.pi):
        raise ValueError(f"inc_ref: must lie in [0, pi] rad, got {inc_ref}")
    return float(a_ref), float(inc_ref)


def reference_of(mission: object, t_s: float) -> tuple[float, float] | None:
    """(a_ref, inc_ref) of the orbit task in force at ``t_s`` (Maintain or Transfer), or None.

    Duck-typed on `hybridorbit.mission.Mission.orbit_task` so that tests may pass None.
    """
    if mission is None or not hasattr(mission, "orbit_task"):
        return None
    task = mission.orbit_task(t_s)
    if task is None:
        return None
    if hasattr(task, "a_ref_m"):
        return float(task.a_ref_m), float(task.inc_ref_rad)
    return float(task.a_target_m), float(task.inc_target_rad)


class MeanElementFilter:
    """Boxcar average of mean elements (a, ex, ey, inc) over the last ``window_s`` seconds.

    One orbital period removes every harmonic of u left by the first-order J2 theory and
    averages the estimator noise. ``clear()`` after an impulsive change (a burn) so that stale
    samples do not lag the new orbit.
    """

    def __init__(self, window_s: float) -> None:
        self.window_s = float(window_s)
        self._t: deque[float] = deque()
        self._x: deque[Array] = deque()

    def clear(self) -> None:
        """Forget every sample."""
        self._t.clear()
        self._x.clear()

    def update(self, t_s: float, mean: Array) -> Array:
        """Add the sample (mean elements (6,)) at t_s; return the averaged (6,) (u is current)."""
        self._t.append(float(t_s))
        self._x.append(np.asarray(mean[:4], dtype=np.float64))
        while self._t and self._t[0] < t_s - self.window_s + 1e-9:
            self._t.popleft()
            self._x.popleft()
        avg = np.mean(np.stack(self._x), axis=0) if self.window_s > 0 else mean[:4]
        return np.concatenate([avg, mean[4:6]])


def _soft(x: Array, band: float) -> Array:
    """Shrink the vector x towards 0 by ``band`` in norm (zero inside the band)."""
    norm = float(np.linalg.norm(x))
    if norm <= band:
        return np.zeros_like(x)
    return x * (1.0 - band / norm)


class HeldReference:
    """The (a, i) reference a station keeper holds (the LQR and sliding-mode keepers share it):
    the one a planner set, else the mission's orbit task, else the orbit it first saw."""

    _mission: object
    _fixed_ref: tuple[float, float] | None

    def set_reference(self, a_ref: float, inc_ref: float) -> None:
        """Keep (a_ref [m], inc_ref [rad]) from now on, whatever the mission says."""
        self._fixed_ref = checked_reference(a_ref, inc_ref)

    def reference(self, estimate: NavigationEstimate, mean: Array) -> tuple[float, float]:
        """The (a_ref, inc_ref) in force: fixed, else the mission's, else the current orbit."""
        if self._fixed_ref is not None:
            return self._fixed_ref
        ref = reference_of(self._mission, estimate.t_s)
        if ref is None:
            self._fixed_ref = (float(mean[0]), float(mean[3]))
            return self._fixed_ref
        return ref


class LQRStationKeeper(HeldReference):
    """Policy "lqr": mean-ROE LQR keeping of the orbit task's (a, i); see the module docstring.

    Standalone it follows `Mission.orbit_task` (a Maintain's reference, or a Transfer's target,
    which it then reaches as a saturated low-thrust spiral). The classic planners use it through
    `set_reference` / `accel_command` for keeping between their burns.
    """

    name = "lqr"

    def __init__(self, config: LQRConfig | None = None, spacecraft: Spacecraft | None = None):
        self.config = config or LQRConfig()
        self.spacecraft = spacecraft or Spacecraft()
        self._mission: object = None
        self._fixed_ref: tuple[float, float] | None = None
        self._gains: dict[tuple[int, int, bool], Array] = {}
        self._filter = MeanElementFilter(0.0)
        self._filter_d = MeanElementFilter(0.0)
        self._ripple = J2RippleCorrector(self.config.j2_ripple) if self.config.j2_ripple else None
        self._along_dv = 0.0
        self._last_t: float | None = None
        self._obs: tuple[float, Array] | None = None
        self._dt = self.config.dt_s
        self.last_error: Array = np.zeros(5)
        """Rotated mean-ROE error X (5,) used at the last decision [m]."""

    # -- Policy protocol ---------------------------------------------------------------------

    def reset(self, mission: object, seed: int | None = None) -> None:
        """Start an episode: forget the history; the reference comes from ``mission``."""
        self._mission = mission
        self._fixed_ref = None
        self._filter.clear()
        self._filter_d.clear()
        self._last_t = None
        self._obs = None
        self._dt = self.config.dt_s
        if self._ripple is not None:
            self._ripple.reset()
        self._along_dv = 0.0

    def act(self, estimate: NavigationEstimate) -> Array:
        """Normalised RTN command (3,) in [-1, 1] (zero inside the mission's no-thrust windows)."""
        accel = self.accel_command(estimate)
        mass = float(estimate.state[6])
        cmd = command_from_accel(
            accel, mass, self.spacecraft.f_max_n, self._mission, float(estimate.t_s), self._dt
        )
        self.note_along_dv(float(cmd[1]) * self.spacecraft.f_max_n / mass * self._dt)
        return cmd

    # -- building blocks for the planners ----------------------------------------------------

    def clear_history(self) -> None:
        """Drop the averaging window (call after a burn that changed the orbit)."""
        self._filter.clear()
        self._filter_d.clear()
        self._obs = None

    def note_along_dv(self, dv_m_s: float) -> None:
        """Along-track Delta-v [m/s] (signed) commanded since the last `observe`, by whoever
        flew it (a planner's avoidance or transfer burn): the J2-scale fit takes it out of a."""
        self._along_dv += float(dv_m_s)

    def gain(self, a_ref: float, dt_s: float, fast: bool = False) -> Array:
        """Cached LQR gain for (a_ref rounded to 100 m, dt rounded to 0.1 s); ``fast`` scales
        u_scale by ``transfer_gain_factor``."""
        key = (round(a_ref / 100.0), round(dt_s * 10.0), fast)
        k = self._gains.get(key)
        if k is None:
            cfg = self.config
            if fast:
                cfg = replace(cfg, u_scale_m_s2=cfg.u_scale_m_s2 * cfg.transfer_gain_factor)
            k = lqr_gain(key[0] * 100.0, key[1] / 10.0, cfg)
            self._gains[key] = k
        return k

    def observe(self, estimate: NavigationEstimate) -> Array:
        """Averaged mean elements (6,) at ``estimate`` (updates the window once per time).

        Use this, not the instantaneous mean elements, for corridor decisions: when the truth's
        J2 differs from the nominal one (the high-perturbation set: J2 x 1.2) the first-order
        theory leaves a ~2 km swing of mean a at 2u, which the one-orbit average removes.
        """
        state = checked_state(estimate)
        t = float(estimate.t_s)
        if self._obs is not None and self._obs[0] == t:
            return self._obs[1]
        if self._last_t is not None and t > self._last_t:
            self._dt = t - self._last_t
        self._last_t = t
        ripple = self._ripple
        if ripple is not None:
            mean_now = ripple.update(t, state[:3], state[3:6], self._along_dv)
            self._along_dv = 0.0
        else:
            mean_now = estimate.mean()
        ref_a, ref_i = self.reference(estimate, mean_now)
        period = 2.0 * math.pi / mean_motion(ref_a)
        self._filter.window_s = self.config.average_window_orbits * period
        self._filter_d.window_s = self._filter.window_s
        # Judge "far from the reference" on the average when there is one: the instantaneous
        # mean a swings ~2 km when the truth J2 differs from the nominal one.
        prev = self._obs[1] if self._obs is not None else mean_now
        big = max(abs(prev[0] - ref_a), ref_a * abs(prev[3] - ref_i))
        big_now = max(abs(mean_now[0] - ref_a), ref_a * abs(mean_now[3] - ref_i))
        if min(big, big_now) > self.config.average_below_m:
            self._filter.clear()
            self._filter_d.clear()
        if ripple is None:
            mean = self._filter.update(t, mean_now)
        else:
            # Average the nominal mean and the short-period term apart, then correct with
            # the latest J2 scale: samples taken before the fit settled carry no stale c.
            mean = self._filter.update(t, ripple.last_nominal)
            d_avg = self._filter_d.update(t, ripple.last_short_period)
            mean[:4] = mean[:4] - ripple.scale_error * d_avg[:4]
        self._obs = (t, mean)
        return mean

    def accel_command(self, estimate: NavigationEstimate) -> Array:
        """RTN acceleration (3,) [m/s^2] the LQR wants now (before normalising and clipping)."""
        mean = self.observe(estimate)
        state = np.asarray(estimate.state, dtype=np.float64)
        t = float(estimate.t_s)
        ref_a, ref_i = self.reference(estimate, mean)
        a_ref, inc_ref = ref_a, ref_i
        da = float(mean[0] - a_ref)
        da = math.copysign(max(abs(da) - self.config.deadband_a_m, 0.0), da)
        de = _soft(mean[1:3].copy(), self.config.deadband_ecc)
        di = float(mean[3] - inc_ref)
        di = math.copysign(max(abs(di) - self.config.deadband_inc_rad, 0.0), di)
        shrunk = np.array([a_ref + da, de[0], de[1], inc_ref + di, mean[4], mean[5]])
        x = roe_error(shrunk, a_ref, inc_ref)
        self.last_error = x
        fast = False
        if self._fixed_ref is None and self._mission is not None:
            fast = hasattr(self._mission.orbit_task(t), "deadline_s")  # type: ignore[attr-defined]
        accel = -self.gain(a_ref, self._dt, fast) @ x
        if self.config.drag_feedforward:
            accel = accel + self.drag_feedforward(state)
        return accel

    def drag_feedforward(self, state: Array) -> Array:
        """Along-track acceleration [m/s^2] that cancels the modelled drag, as RTN (3,)."""
        r, v, m = state[:3], state[3:6], state[6]
        ballistic = float(np.mean(self.spacecraft.cd)) * self.spacecraft.area_m2 / m
        a_drag = accel_drag(r[None], v[None], ballistic)[0]
        t_hat = rtn_basis(r, v)[1]
        return np.array([0.0, -float(a_drag @ t_hat), 0.0])
