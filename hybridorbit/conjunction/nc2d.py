"""2D-Nc: the 3D-Nc with the time integral done analytically (Laplace's method).

Hall, Baars & Casali (2023), "A Multistep Probability of Collision Computational Algorithm",
AAS 23-398, extending Hall (2021), "Expected Collision Rates for Tracked Satellites", J.
Spacecraft Rockets 58(3), 715-728. The relative Gaussians, the peak-overlap-point (POP)
expansion and the sphere flux are those of :mod:`hybridorbit.conjunction.nc3d`; only the time
integral differs:

1. t_min, the minimum of the zero-HBR modified Mahalanobis function Q0(t) = MD^2 + ln det A
   at the POP (two-body motion), is found from the rectilinear estimate by 3-point parabolas
   (t - delta, t, t + delta), delta the parabola's own time scale sigma.
2. At t_min - delta, t_min, t_min + delta each hard-body-sphere point u has
   Q_u(t) = (R u - r_u)^T A^-1 (R u - r_u) + ln det A; the three values give Q_u, Q_u', Q_u''.
3. With exp(-Q_u/2) treated as a Gaussian in t and the flux held at its t_min value,

       Nc = R^2 (2 pi)^-3/2 sum_u w_u F_u exp(-Q*_u / 2) sqrt(4 pi / Q_u''),
       Q*_u = Q_u - Q_u'^2 / (2 Q_u''),

   F_u = E[max(0, -u . v) | r = R u] the expected inflow at t_min (Lebedev 5810 points).

The approximation: each point's density is quadratic in time over the encounter (one
Gaussian time profile) and the flux is constant across it. It is exact for rectilinear motion
with constant covariances, where it is the 2D Pc (Hall 2021 sec. IV), and it departs from the
3D-Nc for extended or blended encounters (slow relative motion, a time profile that is not
one Gaussian, or rates accrued far from t_min).

Batched: every array leads with the event axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.conjunction.nc3d import (
    _CHUNK,
    _LEB_U,
    _LEB_W,
    FCLIP,
    _condition_on_position,
    _expected_inflow,
    _inv_clipped,
    _pop,
    curvilinear_q,
    equinoctial_gaussians,
)

__all__ = ["Nc2DResult", "nc2d_batch"]

Array = NDArray[Any]

TMIN_MAXITER: int = 40
TMIN_TOL: float = 1e-3
"""t_min convergence: the parabola step is below this fraction of its sigma."""
MAX_STEP: float = 3.0
"""Largest t_min step, in units of the current delta (the parabola is local)."""

_STENCIL: Array = np.array([-1.0, 0.0, 1.0])


@dataclass(frozen=True)
class Nc2DResult:
    """2D-Nc over a batch of events (arrays of shape (B,))."""

    pc: Array
    """Nc = Pc (clipped to <= 1); the estimate at the last iterate where not converged."""
    converged: NDArray[np.bool_]
    """t_min found (step below TMIN_TOL sigma, Q0'' > 0) and the POP converged at the stencil."""
    t_min_s: Array
    """Time of the minimum of Q0 relative to the nominal TCA [s]."""
    sigma_s: Array
    """Time scale of the encounter, (Q0''/2)^-1/2, the stencil half-width delta [s]."""
    n_iter: NDArray[np.int64]
    """Parabola steps taken to find t_min."""
    n_negative_curvature: NDArray[np.int64]
    """Sphere points with Q_u'' <= 0, integrated with Q0'' instead (of 5810)."""


def _rectilinear_start(r: Array, v: Array, cov_pos: Array, hbr: Array) -> tuple[Array, Array]:
    """Rectilinear minimum of Q0: t = -v^T A^-1 r / v^T A^-1 v and sigma_t = (v^T A^-1 v)^-1/2."""
    ainv, _ = _inv_clipped(cov_pos, (FCLIP * hbr) ** 2)
    r_ai_v = np.einsum("bi,bij,bj->b", r, ainv, v)
    v_ai_v = np.einsum("bi,bij,bj->b", v, ainv, v)
    return -r_ai_v / v_ai_v, 1.0 / np.sqrt(v_ai_v)


def _q0_parabola(
    t: Array, delta: Array, e1: Array, q1: Array, e2: Array, q2: Array, hbr: Array, mu: float
) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Q0 = c0 + c1 x + c2 x^2 through t + delta * (-1, 0, 1), x = (t' - t) / delta.

    Returns c1, c2 (B,) and whether the POP converged at all three times.
    """
    q, _, ok = curvilinear_q(t[:, None] + delta[:, None] * _STENCIL, e1, q1, e2, q2, hbr, mu)
    c1 = 0.5 * (q[:, 2] - q[:, 0])
    c2 = 0.5 * (q[:, 2] + q[:, 0]) - q[:, 1]
    return c1, c2, np.asarray(ok.all(axis=1), dtype=bool)


