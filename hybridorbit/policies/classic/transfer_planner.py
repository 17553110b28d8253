"""Two-impulse Lambert transfer planning and its closed-loop finite-burn execution.

Planning (`plan_transfer`). The target is an orbit (a_t, e = 0, i_t): its phase and node are
free, so the search variables are the departure time t1, the time of flight tof and the transfer
angle theta (arrival argument of latitude u1 + theta on the target circle, whose node is the
spacecraft's own node drifted to the arrival time: the smallest plane rotation between planes of
inclinations i0 and i_t is |i_t - i0|, reached by turning about the common node line). For each
triple the departure state is the MEAN orbit propagated as a Kepler orbit with the J2 secular
rates (Vallado eq. 9-41 and 9-42) -- planning on the osculating state would mistake the ~9 km J2
swing of the osculating a for an orbit change -- Lambert (`astro.lambert`, Izzo) joins r1 to r2,
and the cost is |v_l1 - v1| + |v_circ(r2) - v_l2|: the second impulse circularises into the
target plane. A batched grid over the window is refined by a multi-start projected Newton search
(`batched_newton`: every start's stencil and line search in one vectorised Lambert call). The
plane change split falls out of the geometry (off-node departure and arrival tilt the transfer
plane), which is why the optimum lands on `maneuvers.combined_transfer_dv`'s optimal split.

Execution (`TransferExecutor`). Each impulse becomes a burn of the available thrust centred on
its time. The plan's arcs are long (a 60 m/s burn at 0.04 m/s^2 lasts ~25 min, ~95 deg of arc),
so open-loop execution loses efficiency and misses the target. Every decision therefore
re-solves the remaining impulse from the current estimate ("velocity to be gained", Battin 1999
sec. 14.7): the mean state is predicted to the impulse time (or taken now once that time has
passed), the required velocity there is the one of the intended orbit through that point
(burn 1: the transfer orbit with the planned apoapsis radius and planned plane inclination;
burn 2: the target orbit, vis-viva with a_t, horizontal, in the plane of inclination i_t through
the point), and the burn runs along the difference until it is spent. Residual errors are then
left to the LQR keeper on the new reference, which the policies hand over to.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import J2_EARTH, MU_EARTH, R_EARTH
from hybridorbit.astro.dynamics import Spacecraft
from hybridorbit.astro.elements import coe_to_rv, mean_elements, mean_to_true, true_to_mean
from hybridorbit.astro.frames import rtn_basis
from hybridorbit.astro.lambert import solve_lambert_batch
from hybridorbit.astro.vectors import cross
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.policies.classic.batched_newton import newton_search

if TYPE_CHECKING:
    from hybridorbit.policies.classic.lqr import LQRStationKeeper

Array = NDArray[np.float64]

_log = logging.getLogger(__name__)

__all__ = [
    "TransferExecutor",
    "TransferPlan",
    "TransferPlannerConfig",
    "mean_kepler_state",
    "plan_transfer",
    "required_velocity",
]


@dataclass(frozen=True)
class TransferPlannerConfig:
    """Search grid and execution settings of the Lambert transfer planner."""

    n_depart: int = 48
    """Grid points in departure time over (at most) one orbital period of the window."""
    n_tof: int = 9
    """Grid points in time of flight over [tof_min_frac, tof_max_frac] x period."""
    n_theta: int = 9
    """Grid points in transfer angle over [180 - theta_half_deg, 180 + theta_half_deg]."""
    tof_min_frac: float = 0.35
    """Shortest time of flight, in periods of the initial orbit."""
    tof_max_frac: float = 0.65
    """Longest time of flight, in periods of the initial orbit."""
    theta_half_deg: float = 30.0
    """Half-width of the transfer-angle grid around 180 deg [deg]."""
    refine: bool = True
    """Refine the best grid points with the batched Newton search (`batched_newton`)."""
    dv_done_m_s: float = 0.02
    """A burn ends when the remaining impulse falls below this [m/s]."""
    max_overrun_s: float = 1800.0
    """A burn also ends this long after its planned end (the LQR trims the rest) [s]."""

    def __post_init__(self) -> None:
        for name in ("n_depart", "n_tof", "n_theta"):
            if getattr(self, name) < 1:
                raise ValueError(f"TransferPlannerConfig.{name}: must be >= 1")
        if not 0.0 < self.tof_min_frac <= self.tof_max_frac:
            raise ValueError(
                f"TransferPlannerConfig.tof_min_frac/tof_max_frac: need 0 < min <= max, got "
                f"{self.tof_min_frac}, {self.tof_max_frac}"
            )
        if not 0.0 <= self.theta_half_deg < 90.0:
            raise ValueError(
                f"TransferPlannerConfig.theta_half_deg: must be in [0, 90), got "
                f"{self.theta_half_deg}"
            )


@dataclass(frozen=True, eq=False)
class TransferPlan:
    """An impulsive two-burn plan (two-body, mean orbit) and the numbers execution needs."""

    t1_s: float
    """Time of the first impulse [s]."""
    t2_s: float
    """Time of the second impulse [s]."""
    dv1_rtn: Array
    """First impulse (3,) in the RTN frame at departure [m/s]."""
    dv2_rtn: Array
    """Second impulse (3,) in the RTN frame at arrival [m/s]."""
    dv_total: float
    """|dv1| + |dv2| [m/s]."""
    a_target: float
    """Target mean semi-major axis [m]."""
    inc_target: float
    """Target mean inclination [rad]."""
    r_apo: float
    """Arrival radius of the transfer arc (its apoapsis for a raise) [m]."""
    inc_transfer: float
    """Inclination of the transfer arc's plane [rad] (the plane-change split)."""
    r2_eci: Array
    """Planned arrival point (3,) ECI, two-body mean orbit [m]."""

    @property
    def dv1(self) -> float:
        """|dv1| [m/s]."""
        return float(np.linalg.norm(self.dv1_rtn))

    @property
    def dv2(self) -> float:
        """|dv2| [m/s]."""
        return float(np.linalg.norm(self.dv2_rtn))


