"""Two-body motion in equinoctial elements, with exact Jacobians, for the 3D-Nc method.

Elements E = (n, af, ag, chi, psi, lM): mean motion [rad/s], the eccentricity vector's
components on the equinoctial axes f, g, the tilt (chi, psi) = tan(i/2) (sin raan, cos raan)
and the mean longitude lM [rad] (Broucke & Cefola 1972; Vallado 2013 sec. 2.4, prograde
set). They are non-singular for circular and equatorial orbits, the state of most conjuncting
LEO objects, which is why Hall (2021) puts the Gaussian on them rather than on (r, v).

Two-body motion changes only lM (lM(t) = lM0 + n t), so propagation is one solve of the
equinoctial Kepler equation lM = F + ag cos F - af sin F. Jacobians dX(t)/dE0 come from
complex-step differentiation (Martins et al. 2003): every step is analytic, so the derivative
is exact to round-off with no step-size tuning.

The prograde set is singular at inclination 180 deg (chi, psi = tan(i/2) (...) diverge; an
exactly retrograde-equatorial state gives 0/0 = NaN) and ill-conditioned near it. Retrograde
conjunctions (several of Alfano's 2009 test cases) are therefore computed in a rotated inertial
frame (:func:`reorient_retrograde`, NASA CARA's ``RetrogradeReorientation``): Pc is invariant
under a rotation of the frame when states and covariances are rotated together (the Gaussians,
the hard-body sphere and two-body motion all are), so the rotation changes the conditioning
of the elements and nothing else. Events whose orbits are both below ``RETROGRADE_INCL_DEG``
are passed through untouched.

Shapes: batch-first, E (..., 6), X = (r, v) (..., 6) [m, m/s].
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import MU_EARTH

__all__ = [
    "RETROGRADE_INCL_DEG",
    "cartesian_to_equinoctial",
    "equinoctial_jacobian",
    "equinoctial_to_cartesian",
    "reorient_retrograde",
]

_CSTEP: float = 1e-30
_KEPLER_ITERS: int = 12
RETROGRADE_INCL_DEG: float = 150.0
"""An orbit inclined more than this [deg] is reoriented (tan(i/2) > 3.7: the tilt elements grow
as 1 / cos(i/2) and their Jacobian loses digits as i -> 180 deg). CARA reorients only within
1e-6 of 180 deg; a wider margin costs nothing, since the rotation leaves Pc unchanged, and no
event of the 27 shared CARA CDMs (all below 100 deg) reaches it."""


def _frame(chi: NDArray, psi: NDArray) -> tuple[NDArray, NDArray]:
    """Equinoctial unit vectors f, g (..., 3) from the tilt (chi, psi)."""
    d = 1.0 + chi * chi + psi * psi
    f = np.stack([1.0 - chi * chi + psi * psi, 2.0 * chi * psi, -2.0 * chi], axis=-1)
    g = np.stack([2.0 * chi * psi, 1.0 + chi * chi - psi * psi, 2.0 * psi], axis=-1)
    return f / d[..., None], g / d[..., None]


def equinoctial_to_cartesian(elements: NDArray, dt: NDArray | float = 0.0, mu: float = MU_EARTH):
    """State (r, v) (..., 6) [m, m/s] at ``dt`` [s] after the epoch of ``elements`` (..., 6).

    Works on complex input (for complex-step derivatives): Newton on the Kepler equation is
    analytic, started from F = lM.
    """
    e = np.asarray(elements)
    n, af, ag, chi, psi, lm0 = (e[..., k] for k in range(6))
    lm = lm0 + n * dt
    a = (mu / (n * n)) ** (1.0 / 3.0)
    big_f = lm
    for _ in range(_KEPLER_ITERS):
        c, s = np.cos(big_f), np.sin(big_f)
        big_f = big_f - (big_f + ag * c - af * s - lm) / (1.0 - ag * s - af * c)
    c, s = np.cos(big_f), np.sin(big_f)
    beta = 1.0 / (1.0 + np.sqrt(1.0 - af * af - ag * ag))
    x1 = a * ((1.0 - ag * ag * beta) * c + af * ag * beta * s - af)
    y1 = a * ((1.0 - af * af * beta) * s + af * ag * beta * c - ag)
    rmag = a * (1.0 - af * c - ag * s)
    k = n * a * a / rmag
    xd = k * (af * ag * beta * c - (1.0 - ag * ag * beta) * s)
    yd = k * ((1.0 - af * af * beta) * c - af * ag * beta * s)
    f, g = _frame(chi, psi)
    r = x1[..., None] * f + y1[..., None] * g
    v = xd[..., None] * f + yd[..., None] * g
    return np.concatenate([r, v], axis=-1)


def cartesian_to_equinoctial(state: NDArray, mu: float = MU_EARTH) -> NDArray[np.float64]:
    """Equinoctial elements (..., 6) of the bound orbit through ``state`` (..., 6) [m, m/s].

    Elements of an unbound or degenerate state (a <= 0, e >= 1, retrograde-equatorial) come
    back NaN; callers treat those as a failed expansion point, as Hall (2021) does.
    """
    x = np.asarray(state, dtype=np.float64)
    r, v = x[..., :3], x[..., 3:]
    rmag = np.linalg.norm(r, axis=-1)
    v2 = np.sum(v * v, axis=-1)
    h = np.cross(r, v)
    w = h / np.linalg.norm(h, axis=-1)[..., None]
    with np.errstate(divide="ignore", invalid="ignore"):
        chi = w[..., 0] / (1.0 + w[..., 2])
        psi = -w[..., 1] / (1.0 + w[..., 2])
        inv_a = 2.0 / rmag - v2 / mu
        a = 1.0 / inv_a
        n = np.sqrt(mu * inv_a**3)
        ecc = ((v2 - mu / rmag)[..., None] * r - np.sum(r * v, axis=-1)[..., None] * v) / mu
        f, g = _frame(chi, psi)
        af = np.sum(ecc * f, axis=-1)
        ag = np.sum(ecc * g, axis=-1)
        x1 = np.sum(r * f, axis=-1)
        y1 = np.sum(r * g, axis=-1)
        s_ = np.sqrt(1.0 - af * af - ag * ag)
        beta = 1.0 / (1.0 + s_)
        cf = af + ((1.0 - af * af * beta) * x1 - af * ag * beta * y1) / (a * s_)
        sf = ag + ((1.0 - ag * ag * beta) * y1 - af * ag * beta * x1) / (a * s_)
        big_f = np.arctan2(sf, cf)
        lm = np.mod(big_f + ag * np.cos(big_f) - af * np.sin(big_f), 2.0 * np.pi)
    out = np.stack([n, af, ag, chi, psi, lm], axis=-1)
    bad = ~(inv_a > 0.0) | ~(af * af + ag * ag < 1.0) | ~np.isfinite(out).all(axis=-1)
    return np.where(bad[..., None], np.nan, out)


def equinoctial_jacobian(
    elements: NDArray, dt: NDArray | float = 0.0, mu: float = MU_EARTH
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """State X(dt) (..., 6) and Jacobian dX(dt)/dE0 (..., 6, 6) by complex step.

    Column k of the Jacobian is Im X(E0 + i h e_k) / h with h = 1e-30 (exact to round-off).
    """
    e = np.asarray(elements, dtype=np.float64)
    dt_ = np.asarray(dt, dtype=np.float64)
    shape = np.broadcast_shapes(e.shape[:-1], dt_.shape)
    e = np.broadcast_to(e, (*shape, 6))
    dt_ = np.broadcast_to(dt_, shape)
    pert = e[..., None, :] + 1j * _CSTEP * np.eye(6)
    xc = equinoctial_to_cartesian(pert, dt_[..., None], mu)
    jac = np.swapaxes(xc.imag / _CSTEP, -1, -2)
    return np.ascontiguousarray(np.real(xc[..., 0, :])), jac


def _unit(x: NDArray) -> NDArray:
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def reorient_retrograde(
    r1: NDArray, v1: NDArray, cov1: NDArray, r2: NDArray, v2: NDArray, cov2: NDArray
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray]:
    """States and covariances in an inertial frame where neither orbit is near retrograde.

    Shapes: r*, v* (B, 3) [m, m/s], cov* (B, 6, 6). For each event with an orbit inclined more
    than ``RETROGRADE_INCL_DEG`` the frame is rotated (a proper rotation M, r -> M r,
    v -> M v, C -> blockdiag(M, M) C blockdiag(M, M)^T) so that its z axis lies along
    w1 + w2 (the sum of the unit angular momenta): both orbits then have inclination
    <= 90 deg. Where w1 + w2 nearly vanishes (head-on orbits) the new z axis is r1 / |r1|,
    normal to both orbit planes at the conjunction (inclinations near 90 deg). Other events
    are returned unchanged (bit for bit). Returns the six arrays and M (B, 3, 3), the identity
    for the events left as they were (x_old = M^T x_new).
    """
    w1 = _unit(np.cross(r1, v1))
    w2 = _unit(np.cross(r2, v2))
    cos_max = np.cos(np.radians(RETROGRADE_INCL_DEG))
    need = (w1[:, 2] < cos_max) | (w2[:, 2] < cos_max)
    if not need.any():
        return r1, v1, cov1, r2, v2, cov2, np.broadcast_to(np.eye(3), (r1.shape[0], 3, 3))
    s = w1 + w2
    ns = np.linalg.norm(s, axis=-1, keepdims=True)
    z = np.where(ns > 0.1, s / np.where(ns > 0.0, ns, 1.0), _unit(r1))
    a = np.where(np.abs(z[:, :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    x = _unit(a - np.sum(a * z, axis=-1, keepdims=True) * z)
    y = np.cross(z, x)
    m = np.stack([x, y, z], axis=1)  # rows: the new axes in the old frame
    m = np.where(need[:, None, None], m, np.eye(3))
    m6 = np.zeros((m.shape[0], 6, 6))
    m6[:, :3, :3] = m6[:, 3:, 3:] = m

    def rot(v: NDArray) -> NDArray:
        return np.where(need[:, None], np.einsum("bij,bj->bi", m, v), v)

    def rot_c(c: NDArray) -> NDArray:
        return np.where(need[:, None, None], m6 @ c @ np.swapaxes(m6, 1, 2), c)

    return rot(r1), rot(v1), rot_c(cov1), rot(r2), rot(v2), rot_c(cov2), m
