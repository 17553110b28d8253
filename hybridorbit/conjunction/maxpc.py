"""Maximum-Pc bounds: the largest 2D Pc over what is not known about the covariances.

Two bounds, both on the Foster 2D integral (:func:`hybridorbit.conjunction.probability`):

- :func:`maxpc_dilution` ("maxpc_dilution"): both covariances known in shape but not in size;
  the largest Pc over one scale factor k on both, k^2 C (the covariance-dilution bound of
  Alfano 2005, "Relating position uncertainty to maximum conjunction probability",
  J. Astronaut. Sci. 53(2)).
- :func:`maxpc_frisbee` ("maxpc"): one object's covariance unknown (Frisbee 2015, "An upper
  bound on high speed satellite collision probability when only one object has position
  uncertainty information", AAS 15-717; NASA CARA's FrisbeeMaxPc). In the encounter plane,
  with miss vector r (|r| = rho, u = r / rho) and the known object's plane covariance C, the
  unknown one is taken as the worst-case rank-1 V u u^T along the miss. With
  Ka^2 = r^T C^-1 r and w = 1 + V u^T C^-1 u, the combined covariance has Mahalanobis
  distance Ka^2 / w and determinant det(C) w, so the small-HBR Pc is proportional to
  exp(-Ka^2 / (2 w)) / sqrt(w), largest at w = Ka^2:
  V_c = rho^2 (Ka^2 - 1) / Ka^2 when Ka > 1, V_c = 0 otherwise (adding covariance along the
  miss then only dilutes). Pc = the Foster integral with C + V u u^T at V_c, in the
  small-HBR limit R^2 exp(-1/2) / (2 sqrt(det C) Ka); for a hard body not small against the
  combined sigma the integral's own maximum over V (a 1D golden-section search around V_c)
  is returned, so that no V >= 0 along the miss gives more.

Batched over events (leading axis). The unknown covariance is marked by an all-zero
position block; with both known, each is treated as unknown in turn and the larger bound is
returned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from hybridorbit.conjunction.probability import (
    collision_probability_2d,
    encounter_frame,
    foster_at_tca,
    miss_at_nominal_tca,
    remediate_covariance,
)

__all__ = ["FrisbeeBound", "maxpc_dilution", "maxpc_frisbee", "unknown_covariance"]

Array = NDArray[Any]


def unknown_covariance(cov: Array) -> Array:
    """(B,) True where the (B, 6, 6) covariance's position block is all zero (not known)."""
    return np.all(np.asarray(cov)[:, :3, :3] == 0.0, axis=(1, 2))


# ---------------------------------------------------------------------------------------------
# Covariance dilution (Alfano 2005)
# ---------------------------------------------------------------------------------------------


def maxpc_dilution(
    r1: Array, v1: Array, c1: Array, r2: Array, v2: Array, c2: Array, hbr: Array
) -> tuple[Array, Array]:
    """Largest Foster Pc over k^2 C, k in [1e-3, 1e3]: a log grid, then Brent on log10 k.

    Shapes (B, 3), (B, 6, 6), (B,); vectorised over the batch on the grid. Returns Pc (B,)
    and the maximising k (B,).
    """
    grid = np.logspace(-3.0, 3.0, 61)
    nb = r1.shape[0]
    rep = np.repeat(np.arange(nb), grid.size)
    scale = np.tile(grid**2, nb)
    vals = foster_at_tca(r1[rep], v1[rep], c1[rep], r2[rep], v2[rep], c2[rep], hbr[rep], scale)
    vals = vals.reshape(nb, grid.size)
    pcs, ks = vals.max(axis=1), grid[np.argmax(vals, axis=1)]
    for b in range(nb):
        i = int(np.argmax(vals[b]))
        sl = slice(b, b + 1)

        def neg_pc(lk: float, sl: slice = sl) -> float:
            k2 = 10.0 ** (2.0 * lk)
            args = (r1[sl], v1[sl], c1[sl], r2[sl], v2[sl], c2[sl], hbr[sl])
            return -float(foster_at_tca(*args, k2)[0])

        lo = np.log10(grid[max(i - 1, 0)])
        hi = np.log10(grid[min(i + 1, grid.size - 1)])
        res = minimize_scalar(neg_pc, bounds=(lo, hi), method="bounded", options={"xatol": 1e-6})
        if -float(res.fun) > pcs[b]:
            pcs[b], ks[b] = -float(res.fun), 10.0 ** float(res.x)
    return pcs, ks


# ---------------------------------------------------------------------------------------------
# One covariance unknown (Frisbee 2015)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FrisbeeBound:
    """Frisbee's maximum Pc of B events."""

    pc: Array
    """(B,) the bound."""
    unknown: Array
    """(B,) 1 or 2: the object whose covariance was treated as unknown for ``pc``."""
    v: Array
    """(B,) the variance along the miss at the maximum [m^2]."""
    v_c: Array
    """(B,) its small-HBR value rho^2 (Ka^2 - 1) / Ka^2 [m^2] (0 when Ka <= 1)."""
    ka: Array
    """(B,) Mahalanobis distance of the miss under the known covariance alone."""
    pc_other: Array
    """(B,) the bound with the other covariance treated as unknown; NaN when only one known."""