def _j2_rates(a: Array, ecc: Array, inc: Array) -> tuple[Array, Array, Array]:
    """Secular J2 rates (raan, argp, mean anomaly) [rad/s] (Vallado eq. 9-41, 9-42)."""
    n = np.sqrt(MU_EARTH / a**3)
    p = a * (1.0 - ecc**2)
    k = 1.5 * n * J2_EARTH * (R_EARTH / p) ** 2
    ci = np.cos(inc)
    raan_dot = -k * ci
    argp_dot = 0.5 * k * (5.0 * ci**2 - 1.0)
    m_dot = n + 0.5 * k * np.sqrt(1.0 - ecc**2) * (3.0 * ci**2 - 1.0)
    return raan_dot, argp_dot, m_dot


def mean_kepler_state(mean: Array, dt: Array) -> tuple[Array, Array]:
    """Two-body state of the mean orbit ``mean`` (6,) after dt (...,) s, J2 secular rates.

    Shapes: mean (6,) = a, ex, ey, inc, raan, u -> r, v (..., 3).
    """
    a, ex, ey, inc, raan, u = (float(x) for x in mean)
    ecc = math.hypot(ex, ey)
    argp = math.atan2(ey, ex) if ecc > 0 else 0.0
    m0 = float(true_to_mean(u - argp, ecc))
    raan_dot, argp_dot, m_dot = _j2_rates(np.asarray(a), np.asarray(ecc), np.asarray(inc))
    dt = np.asarray(dt, dtype=np.float64)
    m = m0 + m_dot * dt
    nu = mean_to_true(m, ecc)
    coe = np.stack(
        np.broadcast_arrays(
            a, ecc, inc, raan + raan_dot * dt, np.mod(argp + argp_dot * dt, 2 * np.pi), nu
        ),
        axis=-1,
    )
    return coe_to_rv(coe)


