"""Lambert's problem: Izzo's algorithm, zero and multi-revolution, scalar and batched.

Given two position vectors and a time of flight, find the two-body (Keplerian) arc that joins
them: the velocities at departure and arrival.

Method: Izzo, D. (2015), "Revisiting Lambert's problem", Celest. Mech. Dyn. Astron. 121, 1-15
(cited below as "Izzo"). The unknown is the Lancaster-Blanchard variable x; the time-of-flight
equation T(x) (Izzo eq. 18, with the Battin hypergeometric series eq. 20 near the parabola) is
solved by Householder's fourth-order iteration (Izzo sec. 3.3, derivatives eq. 22) from Izzo's
initial guesses (eq. 30, with the corrected middle branch, and eq. 31 for multi-revolution).
This is an independent implementation from the paper; no code of other solvers is used.

Conventions
-----------
- SI units: metres, seconds, m^3/s^2.
- ``prograde=True`` means the transfer's angular momentum has a non-negative z component (ECI);
  for orbits with inclination above 90 deg (the project's 98 deg sun-synchronous orbits) the
  physical direction of motion is *retrograde* in this sense, so pass ``h_ref`` (for instance
  the current orbit's angular momentum) instead: the transfer then moves in the sense whose
  angular momentum has a positive component along ``h_ref``, whatever the inclination.
- ``low_path`` picks between the two multi-revolution solutions: ``True`` returns the one with
  the larger x (Izzo's "right" branch, x > x(T_min)), ``False`` the smaller x. This matches
  poliastro/lamberthub's naming.

Behaviour near 180 degrees
--------------------------
The transfer plane is spanned by r1 and r2. Izzo's lambda (eq. in sec. 2) and the velocity
reconstruction are evaluated here in forms that stay accurate as the transfer angle theta
approaches 180 deg (lambda from cos(theta/2) = |u1 + u2| / 2, sigma from |u1 - u2|, never
sqrt(1 - c/s) or sqrt(1 - rho^2), which lose half the digits there). What remains is physics:
the plane normal u1 x u2 / |u1 x u2| is fixed only to about eps / sin(theta), so the returned
velocities rotate about r1 by that angle, and the problem itself is that ill-conditioned (a
metre of change in r2 tilts the plane by 1 / (r sin theta) radians). When
``|u1 x u2| < COLLINEAR_TOL`` the plane is taken as undefined: with ``h_ref`` given at exactly
theta = 180 deg the plane normal is h_ref's component perpendicular to r1 (the classic Hohmann
case); otherwise a ValueError. Collinear vectors pointing the same way (theta = 0 or 360 deg)
have no conic through them in this formulation and always raise.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import hyp2f1

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.astro.vectors import cross

__all__ = [
    "COLLINEAR_TOL",
    "MAX_ITER",
    "solve_lambert",
    "solve_lambert_batch",
]

COLLINEAR_TOL: float = 1e-10
"""Below this |u1 x u2| (sine of the transfer angle) the transfer plane counts as undefined."""

MAX_ITER: int = 35
"""Iteration cap for the Householder and Halley iterations (Izzo reports 2-4 typical)."""

_XTOL: float = 1e-13
"""Stop when |dx| < _XTOL * (1 + |x|): the step after that is below machine precision."""

# Izzo eq. 20 window: the Battin series replaces eq. 18 for M = 0 near the parabola x = 1,
# where eq. 18 divides 0 by 0.
_SERIES_LO: float = math.sqrt(0.6)
_SERIES_HI: float = math.sqrt(1.4)


# ---------------------------------------------------------------------------------------------
# Scalar kernel (pure Python floats: fastest for one solve)
# ---------------------------------------------------------------------------------------------


def _tof(x: float, lam: float, revs: int) -> float:
    """Non-dimensional time of flight T(x) (Izzo eq. 18, eq. 20 near the parabola)."""
    one_x2 = 1.0 - x * x
    y = math.sqrt(1.0 - lam * lam * one_x2)
    if revs == 0 and _SERIES_LO < x < _SERIES_HI:
        eta = y - lam * x
        s1 = 0.5 * (1.0 - lam - x * eta)
        q = 4.0 / 3.0 * float(hyp2f1(3.0, 1.0, 2.5, s1))
        return 0.5 * (eta**3 * q + 4.0 * lam * eta)
    if x < 1.0:
        # Elliptic: psi from eq. 17 (cos psi = x y + lam (1 - x^2)).
        psi = math.acos(max(-1.0, min(1.0, x * y + lam * one_x2)))
        return ((psi + revs * math.pi) / math.sqrt(one_x2) - x + lam * y) / one_x2
    # Hyperbolic: sinh psi = (y - x lam) sqrt(x^2 - 1).
    psi = math.asinh((y - x * lam) * math.sqrt(-one_x2))
    return (psi / math.sqrt(-one_x2) - x + lam * y) / one_x2


def _tof_derivs(x: Any, t: Any, lam: Any, y: Any) -> tuple[Any, Any, Any]:
    """dT/dx, d2T/dx2, d3T/dx3 at (x, T) (Izzo eq. 22), y = sqrt(1 - lam^2 (1 - x^2)).

    Plain arithmetic: floats (scalar path) or arrays (batched path).
    """
    one_x2 = 1.0 - x * x
    lam2 = lam * lam
    lam3 = lam2 * lam
    d1 = (3.0 * t * x - 2.0 + 2.0 * lam3 * x / y) / one_x2
    d2 = (3.0 * t + 5.0 * x * d1 + 2.0 * (1.0 - lam2) * lam3 / y**3) / one_x2
    d3 = (7.0 * x * d2 + 8.0 * d1 - 6.0 * (1.0 - lam2) * lam2 * lam3 * x / y**5) / one_x2
    return d1, d2, d3


def _y(x: float, lam: float) -> float:
    """y = sqrt(1 - lam^2 (1 - x^2)) (Izzo eq. 12)."""
    return math.sqrt(1.0 - lam * lam * (1.0 - x * x))


def _householder(x: float, t_target: float, lam: float, revs: int) -> tuple[float, bool]:
    """Solve T(x) = t_target by Householder's quartic iteration (Izzo sec. 3.3)."""
    for _ in range(MAX_ITER):
        t = _tof(x, lam, revs)
        f = t - t_target
        d1, d2, d3 = _tof_derivs(x, t, lam, _y(x, lam))
        den = d1 * (d1 * d1 - f * d2) + d3 * f * f / 6.0
        if den == 0.0 or not math.isfinite(den):
            return x, False
        step = f * (d1 * d1 - 0.5 * f * d2) / den
        x_new = x - step
        if not math.isfinite(x_new) or x_new <= -1.0:
            return x, False
        if abs(step) < _XTOL * (1.0 + abs(x_new)):
            return x_new, True
        x = x_new
    return x, False