_GOLDEN = 0.5 * (math.sqrt(5.0) - 1.0)
_GOLDEN_ITERS = 60  # bracket of width <= 6 in ln w shrinks to < 1e-11


def frisbee_plane(miss_2d: Array, cov_2d: Array, hbr: Array) -> tuple[Array, ...]:
    """Pc, V, V_c, Ka from encounter-plane misses (B, 2) [m], known covariances (B, 2, 2) [m^2].

    V_c is the small-HBR maximiser (module docstring). When HBR is not small against the
    combined sigma the Foster Pc's own maximum over V moves a little away from V_c, so the
    Pc is maximised over w = 1 + V u^T C^-1 u by golden section on ln w in
    [max(0, ln Ka^2 - 3), ln max(Ka^2, 1) + 3] (vectorised over the batch), and the best of
    that, V_c and V = 0 is returned with its V.
    """
    c = remediate_covariance(cov_2d)
    rho = np.linalg.norm(miss_2d, axis=-1)
    safe = rho > 0.0
    u = np.where(safe[:, None], miss_2d / np.where(safe, rho, 1.0)[:, None], [0.0, 1.0])
    a = np.einsum("bi,bi->b", u, np.linalg.solve(c, u[..., None])[..., 0])  # u^T C^-1 u
    ka2 = rho**2 * a
    v_c = np.where(ka2 > 1.0, rho**2 * (ka2 - 1.0) / np.where(ka2 > 1.0, ka2, 1.0), 0.0)
    uu = u[:, :, None] * u[:, None, :]

    def pc_at(v: Array) -> Array:
        return np.atleast_1d(collision_probability_2d(miss_2d, c + v[:, None, None] * uu, hbr))

    def v_of(lnw: Array) -> Array:
        return np.maximum(np.expm1(lnw), 0.0) / a

    lnk = np.log(np.maximum(ka2, 1.0))
    lo, hi = np.maximum(lnk - 3.0, 0.0), lnk + 3.0
    x1, x2 = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
    f1, f2 = pc_at(v_of(x1)), pc_at(v_of(x2))
    for _ in range(_GOLDEN_ITERS):
        left = f1 >= f2  # the maximum lies in [lo, x2]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        x2n = np.where(left, x1, lo + _GOLDEN * (hi - lo))
        x1n = np.where(left, hi - _GOLDEN * (hi - lo), x2)
        xn = np.where(left, x1n, x2n)
        fn = pc_at(v_of(xn))
        f2, f1 = np.where(left, f1, fn), np.where(left, fn, f2)
        x1, x2 = x1n, x2n
    cand_v = np.stack([np.zeros_like(v_c), v_c, v_of(np.where(f1 >= f2, x1, x2))])
    cand_pc = np.stack([pc_at(cand_v[0]), pc_at(cand_v[1]), np.maximum(f1, f2)])
    best = np.argmax(cand_pc, axis=0)
    take = np.arange(best.size)
    return cand_pc[best, take], cand_v[best, take], v_c, np.sqrt(ka2)


def maxpc_frisbee(
    r1: Array, v1: Array, c1: Array, r2: Array, v2: Array, c2: Array, hbr: Array
) -> FrisbeeBound:
    """Frisbee's maximum Pc with one covariance unknown (see the module docstring).

    Shapes (B, 3), (B, 6, 6), (B,). A covariance whose position block is all zero is the
    unknown one; with both known, the bound is computed with each treated as unknown in
    turn and the larger returned. Both unknown in one event raises ValueError.
    """
    z1, z2 = unknown_covariance(c1), unknown_covariance(c2)
    if np.any(z1 & z2):
        raise ValueError("cov1, cov2: both all zero (allowed: at most one unknown covariance)")
    frame = encounter_frame(r2 - r1, v2 - v1)
    miss = np.einsum("bij,bj->bi", frame, miss_at_nominal_tca(r2 - r1, v2 - v1))
    ft = np.swapaxes(frame, 1, 2)
    # Object 1 unknown: the known covariance is object 2's, and the reverse.
    pcs, vs, vcs, kas = [], [], [], []
    for known, unknown_here in ((c2, z2), (c1, z1)):
        cov = frame @ known[:, :3, :3] @ ft
        # Events where this object's covariance is the unknown one get a placeholder.
        cov = np.where(unknown_here[:, None, None], np.eye(2), cov)
        pc, v, v_c, ka = frisbee_plane(miss, cov, hbr)
        pcs.append(np.where(unknown_here, -1.0, pc))
        vs.append(v)
        vcs.append(v_c)
        kas.append(ka)
    pc_u1, pc_u2 = pcs
    take2 = pc_u2 > pc_u1
    pc = np.where(take2, pc_u2, pc_u1)
    other = np.where(take2, pc_u1, pc_u2)
    return FrisbeeBound(
        pc=pc,
        unknown=np.where(take2, 2, 1),
        v=np.where(take2, vs[1], vs[0]),
        v_c=np.where(take2, vcs[1], vcs[0]),
        ka=np.where(take2, kas[1], kas[0]),
        pc_other=np.where(other < 0.0, np.nan, other),
    )
