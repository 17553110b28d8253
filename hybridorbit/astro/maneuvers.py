"""Delta-v references: Hohmann, combined a + i transfer, Edelbaum, drag make-up, avoidance bound.

These are the fuel yardsticks every report prints (docs/ARCHITECTURE.md "Fuel reference").
SI throughout: radii and semi-major axes in metres, angles in radians, Delta-v in m/s. The
closed forms are batched (NumPy broadcasting over any leading shape); ``combined_transfer_dv``
runs one bounded scalar minimisation per element because the optimal split has no closed form.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from hybridorbit.astro.atmosphere import density
from hybridorbit.astro.constants import MU_EARTH, R_EARTH

Array = NDArray[np.float64]


def _positive(name: str, x: ArrayLike) -> Array:
    arr = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {arr[~np.isfinite(arr)].ravel()[0]}")
    if not np.all(arr > 0):
        raise ValueError(f"{name}: must be > 0, got {arr[~(arr > 0)].ravel()[0]}")
    return arr


def _finite(name: str, x: ArrayLike) -> Array:
    arr = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {arr[~np.isfinite(arr)].ravel()[0]}")
    return arr


def _burn_speeds(r1: Array, r2: Array, mu: float) -> tuple[Array, Array, Array, Array]:
    """Circular speeds v1, v2 and transfer-ellipse speeds at r1 and r2 (vis-viva, Curtis 6.2)."""
    a_t = 0.5 * (r1 + r2)
    v1 = np.sqrt(mu / r1)
    v2 = np.sqrt(mu / r2)
    vt1 = np.sqrt(mu * (2.0 / r1 - 1.0 / a_t))
    vt2 = np.sqrt(mu * (2.0 / r2 - 1.0 / a_t))
    return v1, v2, vt1, vt2


def hohmann_dv(r1: ArrayLike, r2: ArrayLike, mu: float = MU_EARTH) -> tuple[Array, Array, Array]:
    """Coplanar Hohmann transfer between circular orbits of radii r1, r2 [m] (Vallado alg. 36).

    Returns (dv1, dv2, total) in m/s, each the magnitude of its burn (works for r2 < r1 too).
    Batched: r1, r2 broadcast.
    """
    r1a = _positive("r1", r1)
    r2a = _positive("r2", r2)
    v1, v2, vt1, vt2 = _burn_speeds(r1a, r2a, mu)
    dv1 = np.abs(vt1 - v1)
    dv2 = np.abs(v2 - vt2)
    return dv1, dv2, dv1 + dv2


def _two_burn_total(split: float, v1: float, v2: float, vt1: float, vt2: float, di: float) -> float:
    """Total of two burns that each turn the plane: law of cosines (Vallado eq. 6-24)."""
    d1 = np.sqrt(v1 * v1 + vt1 * vt1 - 2.0 * v1 * vt1 * np.cos(split * di))
    d2 = np.sqrt(vt2 * vt2 + v2 * v2 - 2.0 * vt2 * v2 * np.cos((1.0 - split) * di))
    return float(d1 + d2)


def combined_transfer_dv(
    a1: ArrayLike, i1: ArrayLike, a2: ArrayLike, i2: ArrayLike, mu: float = MU_EARTH
) -> tuple[Array, Array]:
    """Impulsive optimum of a circular a1, i1 -> a2, i2 transfer: Hohmann with a split plane change.

    Burn 1 at r1 turns the plane by s * di, burn 2 at r2 by (1 - s) * di; each burn's magnitude
    follows the law of cosines between the velocities before and after it (Vallado sec. 6.4.2).
    The split fraction s in [0, 1] minimises the total (a 41-point grid, then scipy
    ``minimize_scalar``, bounded, to 1e-10 in s). For the paper's LEO transfer s = 0.489: a bit
    more than half of the turn goes to the slower outer burn. The burns are assumed to sit on the
    line of nodes, as in the textbook problem.

    Returns (total dv [m/s], split fraction s), each with the broadcast shape of the inputs.
    Example (the paper's transfer): 6878 km / 98 deg -> 7078 km / 98.5 deg gives 126.8 m/s.
    """
    r1a = _positive("a1", a1)
    r2a = _positive("a2", a2)
    i1a = _finite("i1", i1)
    i2a = _finite("i2", i2)
    r1b, r2b, i1b, i2b = np.broadcast_arrays(r1a, r2a, i1a, i2a)
    v1, v2, vt1, vt2 = _burn_speeds(r1b, r2b, mu)
    di = np.abs(i2b - i1b)
    total = np.empty(r1b.shape)
    split = np.empty(r1b.shape)
    grid = np.linspace(0.0, 1.0, 41)
    # Per element: a coarse grid brackets the global minimum (the objective is convex when the
    # burn speeds differ a lot, as in LEO transfers, but concave for a plane change at one radius,
    # where one burn should do it all), then a bounded Brent search refines it.
    for idx in np.ndindex(r1b.shape):
        args = (float(v1[idx]), float(v2[idx]), float(vt1[idx]), float(vt2[idx]), float(di[idx]))
        values = [_two_burn_total(g, *args) for g in grid]
        best = int(np.argmin(values))
        split[idx], total[idx] = grid[best], values[best]
        if args[4] == 0.0:
            continue
        lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
        res = minimize_scalar(
            _two_burn_total,
            bounds=(lo, hi),
            args=args,
            method="bounded",
            options={"xatol": 1e-10},
        )
        if float(res.fun) < total[idx]:
            split[idx], total[idx] = float(res.x), float(res.fun)
    return total, split


def edelbaum_dv(
    a1: ArrayLike, i1: ArrayLike, a2: ArrayLike, i2: ArrayLike, mu: float = MU_EARTH
) -> Array:
    """Continuous low-thrust Delta-v between circular orbits with a plane change [m/s].

    Edelbaum (1961), in Kechichian's (1997) closed form:
    dv = sqrt(v1^2 + v2^2 - 2 v1 v2 cos(pi/2 * di)), v = sqrt(mu / a). Batched.
    Example (the paper's transfer): 6878 km / 98 deg -> 7078 km / 98.5 deg gives 149.9 m/s.
    """
    a1a = _positive("a1", a1)
    a2a = _positive("a2", a2)
    di = np.abs(_finite("i2", i2) - _finite("i1", i1))
    v1 = np.sqrt(mu / a1a)
    v2 = np.sqrt(mu / a2a)
    return np.asarray(np.sqrt(v1 * v1 + v2 * v2 - 2.0 * v1 * v2 * np.cos(0.5 * np.pi * di)))


def drag_makeup_dv(
    a: ArrayLike,
    span_s: ArrayLike,
    ballistic_m2_kg: ArrayLike,
    density_scale: ArrayLike = 1.0,
    mu: float = MU_EARTH,
    r_body: float = R_EARTH,
) -> Array:
    """Delta-v [m/s] that cancels drag on a circular orbit of radius a [m] over ``span_s`` [s].

    The integral of the drag deceleration 1/2 rho v^2 (Cd A / m) at constant altitude, with
    v = sqrt(mu / a) the inertial circular speed and rho from the exponential table at
    a - r_body (times ``density_scale``). It equals the Delta-v of re-raising the decay
    da = rho sqrt(mu a) (Cd A/m) span with a small tangential (Hohmann) correction,
    dv = da * v / (2 a): the same quantity. Batched.

    What it leaves out (measured against drag integrated along a propagated 500 km, 98 deg orbit):
    the co-rotating atmosphere (at 98 deg the relative wind is ~1% faster: +2% of drag), and J2:
    an orbit whose MEAN a equals ``a`` has a mean radius a few km higher, so about 5% less drag.
    """
    aa = _positive("a", a)
    span = _finite("span_s", span_s)
    if np.any(span < 0):
        raise ValueError(f"span_s: must be >= 0 s, got {np.min(span)}")
    ballistic = _positive("ballistic_m2_kg", ballistic_m2_kg)
    scale = _finite("density_scale", density_scale)
    if np.any(scale < 0):
        raise ValueError(f"density_scale: must be >= 0, got {np.min(scale)}")
    rho = density(aa - r_body, scale)
    v2 = mu / aa
    return np.asarray(0.5 * rho * v2 * ballistic * span)


def _cw_position_from_velocity(n: Array, t: Array) -> Array:
    """Clohessy-Wiltshire block Phi_rv(t) (x radial, y along-track, z normal), shape (..., 3, 3).

    Position change at time t from an impulse dv at time 0 (Curtis eq. 7.53 / Vallado eq. 6-66).
    """
    nt = n * t
    s, c = np.sin(nt), np.cos(nt)
    zero = np.zeros_like(nt)
    row_x = np.stack([s / n, 2.0 * (1.0 - c) / n, zero], axis=-1)
    row_y = np.stack([-2.0 * (1.0 - c) / n, (4.0 * s - 3.0 * nt) / n, zero], axis=-1)
    row_z = np.stack([zero, zero, s / n], axis=-1)
    return np.stack([row_x, row_y, row_z], axis=-2)


def avoidance_dv_lower_bound(
    miss_m: ArrayLike,
    safe_m: ArrayLike,
    lead_time_s: ArrayLike,
    a: ArrayLike,
    mu: float = MU_EARTH,
) -> Array:
    """Smallest impulsive Delta-v [m/s] that can raise a miss from ``miss_m`` to ``safe_m``.

    Definition (linearised relative motion about a circular orbit of radius ``a``): an impulse
    dv applied ``lead_time_s`` before closest approach displaces the spacecraft at that time by
    Phi_rv(t) dv (Clohessy-Wiltshire). The new miss vector is the old one plus (the encounter-
    plane projection of) that displacement, so by the triangle inequality the miss can grow by at
    most |Phi_rv dv| <= sigma_max(Phi_rv) |dv|. Hence

        dv >= max(0, safe_m - miss_m) / sigma_max(Phi_rv(lead_time_s)),

    a bound valid for any burn direction and any encounter geometry (the best direction is
    nearly along-track for lead times beyond a quarter orbit, where the 3 t drift dominates).
    It ignores the debris' own uncertainty and the finite burn duration, so real manoeuvres need
    more. Batched over all arguments; zero when the miss is already safe.
    """
    miss = _finite("miss_m", miss_m)
    if np.any(miss < 0):
        raise ValueError(f"miss_m: must be >= 0 m, got {np.min(miss)}")
    safe = _positive("safe_m", safe_m)
    lead = _positive("lead_time_s", lead_time_s)
    aa = _positive("a", a)
    n = np.sqrt(mu / aa**3)
    n_b, lead_b = np.broadcast_arrays(n, lead)
    sigma_max = np.linalg.svd(_cw_position_from_velocity(n_b, lead_b), compute_uv=False)[..., 0]
    return np.asarray(np.maximum(safe - miss, 0.0) / sigma_max)