def _x_tmin(lam: float, revs: int) -> tuple[float, float]:
    """Location and value of the minimum of T(x) for ``revs`` >= 1 (Halley on dT/dx = 0)."""
    x = 0.1  # Izzo: start right of 0 to stay clear of lam = -1 trouble
    for _ in range(MAX_ITER):
        t = _tof(x, lam, revs)
        d1, d2, d3 = _tof_derivs(x, t, lam, _y(x, lam))
        den = 2.0 * d2 * d2 - d1 * d3
        if den == 0.0:
            break
        step = 2.0 * d1 * d2 / den
        x_new = min(max(x - step, -1.0 + 1e-12), 1.0 - 1e-12)
        if abs(x_new - x) < _XTOL:
            x = x_new
            break
        x = x_new
    return x, _tof(x, lam, revs)


def _bisect(t_target: float, lam: float, revs: int, lo: float, hi: float) -> float:
    """Bracketed fallback: T(x) - t_target changes sign on [lo, hi] (T monotone there)."""
    f_lo = _tof(lo, lam, revs) - t_target
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        f_mid = _tof(mid, lam, revs) - t_target
        if (f_mid > 0.0) == (f_lo > 0.0):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
        if hi - lo < 1e-15 * (1.0 + abs(mid)):
            break
    return 0.5 * (lo + hi)


def _initial_guess(t: float, lam: float, revs: int, low_path: bool) -> float:
    """Izzo eq. 30 (M = 0) and eq. 31 (M >= 1)."""
    if revs == 0:
        t00 = math.acos(lam) + lam * math.sqrt(1.0 - lam * lam)  # eq. 19, T(x = 0)
        t1 = 2.0 / 3.0 * (1.0 - lam**3)  # eq. 21, parabolic T(x = 1)
        if t >= t00:
            return (t00 / t) ** (2.0 / 3.0) - 1.0
        if t < t1:
            return 2.5 * t1 / t * (t1 - t) / (1.0 - lam**5) + 1.0
        # Middle branch: the printed eq. 30 is wrong; this interpolates log-linearly between
        # x = 0 at T00 and x = 1 at T1 (poliastro issue 1362, erratum to Izzo 2015).
        return math.exp(math.log(2.0) * math.log(t / t00) / math.log(t1 / t00)) - 1.0
    a = ((revs * math.pi + math.pi) / (8.0 * t)) ** (2.0 / 3.0)
    b = ((8.0 * t) / (revs * math.pi)) ** (2.0 / 3.0)
    x_left = (a - 1.0) / (a + 1.0)
    x_right = (b - 1.0) / (b + 1.0)
    return max(x_left, x_right) if low_path else min(x_left, x_right)