def _plane_through(r: Array, inc: float, north: Array) -> tuple[Array, Array]:
    """Node angle and unit transverse vector of the plane of inclination ``inc`` through r.

    Shapes: r (..., 3), north (...,) bool (moving north) -> raan (...), t_hat (..., 3).
    sin(dec) = sin(i) sin(u) fixes u (the branch with cos u > 0 when moving north), and the
    node is the right ascension of r minus atan2(cos i sin u, cos u) (spherical trigonometry).
    """
    rn = np.linalg.norm(r, axis=-1)
    sin_dec = np.clip(r[..., 2] / rn, -1.0, 1.0)
    s_u = np.clip(sin_dec / math.sin(inc), -1.0, 1.0)
    c_u = np.sqrt(1.0 - s_u**2) * np.where(north, 1.0, -1.0)
    alpha = np.arctan2(r[..., 1], r[..., 0])
    raan = alpha - np.arctan2(math.cos(inc) * s_u, c_u)
    u = np.arctan2(s_u, c_u)
    # Transverse unit vector of the circular motion at u in that plane (Curtis eq. 4.49 rows).
    co, so = np.cos(raan), np.sin(raan)
    ci, si = math.cos(inc), math.sin(inc)
    su, cu = np.sin(u), np.cos(u)
    t_hat = np.stack([-co * su - so * cu * ci, -so * su + co * cu * ci, cu * si], axis=-1)
    return raan, t_hat


def required_velocity(r: Array, v: Array, a_orbit: float, inc: float) -> Array:
    """Velocity at r on the orbit of semi-major axis ``a_orbit`` whose plane has inclination
    ``inc`` and passes through r, moving horizontally (the apse at r) in the sense of v.

    vis-viva |v| = sqrt(mu (2/|r| - 1/a)) (Curtis eq. 2.71). Shapes: r, v (3,) -> (3,).
    """
    rn = float(np.linalg.norm(r))
    speed = math.sqrt(max(MU_EARTH * (2.0 / rn - 1.0 / a_orbit), 0.0))
    _, t_hat = _plane_through(r, inc, np.asarray(v[2] >= 0.0))
    return speed * t_hat


def _cost_grid(
    mean0: Array, t_now: float, t1: Array, tof: Array, theta: Array, a_t: float, inc_t: float
) -> tuple[Array, ...]:
    """Total dv for each (t1, tof, theta) (N,), with r1, v1, r2, v_l1, v_l2, v2_circ (N, 3)."""
    r1, v1 = mean_kepler_state(mean0, t1 - t_now)
    # Arrival point: argument of latitude u1 + theta on the circle (a_t, inc_t) whose node is
    # the own node at arrival time (the own plane's J2 drift).
    a0, _, _, inc0, raan0, _u0 = mean0
    raan_dot, _, _ = _j2_rates(np.asarray(a0), np.asarray(0.0), np.asarray(inc0))
    r1_hat_u = _arg_lat(r1, v1)
    raan_arr = raan0 + raan_dot * (t1 + tof - t_now)
    n_t = len(t1)
    coe = np.stack(
        [
            np.full(n_t, a_t),
            np.zeros(n_t),
            np.full(n_t, inc_t),
            raan_arr,
            np.zeros(n_t),
            np.mod(r1_hat_u + theta, 2 * np.pi),
        ],
        axis=-1,
    )
    r2, v2c = coe_to_rv(coe)
    h_ref = cross(r1, v1)
    vl1, vl2 = solve_lambert_batch(r1, r2, tof, h_ref=h_ref, strict=False)
    cost = np.linalg.norm(vl1 - v1, axis=1) + np.linalg.norm(v2c - vl2, axis=1)
    cost = np.where(np.isfinite(cost), cost, np.inf)
    return cost, r1, v1, r2, vl1, vl2, v2c


def _arg_lat(r: Array, v: Array) -> Array:
    """Argument of latitude of (r, v) (..., 3) -> (...) rad (angle from the node in the plane)."""
    h = cross(r, v)
    node = cross(np.array([0.0, 0.0, 1.0]), h)
    node = node / np.linalg.norm(node, axis=-1, keepdims=True)
    h_hat = h / np.linalg.norm(h, axis=-1, keepdims=True)
    s = np.einsum("...i,...i->...", cross(node, r), h_hat)
    c = np.einsum("...i,...i->...", node, r)
    return np.arctan2(s, c)