def _find_t_min(
    t0: Array, delta0: Array, e1: Array, q1: Array, e2: Array, q2: Array, hbr: Array, mu: float
) -> tuple[Array, Array, NDArray[np.bool_], NDArray[np.int64]]:
    """Minimum of Q0 by parabola steps: t_min [s], delta [s], converged, steps taken (B,)."""
    t, delta = t0.copy(), delta0.copy()
    conv = np.zeros(t.shape[0], dtype=bool)
    n_iter = np.zeros(t.shape[0], dtype=np.int64)
    act = np.arange(t.shape[0])
    for _ in range(TMIN_MAXITER):
        c1, c2, ok = _q0_parabola(
            t[act], delta[act], e1[act], q1[act], e2[act], q2[act], hbr[act], mu
        )
        convex = c2 > 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(convex, -c1 / (2.0 * c2), -np.sign(c1) * MAX_STEP)
            sigma = np.where(convex, delta[act] / np.sqrt(c2), delta[act])
        x = np.clip(x, -MAX_STEP, MAX_STEP)
        step = x * delta[act]
        done = ok & convex & (np.abs(step) <= TMIN_TOL * sigma)
        t[act] += np.where(ok, step, 0.0)
        delta[act] = np.where(ok, sigma, delta[act])
        n_iter[act] += 1
        conv[act[done]] = True
        # A POP failure at the stencil stops the search: its Q0 values are not to be trusted.
        act = act[~done & ok]
        if act.size == 0:
            break
    return t, delta, conv, n_iter


def _laplace_sphere(
    ru: Array, vu: Array, ps: Array, delta: Array, hbr: Array
) -> tuple[Array, NDArray[np.int64], NDArray[np.bool_]]:
    """Nc (B,) from the POP Gaussians at t_min + delta * (-1, 0, 1).

    Shapes: ru, vu (B, 3, 3) [m, m/s] (event, stencil time, axis), ps (B, 3, 6, 6), delta,
    hbr (B,) [s, m]. Returns Nc, the count of sphere points with Q_u'' <= 0 and whether the
    zero-HBR curvature Q0'' they fall back on is positive.
    """
    nb = ru.shape[0]
    rows = np.repeat(hbr, 3)
    ainv, logdet, bs, csp = _condition_on_position(ps.reshape(-1, 6, 6), rows)
    ainv, logdet = ainv.reshape(nb, 3, 3, 3), logdet.reshape(nb, 3)
    bs, csp = bs.reshape(nb, 3, 3, 3)[:, 1], csp.reshape(nb, 3, 3, 3)[:, 1]
    q0 = np.einsum("bki,bkij,bkj->bk", ru, ainv, ru) + logdet
    q0pp = (q0[:, 2] - 2.0 * q0[:, 1] + q0[:, 0]) / delta**2
    nc = np.empty(nb)
    n_neg = np.empty(nb, dtype=np.int64)
    u = _LEB_U
    for s in range(0, nb, _CHUNK):
        sl = slice(s, s + _CHUNK)
        d = delta[sl, None]
        dr = hbr[sl, None, None, None] * u - ru[sl, :, None, :]  # (m, 3, P, 3)
        qu = np.einsum("mkpi,mkij,mkpj->mkp", dr, ainv[sl], dr) + logdet[sl, :, None]
        qp = (qu[:, 2] - qu[:, 0]) / (2.0 * d)
        qpp = (qu[:, 2] - 2.0 * qu[:, 1] + qu[:, 0]) / d**2
        # Non-convex points (far tails, strongly curved motion) take the zero-HBR curvature.
        neg = ~(qpp > 0.0)
        n_neg[sl] = neg.sum(axis=1)
        qpp = np.where(neg, q0pp[sl, None], qpp)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            q_star = qu[:, 1] - qp**2 / (2.0 * qpp)
            time_int = np.exp(-0.5 * q_star) * np.sqrt(4.0 * np.pi / qpp)  # [s]
        time_int = np.where(qpp > 0.0, time_int, 0.0)
        mv = vu[sl, 1, None, :] + np.einsum("mij,mpj->mpi", bs[sl], dr[:, 1])
        flux = _expected_inflow(u, mv, csp[sl])
        nc[sl] = hbr[sl] ** 2 * np.sum(_LEB_W * flux * time_int, axis=-1)
    return nc * (2.0 * np.pi) ** -1.5, n_neg, q0pp > 0.0


def nc2d_batch(
    r1: Array,
    v1: Array,
    cov1: Array,
    r2: Array,
    v2: Array,
    cov2: Array,
    hbr: Array,
    mu: float = MU_EARTH,
) -> Nc2DResult:
    """Hall's 2D-Nc for B events at once (shapes and units as in :func:`nc3d_batch`).

    States are each object's mean at the nominal TCA; inputs are assumed validated (see
    :mod:`hybridorbit.conjunction.api`).
    """
    e1, q1, e2, q2 = equinoctial_gaussians(r1, v1, cov1, r2, v2, cov2, mu)
    t0, s0 = _rectilinear_start(r2 - r1, v2 - v1, cov1[:, :3, :3] + cov2[:, :3, :3], hbr)
    t_min, delta, conv, n_iter = _find_t_min(t0, s0, e1, q1, e2, q2, hbr, mu)
    nb = r1.shape[0]
    tk = t_min[:, None] + delta[:, None] * _STENCIL
    rows = np.repeat(np.arange(nb), 3)
    ru, vu, ps, _, ok = _pop(tk.ravel(), e1[rows], q1[rows], e2[rows], q2[rows], hbr[rows], mu)
    nc, n_neg, convex = _laplace_sphere(
        ru.reshape(nb, 3, 3), vu.reshape(nb, 3, 3), ps.reshape(nb, 3, 6, 6), delta, hbr
    )
    converged = conv & ok.reshape(nb, 3).all(axis=1) & convex & np.isfinite(nc)
    return Nc2DResult(
        pc=np.clip(nc, 0.0, 1.0),
        converged=converged,
        t_min_s=t_min,
        sigma_s=delta,
        n_iter=n_iter,
        n_negative_curvature=n_neg,
    )