def _max_revs(t: float, lam: float) -> int:
    """Largest revolution count with a solution for non-dimensional time T."""
    m = int(t // math.pi)
    while m > 0:
        if t >= math.acos(lam) + lam * math.sqrt(1.0 - lam * lam) + m * math.pi:
            return m
        if t >= _x_tmin(lam, m)[1]:
            return m
        m -= 1
    return 0


def _check_vec(name: str, r: NDArray[np.float64]) -> float:
    if r.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError(f"{name}={r.tolist()} must be finite")
    n = float(np.linalg.norm(r))
    if n == 0.0:
        raise ValueError(f"{name}={r.tolist()} must be non-zero (|{name}| > 0 m)")
    return n


def _geometry(
    r1: NDArray[np.float64],
    r2: NDArray[np.float64],
    r1n: float,
    r2n: float,
    prograde: bool,
    h_ref: NDArray[np.float64] | None,
) -> tuple[float, float, float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Chord, semi-perimeter, signed lambda and the radial/transverse unit vectors."""
    u1 = r1 / r1n
    u2 = r2 / r2n
    c = float(np.linalg.norm(r2 - r1))
    s = 0.5 * (r1n + r2n + c)
    h = cross(u1, u2)
    hn = float(np.linalg.norm(h))
    cos_half = 0.5 * float(np.linalg.norm(u1 + u2))  # |cos(theta/2)|, accurate near 180 deg
    if hn < COLLINEAR_TOL:
        if cos_half > 0.5:
            raise ValueError(
                f"r1 and r2 are collinear and point the same way (transfer angle 0 or 360 deg, "
                f"|u1 x u2|={hn:.3g} < COLLINEAR_TOL={COLLINEAR_TOL}): no transfer plane; "
                "the transfer angle must be in (0, 360) deg"
            )
        if h_ref is None:
            raise ValueError(
                f"r1 and r2 are collinear and opposite (transfer angle 180 deg, "
                f"|u1 x u2|={hn:.3g} < COLLINEAR_TOL={COLLINEAR_TOL}): the transfer plane is "
                "undefined; pass h_ref (a vector not parallel to r1, e.g. the orbit's angular "
                "momentum) to choose it"
            )
        ih = h_ref - float(np.dot(h_ref, u1)) * u1
        ihn = float(np.linalg.norm(ih))
        if ihn < COLLINEAR_TOL * float(np.linalg.norm(h_ref)) or ihn == 0.0:
            raise ValueError(f"h_ref={h_ref.tolist()} must not be parallel to r1")
        ih = ih / ihn
        lam = math.sqrt(r1n * r2n) * cos_half / s  # = 0 up to rounding at 180 deg
        long_way = False
    else:
        ih = h / hn
        lam = math.sqrt(r1n * r2n) * cos_half / s  # Izzo sec. 2: lam = sqrt(r1 r2) cos(th/2) / s
        if h_ref is not None:
            long_way = float(np.dot(ih, h_ref)) < 0.0
        else:
            long_way = (ih[2] < 0.0) if prograde else (ih[2] >= 0.0)
        if long_way:
            ih = -ih
            lam = -lam
    lam = min(1.0, max(-1.0, lam))
    it1 = cross(ih, u1)
    it2 = cross(ih, u2)
    return c, s, lam, u1, it1, it2


def solve_lambert(
    r1: ArrayLike,
    r2: ArrayLike,
    tof: float,
    mu: float = MU_EARTH,
    revs: int = 0,
    prograde: bool = True,
    low_path: bool = True,
    h_ref: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Velocities of the Keplerian arc from r1 to r2 in time ``tof`` (Izzo 2015).

    Shapes: r1 (3,) m, r2 (3,) m, tof s, mu m^3/s^2 -> v1 (3,) m/s, v2 (3,) m/s.

    :param r1: departure position [m].
    :param r2: arrival position [m].
    :param tof: time of flight [s], > 0.
    :param mu: gravitational parameter [m^3/s^2], > 0.
    :param revs: number of complete revolutions, >= 0 and at most what ``tof`` allows.
    :param prograde: transfer with angular momentum z >= 0 (ignored when ``h_ref`` is given).
    :param low_path: for ``revs`` >= 1, the larger-x (True) or smaller-x (False) solution.
    :param h_ref: optional reference direction for the angular momentum (3,): the transfer
        moves in the sense with positive angular momentum along it; it also fixes the plane at
        exactly 180 deg. Use the current orbit's r x v for orbits inclined beyond 90 deg.
    :returns: ``(v1, v2)`` [m/s].
    :raises ValueError: on bad input (naming the field and the allowed range), degenerate
        geometry, or a ``revs`` that ``tof`` cannot reach.
    """
    r1a, r2a, r1n, r2n, tof, mu, revs, h_arr = _checked_inputs(r1, r2, tof, mu, revs, h_ref)
    c, s, lam, u1, it1, it2 = _geometry(r1a, r2a, r1n, r2n, prograde, h_arr)
    u2 = r2a / r2n
    if abs(lam) >= 1.0:
        raise ValueError("degenerate geometry: |lambda| = 1 (r1 or r2 negligible against chord)")
    t = math.sqrt(2.0 * mu / s**3) * tof  # Izzo eq. 9 non-dimensional time
    x = _solve_x(t, lam, revs, low_path, tof, 1.0 / math.sqrt(2.0 * mu / s**3))
    # sigma = sqrt(1 - rho^2) = 2 sqrt(r1 r2) sin(theta/2) / c, accurate for any angle
    sigma = math.sqrt(r1n * r2n) * float(np.linalg.norm(u1 - u2)) / c
    gamma = math.sqrt(0.5 * mu * s)
    vr1, vr2, vt = _speeds(gamma, (r1n - r2n) / c, sigma, r1n, r2n, lam, x, _y(x, lam))
    v1 = vr1 * u1 + (vt / r1n) * it1
    v2 = vr2 * u2 + (vt / r2n) * it2
    return v1, v2


def _checked_inputs(
    r1: ArrayLike, r2: ArrayLike, tof: float, mu: float, revs: int, h_ref: ArrayLike | None
) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float, float, float, int, Any]:
    """r1, r2 (3,) [m] with their norms, tof [s], mu [m^3/s^2], revs and h_ref (3,) or None.

    ValueError naming the field and the allowed range.
    """
    r1a = np.asarray(r1, dtype=np.float64)
    r2a = np.asarray(r2, dtype=np.float64)
    r1n = _check_vec("r1", r1a)
    r2n = _check_vec("r2", r2a)
    tof = float(tof)
    mu = float(mu)
    if not math.isfinite(tof) or tof <= 0.0:
        raise ValueError(f"tof={tof} s must be finite and > 0")
    if not math.isfinite(mu) or mu <= 0.0:
        raise ValueError(f"mu={mu} m^3/s^2 must be finite and > 0")
    if int(revs) != revs or revs < 0:
        raise ValueError(f"revs={revs} must be an integer >= 0")
    if np.array_equal(r1a, r2a):
        raise ValueError("r1 == r2: the positions must differ (transfer angle in (0, 360) deg)")
    h_arr = None
    if h_ref is not None:
        h_arr = np.asarray(h_ref, dtype=np.float64)
        _check_vec("h_ref", h_arr)
    return r1a, r2a, r1n, r2n, tof, mu, int(revs), h_arr


def _solve_x(
    t: float, lam: float, revs: int, low_path: bool, tof: float, time_unit_s: float
) -> float:
    """The root x of T(x) = t on the requested branch; ValueError if ``revs`` is infeasible.

    ``tof`` [s] and ``time_unit_s`` (non-dimensional time to seconds) are for the message.
    """
    x_min = -1.0
    if revs > 0:
        x_min, t_min = _x_tmin(lam, revs)
        if t < t_min:
            raise ValueError(
                f"revs={revs} has no solution for tof={tof} s: the minimum time of flight for "
                f"{revs} revolutions here is {t_min * time_unit_s:.6g} s; allowed revs for this "
                f"tof: 0..{_max_revs(t, lam)}"
            )
    x, ok = _householder(_initial_guess(t, lam, revs, low_path), t, lam, revs)
    if revs > 0:
        # Izzo's guesses can both fall into one basin when T is close to T_min: enforce the
        # requested branch with a bracket on the monotone side of x(T_min).
        on_branch = (x > x_min) if low_path else (x < x_min)
        if not ok or not on_branch:
            lo, hi = (x_min, 1.0 - 1e-15) if low_path else (-1.0 + 1e-15, x_min)
            x, _ = _householder(_bisect(t, lam, revs, lo, hi), t, lam, revs)
    elif not ok:
        # M = 0: T(x) decreases monotonically on (-1, inf); bracket and polish.
        hi = 1.0
        while _tof(hi, lam, 0) > t:
            hi = 2.0 * hi + 1.0
        x = _bisect(t, lam, 0, -1.0 + 1e-15, hi)
    return x


def _speeds(
    gamma: Any, rho: Any, sigma: Any, r1n: Any, r2n: Any, lam: Any, x: Any, y: Any
) -> tuple[Any, Any, Any]:
    """Radial speeds at r1 and r2 [m/s] and the transverse speed times radius [m^2/s] (Izzo
    Algorithm 1): gamma = sqrt(mu s / 2), rho = (r1 - r2) / c, sigma = sqrt(1 - rho^2).

    Plain arithmetic: floats (scalar path) or arrays (batched path).
    """
    vr1 = gamma * ((lam * y - x) - rho * (lam * y + x)) / r1n
    vr2 = -gamma * ((lam * y - x) + rho * (lam * y + x)) / r2n
    vt = gamma * sigma * (y + lam * x)
    return vr1, vr2, vt


# ---------------------------------------------------------------------------------------------
# Batched kernel (numpy, fixed iteration budget with masks)
# ---------------------------------------------------------------------------------------------


def _tof_v(x: NDArray, lam: NDArray, revs: NDArray) -> NDArray:
    """Vectorised T(x) (Izzo eq. 18 / eq. 20)."""
    one_x2 = 1.0 - x * x
    y = np.sqrt(np.maximum(1.0 - lam * lam * one_x2, 0.0))
    series = (revs == 0) & (x > _SERIES_LO) & (x < _SERIES_HI)
    out = np.empty_like(x)
    if np.any(series):
        xs, ls, ys = x[series], lam[series], y[series]
        eta = ys - ls * xs
        s1 = 0.5 * (1.0 - ls - xs * eta)
        q = 4.0 / 3.0 * hyp2f1(3.0, 1.0, 2.5, s1)
        out[series] = 0.5 * (eta**3 * q + 4.0 * ls * eta)
    rest = ~series
    if np.any(rest):
        xr, lr, yr, o = x[rest], lam[rest], y[rest], one_x2[rest]
        ell = xr < 1.0
        sq = np.sqrt(np.abs(o))
        psi = np.where(
            ell,
            np.arccos(np.clip(xr * yr + lr * o, -1.0, 1.0)),
            np.arcsinh((yr - xr * lr) * sq),
        )
        out[rest] = ((psi + revs[rest] * np.pi) / sq - xr + lr * yr) / o
    return out


def _y_v(x: NDArray, lam: NDArray) -> NDArray:
    """y = sqrt(1 - lam^2 (1 - x^2)) (Izzo eq. 12), clipped at 0 against rounding."""
    return np.sqrt(np.maximum(1.0 - lam * lam * (1.0 - x * x), 0.0))


def _householder_v(
    x: NDArray, t_target: NDArray, lam: NDArray, revs: NDArray, active: NDArray
) -> tuple[NDArray, NDArray]:
    """Masked Householder iteration; returns x and a converged flag per element."""
    x = x.copy()
    done = ~active
    conv = np.zeros(x.shape, dtype=bool)
    for _ in range(MAX_ITER):
        idx = np.flatnonzero(~done)
        if idx.size == 0:
            break
        xi, li, ti, mi = x[idx], lam[idx], t_target[idx], revs[idx]
        t = _tof_v(xi, li, mi)
        f = t - ti
        d1, d2, d3 = _tof_derivs(xi, t, li, _y_v(xi, li))
        den = d1 * (d1 * d1 - f * d2) + d3 * f * f / 6.0
        step = f * (d1 * d1 - 0.5 * f * d2) / den
        x_new = xi - step
        bad = ~np.isfinite(x_new) | (x_new <= -1.0)
        fin = np.abs(step) < _XTOL * (1.0 + np.abs(x_new))
        x[idx] = np.where(bad, xi, x_new)
        conv[idx] = fin & ~bad
        done[idx] = fin | bad
    return x, conv


def _x_tmin_v(lam: NDArray, revs: NDArray) -> tuple[NDArray, NDArray]:
    """Vectorised minimum of T(x) for revs >= 1 (Halley on dT/dx = 0)."""
    x = np.full(lam.shape, 0.1)
    done = np.zeros(lam.shape, dtype=bool)
    for _ in range(MAX_ITER):
        idx = np.flatnonzero(~done)
        if idx.size == 0:
            break
        xi, li = x[idx], lam[idx]
        t = _tof_v(xi, li, revs[idx])
        d1, d2, d3 = _tof_derivs(xi, t, li, _y_v(xi, li))
        x_new = np.clip(xi - 2.0 * d1 * d2 / (2.0 * d2 * d2 - d1 * d3), -1.0 + 1e-12, 1.0 - 1e-12)
        x_new = np.where(np.isfinite(x_new), x_new, xi)
        done[idx] = np.abs(x_new - xi) < _XTOL
        x[idx] = x_new
    return x, _tof_v(x, lam, revs)


def _initial_guess_v(t: NDArray, lam: NDArray, revs: NDArray, low_path: NDArray) -> NDArray:
    t00 = np.arccos(lam) + lam * np.sqrt(1.0 - lam * lam)
    t1 = 2.0 / 3.0 * (1.0 - lam**3)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        g_hi = (t00 / t) ** (2.0 / 3.0) - 1.0
        g_lo = 2.5 * t1 / t * (t1 - t) / (1.0 - lam**5) + 1.0
        g_mid = np.exp(np.log(2.0) * np.log(t / t00) / np.log(t1 / t00)) - 1.0
        x0 = np.where(t >= t00, g_hi, np.where(t < t1, g_lo, g_mid))
        m = np.maximum(revs, 1).astype(np.float64)
        a = ((m * np.pi + np.pi) / (8.0 * t)) ** (2.0 / 3.0)
        b = ((8.0 * t) / (m * np.pi)) ** (2.0 / 3.0)
        xl = (a - 1.0) / (a + 1.0)
        xr = (b - 1.0) / (b + 1.0)
        xm = np.where(low_path, np.maximum(xl, xr), np.minimum(xl, xr))
    return np.where(revs == 0, x0, xm)


def _bisect_v(t_target: NDArray, lam: NDArray, revs: NDArray, lo: NDArray, hi: NDArray) -> NDArray:
    f_lo = _tof_v(lo, lam, revs) - t_target
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        f_mid = _tof_v(mid, lam, revs) - t_target
        same = (f_mid > 0.0) == (f_lo > 0.0)
        lo = np.where(same, mid, lo)
        f_lo = np.where(same, f_mid, f_lo)
        hi = np.where(same, hi, mid)
    return 0.5 * (lo + hi)


def solve_lambert_batch(
    r1: ArrayLike,
    r2: ArrayLike,
    tof: ArrayLike,
    mu: float = MU_EARTH,
    revs: ArrayLike = 0,
    prograde: ArrayLike = True,
    low_path: ArrayLike = True,
    h_ref: ArrayLike | None = None,
    strict: bool = True,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Batched :func:`solve_lambert`: N problems at once, vectorised over the batch.

    Shapes: r1 (N, 3) m, r2 (N, 3) m, tof (N,) s; revs, prograde, low_path scalars or (N,);
    h_ref None, (3,) or (N, 3) -> v1 (N, 3) m/s, v2 (N, 3) m/s.

    Same algorithm and conventions as :func:`solve_lambert` (Izzo 2015), iterated with masks
    until every element has converged (at most ``MAX_ITER`` Householder steps; elements that
    stall fall back to a vectorised bisection on their monotone branch).

    :param strict: if True (default), any infeasible element (``revs`` too large for its
        ``tof``, collinear geometry, r1 == r2) raises ValueError naming its index; if False,
        those rows are NaN in both outputs and the rest are solved (for grid searches).
        Malformed input (shapes, non-finite values, tof <= 0, zero vectors, mu <= 0) always
        raises.
    """
    r1a, r2a, tofa, mu, revsa = _checked_inputs_v(r1, r2, tof, mu, revs)
    n = r1a.shape[0]
    prog = np.broadcast_to(np.asarray(prograde, dtype=bool), (n,))
    lowp = np.broadcast_to(np.asarray(low_path, dtype=bool), (n,))
    r1n, r2n, href = _norms_and_h_ref_v(r1a, r2a, h_ref)
    geo = _geometry_v(r1a, r2a, r1n, r2n, prog, href)
    t = np.sqrt(2.0 * mu / geo.s**3) * tofa
    x_tm, bad = _feasible_revs_v(geo, t, revsa, tofa, mu, strict)
    good = ~bad
    lam_g = np.where(good, geo.lam, 0.0)
    t_g = np.where(good, t, 1.0)
    x = _solve_x_v(t_g, lam_g, revsa, lowp, x_tm, good)
    v1, v2 = _velocities_v(geo, r1n, r2n, mu, lam_g, x)
    v1[bad] = np.nan
    v2[bad] = np.nan
    return v1, v2


def _velocities_v(
    geo: _GeometryV, r1n: NDArray, r2n: NDArray, mu: float, lam: NDArray, x: NDArray
) -> tuple[NDArray, NDArray]:
    """Departure and arrival velocities (N, 3) [m/s] from the roots x (Izzo Algorithm 1)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = (r1n - r2n) / geo.c
        # sigma = sqrt(1 - rho^2) = 2 sqrt(r1 r2) sin(theta/2) / c, accurate for any angle
        sigma = np.sqrt(r1n * r2n) * np.linalg.norm(geo.u1 - geo.u2, axis=1) / geo.c
    gamma = np.sqrt(0.5 * mu * geo.s)
    vr1, vr2, vt = _speeds(gamma, rho, sigma, r1n, r2n, lam, x, _y_v(x, lam))
    it1 = cross(geo.ih, geo.u1)
    it2 = cross(geo.ih, geo.u2)
    v1 = vr1[:, None] * geo.u1 + (vt / r1n)[:, None] * it1
    v2 = vr2[:, None] * geo.u2 + (vt / r2n)[:, None] * it2
    return v1, v2


def _checked_inputs_v(
    r1: ArrayLike, r2: ArrayLike, tof: ArrayLike, mu: float, revs: ArrayLike
) -> tuple[NDArray, NDArray, NDArray, float, NDArray]:
    """r1, r2 (N, 3) [m], tof (N,) [s], mu [m^3/s^2] and revs (N,); ValueError if malformed."""
    r1a = np.asarray(r1, dtype=np.float64)
    r2a = np.asarray(r2, dtype=np.float64)
    if r1a.ndim != 2 or r1a.shape[1] != 3:
        raise ValueError(f"r1 must have shape (N, 3), got {r1a.shape}")
    if r2a.shape != r1a.shape:
        raise ValueError(f"r2 must have the shape of r1 {r1a.shape}, got {r2a.shape}")
    n = r1a.shape[0]
    tofa = np.broadcast_to(np.asarray(tof, dtype=np.float64), (n,))
    mu = float(mu)
    if not math.isfinite(mu) or mu <= 0.0:
        raise ValueError(f"mu={mu} m^3/s^2 must be finite and > 0")
    for name, arr in (("r1", r1a), ("r2", r2a), ("tof", tofa)):
        if not np.all(np.isfinite(arr)):
            i = int(np.flatnonzero(~np.all(np.isfinite(arr.reshape(n, -1)), axis=1))[0])
            raise ValueError(f"{name}[{i}] must be finite")
    if np.any(tofa <= 0.0):
        i = int(np.flatnonzero(tofa <= 0.0)[0])
        raise ValueError(f"tof[{i}]={tofa[i]} s must be > 0")
    revs_raw = np.asarray(revs)
    if revs_raw.dtype.kind not in "iu" and not np.all(np.mod(revs_raw, 1) == 0):
        raise ValueError(f"revs must be integers >= 0, got {revs_raw}")
    revsa = np.broadcast_to(revs_raw.astype(np.int64), (n,))
    if np.any(revsa < 0):
        raise ValueError(f"revs must be >= 0, got min {int(revsa.min())}")
    return r1a, r2a, tofa, mu, revsa


def _norms_and_h_ref_v(
    r1a: NDArray, r2a: NDArray, h_ref: ArrayLike | None
) -> tuple[NDArray, NDArray, NDArray | None]:
    """|r1|, |r2| (N,) [m], non-zero, and h_ref as (N, 3) (finite, non-zero) or None."""
    r1n = np.linalg.norm(r1a, axis=1)
    r2n = np.linalg.norm(r2a, axis=1)
    for name, nrm in (("r1", r1n), ("r2", r2n)):
        if np.any(nrm == 0.0):
            raise ValueError(f"{name}[{int(np.flatnonzero(nrm == 0.0)[0])}] must be non-zero")
    if h_ref is None:
        return r1n, r2n, None
    href = np.broadcast_to(np.asarray(h_ref, dtype=np.float64), r1a.shape)
    if not np.all(np.isfinite(href)) or np.any(np.linalg.norm(href, axis=1) == 0.0):
        raise ValueError("h_ref must be finite and non-zero")
    return r1n, r2n, href


class _GeometryV(NamedTuple):
    """Per-problem transfer geometry of the batched path (same forms as ``_geometry``)."""

    u1: NDArray
    """Unit vector of r1 (N, 3)."""
    u2: NDArray
    """Unit vector of r2 (N, 3)."""
    c: NDArray
    """Chord |r2 - r1| (N,) [m]."""
    s: NDArray
    """Semi-perimeter (r1 + r2 + c) / 2 (N,) [m]."""
    hn: NDArray
    """|u1 x u2| (N,): the sine of the transfer angle."""
    ih: NDArray
    """Unit normal of the transfer plane in the direction of motion (N, 3)."""
    lam: NDArray
    """Izzo's signed lambda (N,)."""
    bad: NDArray
    """Degenerate geometry (collinear without a usable h_ref, or |lambda| = 1) (N,) bool."""


def _geometry_v(
    r1a: NDArray, r2a: NDArray, r1n: NDArray, r2n: NDArray, prog: NDArray, href: NDArray | None
) -> _GeometryV:
    """Chord, semi-perimeter, plane normal and lambda per problem, accurate near 180 deg."""
    u1 = r1a / r1n[:, None]
    u2 = r2a / r2n[:, None]
    c = np.linalg.norm(r2a - r1a, axis=1)
    s = 0.5 * (r1n + r2n + c)
    h = cross(u1, u2)
    hn = np.linalg.norm(h, axis=1)
    cos_half = 0.5 * np.linalg.norm(u1 + u2, axis=1)
    collinear = hn < COLLINEAR_TOL
    same_dir = collinear & (cos_half > 0.5)
    opposite = collinear & ~same_dir
    bad = same_dir.copy()
    with np.errstate(invalid="ignore", divide="ignore"):
        ih = h / hn[:, None]
    if href is not None:
        proj = href - np.sum(href * u1, axis=1)[:, None] * u1
        pn = np.linalg.norm(proj, axis=1)
        bad |= opposite & (pn < COLLINEAR_TOL * np.linalg.norm(href, axis=1))
        with np.errstate(invalid="ignore", divide="ignore"):
            ih = np.where(opposite[:, None], proj / pn[:, None], ih)
        long_way = ~collinear & (np.sum(ih * href, axis=1) < 0.0)
    else:
        bad |= opposite
        long_way = np.where(prog, ih[:, 2] < 0.0, ih[:, 2] >= 0.0) & ~collinear
    sign = np.where(long_way, -1.0, 1.0)
    lam = np.clip(sign * np.sqrt(r1n * r2n) * cos_half / s, -1.0, 1.0)
    bad |= np.abs(lam) >= 1.0
    return _GeometryV(u1, u2, c, s, hn, ih * sign[:, None], lam, bad)


def _feasible_revs_v(
    geo: _GeometryV, t: NDArray, revsa: NDArray, tofa: NDArray, mu: float, strict: bool
) -> tuple[NDArray, NDArray]:
    """x(T_min) per problem (-1 for M = 0) and the bad mask with infeasible ``revs`` added.

    With ``strict`` an infeasible ``revs`` or a degenerate geometry raises ValueError naming
    the element.
    """
    x_tm = np.full(t.shape, -1.0)
    bad = geo.bad.copy()
    multi = (revsa > 0) & ~bad
    if np.any(multi):
        idx = np.flatnonzero(multi)
        xt, tt = _x_tmin_v(geo.lam[idx], revsa[idx])
        x_tm[idx] = xt
        infeasible = t[idx] < tt
        bad[idx[infeasible]] = True
        if strict and np.any(infeasible):
            j = int(np.argmax(infeasible))
            i = int(idx[j])
            t_min_s = tt[j] / math.sqrt(2.0 * mu / geo.s[i] ** 3)
            raise ValueError(
                f"revs[{i}]={int(revsa[i])} has no solution for tof[{i}]={tofa[i]} s: the "
                f"minimum time of flight for that many revolutions is {t_min_s:.6g} s"
            )
    if strict and np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"element {i}: degenerate geometry (r1 and r2 collinear or equal, transfer angle "
            f"0/180/360 deg, |u1 x u2|={geo.hn[i]:.3g} < COLLINEAR_TOL={COLLINEAR_TOL}); pass "
            "h_ref for exact 180 deg transfers or use strict=False to get NaN rows"
        )
    return x_tm, bad


def _solve_x_v(
    t_g: NDArray, lam_g: NDArray, revsa: NDArray, lowp: NDArray, x_tm: NDArray, good: NDArray
) -> NDArray:
    """Roots x of T(x) = t per problem on the requested branch (Householder, then bisection
    on the monotone side for the elements that stalled or left their branch)."""
    x0 = _initial_guess_v(t_g, lam_g, revsa, lowp)
    x, conv = _householder_v(x0, t_g, lam_g, revsa, good)
    on_branch = np.where(revsa == 0, True, np.where(lowp, x > x_tm, x < x_tm))
    retry = good & (~conv | ~on_branch)
    if np.any(retry):
        idx = np.flatnonzero(retry)
        t_i, lam_i, revs_i = t_g[idx], lam_g[idx], revsa[idx]
        m0 = revs_i == 0
        hi0 = np.ones(idx.size)
        # M = 0: T decreases on (-1, inf); widen hi until it brackets the root.
        for _ in range(60):
            need = m0 & (_tof_v(hi0, lam_i, revs_i) > t_i)
            if not np.any(need):
                break
            hi0 = np.where(need, 2.0 * hi0 + 1.0, hi0)
        right = lowp[idx]
        lo = np.where(m0, -1.0 + 1e-15, np.where(right, x_tm[idx], -1.0 + 1e-15))
        hi = np.where(m0, hi0, np.where(right, 1.0 - 1e-15, x_tm[idx]))
        xb = _bisect_v(t_i, lam_i, revs_i, lo, hi)
        x[idx], _ = _householder_v(xb, t_i, lam_i, revs_i, np.ones(idx.size, bool))
    return x
