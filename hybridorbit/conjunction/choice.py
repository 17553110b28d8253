"""Choosing between the 2D (encounter-plane) and the 3D-Nc methods, event by event.

The 2D methods assume a short, rectilinear encounter at TCA (Foster & Estes 1992; Chan 2008
ch. 2). Three indicators test that for the event at hand, as the literature defines them:

- ``extended``: the encounter duration, 2 dtau, against the shorter orbital period P. The
  rectilinear duration is the Coppola (2012b) span of the position Mahalanobis distance along
  the relative motion, dtau = sqrt(2) erfcinv(gamma) sigma_t with sigma_t = (v^T A^-1 v)^-1/2
  the time scale of the covariance across the encounter (gamma = 1e-16). Index
  min(1, 2 dtau / P).
- ``offset``: how far the encounter sits from the nominal TCA, min(1, max|Ta|, |Tb| / P).
- ``inaccurate``: how much curvature (two-body motion of the means and covariances, the change
  of relative velocity and covariance over the encounter) changes Pc in the small-HBR limit.
  Hall's (2021) modified Mahalanobis function Q(t) = MD^2(t) + ln det A(t), taken at the peak
  overlap point at T - sigma_t, T, T + sigma_t, is fitted by a parabola; with the rate
  proportional to exp(-Q/2) |v|, the curvilinear-to-rectilinear Pc ratio is
  exp(-(Qc_min - Qr_min) / 2) (sigma_c |v_c|) / (sigma_t |v|). Index min(1, |ratio - 1|).

These are the indicators of NASA CARA's 2D-Pc usage-violation analysis (UsageViolationPc2D,
CARA Analysis Tools 2023, after Coppola 2012b and Hall 2021); the cut-offs are CARA's
recommended ones (extended 0.02, offset 0.01, inaccurate 0.02), fixed before looking at any
event. 2D is chosen only when all three are below their cut-off; otherwise 3D-Nc.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import erfcinv

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.conjunction.nc3d import (
    FCLIP,
    GAMMA,
    _inv_clipped,
    curvilinear_q,
    equinoctial_gaussians,
)

__all__ = ["EXTENDED_MAX", "INACCURATE_MAX", "OFFSET_MAX", "MethodChoice", "choose_method"]

Array = NDArray[Any]

EXTENDED_MAX: float = 0.02
OFFSET_MAX: float = 0.01
INACCURATE_MAX: float = 0.02


@dataclass(frozen=True)
class MethodChoice:
    """The choice for a batch of events (arrays of shape (B,))."""

    use_2d: NDArray[np.bool_]
    extended: Array
    offset: Array
    inaccurate: Array
    reasons: tuple[str, ...]


def choose_method(
    r1: Array,
    v1: Array,
    cov1: Array,
    r2: Array,
    v2: Array,
    cov2: Array,
    hbr: Array,
    mu: float = MU_EARTH,
) -> MethodChoice:
    """2D or 3D-Nc for each of B events (shapes as in :func:`nc3d_batch`)."""
    r, v = r2 - r1, v2 - v1
    a = cov1[:, :3, :3] + cov2[:, :3, :3]
    ainv, logdet = _inv_clipped(0.5 * (a + np.swapaxes(a, 1, 2)), (FCLIP * hbr) ** 2)
    r_ai_r = np.einsum("bi,bij,bj->b", r, ainv, r)
    r_ai_v = np.einsum("bi,bij,bj->b", r, ainv, v)
    v_ai_v = np.einsum("bi,bij,bj->b", v, ainv, v)
    t_rl = -r_ai_v / v_ai_v
    s_rl = 1.0 / np.sqrt(v_ai_v)
    dtau = s_rl * np.sqrt(2.0) * float(erfcinv(GAMMA))
    e1, q1, e2, q2 = equinoctial_gaussians(r1, v1, cov1, r2, v2, cov2, mu)
    period = 2.0 * np.pi / np.minimum(e1[:, 0], e2[:, 0])
    extended = np.minimum(1.0, 2.0 * dtau / period)
    offset = np.minimum(1.0, np.maximum(np.abs(t_rl - dtau), np.abs(t_rl + dtau)) / period)
    t = t_rl[:, None] + s_rl[:, None] * np.array([-1.0, 0.0, 1.0])
    qc, vc, ok = curvilinear_q(t, e1, q1, e2, q2, hbr, mu)
    qr_min = r_ai_r - r_ai_v**2 / v_ai_v + logdet
    # Parabola through the three points: Q(t) = c0 + c1 x + c2 x^2, x = (t - T) / s.
    c1 = 0.5 * (qc[:, 2] - qc[:, 0])
    c2 = 0.5 * (qc[:, 2] + qc[:, 0]) - qc[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        qc_min = qc[:, 1] - c1**2 / (4.0 * c2)
        sig_ratio = np.sqrt(1.0 / c2)  # sigma_c / s_rl: the rectilinear parabola has c2 = 1
        ratio = np.exp(-0.5 * (qc_min - qr_min)) * sig_ratio * vc[:, 1] / np.linalg.norm(v, axis=1)
        inaccurate = np.minimum(1.0, np.abs(ratio - 1.0))
    inaccurate = np.where(ok.all(axis=1) & (c2 > 0.0) & np.isfinite(inaccurate), inaccurate, 1.0)
    use_2d = (extended <= EXTENDED_MAX) & (offset <= OFFSET_MAX) & (inaccurate <= INACCURATE_MAX)
    reasons = []
    for i in range(r.shape[0]):
        vals = (
            f"extended={extended[i]:.3g} (max {EXTENDED_MAX:g}), offset={offset[i]:.3g} "
            f"(max {OFFSET_MAX:g}), inaccurate={inaccurate[i]:.3g} (max {INACCURATE_MAX:g})"
        )
        if use_2d[i]:
            reasons.append(f"2D assumptions hold: {vals}")
        else:
            broken = [
                name
                for name, val, cut in (
                    ("extended", extended[i], EXTENDED_MAX),
                    ("offset", offset[i], OFFSET_MAX),
                    ("inaccurate", inaccurate[i], INACCURATE_MAX),
                )
                if val > cut
            ]
            reasons.append(f"2D assumptions broken ({', '.join(broken)}): {vals}")
    return MethodChoice(use_2d, extended, offset, inaccurate, tuple(reasons))