_N_STARTS = 4
"""Best grid points refined (each on both sides of the 180 deg transfer angle)."""


def _refine(
    grid_cost: Array,
    grid: Array,
    mean0: Array,
    t_now: float,
    period: float,
    theta_half: float,
    window: tuple[float, float],
    target: tuple[float, float],
) -> tuple[Array, float]:
    """The best (t1, tof, theta) and its cost from the best grid points, refined by
    `batched_newton.newton_search`.

    At theta = 180 deg the Lambert plane is undefined and the cost has a kink (the node-line
    transfer is often the optimum), where a Newton step cannot settle: each start is refined on
    both sides of it, each side a box whose edge is the kink. The search runs in scaled units
    (period / 20 in time, 0.1 rad in angle) so that one unit moves the cost similarly on every
    axis.
    """
    t_lo, t_hi = window
    a_t, inc_t = target
    scale = np.array([period / 20.0, period / 20.0, 0.1])
    starts = grid[np.argsort(grid_cost)[:_N_STARTS]]
    above = np.concatenate([starts[:, 2] >= math.pi, starts[:, 2] < math.pi])
    starts = np.concatenate([starts, starts])
    starts[:, 2] = np.where(
        above, np.maximum(starts[:, 2], math.pi), np.minimum(starts[:, 2], math.pi)
    )
    k = len(starts)
    lower = np.stack(
        [np.full(k, t_lo), np.full(k, 60.0), np.where(above, math.pi, math.pi - theta_half)], -1
    )
    upper = np.stack(
        [
            np.full(k, t_hi),
            np.full(k, 2.0 * period),
            np.where(above, math.pi + theta_half, math.pi),
        ],
        -1,
    )

    def cost(z: Array) -> Array:
        x = z * scale
        return _cost_grid(mean0, t_now, x[:, 0], x[:, 1], x[:, 2], a_t, inc_t)[0]

    z, f_z = newton_search(cost, starts / scale, lower / scale, upper / scale)
    return z * scale, f_z


def plan_transfer(
    estimate_state: Array,
    t_now: float,
    a_target: float,
    inc_target: float,
    t_earliest: float,
    t_latest: float,
    config: TransferPlannerConfig | None = None,
) -> TransferPlan:
    """Least-dv two-impulse plan departing in [t_earliest, t_latest] (see module docstring).

    :param estimate_state: current state estimate (7,) (r, v, mass) at ``t_now``.
    :param t_now: time of the estimate [s].
    :param a_target: target mean semi-major axis [m] (> 6.5e6).
    :param inc_target: target mean inclination [rad] in (0, pi).
    :param t_earliest: earliest departure (impulse) time [s], >= t_now.
    :param t_latest: latest departure time [s], >= t_earliest.
    :raises ValueError: bad input, or no feasible Lambert arc on the grid.
    """
    cfg = config or TransferPlannerConfig()
    s = np.asarray(estimate_state, dtype=np.float64)
    if s.shape != (7,) or not np.all(np.isfinite(s)):
        raise ValueError(f"estimate_state: expected finite (7,) r, v, mass, got shape {s.shape}")
    if not (math.isfinite(a_target) and a_target > 6.5e6):
        raise ValueError(f"a_target: must be finite and > 6.5e6 m, got {a_target}")
    if not (0.0 < inc_target < math.pi):
        raise ValueError(f"inc_target: must lie in (0, pi) rad, got {inc_target}")
    if not (t_earliest >= t_now - 1e-9 and t_latest >= t_earliest):
        raise ValueError(
            f"t_earliest/t_latest: need t_now <= t_earliest <= t_latest, got {t_now}, "
            f"{t_earliest}, {t_latest}"
        )
    mean0 = mean_elements(s[:3], s[3:6])
    period = 2 * math.pi * math.sqrt(mean0[0] ** 3 / MU_EARTH)
    span = min(t_latest - t_earliest, 1.05 * period)
    td = t_earliest + np.linspace(0.0, span, cfg.n_depart) if span > 0 else np.array([t_earliest])
    tofs = period * np.linspace(cfg.tof_min_frac, cfg.tof_max_frac, cfg.n_tof)
    half = math.radians(cfg.theta_half_deg)
    thetas = math.pi + np.linspace(-half, half, cfg.n_theta)
    g_t, g_tof, g_th = (x.ravel() for x in np.meshgrid(td, tofs, thetas, indexing="ij"))
    cost, *_ = _cost_grid(mean0, t_now, g_t, g_tof, g_th, a_target, inc_target)
    if not np.any(np.isfinite(cost)):
        raise ValueError("plan_transfer: no feasible Lambert arc on the search grid")
    best = int(np.argmin(cost))
    x0 = np.array([g_t[best], g_tof[best], g_th[best]])
    if cfg.refine:
        x, f_x = _refine(cost, np.stack([g_t, g_tof, g_th], axis=-1), mean0, t_now, period,
                         half, (t_earliest, t_latest), (a_target, inc_target))  # fmt: skip
        if f_x < cost[best]:
            x0 = x
    c, r1, v1, r2, vl1, vl2, v2c = _cost_grid(
        mean0, t_now, x0[0:1], x0[1:2], x0[2:3], a_target, inc_target
    )
    dv1 = vl1[0] - v1[0]
    dv2 = v2c[0] - vl2[0]
    h_tr = cross(r1[0], vl1[0])
    inc_tr = math.acos(float(np.clip(h_tr[2] / np.linalg.norm(h_tr), -1, 1)))
    return TransferPlan(
        t1_s=float(x0[0]),
        t2_s=float(x0[0] + x0[1]),
        dv1_rtn=rtn_basis(r1[0], v1[0]) @ dv1,
        dv2_rtn=rtn_basis(r2[0], vl2[0]) @ dv2,
        dv_total=float(c[0]),
        a_target=float(a_target),
        inc_target=float(inc_target),
        r_apo=float(np.linalg.norm(r2[0])),
        inc_transfer=inc_tr,
        r2_eci=r2[0].copy(),
    )


