"""Classical orbital elements, anomalies, Kepler's equation and J2 mean elements. Batched.

Element vectors are ``(..., 6)`` = a [m], ecc [-], inc [rad], raan [rad], argp [rad], nu [rad]
(Curtis 2014, algorithms 4.2 and 4.5). Angles are wrapped to [0, 2 pi) except inc in [0, pi].

Conventions where the classical set is singular (Vallado 2013, sec. 2.5):

* circular (ecc < ``ECC_CIRCULAR``): argp = 0 and nu is the argument of latitude u, measured from
  the ascending node;
* equatorial (inc < ``INC_EQUATORIAL`` or pi - inc < ``INC_EQUATORIAL``): raan = 0 and argp is the
  longitude of periapsis, measured from the ECI x axis;
* circular and equatorial: raan = argp = 0 and nu is the true longitude.

``coe_to_rv`` honours the same conventions, so round trips are exact up to rounding.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hybridorbit.astro.constants import J2_EARTH, MU_EARTH, R_EARTH
from hybridorbit.astro.validation import as_vectors, check_positive
from hybridorbit.astro.vectors import cross

Array = NDArray[np.float64]

ECC_CIRCULAR: float = 1e-11
"""Below this eccentricity the orbit is treated as circular (argp := 0)."""

INC_EQUATORIAL: float = 1e-11
"""Below this inclination [rad] (or this close to pi) the orbit is treated as equatorial."""

TWO_PI = 2.0 * np.pi


def _wrap(angle: Array) -> Array:
    return np.mod(angle, TWO_PI)


def rv_to_coe(r: ArrayLike, v: ArrayLike, mu: float = MU_EARTH) -> Array:
    """Classical elements from ECI position and velocity (Curtis algorithm 4.2).

    Shapes: r (..., 3) m, v (..., 3) m/s -> (..., 6) = a, ecc, inc, raan, argp, nu (SI, rad).
    Hyperbolic orbits give a < 0. Raises ValueError for non-finite input or r x v = 0.
    """
    r = as_vectors("r", r, 3)
    v = as_vectors("v", v, 3)
    r_norm = np.linalg.norm(r, axis=-1)
    check_positive("|r|", r_norm)
    h = cross(r, v)
    h_norm = np.linalg.norm(h, axis=-1)
    check_positive("|r x v| (rectilinear orbits have no elements)", h_norm)

    v2 = np.einsum("...i,...i->...", v, v)
    rv = np.einsum("...i,...i->...", r, v)
    e_vec = ((v2 - mu / r_norm)[..., None] * r - rv[..., None] * v) / mu
    ecc = np.linalg.norm(e_vec, axis=-1)
    energy = 0.5 * v2 - mu / r_norm
    a = -mu / (2.0 * energy)

    inc = np.arccos(np.clip(h[..., 2] / h_norm, -1.0, 1.0))
    z_hat = np.broadcast_to(np.array([0.0, 0.0, 1.0]), h.shape)
    node = cross(z_hat, h)
    node_norm = np.linalg.norm(node, axis=-1)
    equatorial = (inc < INC_EQUATORIAL) | (np.pi - inc < INC_EQUATORIAL)
    circular = ecc < ECC_CIRCULAR

    # Reference direction in the orbit plane from which argp (or u, or true longitude) is measured:
    # the ascending node, or the x axis for equatorial orbits.
    x_hat = np.broadcast_to(np.array([1.0, 0.0, 0.0]), h.shape)
    node_hat = np.where(
        equatorial[..., None], x_hat, node / np.where(node_norm > 0, node_norm, 1.0)[..., None]
    )
    raan = np.where(equatorial, 0.0, _wrap(np.arctan2(node[..., 1], node[..., 0])))

    h_hat = h / h_norm[..., None]

    # Signed in-plane angle from node_hat to a vector w: atan2((node x w).h_hat, node.w).
    def signed_angle(w: Array) -> Array:
        s = np.einsum("...i,...i->...", cross(node_hat, w), h_hat)
        c = np.einsum("...i,...i->...", node_hat, w)
        return _wrap(np.arctan2(s, c))

    argp = np.where(circular, 0.0, signed_angle(e_vec))
    # Position angle from the reference direction: u (or true longitude); nu = that - argp.
    arg_lat = signed_angle(r)
    nu = _wrap(arg_lat - argp)
    return np.stack([a, ecc, inc, raan, argp, nu], axis=-1)


def coe_to_rv(coe: ArrayLike, mu: float = MU_EARTH) -> tuple[Array, Array]:
    """ECI position and velocity from classical elements (Curtis algorithm 4.5).

    Shapes: coe (..., 6) = a m, ecc, inc, raan, argp, nu rad -> r (..., 3) m, v (..., 3) m/s.
    Raises ValueError for ecc < 0, a <= 0 on an elliptic orbit, or non-finite input.
    """
    coe = as_vectors("coe", coe, 6)
    a, ecc, inc, raan, argp, nu = np.moveaxis(coe, -1, 0)
    if np.any(ecc < 0):
        raise ValueError(f"ecc: must be >= 0, got {np.min(ecc)}")
    elliptic = ecc < 1.0
    if np.any(elliptic & (a <= 0)):
        raise ValueError(f"a: must be > 0 for ecc < 1, got {np.min(a)}")
    p = a * (1.0 - ecc**2)
    check_positive("semi-latus rectum a(1 - e^2)", p)

    r_pf = (p / (1.0 + ecc * np.cos(nu)))[..., None] * np.stack(
        [np.cos(nu), np.sin(nu), np.zeros_like(nu)], axis=-1
    )
    v_pf = np.sqrt(mu / p)[..., None] * np.stack(
        [-np.sin(nu), ecc + np.cos(nu), np.zeros_like(nu)], axis=-1
    )
    rot = _perifocal_to_eci(raan, inc, argp)
    r = np.einsum("...ij,...j->...i", rot, r_pf)
    v = np.einsum("...ij,...j->...i", rot, v_pf)
    return r, v


def _perifocal_to_eci(raan: Array, inc: Array, argp: Array) -> Array:
    """3-1-3 rotation Q = R3(-raan) R1(-inc) R3(-argp) (Curtis eq. 4.49), shape (..., 3, 3)."""
    cO, sO = np.cos(raan), np.sin(raan)
    ci, si = np.cos(inc), np.sin(inc)
    cw, sw = np.cos(argp), np.sin(argp)
    row0 = np.stack([cO * cw - sO * sw * ci, -cO * sw - sO * cw * ci, sO * si], axis=-1)
    row1 = np.stack([sO * cw + cO * sw * ci, -sO * sw + cO * cw * ci, -cO * si], axis=-1)
    row2 = np.stack([sw * si, cw * si, ci], axis=-1)
    return np.stack([row0, row1, row2], axis=-2)


def solve_kepler(mean_anomaly: ArrayLike, ecc: ArrayLike, tol: float = 1e-14) -> Array:
    """Eccentric anomaly E from M = E - e sin E (elliptic), Newton with a safe start.

    Starting guess E0 = M + e sin M (Vallado algorithm 2) converges for all e < 1 within a few
    iterations; a fixed cap of 50 keeps it a vectorised loop over iterations, not over the batch.
    """
    m = np.asarray(mean_anomaly, dtype=np.float64)
    e = np.asarray(ecc, dtype=np.float64)
    if np.any((e < 0) | (e >= 1)):
        raise ValueError(f"ecc: solve_kepler needs 0 <= ecc < 1, got {e}")
    m = np.mod(m, TWO_PI)
    big_e = np.where(e > 0.8, np.pi * np.ones_like(m), m + e * np.sin(m))
    for _ in range(50):
        f = big_e - e * np.sin(big_e) - m
        step = f / (1.0 - e * np.cos(big_e))
        big_e = big_e - step
        if np.all(np.abs(step) < tol):
            break
    return np.asarray(big_e)


def true_to_eccentric(nu: ArrayLike, ecc: ArrayLike) -> Array:
    """E from nu (Curtis eq. 3.13b), wrapped to [0, 2 pi)."""
    nu = np.asarray(nu, dtype=np.float64)
    e = np.asarray(ecc, dtype=np.float64)
    return _wrap(2.0 * np.arctan2(np.sqrt(1 - e) * np.sin(nu / 2), np.sqrt(1 + e) * np.cos(nu / 2)))


def eccentric_to_true(big_e: ArrayLike, ecc: ArrayLike) -> Array:
    """nu from E (Curtis eq. 3.13a), wrapped to [0, 2 pi)."""
    big_e = np.asarray(big_e, dtype=np.float64)
    e = np.asarray(ecc, dtype=np.float64)
    return _wrap(
        2.0 * np.arctan2(np.sqrt(1 + e) * np.sin(big_e / 2), np.sqrt(1 - e) * np.cos(big_e / 2))
    )


def eccentric_to_mean(big_e: ArrayLike, ecc: ArrayLike) -> Array:
    """M = E - e sin E (Kepler's equation), wrapped to [0, 2 pi)."""
    big_e = np.asarray(big_e, dtype=np.float64)
    return _wrap(big_e - np.asarray(ecc) * np.sin(big_e))


def mean_to_true(mean_anomaly: ArrayLike, ecc: ArrayLike) -> Array:
    """nu from M through Kepler's equation."""
    return eccentric_to_true(solve_kepler(mean_anomaly, ecc), ecc)


def true_to_mean(nu: ArrayLike, ecc: ArrayLike) -> Array:
    """M from nu."""
    return eccentric_to_mean(true_to_eccentric(nu, ecc), ecc)


def mean_elements(
    r: ArrayLike,
    v: ArrayLike,
    mu: float = MU_EARTH,
    j2: float = J2_EARTH,
    r_body: float = R_EARTH,
) -> Array:
    """First-order J2 mean elements of a near-circular orbit, from an osculating state.

    Returns (..., 6) = a [m], ex = e cos(argp), ey = e sin(argp), inc [rad], raan [rad],
    u [rad] (the osculating argument of latitude, kept as a phase only).

    Why: under J2 the osculating a of a circular 500 km, 98 deg orbit swings ~19 km twice per orbit;
    tolerances and rewards need the orbit-averaged (mean) values. The short-period
    terms are the first-order J2 solution of Gauss's variational equations about a circular
    reference (Kozai 1959 for a and i; the e-vector terms are those of Eckstein-Ustinov theory for
    e -> 0), with k = 3/2 J2 (R/a)^2, s = sin^2 i:

        da  = k a s cos 2u
        dex = k [(1 - 5/4 s) cos u + 7/12 s cos 3u]
        dey = k [(1 - 7/4 s) sin u + 7/12 s sin 3u]
        di  = k/4 sin 2i cos 2u
        draan = k/2 cos i sin 2u

    mean = osculating - d (evaluated at the osculating values; error O(J2^2 + J2 e)). Valid for
    e << 1 (LEO station keeping and transfers between near-circular orbits).
    """
    r = as_vectors("r", r, 3)
    v = as_vectors("v", v, 3)
    coe = rv_to_coe(r, v, mu)
    a, ecc, inc, raan, argp, nu = np.moveaxis(coe, -1, 0)
    u = argp + nu
    ex = ecc * np.cos(argp)
    ey = ecc * np.sin(argp)
    k = 1.5 * j2 * (r_body / a) ** 2
    s = np.sin(inc) ** 2
    a_mean = a - k * a * s * np.cos(2 * u)
    ex_mean = ex - k * ((1 - 1.25 * s) * np.cos(u) + (7.0 / 12.0) * s * np.cos(3 * u))
    ey_mean = ey - k * ((1 - 1.75 * s) * np.sin(u) + (7.0 / 12.0) * s * np.sin(3 * u))
    inc_mean = inc - 0.25 * k * np.sin(2 * inc) * np.cos(2 * u)
    raan_mean = _wrap(raan - 0.5 * k * np.cos(inc) * np.sin(2 * u))
    return np.stack([a_mean, ex_mean, ey_mean, inc_mean, raan_mean, _wrap(u)], axis=-1)


def raan_rate_j2(
    a: ArrayLike,
    ecc: ArrayLike,
    inc: ArrayLike,
    mu: float = MU_EARTH,
    j2: float = J2_EARTH,
    r_body: float = R_EARTH,
) -> Array:
    """Secular RAAN rate [rad/s] under J2: -3/2 n J2 (R/p)^2 cos i (Vallado eq. 9-41)."""
    a = np.asarray(a, dtype=np.float64)
    e = np.asarray(ecc, dtype=np.float64)
    p = a * (1 - e**2)
    n = np.sqrt(mu / a**3)
    return np.asarray(-1.5 * n * j2 * (r_body / p) ** 2 * np.cos(inc))


def sun_synchronous_inclination(
    a: float, ecc: float = 0.0, mu: float = MU_EARTH, j2: float = J2_EARTH, r_body: float = R_EARTH
) -> float:
    """Inclination [rad] whose J2 RAAN drift matches the Sun (360 deg per 365.2422 d)."""
    sun_rate = TWO_PI / (365.2422 * 86400.0)
    p = a * (1 - ecc**2)
    n = np.sqrt(mu / a**3)
    cos_i = -sun_rate / (1.5 * n * j2 * (r_body / p) ** 2)
    if abs(cos_i) > 1:
        raise ValueError(f"a: no sun-synchronous inclination exists for a = {a} m")
    return float(np.arccos(cos_i))


def mean_to_rv(
    mean: ArrayLike,
    mu: float = MU_EARTH,
    j2: float = J2_EARTH,
    r_body: float = R_EARTH,
    iterations: int = 3,
) -> tuple[Array, Array]:
    """ECI state whose ``mean_elements`` equal ``mean`` (..., 6) = a, ex, ey, inc, raan, u.

    Inverts `mean_elements` by fixed-point iteration on the osculating set (each pass removes the
    O(J2^2) residual of adding the short-period terms at the mean values). Near-circular only.
    """
    target = as_vectors("mean", mean, 6)
    osc = target.copy()
    for _ in range(iterations + 1):
        r, v = _nonsingular_to_rv(osc, mu)
        residual = target - mean_elements(r, v, mu, j2, r_body)
        residual[..., 4:] = (residual[..., 4:] + np.pi) % TWO_PI - np.pi
        osc = osc + residual
    return _nonsingular_to_rv(osc, mu)


def _nonsingular_to_rv(ns: Array, mu: float) -> tuple[Array, Array]:
    """(a, ex, ey, inc, raan, u) -> r, v through the classical set."""
    a, ex, ey, inc, raan, u = np.moveaxis(ns, -1, 0)
    ecc = np.hypot(ex, ey)
    argp = np.where(ecc > 0, np.arctan2(ey, ex), 0.0)
    coe = np.stack([a, ecc, inc, raan, _wrap(argp), _wrap(u - argp)], axis=-1)
    return coe_to_rv(coe, mu)
