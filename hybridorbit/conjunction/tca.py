"""TCA refinement: move both mean states and covariances to the true time of closest approach.

A CDM's TCA is rounded (to the millisecond) and computed by another propagator; 2D methods
assume the states sit exactly at closest approach. Here the two-body mean motions are
propagated (equinoctial Kepler solution, :mod:`hybridorbit.conjunction.equinoctial`) to the
root of f(t) = (r2 - r1) . (v2 - v1) nearest the nominal TCA (Newton on f, with
f' = |v2 - v1|^2 + (r2 - r1) . (a2 - a1), a = -mu r / |r|^3), and each covariance is carried
with the two-body state transition matrix Phi(t) = J(t) J(0)^-1, J = dX/dE0
(NASA CARA's "Pc2D" adjusts states to the exact TCA in the same way; Hall 2021 sec. II).

Shapes: batch-first, r, v (B, 3) [m, m/s], cov (B, 6, 6) ECI.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.conjunction.equinoctial import (
    cartesian_to_equinoctial,
    equinoctial_jacobian,
    reorient_retrograde,
)

__all__ = ["RefinedTCA", "refine_tca"]

Array = NDArray[Any]

_NEWTON_ITERS: int = 8


@dataclass(frozen=True)
class RefinedTCA:
    """States and covariances at the refined TCA (arrays with a leading batch axis)."""

    dt_s: Array
    """Refined TCA minus nominal TCA [s]."""
    x1: Array
    """Primary (r, v) (B, 6) [m, m/s]."""
    cov1: Array
    """Primary covariance (B, 6, 6)."""
    x2: Array
    """Secondary (r, v) (B, 6)."""
    cov2: Array
    """Secondary covariance (B, 6, 6)."""


def refine_tca(
    r1: Array, v1: Array, cov1: Array, r2: Array, v2: Array, cov2: Array, mu: float = MU_EARTH
) -> RefinedTCA:
    """Propagate both objects to the two-body TCA nearest the nominal one.

    Near-retrograde orbits are propagated in the frame of :func:`reorient_retrograde`; the
    results are rotated back to the input frame.
    """
    r1, v1, cov1, r2, v2, cov2, m = reorient_retrograde(r1, v1, cov1, r2, v2, cov2)
    e1 = cartesian_to_equinoctial(np.concatenate([r1, v1], axis=-1), mu)
    e2 = cartesian_to_equinoctial(np.concatenate([r2, v2], axis=-1), mu)
    _, j10 = equinoctial_jacobian(e1, 0.0, mu)
    _, j20 = equinoctial_jacobian(e2, 0.0, mu)
    dr, dv = r2 - r1, v2 - v1
    t = -np.sum(dr * dv, axis=-1) / np.sum(dv * dv, axis=-1)
    for _ in range(_NEWTON_ITERS):
        x1, _ = equinoctial_jacobian(e1, t, mu)
        x2, _ = equinoctial_jacobian(e2, t, mu)
        dr, dv = x2[:, :3] - x1[:, :3], x2[:, 3:] - x1[:, 3:]
        a1 = -mu * x1[:, :3] / np.linalg.norm(x1[:, :3], axis=-1)[:, None] ** 3
        a2 = -mu * x2[:, :3] / np.linalg.norm(x2[:, :3], axis=-1)[:, None] ** 3
        f = np.sum(dr * dv, axis=-1)
        fp = np.sum(dv * dv, axis=-1) + np.sum(dr * (a2 - a1), axis=-1)
        t = t - f / fp
    x1, j1 = equinoctial_jacobian(e1, t, mu)
    x2, j2 = equinoctial_jacobian(e2, t, mu)
    phi1 = j1 @ np.linalg.inv(j10)
    phi2 = j2 @ np.linalg.inv(j20)
    c1 = phi1 @ cov1 @ np.swapaxes(phi1, -1, -2)
    c2 = phi2 @ cov2 @ np.swapaxes(phi2, -1, -2)
    # Back to the input frame (M^T; exact identity where nothing was rotated).
    mt = np.swapaxes(m, -1, -2)
    m6t = np.zeros((mt.shape[0], 6, 6))
    m6t[:, :3, :3] = m6t[:, 3:, 3:] = mt
    x1 = np.concatenate(
        [np.einsum("bij,bj->bi", mt, x1[:, :3]), np.einsum("bij,bj->bi", mt, x1[:, 3:])], axis=1
    )
    x2 = np.concatenate(
        [np.einsum("bij,bj->bi", mt, x2[:, :3]), np.einsum("bij,bj->bi", mt, x2[:, 3:])], axis=1
    )
    c1 = m6t @ c1 @ np.swapaxes(m6t, -1, -2)
    c2 = m6t @ c2 @ np.swapaxes(m6t, -1, -2)
    return RefinedTCA(
        dt_s=t,
        x1=x1,
        cov1=0.5 * (c1 + np.swapaxes(c1, -1, -2)),
        x2=x2,
        cov2=0.5 * (c2 + np.swapaxes(c2, -1, -2)),
    )