class TransferExecutor:
    """Flies a `TransferPlan` as closed-loop finite burns (module docstring).

    ``step(estimate)`` returns the RTN acceleration [m/s^2] for this decision, or None once the
    burns are done (the caller then keeps the target orbit with the LQR). ``phase`` is one of
    "coast1", "burn1", "coast2", "burn2", "done"; ``pass_index`` counts the passes of a burn.

    With ``passes`` = n > 1 each impulse is split into n equal steps of its targets (the other
    apse's radius and the plane's inclination move 1/n of the way per pass) flown on successive
    passes through the same apse, one orbit apart: each arc is n times shorter, and the
    finite-burn loss, which grows with the square of the arc, about n^2 times smaller.
    """

    def __init__(
        self,
        plan: TransferPlan,
        spacecraft: Spacecraft | None = None,
        config: TransferPlannerConfig | None = None,
        dt_s: float = 30.0,
        passes: int = 1,
    ) -> None:
        if not (isinstance(passes, int) and passes >= 1):
            raise ValueError(f"passes: must be an int >= 1, got {passes}")
        self.plan = plan
        self.spacecraft = spacecraft or Spacecraft()
        self.config = config or TransferPlannerConfig()
        self.dt_s = float(dt_s)
        self.passes = passes
        self.phase = "coast1"
        self.pass_index = 1
        self.delivered_dv = 0.0
        """Delta-v commanded so far [m/s]."""
        self._last_t: float | None = None
        self._t_imp = plan.t1_s
        self._burn_deadline = math.inf
        self._start: tuple[float, float] | None = None  # (other-apse radius, inc) at burn start

    def _next_apse(self, estimate: NavigationEstimate, arrival: bool) -> float | None:
        """Time of the next arrival apse (apoapsis of a raise, periapsis of a descent) or, with
        ``arrival=False``, of the departure apse, on the current mean orbit (None if circular)."""
        a, ex, ey, inc, _, u = estimate.mean()
        ecc = math.hypot(ex, ey)
        if ecc < 1e-4:
            return None
        m = float(true_to_mean(u - math.atan2(ey, ex), ecc))
        _, _, m_dot = _j2_rates(np.asarray(a), np.asarray(ecc), np.asarray(inc))
        raising = self.plan.r_apo > float(a)
        m_apse = math.pi if raising == arrival else 0.0
        return float(estimate.t_s) + float(np.mod(m_apse - m, 2 * math.pi)) / float(m_dot)

    def _targets(self, burn: int, mean: Array, r: Array) -> tuple[float, float, bool]:
        """(other-apse radius or a, inclination, final) for the current pass of ``burn``."""
        if self._start is None:
            if burn == 1:
                self._start = (float(np.linalg.norm(r)), float(mean[3]))
            else:
                # Other apse of the arc at the start of burn 2 (its departure apse).
                r_other = 2.0 * float(mean[0]) - float(np.linalg.norm(r))
                self._start = (r_other, float(mean[3]))
        frac = self.pass_index / self.passes
        r0, i0 = self._start
        if burn == 1:
            return (
                r0 + (self.plan.r_apo - r0) * frac,
                i0 + (self.plan.inc_transfer - i0) * frac,
                False,
            )
        final = self.pass_index == self.passes
        r_t = self.plan.a_target
        return r0 + (r_t - r0) * frac, i0 + (self.plan.inc_target - i0) * frac, final

    def _remaining(self, estimate: NavigationEstimate, burn: int) -> tuple[Array, Array, Array]:
        """Remaining impulse (ECI) at its time, with the predicted r, v there (mean space)."""
        mean = estimate.mean()
        tau = max(self._t_imp, float(estimate.t_s))
        r, v = mean_kepler_state(mean, np.asarray(tau - estimate.t_s))
        r_o, inc, final = self._targets(burn, mean, r)
        if final:
            v_req = required_velocity(r, v, self.plan.a_target, self.plan.inc_target)
        else:
            v_req = self._apse_required(r, v, r_o, inc)
        return v_req - v, r, v

    @staticmethod
    def _apse_required(r: Array, v: Array, r_o: float, inc: float) -> Array:
        """Velocity at r on an orbit whose other apse has radius ``r_o`` (apoapsis of a raise,
        periapsis of a descent), in the plane of inclination ``inc`` through r.

        The radial speed is kept (thrusting against it costs Delta-v without moving the other
        apse); the transverse speed follows from energy and angular momentum conservation
        between r and that apse: v_r^2 = v_t^2 (r^2/r_o^2 - 1) + 2 mu (1/r - 1/r_o). The
        arrival point is left free: chasing the planned arrival point with a finite burn
        (Lambert to a fixed r2, t2) costs ~20% more on the paper's transfer, measured.
        """
        rn = float(np.linalg.norm(r))
        r_hat = r / rn
        v_rad = float(np.dot(v, r_hat))
        num = 2.0 * MU_EARTH * (1.0 / rn - 1.0 / r_o) - v_rad**2
        den = 1.0 - (rn / r_o) ** 2
        if abs(den) < 1e-12 or num / den <= 0.0:
            return v.copy()
        v_tr = math.sqrt(num / den)
        _, t_hat = _plane_through(r, inc, np.asarray(v[2] >= 0.0))
        t_hat = t_hat - np.dot(t_hat, r_hat) * r_hat
        return v_rad * r_hat + v_tr * t_hat / np.linalg.norm(t_hat)

    def step(self, estimate: NavigationEstimate) -> Array | None:
        """RTN acceleration (3,) for this decision, or None when the transfer is executed."""
        t = float(estimate.t_s)
        if self._last_t is not None and t > self._last_t:
            self.dt_s = t - self._last_t
        self._last_t = t
        if self.phase == "done":
            return None
        burn = 1 if self.phase in ("coast1", "burn1") else 2
        if self.phase == "coast2" or (self.phase == "coast1" and self.pass_index > 1):
            nxt = self._next_apse(estimate, arrival=burn == 2)
            if nxt is not None:
                self._t_imp = nxt
        dv_eci, r, v = self._remaining(estimate, burn)
        dv_rtn = rtn_basis(r, v) @ dv_eci
        mag = float(np.linalg.norm(dv_rtn))
        a_axis = self.spacecraft.f_max_n / float(estimate.state[6])
        direction = dv_rtn / mag if mag > 0 else np.zeros(3)
        peak = float(np.max(np.abs(direction))) if mag > 0 else 1.0
        a_dir = a_axis / peak
        burn_time = mag / a_dir
        if self.phase in ("coast1", "coast2"):
            if t + self.dt_s < self._t_imp - 0.5 * burn_time:
                return np.zeros(3)
            self.phase = "burn1" if burn == 1 else "burn2"
            end = max(self._t_imp + 0.5 * burn_time, self._t_imp)
            self._burn_deadline = end + self.config.max_overrun_s
        if mag < self.config.dv_done_m_s or t > self._burn_deadline:
            _log.debug("burn %d pass %d ended at t=%.0f s, %.3f m/s left", burn, self.pass_index,
                       t, mag)  # fmt: skip
            if self.pass_index < self.passes:
                self.pass_index += 1
                self.phase = "coast1" if burn == 1 else "coast2"
                return np.zeros(3)
            self.pass_index = 1
            self._start = None
            self.phase = "coast2" if burn == 1 else "done"
            if burn == 1:
                self._t_imp = self.plan.t2_s
            return np.zeros(3) if burn == 1 else None
        # Spend at most what remains in this decision (the last step of a burn is partial).
        frac = min(1.0, mag / (a_dir * self.dt_s))
        accel = direction / peak * a_axis * frac
        self.delivered_dv += float(np.linalg.norm(accel)) * self.dt_s
        return accel


