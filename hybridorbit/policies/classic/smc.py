"""Sliding-mode tracking of mean orbital elements (a, e-vector, i): policy "smc".

A drop-in keeper for the classic planners (same interface as
`hybridorbit.policies.classic.lqr.LQRStationKeeper`)
and, standalone, a tracker of `Mission.orbit_task` (a Maintain's reference, or a Transfer's
target reached as a saturated low-thrust spiral).

Model. Gauss's variational equations for a near-circular orbit (Vallado 2013 eq. 9-24; Battin
1999 sec. 10.4), RTN acceleration f = (f_R, f_T, f_N), v = n a, u the argument of latitude:

    da/dt  = 2/n f_T
    dex/dt = 1/v (sin u f_R + 2 cos u f_T)         dey/dt = 1/v (-cos u f_R + 2 sin u f_T)
    di/dt  = cos u / v f_N

Three decoupled channels, each with its own sliding variable (the error of the one-orbit
averaged mean elements, `astro.elements.mean_elements`, against the reference; plus an optional
integral term, s = e + lambda int e):

* a on T:  f_T = f_T,eq - K_a sat(s_a / phi_a)
* e on T (and R with ``radial_weight``): f_(R,T) = f_eq - K_e diag(w_R, 1) M(u)^T sat_vec(s_e /
  phi_e), M(u)^T s = (sin u s_x - cos u s_y, cos u s_x + sin u s_y): the direction that makes
  s . ds/dt most negative (the MIMO sliding-mode law u = -K B^T s / |s|). T alone is the
  default: it moves e twice as far per m/s as R, and in a transfer its modulation only
  re-times the raising thrust, so the e correction costs time rather than Delta-v.
* i on N:  f_N = f_N,eq - K_i sat(s_i / phi_i) w(u), with the node weight
  w(u) = sign(cos u) clip((|cos u| - c0) / (1 - c0), 0, 1), c0 = ``node_cos_min``.

Equivalent control: the modelled drift is cancelled: drag from the atmosphere model at the
estimated state (nominal Cd*A/m, Vallado eq. 8-28; along-track component, as the LQR) and the
reference's own rates (for a moving reference), through the orbit-average inverse of the GVE.
J2 has no secular effect on mean a, e (at e = 0) or i, so it needs no equivalent term.

Reaching condition. Outside the boundary layer and with a bounded model error |d| (drag model
error, J2 mismatch), s . ds/dt <= -eta |s| with, orbit-averaged:
eta_a = 2 K_a / n - |d_a|,  eta_e = K_e (1 + w_R / 2) / v - |d_e|,
eta_i = K_i wbar(c0) / v - |d_i|,  wbar(c0) = (acos c0 - c0 sqrt(1 - c0^2)) / (pi (1 - c0))
(`node_weight_mean`: 0.391 at c0 = 0.5). For a the condition holds at every instant; e and i are
only controllable at some phases of u (s . ds/dt <= 0 always, < 0 on average), so their
condition is orbit-averaged, which is exactly what the finite difference of the one-orbit
averaged elements measures (tests/policies/test_smc.py).

Why a boundary layer. Pure sign switching with a 30 s decision period and an averaged (lagged)
measurement chatters: the thrust flips every step, and each flip is Delta-v spent for nothing.
Inside |s| < phi the law is linear, s decays with time constant tau = phi / (reaching rate),
and the loop behaves like the LQR: tau_a = phi_a n / (2 K_a), tau_e = phi_e v / (K_e (1 + w_R /
2)), tau_i = phi_i v / (K_i wbar) (orbit-averaged). The steady-state error against a
residual disturbance d is d tau, metres for the drag-model error, so no integral term is
needed by default (``integral_gain_per_s = 0``).

Why node weighting. A change di costs v di / |cos u| of Delta-v: normal thrust far from the
nodes is mostly wasted (it turns the node instead). Thrusting only where |cos u| > c0, ramped,
keeps the efficiency wbar / mean|w| at 0.90 for c0 = 0.5 (0.785 for w = cos u) and keeps the
sign of cos u w(u) >= 0, so ds_i/dt never has the wrong sign.

Deadband. A soft threshold on each s (metres, -, rad) before the law: estimator noise on the
averaged elements below it buys no Delta-v (the drag feed-forward still runs).

Averaging and lag compensation. The error uses a one-orbit boxcar of the mean elements (it
removes every harmonic of u that first-order theory leaves, e.g. the ~2 km swing of mean a at
2u when the truth J2 is 1.2 x nominal, and averages estimator noise). A boxcar lags a ramp by
half a window (2.8 ks): harmless for the keeping gains (time constants ~2 h, like the LQR's),
fatal for a transfer (a raise at 36 m/s would be seen 100 km late). So the averager is fed
x - C, where C integrates the GVE rates (at the step's mid-phase) of the thrust the keeper
KNOWS was applied, and C is added back, so the estimate is current for the keeper's own thrust
and smooth for everything else: i from the i channel (its node-by-node steps are real, and a
guiding-centre estimate overshot by half a step), e from all of the keeper's R and T (the e
channel then works on the guiding centre: the circle of radius 2 f_T / (n v) that steady T
thrust draws about it is subtracted in the kernel), a from all of its T (the modulation of the
raise is not zero-mean while a large e is removed). The ripple left (a at u from the
modulation, the J2 harmonics) is the boxcar's to remove. Thrust counts as
applied only when `act` sends it or a planner confirms it with `note_applied`: a planner that
asks `accel_command` and then coasts or burns otherwise gets the plain (lagged) boxcar.

Gains (defaults, 500 kg / 20 N spacecraft at 500 km), chosen from these formulas and checked
in closed loop (tests/policies/test_smc.py). Keeping: K_a = 5e-5 m/s^2 (reaching rate 2 K_a / n
= 0.09 m/s: 1 km in 3 h), phi_a = 600 m (tau_a = 1.8 h, like the LQR's 2 h: slow against the
boxcar's 2.8 ks lag, which a planner that does not confirm the thrust leaves in, and fast
against a day's 31 m of decay); K_e = 2e-4 (e by 1e-4 in 1 h), phi_e = 2e-4 (tau_e = 2.1 h);
K_i = 4e-4 (0.01 deg in 2.4 h), phi_i = 0.008 deg (tau_i = 1.9 h). Transfer (standalone, while
a Transfer is the orbit task and its target is not yet reached): K_a = 0.02 m/s^2 (half the
per-axis limit, so that the e channel's 0-2x modulation of the raising thrust fits under it),
K_i = 0.04 (the limit), K_e = 2e-3 on top of the modulation; phi_a = 80 km (tau_a = 37 min:
40 km left a +-3 km ringing and 172 m/s, 120 km 157 m/s but only 0.2 km of margin on a at the
deadline, measured on the typical transfer), phi_e = 2e-3, phi_i = 0.05 deg: time constants of
minutes, safe because the compensated estimate does not lag the keeper's own thrust.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hybridorbit.astro.constants import DEG, MU_EARTH
from hybridorbit.astro.dynamics import Spacecraft, accel_drag
from hybridorbit.astro.elements import mean_elements
from hybridorbit.astro.frames import rtn_basis
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.policies.classic.lqr import (
    DecisionClock,
    HeldReference,
    checked_state,
    command_from_accel,
    reference_of,
)

Array = NDArray[np.float64]

__all__ = [
    "BoxcarAverager",
    "SMCConfig",
    "SlidingModeBatch",
    "SlidingModeKeeper",
    "SlidingModeOutput",
    "drag_feedforward_rtn",
    "gve_element_rates",
    "node_weight",
    "node_weight_mean",
    "sliding_mode_accel",
]


# -- configuration ----------------------------------------------------------------------------


@dataclass(frozen=True)
class SMCConfig:
    """Gains, boundary layers, deadbands and averaging of the sliding-mode keeper."""

    dt_s: float = 30.0
    """Decision period assumed before two estimates have been seen [s] (sets the window)."""
    gain_a_m_s2: float = 5.0e-5
    """Switching gain K_a of the a channel (T axis), keeping [m/s^2]."""
    gain_ecc_m_s2: float = 2.0e-4
    """Switching gain K_e of the e-vector channel (T, and R by ``radial_weight``) [m/s^2]."""
    gain_inc_m_s2: float = 4.0e-4
    """Switching gain K_i of the i channel (N axis, at the nodes' peak weight) [m/s^2]."""
    layer_a_m: float = 600.0
    """Boundary layer phi_a on the a error [m] (linear inside: tau_a = phi_a n / (2 K_a))."""
    layer_ecc: float = 2.0e-4
    """Boundary layer phi_e on |e-vector error| [-]."""
    layer_inc_rad: float = 0.008 * DEG
    """Boundary layer phi_i on the i error [rad]."""
    deadband_a_m: float = 20.0
    """Soft threshold on |s_a| [m]: averaged-estimate noise below it buys no Delta-v."""
    deadband_ecc: float = 1.0e-5
    """Soft threshold on |s_e| [-]."""
    deadband_inc_rad: float = 2.0e-4 * DEG
    """Soft threshold on |s_i| [rad]."""
    node_cos_min: float = 0.5
    """c0 of the node weight: normal thrust only where |cos u| > c0 [-], in [0, 1)."""
    radial_weight: float = 0.0
    """Share w_R of radial thrust in the e channel [-], in [0, 2] (0: T only, 2x cheaper)."""
    integral_gain_per_s: float = 0.0
    """lambda of the integral term s = e + lambda int e [1/s] (0: none); integrated only
    inside the boundary layer (no wind-up during reaching)."""
    drag_feedforward: bool = True
    """Cancel the modelled drag (nominal atmosphere and Cd*A/m) along-track."""
    average_window_orbits: float = 1.0
    """Boxcar length in orbital periods of the reference orbit [-] (0: no averaging)."""
    transfer_gain_a_m_s2: float = 0.02
    """Switching gain of the a channel while flying a Transfer standalone [m/s^2]: half the
    per-axis limit, so that the e channel's modulation of the raising thrust (0 to 2x) fits
    under the limit."""
    transfer_gain_ecc_m_s2: float = 2.0e-3
    """Additive switching gain of the e channel during a Transfer [m/s^2] (on top of the
    modulation of the a channel's thrust)."""
    transfer_gain_inc_m_s2: float = 0.04
    """Switching gain of the i channel during a Transfer [m/s^2] (the per-axis limit)."""
    transfer_layer_a_m: float = 80.0e3
    """Boundary layer on a during a Transfer [m]."""
    transfer_layer_ecc: float = 2.0e-3
    """Boundary layer on |e| during a Transfer [-]."""
    transfer_layer_inc_rad: float = 0.05 * DEG
    """Boundary layer on i during a Transfer [rad]."""
    transfer_ramp_orbits: float = 0.0
    """The transfer's a gain ramps up linearly over this many orbits from the Transfer's start
    [-] (0: a step). A linear ramp over exactly one period leaves the e guiding centre where it
    was; a step of thrust f moves it by 2 f / (n v) (4.7e-3 for 0.02 m/s^2)."""
    handover_fraction: float = 0.5
    """A Transfer counts as reached (keeping gains from then on) when the averaged a, e and i
    errors are all within this fraction of the task's tolerances [-], in (0, 1]."""

    def __post_init__(self) -> None:
        positive = (
            "dt_s",
            "gain_a_m_s2",
            "gain_ecc_m_s2",
            "gain_inc_m_s2",
            "layer_a_m",
            "layer_ecc",
            "layer_inc_rad",
            "transfer_gain_a_m_s2",
            "transfer_gain_ecc_m_s2",
            "transfer_gain_inc_m_s2",
            "transfer_layer_a_m",
            "transfer_layer_ecc",
            "transfer_layer_inc_rad",
        )
        for name in positive:
            _check_range(name, getattr(self, name), 0.0, math.inf, low_open=True)
        for name in (
            "deadband_a_m",
            "deadband_ecc",
            "deadband_inc_rad",
            "integral_gain_per_s",
            "average_window_orbits",
            "transfer_ramp_orbits",
        ):
            _check_range(name, getattr(self, name), 0.0, math.inf)
        _check_range("node_cos_min", self.node_cos_min, 0.0, 1.0, high_open=True)
        _check_range("radial_weight", self.radial_weight, 0.0, 2.0)
        _check_range("handover_fraction", self.handover_fraction, 0.0, 1.0, low_open=True)

    def keeping_gains(self) -> tuple[Array, Array, Array]:
        """(K (3,) m/s^2, phi (3,), deadband (3,)) of the keeping regime, channels (a, e, i)."""
        return (
            np.array([self.gain_a_m_s2, self.gain_ecc_m_s2, self.gain_inc_m_s2]),
            np.array([self.layer_a_m, self.layer_ecc, self.layer_inc_rad]),
            self.deadbands(),
        )

    def transfer_gains(self) -> tuple[Array, Array, Array]:
        """(K, phi, deadband) of the transfer regime, channels (a, e, i)."""
        return (
            np.array(
                [
                    self.transfer_gain_a_m_s2,
                    self.transfer_gain_ecc_m_s2,
                    self.transfer_gain_inc_m_s2,
                ]
            ),
            np.array(
                [self.transfer_layer_a_m, self.transfer_layer_ecc, self.transfer_layer_inc_rad]
            ),
            self.deadbands(),
        )

    def deadbands(self) -> Array:
        """Deadbands (3,) of the channels (a m, e -, i rad)."""
        return np.array([self.deadband_a_m, self.deadband_ecc, self.deadband_inc_rad])


def _check_range(
    name: str,
    value: float,
    low: float,
    high: float,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    v = float(value)
    ok = math.isfinite(v) and (v > low if low_open else v >= low)
    ok = ok and (v < high if high_open else v <= high)
    if not ok:
        lo = "(" if low_open else "["
        hi = ")" if high_open else "]"
        raise ValueError(f"SMCConfig.{name}: got {value}, allowed {lo}{low}, {high}{hi}")


# -- the batched kernel -----------------------------------------------------------------------


class SlidingModeOutput(NamedTuple):
    """What `sliding_mode_accel` computed. Shapes for N members."""

    accel: Array
    """RTN acceleration (N, 3) [m/s^2], clipped to the thrust limit per axis."""
    channels: Array
    """(N, 3, 3): the clipped acceleration split into channel a, e, i (rows), RTN (columns),
    without the drag feed-forward (rows plus feed-forward sum to ``accel``); the e row holds
    the modulation of the a channel's T thrust."""
    surface: Array
    """Sliding variable s = e + lambda z (N, 4) before the deadband: a m, ex, ey, i rad."""
    secular_rate: Array
    """Orbit-averaged element rates (N, 4) of the law (channels only, clip included): what
    the thrust does to the mean elements over an orbit (m/s, 1/s, 1/s, rad/s)."""


def node_weight(u: ArrayLike, node_cos_min: float) -> Array:
    """Node weight w(u) = sign(cos u) clip((|cos u| - c0) / (1 - c0), 0, 1). Shapes: (...)."""
    c = np.cos(np.asarray(u, dtype=np.float64))
    ramp = np.clip((np.abs(c) - node_cos_min) / (1.0 - node_cos_min), 0.0, 1.0)
    return np.copysign(ramp, c)


def node_weight_mean(node_cos_min: float) -> float:
    """Orbit mean of cos(u) w(u): (acos c0 - c0 sqrt(1 - c0^2)) / (pi (1 - c0)) (1/2 at c0 = 0).

    It is di/dt per unit f_N / v, orbit-averaged, for the node-weighted normal thrust.
    """
    c0 = float(node_cos_min)
    alpha = math.acos(c0)
    return (alpha - c0 * math.sqrt(1.0 - c0 * c0)) / (math.pi * (1.0 - c0))


def gve_element_rates(accel_rtn: ArrayLike, u: ArrayLike, a: ArrayLike) -> Array:
    """Mean-element rates (N, 4) (da m/s, dex, dey 1/s, di rad/s) of an RTN acceleration (N, 3)
    [m/s^2] at argument of latitude u (N,) and semi-major axis a (N,) [m]: Gauss's variational
    equations for e -> 0 (Vallado eq. 9-24)."""
    f = np.asarray(accel_rtn, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    n = np.sqrt(MU_EARTH / a**3)
    inv_v = 1.0 / (n * a)
    c, s = np.cos(u), np.sin(u)
    fr, ft, fn = f[..., 0], f[..., 1], f[..., 2]
    return np.stack(
        [
            2.0 / n * ft,
            inv_v * (s * fr + 2.0 * c * ft),
            inv_v * (-c * fr + 2.0 * s * ft),
            inv_v * c * fn,
        ],
        axis=-1,
    )


def _soft_scalar(x: Array, band: Array) -> Array:
    return np.copysign(np.maximum(np.abs(x) - band, 0.0), x)


def sliding_mode_accel(
    error: ArrayLike,
    u: ArrayLike,
    a: ArrayLike,
    accel_max: ArrayLike,
    gains: ArrayLike,
    layers: ArrayLike,
    deadbands: ArrayLike,
    *,
    node_cos_min: float = 0.5,
    radial_weight: float = 0.0,
    ref_rate: ArrayLike | None = None,
    feedforward: ArrayLike | None = None,
    integral: ArrayLike | None = None,
    integral_gain: float = 0.0,
) -> SlidingModeOutput:
    """Sliding-mode RTN acceleration for N members at once (module docstring for the law).

    :param error: mean-element error x - x_ref (N, 4) = (a m, ex, ey -, i rad).
    :param u: argument of latitude (N,) [rad].
    :param a: mean semi-major axis (N,) [m] (sets n and v = n a).
    :param accel_max: per-axis thrust limit F_max / m (N,) or scalar [m/s^2].
    :param gains: switching gains K (N, 3) or (3,) of channels (a, e, i) [m/s^2].
    :param layers: boundary layers phi (N, 3) or (3,): a m, |e| -, i rad.
    :param deadbands: soft thresholds (N, 3) or (3,), same units as ``layers``.
    :param node_cos_min: c0 of the node weight of the i channel.
    :param radial_weight: share of R thrust in the e channel (0: T only).
    :param ref_rate: the reference's own rates (N, 4) (m/s, 1/s, 1/s, rad/s), tracked by the
        equivalent control (orbit-average inverse of the GVE); None: a fixed reference.
    :param feedforward: modelled-disturbance cancellation (N, 3) RTN [m/s^2] (e.g. minus the
        along-track drag), added to the command; None: none.
    :param integral: integral of the error (N, 4) [unit s]; s = error + integral_gain * integral.
    :param integral_gain: lambda [1/s].
    :returns: `SlidingModeOutput` (accel (N, 3) clipped to +-accel_max per axis, the channel
        split (N, 3, 3), the surface (N, 4)).
    """
    err = np.asarray(error, dtype=np.float64)
    if err.ndim != 2 or err.shape[1] != 4:
        raise ValueError(f"error: expected (N, 4) = a, ex, ey, i, got shape {err.shape}")
    u = np.asarray(u, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    k = np.broadcast_to(np.asarray(gains, dtype=np.float64), (err.shape[0], 3))
    phi = np.broadcast_to(np.asarray(layers, dtype=np.float64), (err.shape[0], 3))
    db = np.broadcast_to(np.asarray(deadbands, dtype=np.float64), (err.shape[0], 3))
    s = err if integral is None else err + integral_gain * np.asarray(integral, dtype=np.float64)
    n = np.sqrt(MU_EARTH / a**3)
    v = n * a
    c, sn = np.cos(u), np.sin(u)

    # a channel (T): sat of the deadbanded surface.
    sat_a = np.clip(_soft_scalar(s[:, 0], db[:, 0]) / phi[:, 0], -1.0, 1.0)
    ft_a = -k[:, 0] * sat_a
    ecc = _ecc_channel(s, k, phi, db, ft_a, n, v, c, sn, radial_weight)
    # i channel (N) at the nodes.
    w = node_weight(u, node_cos_min)
    sat_i = np.clip(_soft_scalar(s[:, 3], db[:, 2]) / phi[:, 2], -1.0, 1.0)
    fn_i = -k[:, 2] * sat_i * w
    fr_e, ft_e = ecc.f_r, ecc.f_t
    rr = None
    if ref_rate is not None:
        rr = np.asarray(ref_rate, dtype=np.float64)
        ft_a, fr_e, ft_e, fn_i = _with_reference_rates(
            rr, ft_a, fr_e, ft_e, fn_i, n, v, c, sn, w, node_cos_min, radial_weight
        )
    secular = _secular_rates(ft_a, ecc, k, sat_i, n, v, rr, node_cos_min, radial_weight)
    zero = np.zeros_like(ft_a)
    channels = np.stack(
        [
            np.stack([zero, ft_a, zero], axis=-1),
            np.stack([fr_e, ft_e, zero], axis=-1),
            np.stack([zero, zero, fn_i], axis=-1),
        ],
        axis=1,
    )
    return _clipped_output(channels, feedforward, accel_max, s, secular)


class _EccChannel(NamedTuple):
    """The e channel's RTN thrust (f_R, f_T (N,) [m/s^2]), its T gain with the a channel's
    modulated thrust (N,) [m/s^2], and the saturated guiding-centre surface (g_x, g_y (N,))."""

    f_r: Array
    f_t: Array
    k_t: Array
    g_x: Array
    g_y: Array


def _ecc_channel(
    s: Array,
    k: Array,
    phi: Array,
    db: Array,
    ft_a: Array,
    n: Array,
    v: Array,
    c: Array,
    sn: Array,
    radial_weight: float,
) -> _EccChannel:
    """The e-vector channel on the guiding centre (module docstring)."""
    # Constant T thrust f makes e circle the guiding centre with radius 2 f / (n v) at the
    # orbit rate (integrate the GVE); that circle is not an error (it stops where the thrust
    # does), so it is taken out before the law.
    forced = 2.0 * ft_a / (n * v)
    se = np.stack([s[:, 1] - forced * sn, s[:, 2] + forced * c], axis=-1)
    se_norm = np.sqrt(se[:, 0] ** 2 + se[:, 1] ** 2)
    shrunk = np.maximum(se_norm - db[:, 1], 0.0)
    scale = np.where(se_norm > 0.0, np.minimum(shrunk / phi[:, 1], 1.0) / np.where(
        se_norm > 0.0, se_norm, 1.0), 0.0)  # fmt: skip
    gx, gy = se[:, 0] * scale, se[:, 1] * scale
    p_r = sn * gx - c * gy
    p_t = c * gx + sn * gy
    fr_e = -k[:, 1] * radial_weight * p_r
    # The a channel's own thrust is modulated by the e channel (0 to 2x, never reversed): the
    # raise is re-timed over the orbit to move e, at no Delta-v cost (<p_t> = 0).
    k_t = k[:, 1] + np.abs(ft_a)
    ft_e = -k_t * p_t
    return _EccChannel(fr_e, ft_e, k_t, gx, gy)


def _secular_rates(
    ft_a: Array,
    ecc: _EccChannel,
    k: Array,
    sat_i: Array,
    n: Array,
    v: Array,
    rr: Array | None,
    node_cos_min: float,
    radial_weight: float,
) -> Array:
    """Orbit-averaged rates (N, 4) (m/s, 1/s, 1/s, rad/s) of the mean elements under the
    unclipped command, the reference's own rates ``rr`` included."""
    wbar = node_weight_mean(node_cos_min)
    secular = np.empty((ft_a.shape[0], 4))
    secular[:, 0] = 2.0 / n * ft_a
    secular[:, 1] = -(ecc.k_t + 0.5 * radial_weight * k[:, 1]) / v * ecc.g_x
    secular[:, 2] = -(ecc.k_t + 0.5 * radial_weight * k[:, 1]) / v * ecc.g_y
    secular[:, 3] = -k[:, 2] * sat_i * wbar / v
    if rr is not None:
        secular += rr
    return secular


def _with_reference_rates(
    rr: Array,
    ft_a: Array,
    fr_e: Array,
    ft_e: Array,
    fn_i: Array,
    n: Array,
    v: Array,
    c: Array,
    sn: Array,
    w: Array,
    node_cos_min: float,
    radial_weight: float,
) -> tuple[Array, Array, Array, Array]:
    """The channels' thrust (f_T of a, f_R and f_T of e, f_N of i) plus the equivalent control
    that tracks a moving reference's rates ``rr`` (N, 4)."""
    # Orbit-average inverse of the GVE: <M D M^T> = (2 + w_R / 2) I for the e channel,
    # <cos u w(u)> = wbar for i.
    ft_a = ft_a + 0.5 * n * rr[:, 0]
    ge = v / (2.0 + 0.5 * radial_weight)
    fr_e = fr_e + ge * radial_weight * (sn * rr[:, 1] - c * rr[:, 2])
    ft_e = ft_e + ge * 2.0 * (c * rr[:, 1] + sn * rr[:, 2])
    fn_i = fn_i + v * rr[:, 3] * w / node_weight_mean(node_cos_min)
    return ft_a, fr_e, ft_e, fn_i


def _clipped_output(
    channels: Array,
    feedforward: ArrayLike | None,
    accel_max: ArrayLike,
    s: Array,
    secular: Array,
) -> SlidingModeOutput:
    """Sum of the channels (N, 3, 3) and the feed-forward, clipped per axis to +-accel_max;
    the channels and secular rates shrink by the clip's factor on their axis."""
    n_members = channels.shape[0]
    ff = np.zeros((n_members, 3)) if feedforward is None else np.asarray(feedforward)
    total = channels.sum(axis=1) + ff
    amax = np.broadcast_to(np.asarray(accel_max, dtype=np.float64), (n_members,))[:, None]
    accel = np.clip(total, -amax, amax)
    # Per-axis shrink factor of the clip, shared by every contribution to that axis.
    shrink = np.where(total != 0.0, accel / np.where(total != 0.0, total, 1.0), 1.0)
    secular[:, :3] *= shrink[:, 1:2]
    secular[:, 3] *= shrink[:, 2]
    return SlidingModeOutput(accel, channels * shrink[:, None, :], s, secular)


def drag_feedforward_rtn(states: ArrayLike, spacecraft: Spacecraft) -> Array:
    """Along-track acceleration cancelling the modelled drag, RTN (N, 3) [m/s^2], for (N, 7)
    states (nominal atmosphere, Cd*A/m of ``spacecraft`` at each member's mass; Vallado eq.
    8-28). R and N components are left to the feedback: cancelling them would spend normal
    thrust far from the nodes on a drift that is a fraction of a metre per day."""
    s = np.asarray(states, dtype=np.float64)
    r, v, m = s[:, :3], s[:, 3:6], s[:, 6]
    ballistic = float(np.mean(spacecraft.cd)) * spacecraft.area_m2 / m
    a_drag = accel_drag(r, v, ballistic)
    t_hat = rtn_basis(r, v)[:, 1]
    out = np.zeros((s.shape[0], 3))
    out[:, 1] = -np.einsum("ij,ij->i", a_drag, t_hat)
    return out


# -- the batched averager ---------------------------------------------------------------------


class BoxcarAverager:
    """Batched boxcar of the last ``window`` samples of (N, d) vectors, per-member reset.

    Ring buffer (N, window, d); members that have seen fewer samples average what they have.
    """

    def __init__(self, n_members: int, window: int, n_elements: int = 4) -> None:
        if not (isinstance(n_members, int) and n_members >= 1):
            raise ValueError(f"n_members: must be an int >= 1, got {n_members}")
        if not (isinstance(window, int) and window >= 1):
            raise ValueError(f"window: must be an int >= 1 (samples), got {window}")
        self.window = window
        self.buffer = np.zeros((n_members, window, n_elements))
        self.head = np.zeros(n_members, dtype=np.int64)
        self.count = np.zeros(n_members, dtype=np.int64)
        self._rows = np.arange(n_members)

    @property
    def n_members(self) -> int:
        """Batch size N."""
        return int(self.buffer.shape[0])

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Forget the samples of the members in ``mask`` (N,) bool (all when None)."""
        m = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.buffer[m] = 0.0
        self.head[m] = 0
        self.count[m] = 0

    def update(self, x: ArrayLike, mask: ArrayLike | None = None) -> Array:
        """Add the sample x (N, d) of the members in ``mask`` (all when None); return the
        averages (N, d) (a member without any sample returns its x)."""
        xx = np.asarray(x, dtype=np.float64)
        rows = self._rows if mask is None else self._rows[np.asarray(mask, dtype=bool)]
        self.buffer[rows, self.head[rows]] = xx[rows]
        self.head[rows] = (self.head[rows] + 1) % self.window
        self.count[rows] = np.minimum(self.count[rows] + 1, self.window)
        return self.mean(xx)

    def mean(self, fallback: ArrayLike) -> Array:
        """Averages (N, d); ``fallback`` (N, d) for members without samples."""
        total = self.buffer.sum(axis=1)
        cnt = self.count[:, None]
        return np.where(cnt > 0, total / np.maximum(cnt, 1), np.asarray(fallback))

    def resized(self, window: int) -> BoxcarAverager:
        """A copy with another window that keeps each member's latest min(count, window)
        samples (the reference orbit, hence the period, changed)."""
        out = BoxcarAverager(self.n_members, window, self.buffer.shape[2])
        for i in range(self.n_members):
            k = int(min(self.count[i], window))
            if k == 0:
                continue
            idx = (self.head[i] - 1 - np.arange(k)[::-1]) % self.window
            out.buffer[i, :k] = self.buffer[i, idx]
            out.count[i] = k
            out.head[i] = k % window
        return out


# -- a batch of keepers ----------------------------------------------------------------------


def _window_steps(config: SMCConfig, a_ref: float, dt_s: float) -> int:
    period = 2.0 * math.pi * math.sqrt(a_ref**3 / MU_EARTH)
    return max(1, round(config.average_window_orbits * period / dt_s))


class SlidingModeBatch:
    """N sliding-mode keepers stepped together (one decision time for all): averaging with
    lag compensation, integral state, the kernel. `SlidingModeKeeper` is this with N = 1.

    Per decision: ``observe(t, states)`` -> averaged mean elements, then
    ``command(states, a_ref, inc_ref, transfer)`` -> RTN acceleration, then (optionally)
    ``note_applied(accel)`` with what really reached the thrusters.
    """

    def __init__(
        self,
        n_members: int,
        config: SMCConfig | None = None,
        spacecraft: Spacecraft | None = None,
        window: int | None = None,
    ) -> None:
        self.config = config or SMCConfig()
        self.spacecraft = spacecraft or Spacecraft()
        w = window or _window_steps(self.config, 6878e3, self.config.dt_s)
        self.averager = BoxcarAverager(n_members, w)
        self.n_members = n_members
        self.reset()

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Forget history (averaging window, compensation, integral) of the ``mask`` members."""
        m = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        n = self.n_members
        self.averager.reset(mask)
        if mask is None:
            self.compensation = np.zeros((n, 4))
            self.integral = np.zeros((n, 4))
            self._pending = np.zeros((n, 3, 3))
            self._pending_u = np.zeros(n)
            self._pending_a = np.full(n, 6878e3)
            self._t: float | None = None
            self._obs_t: float | None = None
            self.mean = np.zeros((n, 6))
            """Averaged mean elements (N, 6) at the last observe (a, ex, ey, i, raan, u)."""
            self.surface = np.zeros((n, 4))
            """Sliding variable (N, 4) of the last command."""
            self._last_channels = np.zeros((n, 3, 3))
            self._last_requested = np.zeros((n, 3))
            self._integrand = np.zeros((n, 4))
        else:
            self.compensation[m] = 0.0
            self.integral[m] = 0.0
            self._pending[m] = 0.0

    def set_window(self, window: int) -> None:
        """Averaging window in samples (keeps the latest samples)."""
        if window != self.averager.window:
            self.averager = self.averager.resized(window)

    def observe(self, t_s: float, states: ArrayLike) -> Array:
        """Averaged (lag-compensated) mean elements (N, 6) at ``t_s`` for states (N, 7)."""
        t = float(t_s)
        if self._obs_t is not None and t == self._obs_t:
            return self.mean
        s = np.asarray(states, dtype=np.float64)
        now = mean_elements(s[:, :3], s[:, 3:6])
        if self._t is not None and t > self._t:
            dt = t - self._t
            a_p = self._pending_a
            # Midpoint phase of the RTN thrust held over the step.
            u_mid = self._pending_u + 0.5 * np.sqrt(MU_EARTH / a_p**3) * dt
            p = self._pending
            rate = np.empty((self.n_members, 4))
            # a: the e channel's modulation of T is not zero-mean while it removes a large e
            # (the reduced thrust delays the raise), so a counts every T the keeper applied.
            rate[:, 0] = gve_element_rates(p[:, 0] + p[:, 1], u_mid, a_p)[:, 0]
            # e: the a channel's T moves e too (the circle about the guiding centre).
            rate[:, 1:3] = gve_element_rates(p[:, 0] + p[:, 1], u_mid, a_p)[:, 1:3]
            rate[:, 3] = gve_element_rates(p[:, 2], u_mid, a_p)[:, 3]
            self.compensation += rate * dt
            self.integral += self._integrand * dt
        self._pending = np.zeros((self.n_members, 3, 3))
        self._integrand = np.zeros((self.n_members, 4))
        self._t = t
        self._obs_t = t
        if self.config.average_window_orbits > 0:
            avg = self.averager.update(now[:, :4] - self.compensation) + self.compensation
        else:
            avg = now[:, :4]
        self.mean = np.concatenate([avg, now[:, 4:6]], axis=1)
        return self.mean

    def command(
        self,
        states: ArrayLike,
        a_ref: ArrayLike,
        inc_ref: ArrayLike,
        transfer: ArrayLike = False,
        ecc_ref: ArrayLike | None = None,
        ref_rate: ArrayLike | None = None,
    ) -> Array:
        """RTN acceleration (N, 3) [m/s^2] for the last ``observe``d elements.

        :param a_ref: reference mean a (N,) or scalar [m]; ``inc_ref`` [rad] likewise.
        :param transfer: (N,) or scalar in [0, 1]: 0 keeping gains, > 0 the transfer gains for
            those members, with the a channel's gain scaled by the value (the start-up ramp).
        :param ecc_ref: reference e-vector (N, 2) (default 0).
        """
        cfg = self.config
        s = np.asarray(states, dtype=np.float64)
        n_m = self.n_members
        mean = self.mean
        err = np.empty((n_m, 4))
        err[:, 0] = mean[:, 0] - np.broadcast_to(np.asarray(a_ref, dtype=np.float64), (n_m,))
        err[:, 1:3] = mean[:, 1:3]
        if ecc_ref is not None:
            err[:, 1:3] -= np.asarray(ecc_ref, dtype=np.float64)
        err[:, 3] = mean[:, 3] - np.broadcast_to(np.asarray(inc_ref, dtype=np.float64), (n_m,))
        weight = np.broadcast_to(np.asarray(transfer, dtype=np.float64), (n_m,))
        fast = weight > 0.0
        k_keep, phi_keep, db = cfg.keeping_gains()
        k_tr, phi_tr, _ = cfg.transfer_gains()
        k = np.where(fast[:, None], k_tr, k_keep)
        k[:, 0] = np.where(fast, np.maximum(weight * k_tr[0], k_keep[0]), k[:, 0])
        phi = np.where(fast[:, None], phi_tr, phi_keep)
        ff = drag_feedforward_rtn(s, self.spacecraft) if cfg.drag_feedforward else None
        amax = self.spacecraft.f_max_n / s[:, 6]
        out = sliding_mode_accel(
            err,
            mean[:, 5],
            mean[:, 0],
            amax,
            k,
            phi,
            db,
            node_cos_min=cfg.node_cos_min,
            radial_weight=cfg.radial_weight,
            ref_rate=ref_rate,
            feedforward=ff,
            integral=self.integral if cfg.integral_gain_per_s > 0 else None,
            integral_gain=cfg.integral_gain_per_s,
        )
        self.surface = out.surface
        # Conditional integration: only inside the boundary layer (anti wind-up).
        inside = np.abs(out.surface) < np.stack([phi[:, 0], phi[:, 1], phi[:, 1], phi[:, 2]], 1)
        self._integrand = np.where(inside, err, 0.0) if cfg.integral_gain_per_s > 0 else (
            np.zeros((n_m, 4)))  # fmt: skip
        self._last_channels = out.channels
        self._last_requested = out.accel
        self._pending_u = mean[:, 5].copy()
        self._pending_a = mean[:, 0].copy()
        return out.accel

    def note_applied(self, accel_rtn: ArrayLike, mask: ArrayLike | None = None) -> None:
        """Tell the batch what reached the thrusters at the last command (N, 3) [m/s^2]; only
        confirmed thrust is compensated in the averaged elements. Each axis's channel shares
        are scaled by applied / requested per axis (zero when nothing was requested)."""
        applied = np.asarray(accel_rtn, dtype=np.float64).reshape(self.n_members, 3)
        req = self._last_requested
        ratio = np.where(req != 0.0, applied / np.where(req != 0.0, req, 1.0), 0.0)
        pending = self._last_channels * ratio[:, None, :]
        if mask is None:
            self._pending = pending
        else:
            m = np.asarray(mask, dtype=bool)
            self._pending[m] = pending[m]


# -- the keeper / policy -------------------------------------------------------------------------


class SlidingModeKeeper(HeldReference):
    """Policy "smc": sliding-mode keeping of the orbit task's (a, e = 0, i); module docstring.

    Standalone it follows `Mission.orbit_task` (a Maintain's reference, or a Transfer's target,
    reached with the transfer gains as a saturated low-thrust spiral, then kept). The classic
    planners use it as their keeper through `set_reference` / `accel_command` / `observe` /
    `clear_history` / `drag_feedforward` (the interface of
    `hybridorbit.policies.classic.lqr.LQRStationKeeper`).
    """

    name = "smc"

    def __init__(self, config: SMCConfig | None = None, spacecraft: Spacecraft | None = None):
        self.config = config or SMCConfig()
        self.spacecraft = spacecraft or Spacecraft()
        self._batch = SlidingModeBatch(1, self.config, self.spacecraft)
        self.last_error: Array = np.zeros(4)
        """Sliding variable (4,) at the last decision: a m, ex, ey -, i rad (error + integral)."""
        self.reset(None)

    # -- Policy protocol ---------------------------------------------------------------------

    def reset(self, mission: object, seed: int | None = None) -> None:
        """Start an episode: forget the history; the reference comes from ``mission``."""
        self._mission = mission
        self._fixed_ref: tuple[float, float] | None = None
        self._batch.reset()
        self._clock = DecisionClock(self.config.dt_s)
        self._reached: set[int] = set()
        self._obs_t: float | None = None
        self.last_error = np.zeros(4)
        self.mode = "keep"
        """Gains used at the last decision: "keep" or "transfer"."""

    def act(self, estimate: NavigationEstimate) -> Array:
        """Normalised RTN command (3,) in [-1, 1] (zero inside the mission's no-thrust windows)."""
        accel = self.accel_command(estimate)
        mass = float(estimate.state[6])
        cmd = command_from_accel(
            accel,
            mass,
            self.spacecraft.f_max_n,
            self._mission,
            float(estimate.t_s),
            self._clock.period_s,
        )
        self.note_applied(cmd * self.spacecraft.f_max_n / mass)
        return cmd

    # -- building blocks for the planners ----------------------------------------------------

    def clear_history(self) -> None:
        """Drop the averaging window (call after a burn that changed the orbit)."""
        self._batch.reset()
        self._obs_t = None

    def note_applied(self, accel_rtn: ArrayLike) -> None:
        """The RTN acceleration (3,) [m/s^2] that really reached the thrusters at the last
        `accel_command` (a planner that flies the keeper's request calls this; `act` does)."""
        self._batch.note_applied(np.asarray(accel_rtn, dtype=np.float64).reshape(1, 3))

    def observe(self, estimate: NavigationEstimate) -> Array:
        """Averaged mean elements (6,) = a, ex, ey, i, raan, u at ``estimate`` (once per time).

        Use this, not the instantaneous mean elements, for corridor decisions (the one-orbit
        average removes the u harmonics first-order J2 theory leaves).
        """
        state = checked_state(estimate)
        t = float(estimate.t_s)
        if self._obs_t == t:
            return self._batch.mean[0].copy()
        dt = self._clock.tick(t)
        ref_a = self._fixed_ref[0] if self._fixed_ref is not None else None
        if ref_a is None:
            ref = reference_of(self._mission, t)
            ref_a = ref[0] if ref is not None else float(np.linalg.norm(state[:3]))
        self._batch.set_window(_window_steps(self.config, ref_a, dt))
        self._obs_t = t
        return self._batch.observe(t, state[None])[0].copy()

    def _transfer_mode(self, t: float, mean: Array) -> float:
        """0 (keeping) or the transfer's a-gain weight in (0, 1] (start-up ramp)."""
        if self._fixed_ref is not None or self._mission is None:
            return 0.0
        task = self._mission.orbit_task(t)  # type: ignore[attr-defined]
        if task is None or not hasattr(task, "deadline_s"):
            return 0.0
        key = id(task)
        if key in self._reached:
            return 0.0
        f = self.config.handover_fraction
        e_err = math.hypot(float(mean[1]), float(mean[2])) - float(task.ecc_target)
        if (
            abs(float(mean[0]) - float(task.a_target_m)) < f * float(task.tol_a_m)
            and abs(float(mean[3]) - float(task.inc_target_rad)) < f * float(task.tol_inc_rad)
            and abs(e_err) < f * float(task.tol_ecc)
        ):
            self._reached.add(key)
            return 0.0
        ramp_s = (
            self.config.transfer_ramp_orbits
            * 2.0
            * math.pi
            / math.sqrt(MU_EARTH / float(task.a_target_m) ** 3)
        )
        if ramp_s <= 0.0:
            return 1.0
        return float(min(1.0, max((t - float(task.start_s)) / ramp_s, 1e-3)))

    def accel_command(self, estimate: NavigationEstimate) -> Array:
        """RTN acceleration (3,) [m/s^2] the keeper wants now (clipped to F_max / m per axis)."""
        mean = self.observe(estimate)
        t = float(estimate.t_s)
        a_ref, inc_ref = self.reference(estimate, mean)
        fast = self._transfer_mode(t, mean)
        self.mode = "transfer" if fast > 0.0 else "keep"
        state = np.asarray(estimate.state, dtype=np.float64)[None]
        accel = self._batch.command(state, a_ref, inc_ref, fast)[0]
        self.last_error = self._batch.surface[0].copy()
        return accel

    def drag_feedforward(self, state: Array) -> Array:
        """Along-track acceleration [m/s^2] that cancels the modelled drag, as RTN (3,)."""
        return drag_feedforward_rtn(np.asarray(state, dtype=np.float64)[None], self.spacecraft)[0]