class LambertTransferPolicy:
    """Policy "transfer": plan at the transfer command, fly the two burns, then keep the target.

    Standalone use (tests, the transfer-only baseline): ``LambertTransferPolicy(a_target,
    inc_target, t_start, t_deadline)``; `classic.py` drives the same pieces from a mission.
    Before ``t_start`` and after the burns it keeps with ``keeper`` (an `LQRStationKeeper`).
    """

    name = "transfer"

    def __init__(
        self,
        a_target: float,
        inc_target: float,
        t_start: float = 0.0,
        t_deadline: float = math.inf,
        config: TransferPlannerConfig | None = None,
        spacecraft: Spacecraft | None = None,
        keeper: LQRStationKeeper | None = None,
    ) -> None:
        from hybridorbit.policies.classic.lqr import LQRStationKeeper

        self.a_target = float(a_target)
        self.inc_target = float(inc_target)
        self.t_start = float(t_start)
        self.t_deadline = float(t_deadline)
        self.config = config or TransferPlannerConfig()
        self.spacecraft = spacecraft or Spacecraft()
        self.keeper = keeper if keeper is not None else LQRStationKeeper(spacecraft=spacecraft)
        self.plan: TransferPlan | None = None
        self.executor: TransferExecutor | None = None

    def reset(self, mission: object, seed: int | None = None) -> None:
        """Forget the plan; the keeper follows ``mission`` until the transfer starts."""
        self.keeper.reset(mission, seed)
        self.plan = None
        self.executor = None

    def act(self, estimate: NavigationEstimate) -> Array:
        """Normalised RTN command (3,) in [-1, 1]."""
        t = float(estimate.t_s)
        accel = None
        if t >= self.t_start and self.plan is None:
            period = (
                2 * math.pi * math.sqrt(float(np.linalg.norm(estimate.state[:3])) ** 3 / MU_EARTH)
            )
            # Leave room for half of the first burn before its centre, and for the arc itself
            # plus the second burn before the deadline.
            latest = max(t + 600.0, min(t + 2.0 * period, self.t_deadline - 1.5 * period))
            self.plan = plan_transfer(
                estimate.state, t, self.a_target, self.inc_target, t + 600.0, latest, self.config
            )
            self.executor = TransferExecutor(self.plan, self.spacecraft, self.config)
        if self.executor is not None and self.executor.phase != "done":
            accel = self.executor.step(estimate)
            if accel is None:
                self.keeper.set_reference(self.a_target, self.inc_target)
                self.keeper.clear_history()
        if accel is None:
            accel = self.keeper.accel_command(estimate)
        return np.clip(accel * float(estimate.state[6]) / self.spacecraft.f_max_n, -1.0, 1.0)
